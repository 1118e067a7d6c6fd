"""Write into checkpoints trained before their training loops recorded it the rig and data they
were trained on (``history.trained_on``, :func:`model.data.domain.rig_record`), from the training
logs themselves. The weights and everything else in the JSON stay as they are.

usage: python scripts/record_trained_on.py --logs data/train CHECKPOINT [CHECKPOINT ...]
"""

from __future__ import annotations

import argparse

from model.atomic import atomic_write_json
from model.checkpoint import checkpoint_paths
from model.data.domain import rig_record
from model.data.log import open_logs
from model.files import read_json

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--logs", action="append", required=True, help="a folder of their training logs (repeatable)")
    p.add_argument("checkpoints", nargs="+")
    a = p.parse_args()
    record = rig_record(open_logs(a.logs))
    for checkpoint in a.checkpoints:
        meta = checkpoint_paths(checkpoint)[1]
        doc = read_json(meta)
        if doc.get("history", {}).get("train_frames") not in (None, record["frames"]):
            frames = doc["history"]["train_frames"]
            raise SystemExit(f"{meta}: trained on {frames} frames, the logs hold {record['frames']}")
        doc.setdefault("history", {})["trained_on"] = record
        atomic_write_json(meta, doc)
        print(f"{meta}: trained_on {record}")
