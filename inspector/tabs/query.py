"""The Query tab: the selected query's origin, its reference point and score at every layer, its
training match and its attention weights."""

from __future__ import annotations

from typing import TYPE_CHECKING

from inspector.panels import query_text

if TYPE_CHECKING:
    from inspector.app import ClientView
    from inspector.frame_view import ResultDrawables


class QueryTab:
    def __init__(self, gui, view: ClientView):
        gui.add_markdown("Click a reference point in the 3D view, or pick a query by number.")
        self.number = gui.add_number("Query", -1, min=-1, step=1)
        self.number.on_update(lambda _: view.select(int(self.number.value)))
        self.info = gui.add_markdown("")

    def refresh(self, frame, drawn: ResultDrawables, query: int) -> None:
        self.info.content = query_text(drawn.result, frame, query, drawn.layer) if query >= 0 else ""
