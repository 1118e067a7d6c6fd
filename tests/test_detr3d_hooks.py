"""docs/trace-format.md's DETR3D hook sets, run as the doc writes them, on a module tree with
DETR3D's module names and calling conventions: the trace they record reads back (trace_file.py,
TraceDetector) as the boxes and scores put into the head, and as the references, sampling
locations, visibility and weights that DETR3D's own ``feature_sampling`` computed.

The toy follows ``Detr3DCrossAtten``, ``Detr3DTransformerDecoder`` and ``Detr3DHead`` of
WangYueFt/detr3d (mmdet3d 0.17) and mmdet3d 1.x's ``projects/DETR3D``, which share them: mmcv's
layer passes ``reference_points`` (a sigmoid's output, normalised to ``pc_range``) as a keyword to
``attentions[1]``; ``attention_weights`` is a Linear whose output is viewed as
``(B, 1, Q, cams, points, levels)``; the head returns ``all_cls_scores`` and ``all_bbox_preds``
``[L, B, Q, 10]``. Only the head's box code differs between the two generations.
"""

from __future__ import annotations

import math
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from model.classes import CLASS_IDS
from model.data.log import Camera, LogWriter, Rig, read_log
from model.data.nuscenes.results import sample_tokens
from model.detector.interface import run_on_frame
from model.detector.results import TraceDetector
from model.detector.trace_file import NUSCENES_CLASSES, read_trace_file
from model.geometry import camera_rotation, intrinsics_from_fov, make_transform, rotation_z

DOC = Path(__file__).resolve().parents[1] / "docs" / "trace-format.md"
#: DETR3D's nuScenes classes (its configs' ``class_names``) and cameras (mmdet3d's info order).
CLASS_NAMES = ["car", "truck", "construction_vehicle", "bus", "trailer", "barrier", "motorcycle", "bicycle",
               "pedestrian", "traffic_cone"]  # fmt: skip
CAMERAS = ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
CAMERA_YAWS = [0.0, -55.0, 55.0, 180.0, 110.0, -110.0]  # degrees, as a nuScenes rig points them
PC_RANGE = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
#: The original images (small, so the tiny log is cheap): width, height.
WIDTH, HEIGHT = 160, 90
#: nuScenes' LIDAR_TOP: x to the ego's right, y forward, 1.84 m up.
T_EGO_LIDAR = make_transform(rotation_z(-math.pi / 2), np.array([0.94, 0.0, 1.84]))
BATCH, QUERIES, LAYERS, LEVELS, EMBED = 2, 40, 3, 4, 8


def doc_blocks() -> dict[str, str]:
    """The doc's code blocks that tests/test_detr3d_hooks.py runs, by the name in their marker."""
    text = DOC.read_text()
    found = re.findall(r"<!-- run by tests/test_detr3d_hooks\.py: ([\w-]+) -->\n```python\n(.*?)\n```", text, re.S)
    return dict(found)


# --- DETR3D, as far as the hooks see it ----------------------------------------------------------


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(0, 1)
    return torch.log(x.clamp(min=eps) / (1 - x).clamp(min=eps))


