"""Copy the finished decoder runs into the shipped folder (float16 checkpoints and the learning
histories of the overfitting runs; see model/detector/zoo.py).

usage: python scripts/ship_detectors.py [RUNS] [DEST]   (default: runs and zoo.SHIPPED)
"""

from __future__ import annotations

import sys

from model.detector.zoo import SHIPPED, ship
from model.errors import UserError

if __name__ == "__main__":
    args = sys.argv[1:]
    try:
        for path in ship(args[0] if args else "runs", args[1] if len(args) > 1 else SHIPPED):
            print(path)
    except UserError as e:
        sys.exit(f"ship_detectors: error: {e}")
