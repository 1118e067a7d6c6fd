"""The Metrics tab: the frame's true and false positives and misses, and on request the AP
table of every variant over the log with its precision-recall curves."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import viser

from inspector.panels import ap_table, frame_metrics_text
from inspector.plots import line_plot
from model.classes import CLASS_NAMES
from model.detector.variants import label as variant_label

if TYPE_CHECKING:
    from inspector.app import ClientView


class MetricsTab:
    def __init__(self, gui, view: ClientView):
        self.view = view
        self.frame_metrics = gui.add_markdown("")
        self.log_button = gui.add_button("Evaluate this log (all variants)", icon=viser.Icon.PLAYER_PLAY)
        self.log_button.on_click(lambda _: self.evaluate_log())
        self.log_metrics = gui.add_markdown("")
        self.pr_images = [gui.add_image(np.zeros((2, 2, 3), np.uint8), label=c, visible=False) for c in CLASS_NAMES]

    def refresh(self, frame, outcomes: dict, min_score: float) -> None:
        self.frame_metrics.content = frame_metrics_text(frame, outcomes, min_score)

    def evaluate_log(self) -> None:
        """AP per variant over the whole log under the current what-ifs, with PR curves (paper
        Tables 1-2, Fig. 4)."""
        view = self.view
        inspection = view.shared.inspection
        if inspection is None:
            return
        self.log_button.disabled = True
        bar = view.client.gui.add_progress_bar(0.0, animated=True)
        try:

            def progress(done: int, total: int) -> None:
                bar.value = 100.0 * done / total

            results = inspection.evaluate(view.log, inspection.variants, view.state.what, progress)
            self.log_metrics.content = ap_table(results, view.shared.names[view.state.log])
            for c, (handle, name) in enumerate(zip(self.pr_images, CLASS_NAMES)):
                series = {
                    variant_label(v): (r["ap_bev_iou_0.1"]["recall"][c], r["ap_bev_iou_0.1"]["precision"][c])
                    for v, r in results.items()
                    if len(r["ap_bev_iou_0.1"]["recall"][c])
                }
                if series:
                    handle.image = line_plot(series, f"PR at BEV IoU 0.1, {name} (x recall)", log_y=False)
                    handle.visible = True
        finally:
            bar.remove()
            self.log_button.disabled = False
