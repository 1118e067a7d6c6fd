"""The ``priorlens`` command line: the parser of every subcommand (``inspector/commands/``, each
parser beside its runner) and the one place that turns a user's error into one line.

Errors a user can cause (bad files, bad flags) print one line, ``priorlens: error: ...``, and exit
with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys

from inspector.commands import COMMANDS
from model.errors import UserError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="priorlens", description="Inspect multi-camera 3D detectors of the DETR3D family with 2D priors."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"priorlens: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
