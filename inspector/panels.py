"""Markdown for the inspector's panels: the selected query, the frame's outcomes, the comparison
of two variants and the per-log AP table. Pure: results in, text out (no viser here). Every name
from an input (a camera, a log, a variant's NAME) enters the markdown through
:func:`inspector.markup.literal`.
"""

from __future__ import annotations

import numpy as np

from inspector.markup import literal
from model.classes import CLASS_NAMES
from model.data.log import Frame
from model.detector.inspection import FrameResult
from model.detector.postprocess import rescore_rays
from model.detector.trace import FROM_LIDAR, FROM_PIXEL, FROM_RAY
from model.detector.variants import label as variant_label
from model.priors.interface import FEATURE_STRIDES


def _object(frame: Frame, j: int) -> str:
    x, y = frame.boxes[j, :2]
    return f"{CLASS_NAMES[int(frame.classes[j])]} #{int(frame.track_ids[j])} at ({x:.1f}, {y:.1f}) m"


def query_origin(result: FrameResult, q: int, cameras: tuple[str, ...], ray_step: float) -> str:
    """Where query ``q`` came from, in words."""
    o = result.trace.origins
    kind = int(o.kind[q])
    if kind == FROM_RAY and not result.trace.rays_from_priors:  # a trace file's own 2D sources
        cam, det, step = int(o.camera[q]), int(o.detection[q]), int(o.step[q])
        name = literal(cameras[cam]) if 0 <= cam < len(cameras) else "an unnamed camera"
        return f"ray of {name} 2D source {det} (as the trace file numbers them), step {step}"
    if kind == FROM_RAY:
        cam, det, step = int(o.camera[q]), int(o.detection[q]), int(o.step[q])
        d = result.priors.detections[cam]
        x0, y0, x1, y1 = d.boxes[det].tolist()
        cls = CLASS_NAMES[int(d.classes[det])]
        return (
            f"ray of {literal(cameras[cam])} box {det} ({cls}, objectness {float(d.scores[det]):.2f}, "
            f"[{x0:.0f}, {y0:.0f}, {x1:.0f}, {y1:.0f}] px), step {step} at {ray_step * (step + 1):.0f} m depth"
        )
    if kind == FROM_LIDAR:
        return f"lidar point {int(o.lidar_index[q])}"
    if kind == FROM_PIXEL and o.pixel is not None:
        u, v = o.pixel[q].tolist()
        cam = int(o.camera[q])
        name = literal(cameras[cam]) if 0 <= cam < len(cameras) else "an unnamed camera"
        return f"pixel ({u:.0f}, {v:.0f}) of {name}"
    return f"learned slot {q}"


def query_text(result: FrameResult, frame: Frame, q: int, layer: int, ray_step: float = 5.0) -> str:
    """The selected query: origin, reference point and score per layer, its ground-truth match
    and its attention weights per camera and level at ``layer``."""
    trace = result.trace
    if not 0 <= q < len(trace.origins):
        return f"No query {q} (this frame has {len(trace.origins)})."
    cameras = frame.rig.camera_names
    lines = [f"**Query {q}**: {query_origin(result, q, cameras, ray_step)}", ""]
    lines += ["| layer | reference x, y, z (m) | best score | class |", "|---:|---|---:|---|"]
    for i, lt in enumerate(trace.layers):
        x, y, z = lt.reference[q].tolist()
        s = lt.scores[q]
        mark = " ◀" if i == layer else ""
        lines.append(
            f"| {i + 1}{mark} | {x:.1f}, {y:.1f}, {z:.1f} | {float(s.max()):.3f} | {CLASS_NAMES[int(s.argmax())]} |"
        )
    lines += ["", _post_processing_text(result, q)]
    j = int(result.match_gt[q])
    lines.append("")
    if j >= 0:
        lines.append(f"Matched to {_object(frame, j)}, cost {result.match_cost[q]:.2f} (last layer).")
    else:
        lines.append("Not matched to a ground-truth box (the Hungarian matcher of training, last layer).")
    weights = trace.layers[layer].weights
    if weights is not None:
        n = weights.shape[2]  # a trace file's decoder may have other levels than ours
        levels = (
            [f"stride {s}" for s in FEATURE_STRIDES]
            if n == len(FEATURE_STRIDES)
            else [f"level {k + 1}" for k in range(n)]
        )
        lines += ["", f"Attention weights at layer {layer + 1} (0 where the point is not in view):", ""]
        lines += ["| camera | " + " | ".join(levels) + " |", "|---|" + "---:|" * len(levels)]
        for c, name in enumerate(cameras):
            lines.append(f"| {literal(name)} | " + " | ".join(f"{float(w):.2f}" for w in weights[q, c]) + " |")
    return "\n".join(lines)


