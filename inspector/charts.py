"""Interactive charts in the browser: viser's uPlot elements. Hovering shows the values under the
cursor in the legend; a click on a legend entry turns that series off and on.

The data preparation (:func:`precision_envelope`, :func:`on_shared_range`) is pure and shared
with the tests; :class:`Chart` hands its result to viser. uPlot draws every series over one x
array, so curves with x values of their own are resampled onto one grid where all of them are
defined.
"""

from __future__ import annotations

import numpy as np

from inspector.colours import PLOT_COLOURS

#: Recall values the precision-recall charts are drawn at (VOC's 101 points).
RECALL_GRID = np.linspace(0.0, 1.0, 101)


def precision_envelope(recall: np.ndarray, precision: np.ndarray, grid: np.ndarray = RECALL_GRID) -> np.ndarray:
    """Interpolated precision at each ``grid`` recall: the best precision at that recall or
    beyond (the envelope AP integrates), 0 past the curve's highest recall."""
    recall, precision = np.asarray(recall, np.float64), np.asarray(precision, np.float64)
    if not len(recall):
        return np.zeros(len(grid))
    best_beyond = np.maximum.accumulate(precision[::-1])[::-1]  # [K] best precision at index >= k
    k = np.searchsorted(recall, grid, side="left")  # first point whose recall reaches the grid value
    return np.where(k < len(recall), best_beyond[np.minimum(k, len(recall) - 1)], 0.0)


def on_shared_range(
    curves: dict[str, tuple[np.ndarray, np.ndarray]], points: int = 101
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``points`` x values spread over the range every curve covers (from the latest first x to
    the earliest last x) and each curve's y there, linear between its own points. Every value is
    defined: viser's uPlot draws a NaN as a drop to the axis, not as a gap."""
    curves = {k: (np.asarray(x, np.float64), np.asarray(y, np.float64)) for k, (x, y) in curves.items() if len(x)}
    if not curves:
        return np.zeros(0), {}
    orders = {k: np.argsort(x, kind="stable") for k, (x, _) in curves.items()}
    lo = max(float(x[o[0]]) for (x, _), o in zip(curves.values(), orders.values()))
    hi = min(float(x[o[-1]]) for (x, _), o in zip(curves.values(), orders.values()))
    if hi < lo:
        return np.zeros(0), {}
    grid = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    return grid, {k: np.interp(grid, x[orders[k]], y[orders[k]]) for k, (x, y) in curves.items()}


def learning_curve(history: dict) -> tuple[np.ndarray, np.ndarray]:
    """Epochs and training losses ``[N]`` of a checkpoint's history (its ``loss`` records with a
    finite ``epoch`` and ``total``; anything else in a hand-edited file is skipped)."""
    records = history.get("loss", []) if isinstance(history, dict) else []
    points = []
    for r in records if isinstance(records, list) else []:
        if isinstance(r, dict):
            e, t = r.get("epoch"), r.get("total")
            if isinstance(e, (int, float)) and isinstance(t, (int, float)) and np.isfinite([e, t]).all():
                points.append((float(e), float(t)))
    points.sort()
    return np.array([p[0] for p in points]), np.array([p[1] for p in points])


def hex_colour(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


class Chart:
    """One uPlot chart in the GUI with a fixed set of named lines whose values can be replaced;
    hidden until it has values. Without names there is nothing to draw and no element (uPlot
    needs at least one line)."""

    def __init__(
        self,
        gui,
        title: str,
        x_label: str,
        y_label: str,
        names: list[str],
        colours: dict[str, tuple] | None = None,
        log_y: bool = False,
        y_range: tuple[float, float] | None = None,
        aspect: float = 1.5,
    ):
        self.names = list(names)
        self.handle = None
        if not self.names:
            return
        colours = colours or {}
        series = [{"label": x_label}]
        for k, name in enumerate(self.names):
            colour = colours.get(name, PLOT_COLOURS[k % len(PLOT_COLOURS)])
            series.append({"label": name, "stroke": hex_colour(colour), "width": 2, "spanGaps": False})
        if log_y:
            y_scale = {"distr": 3}
        elif y_range is not None:
            y_scale = {"auto": False, "range": [float(y_range[0]), float(y_range[1])]}
        else:
            y_scale = {"auto": True}
        self.handle = gui.add_uplot(
            self._data(np.array([0.0, 1.0]), {}),
            tuple(series),
            title=title,
            scales={"x": {"time": False, "auto": True}, "y": y_scale},
            axes=({"label": x_label}, {"label": y_label}),
            cursor={"show": True, "drag": {"x": True, "y": False}},
            legend={"show": True, "live": True},
            aspect=aspect,
            visible=False,
        )

    def _data(self, x: np.ndarray, lines: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        """x, then each name's line; a name without one is NaN (uPlot draws it along the axis, so
        the callers give every name a line where they can)."""
        x = np.asarray(x, np.float64)
        return (x, *(np.asarray(lines.get(n, np.full(len(x), np.nan)), np.float64) for n in self.names))

    def show(self, x: np.ndarray, lines: dict[str, np.ndarray]) -> None:
        """Draw ``lines`` (name -> y [N], a subset of the names) over ``x`` [N]; no values hide
        the chart."""
        unknown = set(lines) - set(self.names)
        if unknown:
            raise ValueError(f"chart lines: expected some of {self.names}, got {sorted(unknown)}")
        if self.handle is None:
            return
        if not len(x) or not lines:
            self.handle.visible = False
            return
        self.handle.data = self._data(x, lines)
        self.handle.visible = True
