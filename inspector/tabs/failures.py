"""The Failures tab: the worst failures of a failure index (docs/failures.md), filtered by variant,
class, distance band, camera and kind, each in words; picking one jumps there (its log, frame and
variant, its query selected, the failing object highlighted in every view), and *previous* /
*next* step through the list as a debugger steps through errors. A second variant turns the list
into what the first fixed and broke against it, object by object. Without ``--index`` the tab
builds an index of the served logs and variants in the background (:class:`IndexBuild`)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from inspector.markup import literal
from inspector.prefetch import WORKER_NICE
from inspector.scene import Highlight, highlight_of
from inspector.widgets import on_user_change, set_quietly
from model.classes import CLASS_NAMES
from model.detector.failures import BANDS, FP_KINDS, MISSED, NEAR_M
from model.detector.metrics3d import BEV_IOU_THRESHOLD, bev_iou, centre_distance
from model.detector.truth import FrameTruth, frame_truth
from model.failure_index import FailureIndex, FrameDetector, build_index, log_hash

if TYPE_CHECKING:
    from inspector.app import ClientView
    from model.data.log import Log

ANY = "any"
#: The second variant's entry for no comparison (not "none": that is vanilla's name).
NONE = "— none —"
#: The list of frames (not objects): the frames that lose the most AP.
FRAMES = "worst frames"
#: The kinds a user filters by: a missed object, a false positive of one kind, or whole frames.
KINDS = (MISSED, *(f"false positive: {k}" for k in FP_KINDS), FRAMES)
#: Rows the list holds at most.
LIST_ROWS = 100
#: The list's first entry: nothing picked (a new list jumps nowhere until a failure is picked).
PICK = "— pick a failure —"
#: A dropdown's options before there is an index (viser refuses an empty list).
NOTHING = "—"
#: How close a shown prediction's score must be to an index row's to be that row's prediction
#: (a results file's scores go through a logit and back).
SCORE_MATCH = 1e-3
#: The false-positive kinds that are near an object, which a pick highlights beside them.
NEAR_KINDS = ("duplicate", "class", "localisation")


def describe(row: dict) -> str:
    """A failure in words (plain text: a dropdown shows it as it is)."""
    if "failure_score" in row:  # a frame
        fps = sum(row[f"fp_{k}"] for k in FP_KINDS)
        kinds = ", ".join(f"{row[f'fp_{k}']} {k}" for k in FP_KINDS if row[f"fp_{k}"])
        gains = [
            f"{c} AP +{row[f'ap_gain_{c}']:.3f}"
            for c in CLASS_NAMES
            if row.get(f"ap_gain_{c}") is not None and row[f"ap_gain_{c}"] == row[f"ap_gain_{c}"]
        ]
        head = f"{row['log']} frame {row['frame']}: {row['missed']} of {row['objects']} objects missed"
        head += f", {fps} false positives"
        return head + (f" ({kinds})" if kinds else "") + (f"; its errors fixed: {', '.join(gains)}" if gains else "")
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


def describe_change(row: dict) -> str:
    """An object one variant fixed or broke against another (:meth:`FailureIndex.compare`'s row)."""
    return f"{row['change']}: {row['class']} {row['distance']:.0f} m, {row['cameras'] or 'no camera'}"


# --- what a pick highlights -----------------------------------------------------------------------


def near_object(truth: FrameTruth, box: np.ndarray, cls: int, fp_kind: str) -> int:
    """The truth row a false positive (``box`` [7], class id ``cls``) is near, as its kind says
    (:mod:`model.detector.failures`): a duplicate's object of its class and a class error's object
    of another class, each the one it overlaps most at BEV IoU >= 0.1; a localisation error's
    nearest object of its class within 4 m. -1 for a background box, or none."""
    if fp_kind not in NEAR_KINDS or not len(truth.boxes):
        return -1
    box = np.asarray(box, np.float64).reshape(1, 7)
    same = np.asarray(truth.classes) == cls  # [M]
    if fp_kind == "localisation":
        dist = np.where(same, centre_distance(box, truth.boxes)[0], np.inf)
        j = int(np.argmin(dist))
        return j if dist[j] <= NEAR_M else -1
    iou = np.where(same if fp_kind == "duplicate" else ~same, bev_iou(box, truth.boxes)[0], -1.0)
    j = int(np.argmax(iou))
    return j if iou[j] >= BEV_IOU_THRESHOLD else -1


def _prediction_box(row: dict, predictions: dict | None) -> np.ndarray | None:
    """The box [7] of a prediction row among the variant's ``predictions`` as the inspector shows
    them (``boxes`` [N, 7], ``scores``, ``classes``, ``queries`` [N]): the row's own when its class,
    score and query agree, else the one of that class, score and query nearest its distance (a
    results file's rows are its boxes in the file's order, the inspector's are ranked)."""
    if predictions is None:
        return None
    boxes = np.asarray(predictions["boxes"], np.float64).reshape(-1, 7)
    ok = np.asarray(predictions["classes"]) == CLASS_NAMES.index(row["class"])
    ok &= np.abs(np.asarray(predictions["scores"], np.float64) - row["score"]) <= SCORE_MATCH
    if row["query"] is not None and row["query"] >= 0:
        ok &= np.asarray(predictions["queries"]) == row["query"]
    k = int(row["row"])
    if 0 <= k < len(boxes) and ok[k]:
        return boxes[k]
    found = np.flatnonzero(ok)
    if not len(found):
        return None
    return boxes[found[np.argmin(np.abs(np.hypot(boxes[found, 0], boxes[found, 1]) - row["distance"]))]]


def _at(box: np.ndarray) -> str:
    return f"x {box[0]:.1f} m, y {box[1]:.1f} m"


def failure_highlight(row: dict, frame, predictions: dict | None) -> Highlight | None:
    """What a pick of the index row ``row`` highlights on ``frame``: an object's ground-truth box
    (its ``row`` in :func:`frame_truth`) and, where ``row['nearest_row']`` gives it, its nearest
    prediction of its class; a false positive's box (found among ``predictions``, the
    variant's kept predictions on the frame; None: not shown) and the object it is near
    (:func:`near_object`). None when there is nothing to mark."""
    truth = frame_truth(frame)
    if "score" not in row:
        k = int(row["row"])
        if not 0 <= k < len(truth.boxes):
            return None
        boxes, names = [truth.boxes[k]], [f"the {row['class']} at {_at(truth.boxes[k])}"]
        nearest = row.get("nearest_row")  # the predictions row of its nearest box of its class (jump adds it)
        box = _prediction_box(nearest, predictions) if nearest is not None else None
        if box is not None:
            boxes.append(box)
            names.append(f"the nearest {row['class']} box, {row['nearest_distance']:.1f} m off, at {_at(box)}")
        return highlight_of(boxes, names)
    box = _prediction_box(row, predictions)
    if box is None:
        return None
    boxes, names = [box], [f"the {row['fp_kind']} false positive ({row['class']}) at {_at(box)}"]
    near = near_object(truth, box, CLASS_NAMES.index(row["class"]), row["fp_kind"])
    if near >= 0:
        boxes.append(truth.boxes[near])
        names.append(f"the {CLASS_NAMES[int(truth.classes[near])]} it is near, at {_at(truth.boxes[near])}")
    return highlight_of(boxes, names)


# --- building an index in the background ----------------------------------------------------------


def cache_folder() -> Path:
    """The user's cache folder of priorlens (``$XDG_CACHE_HOME/priorlens``, else ``~/.cache/priorlens``)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "priorlens"


def default_index_folder(logs: list[Log], variants: list[str]) -> Path:
    """Where the tab builds the index of ``logs`` under ``variants``: a folder of the user's cache
    named by a hash of the logs' names and contents and the variants' names (no input name is
    ever a path; two inspectors on the same logs share it)."""
    key = hashlib.sha256()
    for log in logs:
        key.update(f"{log.name}\0{log_hash(log)}\0".encode())
    key.update("\0".join(variants).encode())
    return cache_folder() / "failure-index" / key.hexdigest()[:16]


class IndexBuild:
    """The failure index of ``logs`` under ``detectors`` (variant -> :data:`FrameDetector`, with
    their content ``keys`` where known: what an earlier build there computed from the same files is
    kept), built into ``out`` in a background thread when a tab asks (:meth:`start`); every tab watches it
    (:meth:`watch`). ``done`` of ``total`` (frames times variants) are indexed; then ``index`` is
    the opened index, or ``error`` says in one line why there is none, the watchers are told, and
    ``finished`` is set. The thread runs at a lower CPU priority, as the prefetching does, so that
    the tabs' clicks get the cores first; it refuses to replace a folder that is not an index."""

    def __init__(
        self, logs: list[Log], detectors: dict[str, FrameDetector], out: Path, keys: dict[str, str] | None = None
    ):
        self.logs, self.detectors, self.out, self.keys = logs, detectors, Path(out), keys
        self.total = sum(len(log) for log in logs) * len(detectors)
        self.done = 0
        self.index: FailureIndex | None = None
        self.error: str | None = None
        self.running = False
        self.finished = threading.Event()
        self._watchers: list[Callable[[IndexBuild], None]] = []
        self._lock = threading.Lock()

    def watch(self, fn: Callable[[IndexBuild], None]) -> None:
        """Call ``fn(build)`` after every indexed frame and once at the end."""
        with self._lock:
            self._watchers.append(fn)

    def start(self) -> bool:
        """Start building (again, after an error); False while a build runs or once one succeeded."""
        with self._lock:
            if self.running or self.index is not None:
                return False
            self.done, self.error, self.running = 0, None, True
            self.finished.clear()
        self._tell()
        threading.Thread(target=self._run, name="priorlens-failure-index", daemon=True).start()
        return True

    def _run(self) -> None:
        with contextlib.suppress(AttributeError, OSError):  # below the tabs' threads, where allowed
            lower = min(19, os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICE)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), lower)
        try:
            if self.out.exists() and not (self.out / "index.json").is_file():
                raise OSError(f"{self.out} exists and is not a failure index; remove it to build one there")
            build_index(self.logs, self.detectors, self.out, progress=self._step, reuse=self.out, keys=self.keys)
            self.index = FailureIndex.open(self.out, self.logs, keys=self.keys)
        except Exception as e:  # noqa: BLE001 (whatever stops the build is one line in the tab)
            self.error = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:300]
        finally:
            self.running = False
            self._tell()
            self.finished.set()

    def _step(self) -> None:
        self.done += 1
        self._tell()

    def _tell(self) -> None:
        with self._lock:
            watchers = list(self._watchers)
        for fn in watchers:
            try:
                fn(self)
            except Exception:  # noqa: BLE001 (a closed tab's widgets; the others still hear)
                with self._lock:
                    self._watchers.remove(fn)


