"""``priorlens inspect``: serve the browser inspector."""

from __future__ import annotations

import argparse


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="serve the browser inspector on logs (default: the sample logs)")
    p.add_argument("logs", nargs="*", default=["sample_logs"], help="log folders, or folders that contain logs")
    p.add_argument(
        "--checkpoints",
        default="sample_logs/checkpoints",
        help="folder of decoders, detector-<variant> (default: shipped)",
    )
    p.add_argument("--backbone", default=None, help="backbone checkpoint (default: CHECKPOINTS/backbone)")
    p.add_argument("--no-model", action="store_true", help="show the logs only, without the detector")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others print a warning)")
    p.add_argument("--port", type=int, default=8080)

    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from inspector.app import serve

    return serve(a.logs, None if a.no_model else a.checkpoints, a.backbone, host=a.host, port=a.port)
