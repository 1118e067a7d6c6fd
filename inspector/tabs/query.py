"""The Query tab: the selected query's origin, its reference point and score at every layer, its
training match and its attention weights."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from inspector.charts import Chart
from inspector.colours import CLASS_COLORS
from inspector.panels import query_text
from inspector.widgets import on_user_change
from model.classes import CLASS_NAMES

if TYPE_CHECKING:
    from inspector.app import ClientView
    from inspector.frame_view import ResultDrawables


class QueryTab:
    def __init__(self, gui, view: ClientView):
        gui.add_markdown("Click a reference point in the 3D view, or pick a query by number.")
        self.number = gui.add_number("Query", -1, min=-1, step=1)
        on_user_change(self.number, lambda: view.select(int(self.number.value)))
        self.scores = Chart(
            gui,
            "Class scores per decoder block",
            "block",
            "score",
            list(CLASS_NAMES),
            colours=dict(zip(CLASS_NAMES, CLASS_COLORS.tolist())),
            y_range=(0.0, 1.0),
        )
        self.info = gui.add_markdown("")

    def refresh(self, frame, drawn: ResultDrawables, query: int) -> None:
        self.info.content = query_text(drawn.result, frame, query, drawn.layer) if query >= 0 else ""
        self.scores.show(*query_scores(drawn.result.trace, query))


def query_scores(trace, query: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Blocks 1..L and the class scores of ``query`` at each (nothing for no or an unknown query)."""
    if not 0 <= query < len(trace.origins):
        return np.zeros(0), {}
    scores = np.stack([layer.scores[query].numpy() for layer in trace.layers])  # (L, C)
    blocks = np.arange(1, len(trace.layers) + 1, dtype=np.float64)
    return blocks, {name: scores[:, c] for c, name in enumerate(CLASS_NAMES[: scores.shape[1]])}
