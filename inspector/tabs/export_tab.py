"""The Export tab: the current log under the current variant, sent to the browser as a download in
each format of :data:`inspector.export.formats.FORMATS` that exports logs under variants (a folder
zipped)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from inspector.export.formats import FORMATS, VARIANTS
from inspector.markup import literal
from model.naming import safe_name

if TYPE_CHECKING:
    from inspector.app import ClientView


#: The tab's formats by the name its dropdown shows.
TAB_FORMATS = {f.tab_label: f for f in FORMATS.values() if f.reads == VARIANTS}


class ExportTab:
    def __init__(self, gui, view: ClientView):
        self.view = view
        gui.add_markdown("The current log under the current variant; the browser downloads the file.")
        self.format = gui.add_dropdown("Format", list(TAB_FORMATS), initial_value=next(iter(TAB_FORMATS)))
        button = gui.add_button("Export", icon=viser.Icon.DOWNLOAD)
        button.on_click(lambda _: self.export())
        self.note = gui.add_markdown("")

    def export(self) -> None:
        view = self.view
        fmt = TAB_FORMATS[self.format.value]
        variants = [view.state.variant] if view.state.variant else []
        bar = view.client.gui.add_progress_bar(0.0, animated=True)
        done = [0]

        def progress() -> None:
            done[0] += 1
            bar.value = 100.0 * done[0] / len(view.log)

        try:
            with tempfile.TemporaryDirectory() as tmp:
                written = fmt.exporter()([view.log], view.shared.inspection, variants, Path(tmp) / "export", progress)
                if fmt.suffix is None or fmt.beside:  # a folder, or a file and what lies beside it: zipped
                    stem = f"{safe_name(view.log.name)}-{fmt.name}"
                    archive = shutil.make_archive(str(Path(tmp) / stem), "zip", written[0].parent)
                    path = Path(archive)
                else:
                    path = written[0]
                view.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
                self.note.content = f"Sent {literal(path.name)} ({path.stat().st_size / 1e6:.1f} MB)."
        finally:
            bar.remove()
