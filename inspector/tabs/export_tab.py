"""The Export tab: the current log under the current variant, sent to the browser as a download
(.rrd, .viser, .mp4 or the zipped static site)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from inspector.markup import literal
from model.naming import safe_name

if TYPE_CHECKING:
    from inspector.app import ClientView


class ExportTab:
    def __init__(self, gui, view: ClientView):
        self.view = view
        gui.add_markdown("The current log under the current variant; the browser downloads the file.")
        self.format = gui.add_dropdown("Format", ["rrd", "viser", "mp4", "web (zip)"], initial_value="rrd")
        button = gui.add_button("Export", icon=viser.Icon.DOWNLOAD)
        button.on_click(lambda _: self.export())
        self.note = gui.add_markdown("")

    def export(self) -> None:
        from inspector.export.rrd import export_rrd
        from inspector.export.site import export_web
        from inspector.export.video import export_mp4
        from inspector.export.viser_recording import export_viser

        view = self.view
        fmt = self.format.value.split()[0]
        variants = [view.state.variant] if view.state.variant else []
        exporter = {"rrd": export_rrd, "viser": export_viser, "mp4": export_mp4, "web": export_web}[fmt]
        bar = view.client.gui.add_progress_bar(0.0, animated=True)
        done = [0]

        def progress() -> None:
            done[0] += 1
            bar.value = 100.0 * done[0] / len(view.log)

        try:
            with tempfile.TemporaryDirectory() as tmp:
                written = exporter([view.log], view.shared.inspection, variants, Path(tmp) / "export", progress)
                if fmt == "web":
                    stem = f"{safe_name(view.log.name)}-site"
                    archive = shutil.make_archive(str(Path(tmp) / stem), "zip", written[0].parent)
                    path = Path(archive)
                else:
                    path = written[0]
                view.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
                self.note.content = f"Sent {literal(path.name)} ({path.stat().st_size / 1e6:.1f} MB)."
        finally:
            bar.remove()