def _post_processing_text(result: FrameResult, q: int) -> str:
    """What the post-processing made of query ``q``'s best class at the last block: its rescoring
    along its ray, and whether it is among the frame's predictions."""
    trace = result.trace
    raw = trace.layers[-1].scores
    c = int(raw[q].argmax())
    before, after = float(raw[q, c]), float(rescore_rays(raw, trace.origins)[q, c])
    name = CLASS_NAMES[c]
    text = f"Post-processing ({name}): score {before:.3f}"
    if after < before:
        text += f", rescored to {after:.3f} (another query of its ray scores higher)"
    kept = (result.predictions["queries"] == q) & (result.predictions["classes"] == c)
    if kept.any():
        return text + ", kept among the frame's predictions."
    return text + ", not among the frame's predictions (a duplicate of a better one, or beyond the best 100)."


def frame_metrics_text(frame: Frame, outcomes: dict[str, np.ndarray], min_score: float) -> str:
    """True and false positives and misses of the frame at BEV IoU 0.1 within 50 m."""
    pred, gt = outcomes["pred_match"], outcomes["gt_match"]
    lines = [f"**This frame** (BEV IoU 0.1, within 50 m, score >= {min_score:.2f})", ""]
    tp, fp = int((pred >= 0).sum()), int((pred == -1).sum())
    lines.append(f"true positives {tp} · false positives {fp} · misses {int((gt == -1).sum())}")
    missed = [_object(frame, j) for j in np.flatnonzero(gt == -1)]
    if missed:
        lines += ["", "Missed: " + "; ".join(missed[:12]) + (" ..." if len(missed) > 12 else "")]
    return "\n".join(lines)


def compare_summary(frame: Frame, a: str, found_a: dict, b: str, found_b: dict) -> str:
    """The ground-truth objects that only one of two variants finds (BEV IoU 0.1)."""
    hit_a, hit_b = found_a["gt_match"] >= 0, found_b["gt_match"] >= 0
    lines = [f"**{literal(variant_label(a))}** (score-shaded) vs **{literal(variant_label(b))}** (green)", ""]
    for name, only in ((a, hit_a & ~hit_b), (b, hit_b & ~hit_a)):
        objs = [_object(frame, j) for j in np.flatnonzero(only)]
        lines.append(f"Only {literal(variant_label(name))}: " + ("; ".join(objs) if objs else "none"))
        lines.append("")
    lines.append(
        f"Both: {int((hit_a & hit_b).sum())} · neither: {int((~hit_a & ~hit_b & (found_a['gt_match'] != -2)).sum())}"
    )
    return "\n".join(lines)


def ap_table(results: dict[str, dict], log_name: str) -> str:
    """Markdown table of AP at IoU 0.1, at 4 m and nuScenes' AP per variant
    (``Inspection.evaluate``'s output)."""
    lines = [
        f"**{literal(log_name)}**: AP within 50 m (nuSc: nuScenes' AP, mean over 0.5 to 4 m)",
        "",
        "| variant | IoU 0.1 V | IoU 0.1 H | 4 m V | 4 m H | nuSc V | nuSc H |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for v, r in results.items():
        a, b, n = r["ap_bev_iou_0.1"]["ap"], r["ap_centre_4m"]["ap"], r["ap_nuscenes"]["ap"]
        figures = " | ".join(f"{x:.3f}" for x in (a[0], a[1], b[0], b[1], n[0], n[1]))
        lines.append(f"| {literal(variant_label(v))} | {figures} |")
    return "\n".join(lines)


def dap_table(result: dict, variant: str) -> str:
    """Markdown table of each kind of error's dAP at BEV IoU 0.1 for one variant, per class, all
    distances (``Inspection.evaluate``'s ``error_breakdown`` of ``variant``; the charts give the
    bands), narrow enough for the side panel."""
    from model.detector.error_breakdown import SHOWN_KINDS

    cell = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731  (NaN: no object of the class)
    short = {"miss": "miss", "localisation": "loc", "background": "bg", "duplicate": "dup", "class": "cls"}
    lines = [
        f"**{literal(variant_label(variant))}**, all distances: the AP at IoU 0.1 gained when an oracle "
        "fixes each kind of error (TIDE's dAP: miss, localisation, background, duplicate, class)",
        "",
        "| | AP | " + " | ".join(short[k] for k in SHOWN_KINDS) + " |",
        "|---|---:|" + "---:|" * len(SHOWN_KINDS),
    ]
    b = result["error_breakdown"]["all"]
    for c, name in enumerate(CLASS_NAMES):
        cells = " | ".join(cell(float(b[k][c])) for k in SHOWN_KINDS)
        lines.append(f"| {name} | {cell(float(b['ap'][c]))} | {cells} |")
    return "\n".join(lines)
