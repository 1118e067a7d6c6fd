"""The Metrics tab: the frame's true and false positives and misses, the training curves of the
variants, and on request the AP table of every variant over the log with its precision-recall
curves (interactive charts: :mod:`inspector.charts`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import viser

from inspector.charts import RECALL_GRID, Chart, learning_curve, on_shared_range, precision_envelope
from inspector.panels import ap_table, frame_metrics_text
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
        inspection = view.shared.inspection
        variants = inspection.variants if inspection is not None else []
        labels = [variant_label(v) for v in variants]
        self.pr_charts = [
            Chart(gui, f"PR at BEV IoU 0.1, {name}", "recall", "precision", labels, y_range=(0.0, 1.0))
            for name in CLASS_NAMES
        ]
        # Runs of different lengths share one axis: the fraction of each run's epochs (its cosine
        # schedule ends at 1); the legend says how many epochs each run had.
        curves = {v: learning_curve(inspection.history(v)) for v in variants}
        epochs = {v: float(c[0][-1]) for v, c in curves.items() if len(c[0]) and c[0][-1] > 0}
        # Only the runs with a history get a line: a line without values would be drawn as zeros.
        named = {v: f"{variant_label(v)} ({e:g} epochs)" for v, e in epochs.items()}
        names = list(named.values())
        self.loss_chart = Chart(gui, "Training loss", "fraction of the run", "loss (log)", names, log_y=True)
        fractions = {named[v]: (curves[v][0] / e, curves[v][1]) for v, e in epochs.items()}
        self.loss_chart.show(*on_shared_range(fractions))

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
            pr = {v: r["ap_bev_iou_0.1"] for v, r in results.items()}
            for c, chart in enumerate(self.pr_charts):
                chart.show(
                    RECALL_GRID,
                    {variant_label(v): precision_envelope(p["recall"][c], p["precision"][c]) for v, p in pr.items()},
                )
        finally:
            bar.remove()
            self.log_button.disabled = False
