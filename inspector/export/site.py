"""The static site: ``web/index.html`` lists an export's recordings with a thumbnail each and plays
the chosen ``.viser`` recording with the viser client that the viser wheel ships. The export
writes the whole site into one folder that any static file server can host; nothing runs in
Python at view time.

Layout: ``index.html``, ``recordings.json`` (title, recording, thumbnail, frames per entry),
``viewer/index.html`` (the viser client), ``recordings/*.viser``, ``thumbnails/*.jpg``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import viser

from inspector.export.formats import FORMATS
from inspector.export.naming import output_name
from inspector.export.video import composite
from inspector.export.viser_recording import record_logs
from inspector.frame_view import DrawOptions
from model.atomic import atomic_write_bytes, atomic_write_json, replace_directory, scratch_folder
from model.data.log import Log
from model.detector.inspection import Inspection
from model.detector.variants import label as variant_label

WEB = Path(__file__).resolve().parents[2] / "web"
VISER_CLIENT = Path(viser.__file__).parent / "client" / "build" / "index.html"
THUMBNAIL_WIDTH = 320


def thumbnail(log: Log, inspection: Inspection | None, variant: str | None) -> bytes:
    """JPEG of the middle frame's camera views and BEV, :data:`THUMBNAIL_WIDTH` pixels wide."""
    frame = log.frames[len(log) // 2]
    result = inspection.run(frame, variant, remember=False) if inspection and variant else None
    image = composite(frame, result, variant, DrawOptions())
    h = round(image.shape[0] * THUMBNAIL_WIDTH / image.shape[1])
    small = cv2.resize(image, (THUMBNAIL_WIDTH, h), interpolation=cv2.INTER_AREA)
    return cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()


def export_web(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """Write the site into the folder ``out`` (built aside, then moved into place)."""
    out = Path(out)
    staging = scratch_folder(out)
    try:
        shutil.copyfile(WEB / "index.html", staging / "index.html")
        (staging / "viewer").mkdir()
        shutil.copyfile(VISER_CLIENT, staging / "viewer" / "index.html")
        entries, recordings = [], []
        for log in logs:
            shown = variants or [None]
            for variant, recording in zip(shown, record_logs(log, inspection, shown, progress)):
                path = staging / "recordings" / output_name(log.name, variant, FORMATS["viser"].suffix)
                atomic_write_bytes(path, recording)
                thumb = staging / "thumbnails" / output_name(log.name, variant, ".jpg")
                atomic_write_bytes(thumb, thumbnail(log, inspection, variant))
                title = f"{log.name} · {variant_label(variant) if variant else 'ground truth'}"
                entry = {"title": title, "recording": f"recordings/{path.name}", "frames": len(log)}
                entries.append(entry | {"thumbnail": f"thumbnails/{thumb.name}"})
                recordings.append(path)
        atomic_write_json(staging / "recordings.json", entries)
        staging.chmod(0o755)
        replace_directory(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [out / "index.html", *(out / "recordings" / p.name for p in recordings)]
