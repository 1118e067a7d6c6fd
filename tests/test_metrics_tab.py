"""The Metrics tab's error breakdown: after *Evaluate this log*, for the variant picked, a table
of each kind of error's dAP per class and a chart per class of the dAP by distance band, the same
figures as the evaluation's (Inspection.evaluate, one evaluation of frames)."""

from __future__ import annotations

import html

import numpy as np

from inspector.app import ClientView
from inspector.server import serve
from model.detector.error_breakdown import BAND_MIDDLES, SHOWN_KINDS
from model.detector.variants import label
from tests.conftest import free_port, write_small_zoo
from tests.support import server_client


def test_evaluating_a_log_shows_the_breakdown_of_the_variant_picked(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc"))
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False)
    try:
        view = ClientView(server_client(srv), srv.shared)
        tab = view.metrics_tab
        assert not tab.dap_variant.visible and all(not c.handle.visible for c in tab.dap_charts)
        tab.evaluate_log()
        assert tab.dap_variant.visible
        for variant in ("none", "feat,loc"):
            tab.dap_variant.value = label(variant)  # on_update redraws the table and the charts
            tab.show_breakdown()
            figures = tab.results[variant]["error_breakdown"]
            text = html.unescape(tab.dap_table.content)
            assert text.startswith(f"**{label(variant)}**") and "| vehicle |" in text and "| human |" in text
            ap = figures["all"]["ap"][0]
            assert f"| vehicle | {'-' if ap != ap else f'{ap:.2f}'} |" in text
            for c, chart in enumerate(tab.dap_charts):
                x, *lines = chart.handle.data
                assert list(x) == list(BAND_MIDDLES.values()) and chart.handle.visible
                for kind, line in zip(SHOWN_KINDS, lines):
                    want = [float(figures[band][kind][c]) for band in BAND_MIDDLES]
                    np.testing.assert_allclose(line, want, equal_nan=True)
    finally:
        srv.stop()
