"""``priorlens report`` on tiny trained variants: tables, checks and figures are written."""

from __future__ import annotations

import torch

from inspector.report import build_report
from model.checkpoint import save_checkpoint
from model.data.log import read_log
from model.detector.decoder import DetectorConfig, PriorConfig
from model.detector.single_camera import SingleCameraConfig
from model.detector.training import DetectorTrainConfig, train_detector, train_single_camera
from model.detector.zoo import run_folder, ship
from model.priors.backbone import MultiTaskBackbone
from model.priors.cache import FeatureCache
from model.priors.sources import BackboneSource
from model.priors.training import BACKBONE_KIND
from tests.conftest import SMALL


def _config(priors: str) -> DetectorConfig:
    return DetectorConfig(
        priors=PriorConfig.parse(priors), embed_dim=16, num_heads=2, num_layers=2, ffn_dim=32,
        num_queries=20, feature_channels=SMALL.fpn_channels, max_rays=8, lidar_queries=20,
    )  # fmt: skip


def test_report_writes_the_tables_the_checks_and_the_figures(tiny_log, tmp_path):
    log = read_log(tiny_log)
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "bb", BACKBONE_KIND, SMALL, MultiTaskBackbone(SMALL).state_dict())
    cache = FeatureCache(tmp_path / "cache", BackboneSource(tmp_path / "bb"))
    runs = tmp_path / "runs"
    for priors in ("none", "feat", "feat,loc", "feat,loc,query", "feat,lidar", "feat,loc,depth,query"):
        train_detector([log], cache, run_folder(runs, priors), _config(priors), DetectorTrainConfig(epochs=1), False)
    for priors in ("none", "feat,loc,query"):
        out = run_folder(runs, priors, overfit=True)
        train_detector([log], cache, out, _config(priors), DetectorTrainConfig(epochs=9), False)
    config = SingleCameraConfig(feature_channels=SMALL.fpn_channels, head_channels=16)
    train_single_camera([log], cache, run_folder(runs, "single-camera"), config, DetectorTrainConfig(epochs=1), False)
    shipped = tmp_path / "shipped"
    written = ship(runs, shipped)
    assert sorted(p.name for p in shipped.iterdir()) == sorted(
        [
            f"detector-{v}.{ext}"
            for v in (
                "none",
                "feat",
                "feat-loc",
                "feat-loc-query",
                "feat-lidar",
                "feat-loc-depth-query",
                "single-camera",
            )
            for ext in ("json", "safetensors")
        ]
        + ["overfit-none.json", "overfit-feat-loc-query.json"]
    )
    assert len(written) == 9
    (shipped / "detector-feat-lidar.json").unlink()  # a missing variant is reported, not skipped silently
    text = build_report(shipped, [log], cache, tmp_path / "docs" / "results.md")
    assert "## Table 1: AP at BEV IoU 0.1" in text and "## Table 2: AP at 4 m centre distance" in text
    assert "| +feat +loc +query | 1 | 1 plain |" in text and "Variants not found: feat,lidar." in text
    tables_1_2 = text.split("## Table 1")[1].split("## Table 3")[0]
    assert "| vanilla |" in tables_1_2 and "| +feat +loc |" in tables_1_2  # the variants table's labels
    assert "| none |" not in text and "| feat,loc |" not in text
    assert "rises in the paper's order:" in text and "overfitting: all priors reach" in text
    table_3 = text.split("## Table 3")[1].split("##")[0]
    assert "| single-camera baseline |" in table_3 and "| +feat +loc +query |" in table_3
    assert "single-camera" not in text.split("## Table 1")[1].split("## Table 3")[0]  # not a decoder variant
    depth = text.split("## Depth-guided location priors")[1].split("##")[0]
    assert "| +feat +loc (depth-guided) +query |" in depth and "| +feat +loc +query |" in depth
    assert "All priors minus the single-camera baseline at IoU 0.1:" in table_3
    assert "+feat +loc (depth-guided) +query: with" in depth and "of the 5 m sampling's vehicle AP" in depth
    assert "depth" not in text.split("## Table 1")[1].split("## Table 3")[0]  # a table of its own
    dap = text.split("## Error breakdown")[1].split("\n## ")[0]
    assert "| +feat +loc +query | human |" in dap and "| vanilla | vehicle | 40-50 |" in dap
    for png in (
        "results-pr-vehicle.png",
        "results-pr-human.png",
        "results-learning-curves.png",
        "results-dap-human.png",
    ):
        assert (tmp_path / "docs" / png).read_bytes()[:4] == b"\x89PNG"


def test_the_data_scale_section_gives_each_size_the_gap_and_a_plot(tmp_path):
    import json

    from inspector.report import DATA_SCALE, _data_scale

    def point(variant, frames, v, h4):
        return {
            "variant": variant, "train_frames": frames,
            "ap_bev_iou_0.1": {"vehicle": v, "human": 0.01}, "ap_centre_4m": {"vehicle": 0.5, "human": h4},
        }  # fmt: skip

    assert "Not measured" in "\n".join(_data_scale(tmp_path))
    points = [point("none", 400, 0.30, 0.20), point("feat,loc,query", 400, 0.50, 0.45)]
    points += [point("none", 1600, 0.45, 0.30), point("feat,loc,query", 1600, 0.60, 0.55)]
    points.append(point("none", 800, 0.40, 0.25))  # vanilla alone at a size: no gap, no row
    (tmp_path / DATA_SCALE).write_text(json.dumps({"test_frames": 320, "points": points}))
    text = "\n".join(_data_scale(tmp_path))
    assert "| 400 | +feat +loc +query | 0.500 | 0.010 | 0.500 | 0.450 | +20.0 | +25.0 |" in text
    assert "| 1600 | +feat +loc +query | 0.600 | 0.010 | 0.500 | 0.550 | +15.0 | +25.0 |" in text
    assert "| 800 |" not in text
    assert "all priors gains +10.0" in text and "vanilla +15.0" in text and "+20.0 to +15.0 points (shrinks)" in text
    assert (tmp_path / "results-data-scale.png").read_bytes()[:4] == b"\x89PNG"


def test_the_depth_table_adds_the_runs_that_are_not_shipped(tmp_path):
    import json

    from inspector.report import DEPTH_RUNS, _depth_table

    def figures(v, h, queries, **extra):
        cov = {"median": 1.0, "within_4m": 0.9}
        return {
            "ap_bev_iou_0.1": {"vehicle": v, "human": h}, "ap_centre_4m": {"vehicle": v, "human": h},
            "coverage_m": {"vehicle": cov, "human": cov}, "smearing_queries": {"queries": queries, "per_object": 2.0},
            "frames": 10, "decoder_ms": 30.0, **extra,
        }  # fmt: skip

    shown = {"feat,loc,query": figures(0.6, 0.06, 7200), "feat,loc,depth,query": figures(0.5, 0.07, 3600)}
    run = figures(0.66, 0.05, 7200, depth_points=12, checkpoint="runs/x/detector")
    (tmp_path / DEPTH_RUNS).write_text(json.dumps({"runs": [run]}))
    text = "\n".join(_depth_table(shown, tmp_path))
    assert "| +feat +loc (depth-guided) +query, 12 a ray (not shipped) | 720 | 0.660 | 0.050 |" in text
    assert "| +feat +loc (depth-guided) +query | 360 | 0.500 | 0.070 |" in text
    assert "+feat +loc (depth-guided) +query: with 0.50 of the queries, 0.83 of the 5 m" in text
    assert "12 a ray (not shipped): with 1.00 of the queries, 1.10 of the 5 m" in text
