"""The Failures tab: the worst failures of a failure index (docs/failures.md), filtered by variant,
class, distance band and kind, each in words; picking one jumps there (its log, frame and variant,
its query selected), and *previous* / *next* step through the list as a debugger steps through
errors."""

from __future__ import annotations

from typing import TYPE_CHECKING

from inspector.markup import literal
from model.detector.failures import BANDS, FP_KINDS, MISSED

if TYPE_CHECKING:
    from inspector.app import ClientView
    from model.failure_index import FailureIndex

ANY = "any"
#: The kinds a user filters by: a missed object, or a false positive of one kind.
KINDS = (MISSED, *(f"false positive: {k}" for k in FP_KINDS))
#: Rows the list holds at most.
LIST_ROWS = 100
#: The list's first entry: nothing picked (a new list jumps nowhere until a failure is picked).
PICK = "— pick a failure —"


def describe(row: dict) -> str:
    """A failure in words (plain text: a dropdown shows it as it is)."""
    if "score" not in row:  # an object
        where = row["cameras"] or "no camera"
        head = f"{row['class']} {row['distance']:.0f} m, {where}, missed: "
        distance = row["nearest_distance"]
        if distance is None or distance != distance:  # NaN: no box of its class on the frame
            return head + "no box of its class"
        return head + (
            f"the nearest {row['class']} box is {row['nearest_distance']:.1f} m off "
            f"({row['error_along_m']:+.1f} m along its ray, {row['error_across_m']:.1f} m across), "
            f"best score within 4 m {row['best_score_4m']:.2f}"
        )
    origin = row["origin"] or "a results file"
    if row["origin"] == "ray":
        origin = f"a ray query of {row['origin_camera']}, step {row['origin_step']}"
    elif row["origin"]:
        origin = f"a {row['origin']} query"
    what = f"{row['class']} {row['distance']:.0f} m, score {row['score']:.2f}"
    return f"{row['fp_kind']} false positive: {what}, from {origin}"


class FailuresTab:
    """Filters, the list, previous/next and the failure's words; ``index`` None says how to get one."""

    def __init__(self, gui, view: ClientView, index: FailureIndex | None):
        self.view, self.index = view, index
        self.rows: list[dict] = []
        if index is None:
            gui.add_markdown(
                "No failure index: build one with `priorlens mine --logs LOGS --checkpoints DIR --out INDEX` "
                "and open it with `priorlens inspect LOGS --index INDEX` (docs/failures.md)."
            )
            return
        served = set(view.shared.inspection.variants) if view.shared.inspection else set()
        variants = [v["name"] for v in index.manifest.get("variants", []) if v.get("name") in served]
        if not variants:
            gui.add_markdown("The index holds none of the variants this inspector serves.")
            return
        self.variant = gui.add_dropdown("Variant", variants, initial_value=variants[-1])
        self.cls = gui.add_dropdown("Class", (ANY, "vehicle", "human"), initial_value=ANY)
        self.band = gui.add_dropdown("Distance", (ANY, *BANDS), initial_value=ANY)
        self.kind = gui.add_dropdown("Kind", KINDS, initial_value=MISSED)
        for control in (self.variant, self.cls, self.band, self.kind):
            control.on_update(lambda _: self.refresh())
        self.list = gui.add_dropdown("Failure", (PICK,), initial_value=PICK)
        self.list.on_update(lambda _: self.jump())
        steps = gui.add_button_group("Step", ("◀ previous failure", "next failure ▶"))
        steps.on_click(lambda e: self.step(-1 if e.target.value.startswith("◀") else 1))
        self.note = gui.add_markdown("")
        self.refresh()

    def refresh(self) -> None:
        """The list for the filters: missed objects (none of their class near first) or false
        positives (highest score first), of the logs this inspector opened."""
        controls = (("class", self.cls), ("band", self.band))
        filters = {c: control.value for c, control in controls if control.value != ANY}
        kind = MISSED if self.kind.value == MISSED else self.kind.value.split(": ")[1]
        self.rows = self.index.worst_failures(
            self.variant.value, kind, logs=self.view.shared.names, filters=filters, limit=LIST_ROWS
        )
        labels = [PICK, *(f"{k + 1}. {describe(r)}" for k, r in enumerate(self.rows))]
        self.list.options = labels
        self.list.value = PICK
        first = f" (the first {LIST_ROWS})" if len(self.rows) == LIST_ROWS else ""
        self.note.content = f"{len(self.rows)} failures{first}."

    def step(self, delta: int) -> None:
        """The next or previous failure of the list (from none picked: the first or the last)."""
        if not self.rows:
            return
        k = self._current()
        k = (0 if delta > 0 else len(self.rows) - 1) if k < 0 else (k + delta) % len(self.rows)
        self.list.value = self.list.options[k + 1]  # calls jump

    def _current(self) -> int:
        """The picked row's index into :attr:`rows`, -1 for none."""
        options = list(self.list.options)
        return options.index(self.list.value) - 1 if self.list.value in options else -1

    def jump(self) -> None:
        """Show the picked failure: its log, frame and variant, the query that best explains it."""
        k = self._current()
        if k < 0:
            return
        row = self.rows[k]
        query = row["query"] if "score" in row else row["nearest_query"]
        self.view.jump(row["log"], row["frame"], row["variant"], int(query) if query is not None else -1)
        self.note.content = f"**{literal(row['log'])}**, frame {row['frame']}: {literal(describe(row))}"
