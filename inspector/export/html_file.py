"""One HTML file per log and variant that opens from disk (``file://``) with no server: the viser
client's single-file build with the ``.viser`` recording embedded in it. viser's serializer makes
the page (``StateSerializer.as_html``: the recording's base64 in ``window.__VISER_EMBED_DATA__``,
which the client plays); the recording is the one the ``.viser`` export writes, the same scene
and frame timing, made in the same pass over the log.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm
from viser.infra import StateSerializer

from inspector.export.formats import output_paths
from inspector.export.viser_recording import record_logs
from inspector.markup import literal
from model.atomic import atomic_write_bytes
from model.data.log import Log
from model.detector.inspection import Inspection
from model.detector.variants import label as variant_label
from model.errors import UserError

#: Above this size (bytes) a file gets a warning: browsers are slow to open it, and hold it all.
WARN_BYTES = 100_000_000
#: The title of viser's client page, replaced by the log's and the variant's.
CLIENT_TITLE = "<title>Viser</title>"


def titled(page: str, title: str) -> str:
    """``page`` (the viser client's) with the title ``title``, shown as the text it is: no
    character of it is read as markup (``literal``)."""
    if CLIENT_TITLE not in page:
        raise ValueError(f"the viser client's page has no {CLIENT_TITLE}")
    return page.replace(CLIENT_TITLE, f"<title>{literal(title)}</title>", 1)


def size_warning(path: Path, size: int, frames: int) -> str | None:
    """The one line to print when ``path`` (``size`` bytes, ``frames`` frames) is over
    :data:`WARN_BYTES`; nothing under it. The line says how to make it smaller."""
    if size <= WARN_BYTES:
        return None
    return (
        f"priorlens: warning: {path}: {size / 1e6:.1f} MB for {frames} frames, over {WARN_BYTES / 1e6:g} MB "
        "(browsers are slow to open it): export fewer frames (--frames START:END) or fewer variants a file"
    )


def export_html(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``<log>-<variant>.html`` per log and variant (``<log>.html`` without a model) in the
    folder ``out``, or the file ``out`` itself where it names one (``FILE.html``, one log and
    variant)."""
    shown = variants or [None]
    paths = output_paths("html", [log.name for log in logs], variants, Path(out))  # log by log, variant by variant
    folder = next((p for p in paths if p.is_dir()), None)
    if folder is not None:
        raise UserError(f"--out: {folder} is a folder, not an HTML file")
    remaining = iter(paths)
    written = []
    for log in logs:
        pages = record_logs(log, inspection, shown, progress, finish=StateSerializer.as_html)
        for variant, page, path in zip(shown, pages, remaining):  # a path taken only with its page
            title = f"{log.name} · {variant_label(variant) if variant else 'ground truth'}"
            data = titled(page, title).encode("utf-8")
            atomic_write_bytes(path, data)
            if warning := size_warning(path, len(data), len(log)):
                tqdm.write(warning, file=sys.stderr)  # on a line of its own, above the command's progress bar
            written.append(path)
    return written
