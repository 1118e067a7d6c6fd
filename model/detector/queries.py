"""Where the decoder's queries start: reference points from 2D priors or lidar, and the
object-level query priors (paper, Sec. III-B and III-C).

- Location priors: for every 2D detection, reference points along the camera ray through its box
  centroid, every ``step`` metres of z-depth up to ``max_depth``.
- Depth-guided location priors (beyond the paper, its future work): the same rays, with a few
  points placed where the depth prior puts the object (the depth map under the 2D box) and spread
  by how much that depth varies there, instead of every ``step`` metres.
- Lidar ablation: lidar returns sub-sampled uniformly over the ground plane as reference points.
- Query priors: the semantic, depth and feature maps cropped by the 2D box, weighted by the box
  class's semantic channel and pooled, with the class, objectness and box parameters appended.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from model.classes import semantic_channel
from model.detector.trace import FROM_LIDAR, FROM_RAY, QueryOrigins
from model.priors.interface import MAX_DEPTH, Detections2D


def box_centres(boxes: torch.Tensor) -> torch.Tensor:
    """Centroids ``[M, 2]`` (u, v pixels) of xyxy boxes ``[M, 4]``."""
    return 0.5 * (boxes[:, :2] + boxes[:, 2:])


def ray_reference_points(
    detections: list[Detections2D],
    K: torch.Tensor,
    T_ego_cam: torch.Tensor,
    step: float = 5.0,
    max_depth: float = 60.0,
    max_rays: int = 60,
) -> tuple[torch.Tensor, QueryOrigins]:
    """Reference points ``[R * S, 3]`` (ego frame, metres) along the rays through the centroids of
    the ``max_rays`` best-scoring 2D detections (all cameras; ties go to the larger box), at
    z-depths ``step, 2 step, ..., <= max_depth``; and their origins. ``K`` [N_cam, 3, 3],
    ``T_ego_cam`` [N_cam, 4, 4]."""
    device = K.device
    depths = torch.arange(1, int(max_depth / step + 1e-6) + 1, dtype=torch.float32, device=device) * step  # (s,)
    cam, det, uv = best_detections(detections, max_rays, device)
    if not len(cam):
        return _no_rays(device)
    return _points_on_rays(uv, cam, det, K, T_ego_cam, depths.expand(len(cam), -1))


def best_detections(
    detections: list[Detections2D], max_rays: int, device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``max_rays`` best-scoring detections of all cameras (ties go to the larger box):
    their cameras ``[R]``, indices within the camera ``[R]`` and box centroids ``[R, 2]`` pixels."""
    cams, dets, centres, scores, areas = [], [], [], [], []
    for c, det in enumerate(detections):
        if len(det):
            cams.append(torch.full((len(det),), c, dtype=torch.long, device=device))
            dets.append(torch.arange(len(det), device=device))
            centres.append(box_centres(det.boxes.float()))
            scores.append(det.scores.float())
            b = det.boxes.float()
            areas.append((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))
    if not cams:
        none = torch.zeros(0, dtype=torch.long, device=device)
        return none, none.clone(), torch.zeros(0, 2, device=device)
    cam, det, uv, score, area = (torch.cat(x) for x in (cams, dets, centres, scores, areas))
    # Best score first; among equal scores (the oracle gives every box 1) the larger box first, so
    # that a cut at max_rays drops distant objects rather than whole cameras.
    by_area = torch.argsort(area, descending=True, stable=True)
    keep = by_area[torch.argsort(score[by_area], descending=True, stable=True)][:max_rays]
    return cam[keep], det[keep], uv[keep]


def _rays(uv: torch.Tensor, cam: torch.Tensor, K: torch.Tensor, T_ego_cam: torch.Tensor):
    """Per pixel ``uv`` [R, 2] of camera ``cam`` [R]: the ray direction in the ego frame scaled to
    unit z-depth ``[R, 3]``, and the camera centre ``[R, 3]``."""
    pix = torch.cat([uv, torch.ones(len(uv), 1, device=uv.device)], dim=1)  # (r, 3)
    rays_cam = torch.einsum("rij,rj->ri", torch.linalg.inv(K[cam]), pix)  # z component 1
    return torch.einsum("rij,rj->ri", T_ego_cam[cam, :3, :3], rays_cam), T_ego_cam[cam, :3, 3]


#: The most depth-guided points a ray may have: as many as the 5 m sampling's twelve.
MAX_DEPTH_POINTS = 12


def depth_offsets(points: int) -> torch.Tensor:
    """Where a ray's ``points`` depth-guided points sit, in multiples of the prior's spread about
    its depth: one spread apart, centred (4 points: -1.5, -0.5, 0.5, 1.5)."""
    return torch.arange(points, dtype=torch.float32) - (points - 1) / 2


#: The least spread (fraction of the depth, and metres) a ray's points are placed with: a depth
#: map that is flat under a box is not certain to a centimetre.
MIN_SPREAD, MIN_SPREAD_M = 0.08, 0.5