# --- the tab --------------------------------------------------------------------------------------


class FailuresTab:
    """Filters, the list, previous/next and the failure's words, over ``view.shared.index``; without
    one, a button that builds it (``view.shared.index_build``) or the command that does."""

    def __init__(self, gui, view: ClientView):
        self.view = view
        self.index: FailureIndex | None = None
        self.rows: list[dict] = []
        self.status = gui.add_markdown("")
        build = view.shared.index_build
        self.build_button = gui.add_button("Build failure index", visible=False)
        if build is not None:
            self.build_button.on_click(lambda _: build.start())
        self.progress = gui.add_progress_bar(0.0, visible=False)
        filters = self._filter_widgets(gui)
        self.summary = gui.add_markdown("")  # how many the list holds, or what one variant fixed and broke
        self.list = gui.add_dropdown("Failure", (PICK,), initial_value=PICK, visible=False)
        on_user_change(self.list, self.jump)
        self.steps = gui.add_button_group("Step", ("◀ previous failure", "next failure ▶"), visible=False)
        self.steps.on_click(lambda e: self.step(-1 if e.target.value.startswith("◀") else 1))
        self.note = gui.add_markdown("")  # the picked failure in words
        self._widgets = (*filters, self.summary, self.list, self.steps)
        if view.shared.index is not None:
            self.open(view.shared.index)
        elif build is not None:
            frames = sum(len(log) for log in build.logs)
            self.status.content = (
                f"No failure index (`--index`). Build one of these {len(build.logs)} logs ({frames} frames) under "
                f"the {len(build.detectors)} variants served, in the background: the inspector stays usable."
            )
            self.build_button.visible = True
            build.watch(self.show_build)
            if build.running or build.finished.is_set():
                self.show_build(build)
        else:
            self.status.content = (
                "No failure index: build one with `priorlens mine --logs LOGS --checkpoints DIR --out INDEX` "
                "and open it with `priorlens inspect LOGS --index INDEX` (docs/failures.md)."
            )

    def _filter_widgets(self, gui) -> tuple:
        cameras = list(dict.fromkeys(name for log in self.view.shared.logs for name in log.rig.camera_names))
        self.variant = gui.add_dropdown("Variant", (NOTHING,), visible=False)
        self.against = gui.add_dropdown(
            "Against", (NONE,), initial_value=NONE, visible=False,
            hint="list what Variant fixed and broke against this variant, object by object "
            "(found at the View tab's score threshold)",
        )  # fmt: skip
        self.cls = gui.add_dropdown("Class", (ANY, *CLASS_NAMES), initial_value=ANY, visible=False)
        self.band = gui.add_dropdown("Distance", (ANY, *BANDS), initial_value=ANY, visible=False)
        self.camera = gui.add_dropdown("Camera", (ANY, *cameras), initial_value=ANY, visible=False)
        self.kind = gui.add_dropdown("Kind", KINDS, initial_value=MISSED, visible=False)
        controls = (self.variant, self.against, self.cls, self.band, self.camera, self.kind)
        for control in controls:
            on_user_change(control, self.refresh)
        return controls

    def show_build(self, build: IndexBuild) -> None:
        """The build's progress, then its index opened into the tab, or its error in one line."""
        self.progress.visible = build.running or build.index is not None
        self.progress.value = 100.0 * build.done / build.total if build.total else 100.0
        self.build_button.disabled = build.running
        if build.running:
            self.status.content = f"Building the failure index: {build.done} of {build.total} frames and variants."
        elif build.error is not None:
            self.status.content = f"Building the failure index failed: {literal(build.error)}"
            self.build_button.visible = True
        elif build.index is not None and self.index is None:
            self.view.shared.index = build.index  # tabs opened from now on have it
            self.build_button.visible = False
            self.open(build.index)
            self.status.content += f" Built in {literal(build.out)} (next time: `--index` that folder)."

    def open(self, index: FailureIndex) -> None:
        """Show ``index``: the variants it shares with this inspector, the filters, the list."""
        served = set(self.view.shared.inspection.variants) if self.view.shared.inspection else set()
        variants = [v["name"] for v in index.manifest.get("variants", []) if v.get("name") in served]
        if not variants:
            self.status.content = "The index holds none of the variants this inspector serves."
            return
        self.variant.options = variants
        set_quietly(self.variant, variants[-1])
        self.against.options = [NONE, *(v for v in variants if v != NONE)]
        self.status.content = f"Failure index of {len(index.log_names())} logs and {len(variants)} variants."
        for widget in self._widgets:
            widget.visible = True
        self.index = index
        self.refresh()

    def refresh(self) -> None:
        """The list for the filters: missed objects (none of their class near first) or false
        positives (highest score first) of the logs this inspector opened; with a variant to
        compare against, the objects the Variant fixed and broke against it."""
        if self.index is None:
            return
        controls = (("class", self.cls), ("band", self.band), ("camera", self.camera))
        filters = {c: control.value for c, control in controls if control.value != ANY}
        self.kind.disabled = self.against.value != NONE  # a comparison is of objects
        frames = self.kind.value == FRAMES and self.against.value == NONE
        self.band.disabled = self.camera.disabled = frames  # a frame has every band and camera
        if frames:
            cls = filters.get("class")
            self.rows = self.index.worst_frames(self.variant.value, self.view.shared.names, cls, LIST_ROWS)
            labels = [f"{k + 1}. {describe(r)}" for k, r in enumerate(self.rows)]
            first = f" (the first {LIST_ROWS})" if len(self.rows) == LIST_ROWS else ""
            counts = f"{len(self.rows)} frames{first}, the most AP lost first."
        elif self.against.value != NONE:
            self.rows, counts = self._changes(filters)
            labels = [f"{k + 1}. {describe_change(r)}" for k, r in enumerate(self.rows)]
        else:
            kind = MISSED if self.kind.value == MISSED else self.kind.value.split(": ")[1]
            self.rows = self.index.worst_failures(
                self.variant.value, kind, logs=self.view.shared.names, filters=filters, limit=LIST_ROWS
            )
            labels = [f"{k + 1}. {describe(r)}" for k, r in enumerate(self.rows)]
            first = f" (the first {LIST_ROWS})" if len(self.rows) == LIST_ROWS else ""
            counts = f"{len(self.rows)} failures{first}."
        self.list.options = [PICK, *labels]
        set_quietly(self.list, PICK)
        self.summary.content, self.note.content = counts, ""

    def threshold_changed(self) -> None:
        """The View tab's score threshold moved: a comparison, found at that threshold, is made again."""
        if self.index is not None and self.against.value != NONE:
            self.refresh()

    def _changes(self, filters: dict[str, str]) -> tuple[list[dict], str]:
        """The objects the Variant (B) fixed and broke against the second variant (A) on this
        inspector's logs under ``filters``, at most :data:`LIST_ROWS` (half each where both have
        more), each with its ``change`` and the ``variant`` that missed it; and the counts in words."""
        a, b, threshold = self.against.value, self.variant.value, self.view.state.min_score
        changed = self.index.compare(a, b, threshold)
        logs = set(self.view.shared.names)

        def kept(r: dict) -> bool:
            cameras = (r["cameras"] or "").split(",")
            return (
                r["log"] in logs
                and filters.get("class", r["class"]) == r["class"]
                and filters.get("band", r["band"]) == r["band"]
                and ("camera" not in filters or filters["camera"] in cameras)
            )

        fixed = [r | {"change": "fixed", "variant": a} for r in changed["fixed"] if kept(r)]
        broke = [r | {"change": "broke", "variant": b} for r in changed["broke"] if kept(r)]
        n_fixed = min(len(fixed), max(LIST_ROWS // 2, LIST_ROWS - len(broke)))
        rows = fixed[:n_fixed] + broke[: LIST_ROWS - n_fixed]
        said = (
            f"**{literal(b)}** fixed {len(fixed)} objects and broke {len(broke)} against **{literal(a)}** "
            f"(found: by a score of at least {threshold:.2f}, the View tab's threshold)."
        )
        return rows, said

    def step(self, delta: int) -> None:
        """The next or previous failure of the list (from none picked: the first or the last)."""
        if not self.rows:
            return
        k = self._current()
        k = (0 if delta > 0 else len(self.rows) - 1) if k < 0 else (k + delta) % len(self.rows)
        set_quietly(self.list, self.list.options[k + 1])
        self.jump()

    def _current(self) -> int:
        """The picked row's index into :attr:`rows`, -1 for none."""
        options = list(self.list.options)
        return options.index(self.list.value) - 1 if self.list.value in options else -1

    def jump(self) -> None:
        """Show the picked failure: its log, frame and variant, the query that best explains it,
        the failing object highlighted."""
        k = self._current()
        if k < 0:
            return
        row = self.rows[k]
        if "failure_score" in row:  # a frame: no object to mark, no query to select
            self.view.jump(row["log"], row["frame"], row["variant"], -1)
            self.note.content = literal(describe(row)) + "."
            return
        said = describe(row) if "change" not in row else ""
        if "change" in row:  # the object's row of the variant that missed it
            found = self.index.query(
                "SELECT * FROM objects WHERE variant = ? AND log = ? AND frame = ? AND row = ?",
                [row["variant"], row["log"], row["frame"], row["row"]],
            )
            if not found:
                return
            b, a = self.variant.value, self.against.value
            said = f"{b} {row['change']} it against {a}; under {row['variant']}: {describe(found[0])}"
            row = found[0]
        nearest_prediction = row.get("nearest_prediction")
        if "score" not in row and nearest_prediction is not None and nearest_prediction >= 0:
            nearest = self.index.query(
                "SELECT * FROM predictions WHERE variant = ? AND log = ? AND frame = ? AND row = ?",
                [row["variant"], row["log"], row["frame"], nearest_prediction],
            )
            row = row | {"nearest_row": nearest[0]} if nearest else row
        query = row["query"] if "score" in row else row["nearest_query"]
        query = int(query) if query is not None else -1
        self.view.jump(row["log"], row["frame"], row["variant"], query, failure=row)
        highlight = self.view.state.highlight
        marked = f" Highlighted: {literal('; '.join(highlight.names))}." if highlight is not None else ""
        self.note.content = f"**{literal(row['log'])}**, frame {row['frame']}: {literal(said)}.{marked}"
