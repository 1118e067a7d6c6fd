"""Data of the interactive charts: PR envelopes, curves on one x axis, learning curves of hostile
histories."""

from __future__ import annotations

import numpy as np

from inspector.charts import RECALL_GRID, learning_curve, on_shared_range, precision_envelope
from model.priors.metrics2d import average_precision


def test_the_precision_envelope_is_what_ap_integrates():
    recall = np.array([0.1, 0.2, 0.2, 0.4, 0.5])
    precision = np.array([1.0, 0.5, 0.67, 0.8, 0.4])
    env = precision_envelope(recall, precision)
    # Best precision at or beyond each recall, nothing past the last recall reached.
    assert env[0] == 1.0 and env[10] == 1.0 and env[15] == 0.8 and env[40] == 0.8 and env[45] == 0.4
    assert np.all(env[51:] == 0.0) and np.all(np.diff(env) <= 0)
    # The area under the envelope on 101 points approaches the all-point AP.
    assert abs(np.trapezoid(env, RECALL_GRID) - average_precision(recall, precision)) < 0.02
    assert np.all(precision_envelope(np.zeros(0), np.zeros(0)) == 0.0)


def test_curves_are_resampled_where_all_of_them_are_defined():
    a = (np.array([0.0, 2.0]), np.array([1.0, 3.0]))
    b = (np.array([3.0, 1.0]), np.array([5.0, 7.0]))  # unsorted x
    x, ys = on_shared_range({"a": a, "b": b}, points=3)
    assert x.tolist() == [1.0, 1.5, 2.0]
    assert ys["a"].tolist() == [2.0, 2.5, 3.0] and ys["b"].tolist() == [7.0, 6.5, 6.0]
    assert all(np.isfinite(y).all() for y in ys.values())
    assert on_shared_range({"a": a, "c": (np.array([5.0, 6.0]), np.array([1.0, 1.0]))})[0].size == 0  # no overlap
    assert on_shared_range({})[0].size == 0 and on_shared_range({"e": (np.zeros(0), np.zeros(0))})[0].size == 0


def test_a_learning_curve_skips_what_a_hand_edited_history_garbles():
    history = {
        "loss": [
            {"epoch": 1.0, "total": 5.0},
            {"epoch": 0.5, "total": 9.0},
            {"epoch": "x", "total": 1.0},
            {"epoch": 2.0, "total": float("nan")},
            ["not", "a", "record"],
            {"total": 3.0},
        ]
    }
    epochs, losses = learning_curve(history)
    assert epochs.tolist() == [0.5, 1.0] and losses.tolist() == [9.0, 5.0]
    for bad in ({}, {"loss": "none"}, [], None):
        assert learning_curve(bad)[0].size == 0


def test_a_chart_without_lines_adds_no_element_and_ignores_values():
    from inspector.charts import Chart

    class Gui:
        calls = 0

        def add_uplot(self, *args, **kwargs):
            Gui.calls += 1

    chart = Chart(Gui(), "empty", "x", "y", [])
    chart.show(np.array([0.0, 1.0]), {})
    assert Gui.calls == 0 and chart.handle is None


def test_a_png_plot_of_series_without_values_draws_the_others_and_no_line_for_them():
    """A diagnose run of untrained decoders gives series of NaN only: the PNG plot still draws,
    with the finite series' line and none for the empty one."""
    from inspector.plots import PLOT_COLOURS, line_plot

    x = np.arange(4.0)
    both = line_plot({"empty": (x, np.full(4, np.nan)), "some": (x, np.array([0.1, 0.4, np.nan, 0.2]))}, "AP", False)
    alone = line_plot({"empty": (x, np.full(4, np.nan))}, "AP", True)
    colour = np.array(PLOT_COLOURS[1])
    assert (np.abs(both.astype(int) - colour).sum(-1) == 0).sum() > 50  # the second series' line
    empty = np.array(PLOT_COLOURS[0])
    inside = alone[40:-50, 70:-160]  # the frame's inside, left of the legend
    assert not (np.abs(inside.astype(int) - empty).sum(-1) == 0).any()  # no line for the empty one