def feature_sampling(mlvl_feats, reference_points, pc_range, img_metas):
    """DETR3D's: the references in metres, projected with each camera's ``lidar2img``, sampled from
    every level; returns ``(metres [B, Q, 3], pixels [B, N, Q, 2], depth [B, N, Q], features
    [B, C, Q, N, 1, levels], mask [B, 1, Q, N, 1, 1])``."""
    lidar2img = reference_points.new_tensor(np.asarray([m["lidar2img"] for m in img_metas]))  # (b, n, 4, 4)
    r = reference_points.new_tensor(pc_range)
    points = reference_points * (r[3:] - r[:3]) + r[:3]  # (b, q, 3)
    B, Q = points.shape[:2]
    homo = torch.cat([points, torch.ones_like(points[..., :1])], -1)  # (b, q, 4)
    cam = torch.einsum("bnij,bqj->bnqi", lidar2img, homo)  # (b, n, q, 4)
    eps = 1e-5
    depth = cam[..., 2]
    pixels = cam[..., :2] / torch.maximum(depth, torch.full_like(depth, eps))[..., None]  # (b, n, q, 2)
    height, width = img_metas[0]["img_shape"][0][:2]
    norm = (pixels / pixels.new_tensor([width, height]) - 0.5) * 2  # grid_sample's [-1, 1]
    mask = (depth > eps) & (norm > -1).all(-1) & (norm < 1).all(-1)  # (b, n, q)
    sampled = []
    for feat in mlvl_feats:
        N, C = feat.shape[1:3]
        s = F.grid_sample(feat.flatten(0, 1), norm.flatten(0, 1)[:, :, None], align_corners=False)  # (b*n, c, q, 1)
        sampled.append(s.view(B, N, C, Q, 1).permute(0, 2, 3, 1, 4))  # (b, c, q, n, 1)
    feats = torch.stack(sampled, -1)  # (b, c, q, n, 1, levels)
    return points, pixels, depth, feats, mask.permute(0, 2, 1)[:, None, :, :, None, None].float()


class Detr3DCrossAtten(nn.Module):
    def __init__(self, embed_dims, num_cams, num_points, num_levels, pc_range):
        super().__init__()
        self.pc_range, self.num_cams, self.num_points, self.num_levels = pc_range, num_cams, num_points, num_levels
        self.attention_weights = nn.Linear(embed_dims, num_cams * num_points * num_levels)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.position_encoder = nn.Linear(3, embed_dims)
        self.sampled = None  # what feature_sampling computed in the last pass, for the test

    def forward(self, query, key, value, residual=None, query_pos=None, reference_points=None, **kwargs):
        inp_residual = query  # (q, b, c): mmcv's layers are sequence-first
        query = (query + query_pos).permute(1, 0, 2)  # (b, q, c)
        bs, num_query, _ = query.size()
        attention_weights = self.attention_weights(query).view(
            bs, 1, num_query, self.num_cams, self.num_points, self.num_levels
        )
        points, pixels, depth, output, mask = feature_sampling(
            value, reference_points, self.pc_range, kwargs["img_metas"]
        )
        attention_weights = attention_weights.sigmoid() * mask
        self.sampled = types.SimpleNamespace(
            points=points, pixels=pixels, depth=depth, mask=mask[:, 0, :, :, 0, 0].permute(0, 2, 1).bool(),
            weights=attention_weights[:, 0].sum(3),  # (b, q, n, levels): a camera's points read one location
        )  # fmt: skip
        output = (output * attention_weights).sum(-1).sum(-1).sum(-1).permute(2, 0, 1)  # (q, b, c)
        pos_feat = self.position_encoder(inverse_sigmoid(reference_points)).permute(1, 0, 2)
        return self.output_proj(output) + inp_residual + pos_feat


class SelfAttention(nn.Module):
    def __init__(self, embed_dims):
        super().__init__()
        self.attn = nn.MultiheadAttention(embed_dims, 2)

    def forward(self, query, key=None, value=None, residual=None, query_pos=None, **kwargs):
        q = query + query_pos
        return query + self.attn(q, q, query)[0]


class DecoderLayer(nn.Module):
    """mmcv's DetrTransformerDecoderLayer: self-attention, then cross-attention, each given the
    layer's keywords (``reference_points``, ``img_metas``) as keywords."""

    def __init__(self, embed_dims, cross: Detr3DCrossAtten):
        super().__init__()
        self.attentions = nn.ModuleList([SelfAttention(embed_dims), cross])
        self.ffn = nn.Linear(embed_dims, embed_dims)

    def forward(self, query, key=None, value=None, query_pos=None, **kwargs):
        query = self.attentions[0](query, query, query, None, query_pos=query_pos)
        query = self.attentions[1](query, key, value, None, query_pos=query_pos, **kwargs)
        return query + self.ffn(query)


