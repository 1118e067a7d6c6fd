"""``priorlens info``: validate a log and describe it."""

from __future__ import annotations

import argparse


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="validate a log and print its rig, frames and objects")
    p.add_argument("log", help="a log folder")
    p.add_argument("--quick", action="store_true", help="check the manifest only, not every file")

    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from inspector.info import run_info

    return run_info(a.log, quick=a.quick)