def box_depths(
    det: Detections2D, depth: torch.Tensor, image_size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The depth prior under each box of one camera: the median z-depth (metres) of the depth
    map's cells in the central half of the box (the box's edges hold background), and its spread,
    1.4826 times the median absolute deviation (a standard deviation for normal noise), at least
    :data:`MIN_SPREAD` of the depth and :data:`MIN_SPREAD_M`. ``depth`` [1, h, w] in [0, 1] (z-depth
    / MAX_DEPTH). Returns ``[M]`` and ``[M]``."""
    H, W = image_size
    h, w = depth.shape[-2:]
    flat = depth.reshape(h, w) * MAX_DEPTH
    medians, spreads = [], []
    for x0, y0, x1, y1 in det.boxes.float().tolist():
        cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4
        # map cells whose centres lie in the central half, at least the centroid's cell
        j0, j1 = (int(round((cx - hw) * w / W - 0.5)), int(round((cx + hw) * w / W - 0.5)))
        i0, i1 = (int(round((cy - hh) * h / H - 0.5)), int(round((cy + hh) * h / H - 0.5)))
        j0, j1 = sorted((min(max(j0, 0), w - 1), min(max(j1, 0), w - 1)))
        i0, i1 = sorted((min(max(i0, 0), h - 1), min(max(i1, 0), h - 1)))
        cells = flat[i0 : i1 + 1, j0 : j1 + 1].reshape(-1)
        d = cells.median()
        medians.append(d)
        spreads.append(1.4826 * (cells - d).abs().median())
    if not medians:
        return torch.zeros(0), torch.zeros(0)
    d, s = torch.stack(medians), torch.stack(spreads)
    return d, torch.maximum(s, torch.clamp(MIN_SPREAD * d, min=MIN_SPREAD_M))


def depth_reference_points(
    detections: list[Detections2D],
    depth: torch.Tensor,
    image_size: tuple[int, int],
    K: torch.Tensor,
    T_ego_cam: torch.Tensor,
    points: int = 4,
    max_depth: float = 60.0,
    max_rays: int = 60,
) -> tuple[torch.Tensor, QueryOrigins]:
    """Reference points ``[R * points, 3]`` (ego frame, metres) on the rays of
    :func:`ray_reference_points` (the same detections, in the same order), ``points`` of them per
    ray at the z-depths the depth prior gives (:func:`box_depths`): its depth plus
    :func:`depth_offsets` times its spread, clipped to 1 m .. ``max_depth``. ``depth`` [N_cam, 1,
    h, w] in [0, 1]; ``image_size`` (H, W) pixels."""
    if not 1 <= points <= MAX_DEPTH_POINTS:
        raise ValueError(f"depth_points: expected 1 to {MAX_DEPTH_POINTS} points a ray, got {points}")
    device = K.device
    cam, det, uv = best_detections(detections, max_rays, device)
    if not len(cam):
        return _no_rays(device)
    per_camera = [box_depths(d, depth[c], image_size) if len(d) else None for c, d in enumerate(detections)]
    d = torch.stack([per_camera[c][0][k] for c, k in zip(cam.tolist(), det.tolist())]).to(device)  # (r,)
    spread = torch.stack([per_camera[c][1][k] for c, k in zip(cam.tolist(), det.tolist())]).to(device)
    offsets = depth_offsets(points).to(device)
    depths = (d[:, None] + spread[:, None] * offsets[None, :]).clamp(1.0, max_depth)  # (r, points)
    return _points_on_rays(uv, cam, det, K, T_ego_cam, depths)


def _points_on_rays(uv, cam, det, K, T_ego_cam, depths: torch.Tensor) -> tuple[torch.Tensor, QueryOrigins]:
    """Reference points ``[R * S, 3]`` at z-depths ``depths`` [R, S] along the rays through the
    pixels ``uv`` [R, 2] of cameras ``cam`` [R] (detection ``det`` [R] there), and their origins."""
    rays_ego, origins = _rays(uv, cam, K, T_ego_cam)
    points = origins[:, None, :] + depths[:, :, None] * rays_ego[:, None, :]  # (r, s, 3)
    return points.reshape(-1, 3), _ray_origins(cam.cpu(), det.cpu(), depths.shape[1])


def _no_rays(device) -> tuple[torch.Tensor, QueryOrigins]:
    """No reference points and no origins: a frame without 2D detections."""
    none = torch.zeros(0, dtype=torch.long)
    return torch.zeros(0, 3, device=device), _ray_origins(none, none, 0)


def _ray_origins(cam: torch.Tensor, det: torch.Tensor, steps: int) -> QueryOrigins:
    """Origins (on the CPU, like all :class:`QueryOrigins`) of ``steps`` queries per ray."""
    n = len(cam) * steps
    return QueryOrigins(
        kind=torch.full((n,), FROM_RAY, dtype=torch.long),
        camera=cam.repeat_interleave(steps),
        detection=det.repeat_interleave(steps),
        step=torch.arange(steps).repeat(len(cam)),
        lidar_index=torch.full((n,), -1, dtype=torch.long),
    )


#: Side (metres) of the BEV cells the lidar ablation draws its reference points from.
LIDAR_CELL = 2.0


def lidar_reference_points(
    points: torch.Tensor, num: int, seed: int = 0, cell: float = LIDAR_CELL
) -> tuple[torch.Tensor, QueryOrigins]:
    """``num`` lidar returns ``[num, 3]`` sub-sampled uniformly over the ground plane, and their
    origins; deterministic for ``seed``.

    ``points`` [P, 3+] ego frame. One return is drawn from each occupied ``cell`` x ``cell`` m BEV
    cell, then ``num`` of those cells at random. Drawing returns uniformly instead would spend the
    queries where the lidar is dense (the road next to the car) and leave distant objects with
    none: on validation worlds, 480 uniform returns put the nearest reference point within 4 m of
    65 % of the objects, 480 returns of 2 m cells within 4 m of 98 %.
    """
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(points), generator=g)
    key = torch.floor(points[perm, :2].double() / cell).long()  # (p, 2) cell of each return, in random order
    _, inverse = torch.unique(key, dim=0, return_inverse=True)
    first = torch.full((int(inverse.max()) + 1 if len(inverse) else 0,), len(perm), dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(len(perm)), reduce="amin")  # first return of each cell
    cells = perm[first]
    idx = cells[torch.randperm(len(cells), generator=g)[:num]].sort().values
    n = len(idx)
    none = torch.full((n,), -1, dtype=torch.long)
    origins = QueryOrigins(torch.full((n,), FROM_LIDAR, dtype=torch.long), none, none.clone(), none.clone(), idx)
    return points[idx, :3].float(), origins


def query_prior_inputs(
    detections: list[Detections2D],
    semantic: torch.Tensor,
    depth: torch.Tensor,
    features: torch.Tensor,
    image_size: tuple[int, int],
    num_classes: int = 2,
) -> torch.Tensor:
    """Object-level inputs ``[M_total, C + 3 + 1 + num_classes + 1 + 4]`` of the query priors, one
    row per detection in camera order (the order :func:`ray_reference_points` indexes into).

    Per detection: the feature, semantic and depth maps are cropped by its box (the cells of
    ``features``' grid whose centres lie in the box, at least the cell of its centroid), weighted
    by the semantic probability of the box's class and averaged; then the class one-hot, the
    objectness and the box (centre and size divided by the image size) are appended.
    ``semantic`` [N_cam, 3, h, w], ``depth`` [N_cam, 1, h, w], ``features`` [N_cam, C, h', w'].
    """
    H, W = image_size
    n_cam, _, hf, wf = features.shape
    device = features.device
    # Semantic and depth at the feature grid, so all three maps share one set of cells.
    sem = F.adaptive_avg_pool2d(semantic, (hf, wf))
    dep = F.adaptive_avg_pool2d(depth, (hf, wf))
    maps = torch.cat([features, sem, dep], dim=1).flatten(2)  # (n, c + 4, hf * wf)
    stride_y, stride_x = H / hf, W / wf
    cy = torch.arange(hf, dtype=torch.float32, device=device) * stride_y + (stride_y - 1) / 2  # cell centres, px
    cx = torch.arange(wf, dtype=torch.float32, device=device) * stride_x + (stride_x - 1) / 2
    rows = []
    for c, det in enumerate(detections):
        if not len(det):
            continue
        b = det.boxes.float()
        inside = (
            (cx[None, None, :] >= b[:, 0, None, None])
            & (cx[None, None, :] <= b[:, 2, None, None])
            & (cy[None, :, None] >= b[:, 1, None, None])
            & (cy[None, :, None] <= b[:, 3, None, None])
        ).flatten(1)  # (m, hf * wf)
        centre = box_centres(b)
        j = ((centre[:, 0] - (stride_x - 1) / 2) / stride_x).round().clamp(0, wf - 1).long()
        i = ((centre[:, 1] - (stride_y - 1) / 2) / stride_y).round().clamp(0, hf - 1).long()
        inside[torch.arange(len(b), device=device), i * wf + j] = True
        channel = torch.tensor([semantic_channel(int(k)) for k in det.classes.tolist()], device=device)
        weight = inside.float() * sem[c].flatten(1)[channel]  # (m, cells): class probability in the box
        weight = weight + 1e-6 * inside.float()  # a box on no cell of its class still averages its cells
        pooled = (weight @ maps[c].T) / weight.sum(1, keepdim=True)  # (m, c + 4)
        one_hot = F.one_hot(det.classes.long(), num_classes).float()
        box = torch.stack([centre[:, 0] / W, centre[:, 1] / H, (b[:, 2] - b[:, 0]) / W, (b[:, 3] - b[:, 1]) / H], 1)
        rows.append(torch.cat([pooled, one_hot, det.scores.float()[:, None], box], dim=1))
    width = features.shape[1] + 4 + num_classes + 1 + 4
    return torch.cat(rows) if rows else torch.zeros(0, width, device=device)