class Detr3DTransformerDecoder(nn.Module):
    def __init__(self, layers: list[DecoderLayer]):
        super().__init__()
        self.layers = nn.ModuleList(layers)

    def forward(self, query, *args, reference_points=None, reg_branches=None, **kwargs):
        output, intermediate, intermediate_reference_points = query, [], []
        for lid, layer in enumerate(self.layers):
            output = layer(output, *args, reference_points=reference_points, **kwargs).permute(1, 0, 2)
            tmp = reg_branches[lid](output)
            new_reference_points = torch.zeros_like(reference_points)
            new_reference_points[..., :2] = tmp[..., :2] + inverse_sigmoid(reference_points[..., :2])
            new_reference_points[..., 2:3] = tmp[..., 4:5] + inverse_sigmoid(reference_points[..., 2:3])
            reference_points = new_reference_points.sigmoid().detach()
            output = output.permute(1, 0, 2)
            intermediate.append(output)
            intermediate_reference_points.append(reference_points)
        return torch.stack(intermediate), torch.stack(intermediate_reference_points)


class Detr3DTransformer(nn.Module):
    def __init__(self, embed_dims, decoder):
        super().__init__()
        self.embed_dims, self.decoder = embed_dims, decoder
        self.reference_points = nn.Linear(embed_dims, 3)

    def forward(self, mlvl_feats, query_embed, reg_branches=None, **kwargs):
        bs = mlvl_feats[0].size(0)
        query_pos, query = torch.split(query_embed, self.embed_dims, dim=1)
        query_pos = query_pos.unsqueeze(0).expand(bs, -1, -1)
        query = query.unsqueeze(0).expand(bs, -1, -1)
        reference_points = self.reference_points(query_pos).sigmoid()  # (b, q, 3) in [0, 1]
        inter_states, inter_references = self.decoder(
            query=query.permute(1, 0, 2), key=None, value=mlvl_feats, query_pos=query_pos.permute(1, 0, 2),
            reference_points=reference_points, reg_branches=reg_branches, **kwargs,
        )  # fmt: skip
        return inter_states, reference_points, inter_references


class Detr3DHead(nn.Module):
    """DETR3D's head, but for its last step: it runs the transformer (its ``reg_branches`` refine
    the references) and returns the logits and box codes planted in it, ``[L, B, Q, 10]`` each,
    which the trace must give back."""

    def __init__(self, transformer, logits: torch.Tensor, codes: torch.Tensor):
        super().__init__()
        self.transformer = transformer
        dims = transformer.embed_dims
        self.query_embedding = nn.Embedding(logits.shape[2], 2 * dims)
        self.reg_branches = nn.ModuleList([nn.Linear(dims, 10) for _ in range(logits.shape[0])])
        self.register_buffer("planted_logits", logits)
        self.register_buffer("planted_codes", codes)

    def forward(self, mlvl_feats, img_metas):
        self.transformer(mlvl_feats, self.query_embedding.weight, reg_branches=self.reg_branches, img_metas=img_metas)
        return {"all_cls_scores": self.planted_logits, "all_bbox_preds": self.planted_codes,
                "enc_cls_scores": None, "enc_bbox_preds": None}  # fmt: skip


class DETR3D(nn.Module):
    """The detector: a stand-in image backbone (a 1x1 convolution and a pyramid of poolings), then
    ``pts_bbox_head`` on the features and ``img_metas``."""

    def __init__(self, logits, codes, num_points):
        super().__init__()
        layers = [
            DecoderLayer(EMBED, Detr3DCrossAtten(EMBED, len(CAMERAS), num_points, LEVELS, PC_RANGE))
            for _ in range(LAYERS)
        ]
        self.img_backbone = nn.Conv2d(3, EMBED, 1)
        self.pts_bbox_head = Detr3DHead(Detr3DTransformer(EMBED, Detr3DTransformerDecoder(layers)), logits, codes)

    def forward(self, img, img_metas):
        B, N = img.shape[:2]
        x = self.img_backbone(img.flatten(0, 1))
        feats = [F.avg_pool2d(x, 2**k).unflatten(0, (B, N)) for k in range(LEVELS)]  # (b, n, c, h, w) each
        return self.pts_bbox_head(feats, img_metas)


# --- the boxes put in, in each generation's code -----------------------------------------------


