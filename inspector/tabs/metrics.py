"""The Metrics tab: the frame's true and false positives and misses, the training curves of the
variants, and on request the AP table of every variant over the log with its precision-recall
curves (interactive charts: :mod:`inspector.charts`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import viser

from inspector.charts import RECALL_GRID, Chart, learning_curve, on_shared_range, precision_envelope
from inspector.panels import ap_table, dap_table, frame_metrics_text
from inspector.widgets import on_user_change
from model.classes import CLASS_NAMES
from model.detector.error_breakdown import BAND_MIDDLES, SHOWN_KINDS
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
        # What each kind of error costs, by distance band, for the variant picked (after an evaluation).
        self.results: dict[str, dict] = {}
        self.dap_variant = gui.add_dropdown(
            "Error breakdown of", options=labels or ["-"], initial_value=(labels or ["-"])[0], visible=False
        )
        on_user_change(self.dap_variant, self.show_breakdown)
        self.dap_table = gui.add_markdown("")
        self.dap_charts = [
            Chart(gui, f"dAP by distance band, {c}", "distance (m)", "dAP", list(SHOWN_KINDS)) for c in CLASS_NAMES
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
            self.results = results
            self.dap_variant.visible = True
            self.show_breakdown()
        finally:
            bar.remove()
            self.log_button.disabled = False

    def show_breakdown(self) -> None:
        """The dAP of each kind of error of the variant picked: the table, and by distance band a
        chart per class."""
        by_label = {variant_label(v): (v, r) for v, r in self.results.items()}
        if self.dap_variant.value not in by_label:
            return
        variant, result = by_label[self.dap_variant.value]
        self.dap_table.content = dap_table(result, variant)
        x = list(BAND_MIDDLES.values())
        for c, chart in enumerate(self.dap_charts):
            lines = {
                kind: [float(result["error_breakdown"][band][kind][c]) for band in BAND_MIDDLES] for kind in SHOWN_KINDS
            }
            chart.show(x, lines)
