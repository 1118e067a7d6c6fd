"""``priorlens inspect``: serve the browser inspector."""

from __future__ import annotations

import argparse

from inspector.commands.detector import add_precision
from inspector.commands.list_flags import named_runs
from model.detector.zoo import SAMPLE_LOGS, SHIPPED
from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="serve the browser inspector on logs (default: the sample logs)")
    p.add_argument(
        "logs", nargs="*", default=list(SAMPLE_LOGS),
        help="log folders, or folders that contain logs (default: the synthetic sample logs, then the real one)",
    )  # fmt: skip
    p.add_argument(
        "--checkpoints", default=str(SHIPPED), help=f"folder of decoders, detector-<variant> (default: {SHIPPED})"
    )
    p.add_argument("--backbone", default=None, help="backbone checkpoint (default: CHECKPOINTS/backbone)")
    p.add_argument("--no-model", action="store_true", help="show the logs only, without the detector")
    add_precision(p, "auto")
    p.add_argument(
        "--results", nargs="+", default=[], metavar="NAME=FILE.json",
        help="nuScenes results files of any detector, each shown as one more variant (docs/nuscenes.md)",
    )  # fmt: skip
    p.add_argument(
        "--traces", nargs="+", default=[], metavar="NAME=FILE.safetensors",
        help="decoder trace files of any DETR3D-family detector, each one more variant (docs/trace-format.md)",
    )  # fmt: skip
    p.add_argument(
        "--index", default=None,
        help="a failure index (priorlens mine) for the Failures tab; without one, the tab builds one on request, "
        "in the background, into ~/.cache/priorlens (XDG_CACHE_HOME)",
    )  # fmt: skip
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others print a warning)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument(
        "--cache-mb",
        type=int,
        default=None,
        help="memory budget of the cached priors and decoder results, MB (default 1024)",
    )

    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from inspector.server import serve
    from model.detector.inspection import CACHE_BYTES

    if a.cache_mb is not None and a.cache_mb < 16:
        raise UserError(f"--cache-mb: expected at least 16 (MB), got {a.cache_mb}")
    cache = CACHE_BYTES if a.cache_mb is None else a.cache_mb << 20
    results, traces = named_runs(a.results, a.traces)
    checkpoints = None if a.no_model else a.checkpoints
    return serve(
        a.logs, checkpoints, a.backbone, host=a.host, port=a.port, cache_bytes=cache, results=results, traces=traces,
        precision=a.backbone_precision, index=a.index,
    )  # fmt: skip