def code_017(boxes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """mmdet3d 0.17's ``normalize_bbox`` of our boxes [..., 7] (x, y, z, l, w, h, yaw): its LiDAR
    boxes are (w, l, h) with yaw -yaw - pi/2 (the v1.0 coordinate refactor, undone)."""
    x, y, z, length, width, height, yaw = np.moveaxis(boxes, -1, 0)
    old = -yaw - math.pi / 2
    cols = [x, y, np.log(width), np.log(length), z, np.log(height), np.sin(old), np.cos(old)]
    return np.concatenate([np.stack(cols, -1), velocity], -1)


def code_1x(boxes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """mmdet3d 1.x's ``normalize_bbox`` (projects/DETR3D/detr3d/util.py): (l, w, h), our yaw."""
    x, y, z, length, width, height, yaw = np.moveaxis(boxes, -1, 0)
    cols = [x, y, np.log(length), np.log(width), z, np.log(height), np.sin(yaw), np.cos(yaw)]
    return np.concatenate([np.stack(cols, -1), velocity], -1)


GENERATIONS = {"0.17.1": code_017, "1.4.0": code_1x}


def write_rig_log(path: Path) -> Path:
    """A log of BATCH frames with a nuScenes-like rig of six cameras (and no objects)."""
    K = intrinsics_from_fov(math.radians(70), WIDTH, HEIGHT)
    cams = tuple(
        Camera(name, K, WIDTH, HEIGHT, make_transform(camera_rotation(math.radians(yaw)), np.array([1.0, 0.0, 1.6])))
        for name, yaw in zip(CAMERAS, CAMERA_YAWS)
    )
    rig = Rig(cameras=cams, T_ego_lidar=T_EGO_LIDAR)
    with LogWriter(path, rig, name=path.name, source={"kind": "test"}) as w:
        for i in range(BATCH):
            images = {c: np.zeros((HEIGHT, WIDTH, 3), np.uint8) for c in CAMERAS}
            w.add_frame(i, 0.5 * i, make_transform(np.eye(3), np.array([2.0 * i, 0, 0])), [], images)
    return path


def lidar2img(rig: Rig) -> np.ndarray:
    """[N, 4, 4] each camera's projection from the lidar frame to pixels, as DETR3D's img_metas."""
    out = []
    for cam in rig.cameras:
        viewpad = np.eye(4)
        viewpad[:3, :3] = cam.K
        out.append(viewpad @ np.linalg.inv(cam.T_ego_cam) @ T_EGO_LIDAR)
    return np.stack(out)


@pytest.fixture(scope="module")
def rig_log(tmp_path_factory):
    return read_log(write_rig_log(tmp_path_factory.mktemp("rig") / "rig"))


@pytest.mark.parametrize("num_points", [1, 2])
@pytest.mark.parametrize("trained_with", list(GENERATIONS))
def test_the_docs_detr3d_hooks_record_the_boxes_put_into_the_head(
    rig_log, tmp_path, monkeypatch, trained_with, num_points
):
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    shape = (LAYERS, BATCH, QUERIES)
    # Our boxes in the lidar frame: l well above w, so a swap shows; yaw all the way round.
    boxes = np.concatenate([rng.uniform(-40, 40, (*shape, 2)), rng.uniform(-2, 1, (*shape, 1)),
                            rng.uniform(3, 6, (*shape, 1)), rng.uniform(1, 2, (*shape, 2)),
                            rng.uniform(-math.pi, math.pi, (*shape, 1))], -1)  # fmt: skip
    codes = GENERATIONS[trained_with](boxes, rng.normal(0, 1, (*shape, 2)))
    logits = rng.normal(0, 3, (*shape, len(CLASS_NAMES)))
    model = DETR3D(torch.tensor(logits, dtype=torch.float32), torch.tensor(codes, dtype=torch.float32), num_points)
    projections = np.stack([lidar2img(rig_log.rig)] * BATCH)  # (b, n, 4, 4)
    img_metas = [{"lidar2img": list(p), "img_shape": [(HEIGHT, WIDTH, 3)] * len(CAMERAS)} for p in projections]

    # The doc's blocks, as it writes them, given what it says they take.
    blocks = doc_blocks()
    assert set(blocks) == {"record", "detr3d-hooks", "detr3d-header"}, list(blocks)
    monkeypatch.setitem(sys.modules, "mmdet3d", types.SimpleNamespace(__version__=trained_with))
    monkeypatch.chdir(tmp_path)
    scope = {
        "model": model,
        "cfg": types.SimpleNamespace(class_names=CLASS_NAMES, point_cloud_range=PC_RANGE),
        "CAMERAS": CAMERAS,
        "tokens": sample_tokens(rig_log),
        "batch": {"img": torch.rand(BATCH, len(CAMERAS), 3, HEIGHT, WIDTH), "img_metas": img_metas},
        "lidar2img": projections,
        "sizes": np.array([[[WIDTH, HEIGHT]] * len(CAMERAS)] * BATCH),
        "T_ego_trace": [T_EGO_LIDAR] * BATCH,
    }
    for name in ("detr3d-hooks", "detr3d-header", "record"):
        exec(compile(blocks[name], f"{DOC}: block {name}", "exec"), scope)
    assert scope["box_order"] == ("x,y,z,w,l,h,yaw" if trained_with.startswith("0.") else "x,y,z,l,w,h,yaw")

    file = read_trace_file(tmp_path / "traces.safetensors")
    detector = TraceDetector(file, [rig_log])
    assert detector.num_layers == LAYERS
    R, t = T_EGO_LIDAR[:3, :3], T_EGO_LIDAR[:3, 3]
    turn = math.atan2(R[1, 0], R[0, 0])
    probes = [layer.attentions[1].sampled for layer in model.pts_bbox_head.transformer.decoder.layers]
    for b, frame in enumerate(rig_log.frames):
        _, trace = run_on_frame(detector, frame, None, trace="full")  # as the inspector runs it
        assert len(trace.layers) == LAYERS
        for k, (layer, seen) in enumerate(zip(trace.layers, probes)):
            want = boxes[k, b]
            got = layer.boxes.numpy()
            assert np.allclose(got[:, :3], want[:, :3] @ R.T + t, atol=1e-4)  # centres, ego frame
            assert np.allclose(got[:, 3:6], want[:, 3:6], rtol=1e-5)  # l, w, h
            turned = np.angle(np.exp(1j * (got[:, 6] - want[:, 6] - turn)))
            assert np.abs(turned).max() < 1e-4  # yaw, ego frame
            p = 1 / (1 + np.exp(-logits[k, b]))
            vehicle = [CLASS_NAMES.index(c) for c, ours in NUSCENES_CLASSES.items() if ours == "vehicle"]
            assert np.allclose(layer.scores[:, CLASS_IDS["vehicle"]], p[:, vehicle].max(1), atol=1e-6)
            assert np.allclose(layer.scores[:, CLASS_IDS["human"]], p[:, CLASS_NAMES.index("pedestrian")], atol=1e-6)
            assert np.allclose(layer.reference, seen.points[b].numpy() @ R.T + t, atol=1e-4)
            # Sampling locations and visibility as DETR3D computed them; its mask and ours differ
            # only within a pixel of an image's border or a hair from the camera's plane.
            pixels, depth, mask = seen.pixels[b].numpy(), seen.depth[b].numpy(), seen.mask[b].numpy()
            u, v = pixels[..., 0], pixels[..., 1]
            clear = ((depth < 0) | (depth > 0.2)) & (np.minimum(np.abs(u), np.abs(u - WIDTH)) > 1)
            clear &= np.minimum(np.abs(v), np.abs(v - HEIGHT)) > 1
            valid = layer.valid.numpy()
            assert (valid == mask)[clear].all() and valid.any() and (~valid).any()
            assert np.allclose(layer.uv.numpy()[valid], pixels[valid], atol=1e-3)
            agree = (valid == mask).T  # (q, n)
            assert np.allclose(layer.weights.numpy()[agree], seen.weights[b].numpy()[agree], atol=1e-6)
