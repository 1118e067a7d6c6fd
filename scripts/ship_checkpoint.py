"""Copy a trained checkpoint into the shipped set, with its tensors in float16 (half the bytes;
the repository budget is 40 MB for sample logs and checkpoints together).

usage: python scripts/ship_checkpoint.py SOURCE DEST
"""

from __future__ import annotations

import sys

from model.checkpoint import save_half_copy

if __name__ == "__main__":
    print(save_half_copy(*sys.argv[1:3]))
