"""The nuScenes devkit's own view of our export, in the devkit's environment (`.venv-nuscenes`,
made here by `scripts/nuscenes_env.sh` when missing: it pins numpy<2, so priorlens never imports
it). It opens the export, its per-camera boxes are ours, the ground truth as results scores AP 1,
and its AP of our decoder's results file is ours within 0.01 (`make check-nuscenes` runs the
same steps)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from inspector.cli import main

REPO = Path(__file__).resolve().parents[1]
LOGS = ["sample_logs/test-000000", "sample_logs/test-000001"]


def test_the_devkit_opens_our_export_sees_our_boxes_and_scores_our_results_as_we_do(tmp_path):
    subprocess.run(["bash", str(REPO / "scripts" / "nuscenes_env.sh")], check=True, timeout=1200)
    root, ours, results = tmp_path / "nuscenes", tmp_path / "ours.json", tmp_path / "results.json"
    assert main(["export", *LOGS, "--format", "nuscenes", "--out", str(root)]) == 0
    checkpoint = "sample_logs/checkpoints/detector-feat-loc-query"
    common = ["--logs", *LOGS, "--cache", str(tmp_path / "cache")]
    assert main(["eval", "--checkpoint", checkpoint, *common, "--json", str(ours), "--results-out", str(results)]) == 0
    run = subprocess.run(
        [str(REPO / ".venv-nuscenes" / "bin" / "python"), str(REPO / "scripts" / "nuscenes_devkit_check.py"),
         str(root), *LOGS, "--results", str(results), "--ours", str(ours)],
        capture_output=True, text=True, timeout=600, cwd=REPO,
    )  # fmt: skip
    out = run.stdout
    assert run.returncode == 0 and "devkit check: passed" in out, out + run.stderr[-2000:]
    assert "360 of 360 sample-camera pairs agree" in out
    assert out.count("(diff 0.00") == 2  # vehicle and human within 0.01
