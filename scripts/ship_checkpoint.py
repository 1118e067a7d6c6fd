"""Copy a trained checkpoint into the shipped set, with its tensors in float16 (half the bytes;
the repository budget is 40 MB for sample logs and checkpoints together).

usage: python scripts/ship_checkpoint.py SOURCE DEST
"""

from __future__ import annotations

import json
import sys

from safetensors.torch import load as load_safetensors

from model.checkpoint import checkpoint_paths, save_checkpoint


def main(source: str, dest: str) -> None:
    weights, meta = checkpoint_paths(source)
    doc = json.loads(meta.read_text())
    tensors = load_safetensors(weights.read_bytes())
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in tensors.items()}
    history = doc.get("history", {}) | {"shipped_as": "float16", "shipped_from": str(weights)}
    out = save_checkpoint(dest, doc["kind"], doc["config"], half, history)
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
