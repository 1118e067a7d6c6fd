"""The DETR3D decoder with the three 2D priors of the paper.

One forward pass handles one frame (all its cameras): the number of queries depends on the frame
when they come from 2D detections or lidar.

- Vanilla DETR3D: learned ``q_pos`` and ``q_feat`` per query slot; ``ref = sigmoid(MLP(q_pos))``.
- Feature-map priors: the semantic map (3 channels) and the depth map (1 channel), resized to each
  level, are concatenated to the image features that cross-attention samples.
- Location priors: reference points along the rays through 2D box centroids; ``q_pos = MLP(ref)``
  (the reverse of vanilla). Depth-guided (beyond the paper): a few points per ray where the depth
  prior puts the object, instead of every 5 m.
- Query priors: ``q_feat = MLP(pooled object features) + q_pos`` (queries of one ray differ by
  their position).
- Lidar ablation: sub-sampled lidar points as reference points, ``q_pos = MLP(ref)``.

Each of the 6 blocks: self-attention, DETR3D cross-attention (project the reference point into every
camera and level, bilinear sampling, per camera/level sigmoid weights masked by visibility, sum,
output projection, plus an encoding of the reference position), FFN; then a head regresses the box
and the reference point moves to the predicted centre for the next block (iterative refinement).
The centre offset is coded in metres in each query's own frame (along its camera ray, across it)
by default, or as DETR3D's inverse-sigmoid offset (``DetectorConfig.centre_coding``).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from model.checkpoint import check_sizes
from model.detector.box_coding import decode_boxes
from model.detector.interface import Need
from model.detector.queries import (
    MAX_DEPTH_POINTS,
    depth_reference_points,
    lidar_reference_points,
    query_prior_inputs,
    ray_reference_points,
)
from model.detector.sampling import project_points, visible, weighted_samples
from model.detector.trace import FROM_RAY, DecoderTrace, LayerTrace, QueryOrigins
from model.detector.variants import PRIORS, check_combination, name_of, prior_names
from model.priors.interface import NUM_SEMANTIC, PriorOutputs


@dataclass(frozen=True)
class PriorConfig:
    """Which priors the detector uses (the paper's variants are none, feat, feat+loc,
    feat+loc+query; lidar replaces loc in the ablation; depth moves loc's points to where the
    depth prior puts the object)."""

    feature: bool = False
    location: bool = False
    depth_location: bool = False  # the location priors' points where the depth prior puts the object
    query: bool = False
    lidar: bool = False

    #: Fields added after checkpoints were first written, with the value older files meant.
    ADDED_FIELDS: typing.ClassVar[dict[str, object]] = {"depth_location": False}

    def __post_init__(self):
        check_combination([p.name for p in PRIORS if getattr(self, p.field)])

    @staticmethod
    def parse(text: str) -> PriorConfig:
        """From ``none`` or a comma list of prior names (``feat``, ``loc``, ``query``, ``lidar``)."""
        parts = prior_names(text)
        return PriorConfig(**{p.field: True for p in PRIORS if p.name in parts})

    @property
    def name(self) -> str:
        return name_of([p.name for p in PRIORS if getattr(self, p.field)])


#: How a block's head moves the reference point to the box centre:
#: - ``sigmoid``: DETR3D's offset added in the inverse-sigmoid space of ``pc_range`` (one scale,
#:   about 27-30 m per unit near the ego car, for every axis);
#: - ``ray``: an offset in metres in each query's own frame. A ray query's axes are its camera ray
#:   (along, ``RAY_SCALES[0]`` m a unit: the depth it has to find), the horizontal normal to it and
#:   their normal (``RAY_SCALES[1:]``: the cameras already pin the object across the ray); other
#:   queries use the ego axes at ``EGO_SCALE`` m a unit. The offset's output layer starts at zero,
#:   so block 1 starts where the query's prior put it.
CENTRE_CODINGS = ("sigmoid", "ray")
# The scales are part of what a "ray" checkpoint means: other scales need another coding name.
RAY_SCALES = (2.5, 0.5, 0.5)
EGO_SCALE = 2.0
#: The ``kind`` of this decoder's checkpoints (a :class:`DetectorConfig` beside its weights).
DETECTOR_KIND = "detector"


@dataclass(frozen=True)
class DetectorConfig:
    """Sizes of the decoder and its priors. ``pc_range``: (x, y, z) min and max, metres, of the
    normalised reference space; ``ray_step``/``ray_max_depth``: spacing and reach (z-depth, m) of
    the location priors; ``max_rays``: most 2D detections turned into rays per frame;
    ``lidar_queries``: reference points drawn from the lidar in the ablation; ``centre_coding``:
    one of :data:`CENTRE_CODINGS`; ``depth_points``: points per ray of the depth-guided location
    priors (1 to 12, ``queries.depth_offsets``)."""

    priors: PriorConfig = field(default_factory=PriorConfig)
    embed_dim: int = 128
    num_heads: int = 4  # 32 dimensions a head, as DETR3D's 8 heads of its 256
    num_layers: int = 6
    ffn_dim: int = 256
    dropout: float = 0.0  # the decoders underfit; dropout also cost half of a training step
    num_queries: int = 300
    feature_channels: int = 64
    num_levels: int = 3
    num_classes: int = 2
    pc_range: tuple[float, ...] = (-60.0, -60.0, -3.0, 60.0, 60.0, 5.0)
    ray_step: float = 5.0
    ray_max_depth: float = 60.0
    max_rays: int = 60
    lidar_queries: int = 480
    centre_coding: str = "ray"
    depth_points: int = 4

    #: Fields added after checkpoints were first written, with the value older files meant.
    ADDED_FIELDS: typing.ClassVar[dict[str, object]] = {"centre_coding": "sigmoid", "depth_points": 4}

    def __post_init__(self):
        if self.centre_coding not in CENTRE_CODINGS:
            raise ValueError(f"centre_coding: expected one of {', '.join(CENTRE_CODINGS)}, got {self.centre_coding!r}")
        check_sizes(self, ("embed_dim", "num_heads", "ffn_dim", "num_queries", "feature_channels"))
        check_sizes(self, ("num_layers",), 64)  # built one by one: a huge count would take minutes
        check_sizes(self, ("num_levels",), 3)
        check_sizes(self, ("depth_points",), MAX_DEPTH_POINTS)
        check_sizes(self, ("num_classes", "max_rays", "lidar_queries"), 4096)
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim: expected a multiple of num_heads ({self.num_heads}), got {self.embed_dim}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout: expected 0 <= dropout < 1, got {self.dropout}")
        r = self.pc_range
        if len(r) != 6 or not all(np.isfinite(r)) or not all(r[i] < r[i + 3] for i in range(3)):
            raise ValueError(f"pc_range: expected finite (x, y, z) minima below maxima, got {r}")
        if not (0 < self.ray_step <= self.ray_max_depth <= 1000):
            raise ValueError(
                "ray_step/ray_max_depth: expected 0 < step <= depth <= 1000 m, "
                f"got {self.ray_step} and {self.ray_max_depth}"
            )


def detector_config(variant: str, **fields) -> DetectorConfig:
    """The config of a variant (``none`` or a comma list of prior names), the defaults but for
    ``fields``; a ValueError says which name or field is wrong."""
    return DetectorConfig(priors=PriorConfig.parse(variant), **fields)


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


def mlp(d_in: int, d_hidden: int, d_out: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = d_in
    for _ in range(layers - 1):
        mods += [nn.Linear(d, d_hidden), nn.ReLU(inplace=True)]
        d = d_hidden
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


class CrossAttention(nn.Module):
    """DETR3D's local cross-attention: one sample per camera and level at the projected reference
    point, weighted by sigmoid weights predicted from the query and zeroed where the point is not
    visible."""

    def __init__(self, config: DetectorConfig, in_channels: int, num_cams: int = 6):
        super().__init__()
        self.num_levels = config.num_levels
        self.num_cams = num_cams
        self.weights = nn.Linear(config.embed_dim, num_cams * config.num_levels)
        self.output = nn.Linear(in_channels, config.embed_dim)
        self.position = mlp(3, config.embed_dim, config.embed_dim)
        self.dropout = nn.Dropout(config.dropout)

    def forward(
        self,
        query: torch.Tensor,
        ref_norm: torch.Tensor,
        ref: torch.Tensor,
        features: list[torch.Tensor],
        cameras: dict,
        image_size: tuple[int, int],
        trace: bool = False,
    ) -> tuple[torch.Tensor, dict]:
        """``query`` [B, Q, D]; ``ref_norm`` [B, Q, 3] in [0, 1]; ``ref`` [B, Q, 3] metres;
        ``features`` per level [B, N_cam, C, h, w]; ``cameras`` with ``K`` [B, N_cam, 3, 3] and
        ``T_cam_ego`` [B, N_cam, 4, 4]. Returns [B, Q, D]."""
        n_cam = features[0].shape[1]
        uv, depth = project_points(ref, cameras["K"], cameras["T_cam_ego"])  # (b, n, q, 2), (b, n, q)
        mask = visible(uv, depth, image_size)  # (b, n, q)
        w = torch.sigmoid(self.weights(query)).unflatten(-1, (self.num_cams, self.num_levels))[:, :, :n_cam]
        w = w * mask.transpose(1, 2)[..., None].float()  # (b, q, n, l)
        out = weighted_samples(features, uv, w, image_size)  # (b, q, c)
        out = self.dropout(self.output(out)) + self.position(inverse_sigmoid(ref_norm))
        extra = {"uv": uv, "valid": mask, "weights": w} if trace else {}
        return out, extra


def self_attention(
    attn: nn.MultiheadAttention, x: torch.Tensor, values: torch.Tensor, padding: torch.Tensor | None
) -> torch.Tensor:
    """``attn`` (batch first) over the queries ``x`` [B, Q, D] as queries and keys and ``values``
    [B, Q, D], padded slots (``padding`` [B, Q], None: none) never attended to: what
    ``attn(x, x, values, key_padding_mask=padding, need_weights=False)`` answers, bit for bit, with
    its weights, in the fused attention kernel, without the transposed copies its sequence-first
    layout makes of every input and of the output (5 % of a training step)."""
    b, q, d = x.shape
    heads = attn.num_heads
    w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
    b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
    split = (b, q, heads, d // heads)
    queries = F.linear(x, w_q, b_q).view(split).transpose(1, 2)  # (b, heads, q, d / heads)
    keys = F.linear(x, w_k, b_k).view(split).transpose(1, 2)
    vals = F.linear(values, w_v, b_v).view(split).transpose(1, 2)
    mask = None
    if padding is not None:
        mask = torch.zeros(padding.shape, dtype=x.dtype, device=x.device).masked_fill_(padding, -torch.inf)
        mask = mask[:, None, None, :]  # (b, 1, 1, q): every head, every query
    dropout = attn.dropout if attn.training else 0.0
    out = F.scaled_dot_product_attention(queries, keys, vals, attn_mask=mask, dropout_p=dropout)
    return F.linear(out.transpose(1, 2).reshape(b, q, d), attn.out_proj.weight, attn.out_proj.bias)


class DecoderLayer(nn.Module):
    def __init__(self, config: DetectorConfig, in_channels: int):
        super().__init__()
        d = config.embed_dim
        self.self_attn = nn.MultiheadAttention(d, config.num_heads, dropout=config.dropout, batch_first=True)
        self.cross_attn = CrossAttention(config, in_channels)
        self.ffn = nn.Sequential(
            nn.Linear(d, config.ffn_dim),
            nn.ReLU(inplace=True),
            nn.Dropout(config.dropout),
            nn.Linear(config.ffn_dim, d),
        )
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(3))
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, q, q_pos, padding, ref_norm, ref, features, cameras, image_size, trace=False):
        """``q``, ``q_pos`` [B, Q, D]; ``padding`` [B, Q] true for the padded query slots (None
        when there are none); the rest as :class:`CrossAttention`."""
        attended = self_attention(self.self_attn, q + q_pos, q, padding)
        q = self.norms[0](q + self.dropout(attended))
        attended, extra = self.cross_attn(q, ref_norm, ref, features, cameras, image_size, trace)
        q = self.norms[1](q + attended)
        q = self.norms[2](q + self.dropout(self.ffn(q)))
        return q, extra


@dataclass
class FrameInputs:
    """What the decoder reads of one frame: its 2D priors, its cameras (``K``, ``T_ego_cam``,
    ``T_cam_ego`` [N_cam, ...], :func:`model.detector.interface.camera_tensors`) and, for the
    lidar ablation, its lidar points [P, 3+] (ego frame)."""

    priors: PriorOutputs
    cameras: dict
    lidar: torch.Tensor | None = None


class PriorDETR3D(nn.Module):
    """DETR3D decoder with switchable 2D priors (module docstring)."""

    def __init__(self, config: DetectorConfig = DetectorConfig()):
        super().__init__()
        self.config = config
        p = config.priors
        d = config.embed_dim
        in_channels = config.feature_channels + (NUM_SEMANTIC + 1 if p.feature else 0)
        self.layers = nn.ModuleList(DecoderLayer(config, in_channels) for _ in range(config.num_layers))
        if p.location or p.lidar:
            self.ref_to_pos = mlp(3, d, d)  # q_pos = MLP(ref)
            if p.query:
                prior_dim = config.feature_channels + NUM_SEMANTIC + 1 + config.num_classes + 1 + 4
                self.query_prior = mlp(prior_dim, d, d)
            else:
                self.shared_feat = nn.Parameter(torch.zeros(d))  # one learned content vector
        else:
            self.q_pos = nn.Embedding(config.num_queries, d)
            self.q_feat = nn.Embedding(config.num_queries, d)
            self.pos_to_ref = mlp(d, d, 3)  # ref = sigmoid(MLP(q_pos))
        self.cls_heads = nn.ModuleList(mlp(d, d, config.num_classes) for _ in range(config.num_layers))
        # centre offset (CENTRE_CODINGS), log l, log w, log h, sin yaw, cos yaw
        self.reg_heads = nn.ModuleList(mlp(d, d, 8) for _ in range(config.num_layers))
        for head in self.cls_heads:
            nn.init.constant_(head[-1].bias, -4.6)  # focal-loss prior: sigmoid 0.01
        if config.centre_coding == "ray":
            for head in self.reg_heads:  # block 1 starts at the prior's reference point
                nn.init.zeros_(head[-1].weight[:3])
                nn.init.zeros_(head[-1].bias[:3])
        self.register_buffer("range_min", torch.tensor(config.pc_range[:3]), persistent=False)
        self.register_buffer(
            "range_size", torch.tensor(config.pc_range[3:]) - torch.tensor(config.pc_range[:3]), persistent=False
        )

    @property
    def num_layers(self) -> int:
        return self.config.num_layers

    @property
    def needs(self) -> frozenset[Need]:
        """The 2D priors always (their features); the lidar points for the lidar ablation."""
        return frozenset({Need.PRIORS, Need.LIDAR} if self.config.priors.lidar else {Need.PRIORS})

    @property
    def variant(self) -> str:
        """The variant this decoder is: its priors (``feat,loc,query``)."""
        return self.config.priors.name

    # --- reference space -------------------------------------------------------------------------

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        return ((points - self.range_min) / self.range_size).clamp(0.0, 1.0)

    def denormalise(self, norm: torch.Tensor) -> torch.Tensor:
        return norm * self.range_size + self.range_min

    # --- queries ---------------------------------------------------------------------------------

    def query_axes(self, ref: torch.Tensor, origins: QueryOrigins, cameras: dict) -> torch.Tensor:
        """``[Q, 3, 3]``: per query the three axes of its centre offset, scaled to metres a unit
        (:data:`CENTRE_CODINGS`); ``ref`` [Q, 3] the initial reference points (metres)."""
        axes = torch.eye(3, device=ref.device).expand(len(ref), 3, 3) * EGO_SCALE
        rays = (origins.kind == FROM_RAY).to(ref.device)
        if not bool(rays.any()):
            return axes
        centres = cameras["T_ego_cam"][origins.camera.to(ref.device)[rays], :3, 3]  # (r, 3)
        along = F.normalize(ref[rays] - centres, dim=-1)
        up = torch.tensor([0.0, 0.0, 1.0], device=ref.device).expand_as(along)
        side = torch.linalg.cross(up, along)
        # A ray straight up or down has no horizontal normal; the ego x axis stands in.
        ego_x = torch.tensor([1.0, 0.0, 0.0], device=ref.device)
        side = torch.where(side.norm(dim=-1, keepdim=True) > 1e-6, side, ego_x)
        side = F.normalize(side, dim=-1)
        normal = torch.linalg.cross(along, side)
        scales = torch.tensor(RAY_SCALES, device=ref.device)[None, :, None]
        axes = axes.clone()
        axes[rays] = torch.stack([along, side, normal], dim=1) * scales
        return axes

    def initial_queries(self, priors: PriorOutputs, cameras: dict, lidar: torch.Tensor | None):
        """``(q_feat [Q, D], q_pos [Q, D], ref_norm [Q, 3], origins, axes [Q, 3, 3])`` for one
        frame (axes: :meth:`query_axes`; None under the sigmoid coding, which has no use for them)."""
        q_feat, q_pos, ref_norm, origins = self._initial_queries(priors, cameras, lidar)
        if self.config.centre_coding != "ray":
            return q_feat, q_pos, ref_norm, origins, None
        return q_feat, q_pos, ref_norm, origins, self.query_axes(self.denormalise(ref_norm), origins, cameras)

    def _initial_queries(self, priors: PriorOutputs, cameras: dict, lidar: torch.Tensor | None):
        p, cfg = self.config.priors, self.config
        if p.depth_location:
            ref, origins = depth_reference_points(
                priors.detections, priors.depth, priors.image_size, cameras["K"], cameras["T_ego_cam"],
                cfg.depth_points, cfg.ray_max_depth, cfg.max_rays,
            )  # fmt: skip
        elif p.location:
            ref, origins = ray_reference_points(
                priors.detections, cameras["K"], cameras["T_ego_cam"], cfg.ray_step, cfg.ray_max_depth, cfg.max_rays
            )
        elif p.lidar:
            if lidar is None:
                raise ValueError("the lidar ablation needs the frame's lidar points")
            ref, origins = lidar_reference_points(lidar.cpu(), cfg.lidar_queries)  # drawn on the CPU
            ref = ref.to(self.range_min.device)
        else:
            q_pos = self.q_pos.weight
            ref_norm = torch.sigmoid(self.pos_to_ref(q_pos))
            return self.q_feat.weight, q_pos, ref_norm, QueryOrigins.learned(len(q_pos))
        ref_norm = self.normalise(ref)
        q_pos = self.ref_to_pos(inverse_sigmoid(ref_norm))
        if p.query:
            inputs = query_prior_inputs(
                priors.detections, priors.semantic, priors.depth, priors.features[0], priors.image_size, cfg.num_classes
            )
            # ray_reference_points keeps the best detections in score order; pick their rows.
            flat = torch.cat(
                [torch.zeros(1, dtype=torch.long), torch.cumsum(torch.tensor([len(d) for d in priors.detections]), 0)]
            )
            rows = flat[origins.camera.clamp(min=0)] + origins.detection.clamp(min=0)
            q_feat = self.query_prior(inputs[rows.to(inputs.device)]) + q_pos if len(rows) else q_pos
        else:
            q_feat = self.shared_feat.expand(len(ref_norm), -1)
        return q_feat, q_pos, ref_norm, origins

    def image_features(self, priors: PriorOutputs) -> list[torch.Tensor]:
        """The levels cross-attention samples, with the semantic and depth maps appended to every
        level when feature-map priors are on."""
        if not self.config.priors.feature:
            return priors.features
        maps = torch.cat([priors.semantic, priors.depth], dim=1)
        return [torch.cat([f, F.interpolate(maps, size=f.shape[-2:], mode="area")], dim=1) for f in priors.features]

    # --- forward ---------------------------------------------------------------------------------

    def forward_frame(
        self,
        priors: PriorOutputs,
        cameras: dict,
        lidar: torch.Tensor | None = None,
        trace: bool | str = False,
        frame=None,
    ) -> tuple[list[dict], DecoderTrace | None]:
        """Predictions of every block for one frame.

        ``cameras``: ``K`` [N_cam, 3, 3], ``T_ego_cam`` and ``T_cam_ego`` [N_cam, 4, 4]. Returns a
        list over blocks of dicts with ``logits`` [Q, C], ``code`` [Q, 8] (x, y, z metres, log
        l, w, h, sin, cos yaw), ``boxes`` [Q, 7]; and, when ``trace`` is true, a
        :class:`DecoderTrace` (``trace="full"`` adds the sampling locations and weights).
        ``frame`` goes unread: the decoder reads what :attr:`needs` says.
        """
        outputs, traces = self([FrameInputs(priors, cameras, lidar)], trace)
        single = [{k: v[0] for k, v in o.items() if k != "valid"} for o in outputs]
        return single, (traces[0] if trace else None)

    def forward(
        self, frames: list[FrameInputs], trace: bool | str = False
    ) -> tuple[list[dict], list[DecoderTrace] | None]:
        """Predictions of every block for a batch of frames, their query sets padded to the
        largest.

        Returns a list over blocks of dicts with ``logits`` [B, Q, C], ``code`` [B, Q, 8],
        ``boxes`` [B, Q, 7] and ``valid`` [B, Q] (false for padded slots, whose outputs mean
        nothing); and, when ``trace`` is true, one :class:`DecoderTrace` per frame (its own
        queries only).
        """
        if not frames:
            raise ValueError("the decoder needs at least one frame")
        shapes = {(tuple(f.priors.features[0].shape[:1]), tuple(f.priors.image_size)) for f in frames}
        if len(shapes) > 1:
            raise ValueError(f"frames of one batch need the same cameras and image size, got {sorted(shapes)}")
        image_size = frames[0].priors.image_size
        starts = [self.initial_queries(f.priors, f.cameras, f.lidar) for f in frames]
        counts = [len(s[2]) for s in starts]
        # (b, q, ...) each
        q, q_pos, ref_norm = (_pad_stack([s[k] for s in starts], max(counts)) for k in range(3))
        axes = None if starts[0][4] is None else _pad_stack([s[4] for s in starts], max(counts))
        valid = torch.arange(q.shape[1], device=q.device)[None, :] < torch.tensor(counts, device=q.device)[:, None]
        padding = None if bool(valid.all()) else ~valid
        if padding is not None:
            # A frame without queries keeps one padded slot to attend to: a row with every key
            # masked has no softmax (NaN), which would reach the gradients through the loss mask.
            padding[:, 0] &= valid.any(dim=1)
        features = [torch.stack(level) for level in zip(*(self.image_features(f.priors) for f in frames))]
        cameras = {k: torch.stack([f.cameras[k] for f in frames]) for k in ("K", "T_cam_ego")}
        initial = self.denormalise(ref_norm)
        outputs, layers = [], []
        for layer, cls_head, reg_head in zip(self.layers, self.cls_heads, self.reg_heads):
            ref = self.denormalise(ref_norm)
            q, extra = layer(q, q_pos, padding, ref_norm, ref, features, cameras, image_size, trace == "full")
            logits = cls_head(q)
            reg = reg_head(q)
            if self.config.centre_coding == "ray":
                centre = ref + torch.einsum("bqi,bqij->bqj", reg[..., :3], axes)
                centre_norm = self.normalise(centre)
            else:
                centre_norm = torch.sigmoid(inverse_sigmoid(ref_norm) + reg[..., :3])
                centre = self.denormalise(centre_norm)
            code = torch.cat([centre, reg[..., 3:]], dim=-1)
            boxes = decode_boxes(code)
            outputs.append({"logits": logits, "code": code, "boxes": boxes, "valid": valid})
            if trace:
                layers.append((ref, boxes, torch.sigmoid(logits), extra))
            ref_norm = centre_norm.detach()  # refinement: the next block samples at the new centre
        if not trace:
            return outputs, None
        traces = []
        for b, n in enumerate(counts):
            per_layer = [
                LayerTrace(
                    ref[b, :n].detach(),
                    boxes[b, :n].detach(),
                    scores[b, :n].detach(),
                    **{k: _frame_slice(k, v[b], n) for k, v in extra.items()},
                )
                for ref, boxes, scores, extra in layers
            ]
            traces.append(DecoderTrace(per_layer, starts[b][3], initial[b, :n].detach()))
        return outputs, traces


def _pad_stack(tensors: list[torch.Tensor], length: int) -> torch.Tensor:
    """Stack ``[Q_i, ...]`` tensors into ``[B, length, ...]``, zero-padded (padding is masked)."""
    return torch.stack([F.pad(t, (0, 0) * (t.dim() - 1) + (0, length - len(t))) for t in tensors])


def _frame_slice(key: str, value: torch.Tensor, n: int) -> torch.Tensor:
    """One frame's own queries of a full-trace tensor: ``uv`` [N_cam, Q, 2] and ``valid``
    [N_cam, Q] have queries second, ``weights`` [Q, N_cam, L] first."""
    return (value[:n] if key == "weights" else value[:, :n]).detach()
