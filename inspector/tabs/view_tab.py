"""The View tab: playback (log, frame, play), the model (variant, per-prior checkboxes, decoder
layer, score threshold, compare) and the drawing layers."""

from __future__ import annotations

from typing import TYPE_CHECKING

from inspector.frame_view import SCORE_STEP
from inspector.markup import literal
from inspector.widgets import on_user_change, set_quietly
from model.detector.variants import PRIORS, Prior, name_of, prior_names, shown_priors
from model.detector.variants import label as variant_label

if TYPE_CHECKING:
    from inspector.app import ClientView

#: The drawing toggles of the Layers folder: key -> label. The lidar and the images belong to the
#: frame (they redraw the frame, which redraws the model after it); the others to the model.
LAYERS = {
    "gt": "Ground-truth boxes",
    "pred": "Predicted boxes",
    "refs": "Reference points",
    "priors2d": "2D prior boxes (camera views)",
    "rays": "Camera rays",
    "paths": "Query paths (above threshold)",
    "lidar": "Lidar",
    "images": "Images on frustums",
}
FRAME_LAYERS = ("lidar", "images")
#: While playing, how far (seconds of frames) the shown frame may lag the clock while the frames
#: past it are still being prepared, before the tab draws the clock's frame itself.
MAX_LAG_S = 0.5


class Playback:
    """Log, frame slider, step buttons, play and its rate, and the frame's summary."""

    def __init__(self, gui, view: ClientView):
        self.view = view
        shared = view.shared
        with gui.add_folder("Playback"):
            if len(shared.logs) > 1:
                self.log_dropdown = gui.add_dropdown("Log", shared.names, initial_value=shared.names[0])
                on_user_change(self.log_dropdown, lambda: view.set_log_by_name(self.log_dropdown.value))
            # Whether the models were trained on cameras like this log's (one line, or empty).
            self.domain = gui.add_markdown("")
            self.frame_slider = gui.add_slider("Frame", min=0, max=len(view.log) - 1, step=1, initial_value=0)
            on_user_change(self.frame_slider, lambda: view.set_frame(int(self.frame_slider.value)))
            buttons = gui.add_button_group("Step", ("◀ prev", "next ▶"))
            buttons.on_click(lambda e: self.step(-1 if e.target.value == "◀ prev" else 1))
            self.playing = gui.add_checkbox("Play", initial_value=False)
            self.fps = gui.add_slider("FPS", min=1, max=10, step=1, initial_value=2)
            self.info = gui.add_markdown("")
        self._clock: tuple[float, float] | None = None  # (start time, fps) of the current play
        self._advanced = 0  # frames advanced since the clock started
        self.shown = 0  # frames shown while playing
        self.dropped = 0  # frames skipped to keep time

    def step(self, delta: int) -> None:
        frame = (self.view.state.frame + delta) % len(self.view.log)
        set_quietly(self.frame_slider, frame)
        self.view.set_frame(frame)

    def new_log(self) -> None:
        """The slider follows a new log (shown from its first frame)."""
        self.frame_slider.max = len(self.view.log) - 1
        set_quietly(self.frame_slider, 0)

    def tick(self, now: float) -> None:
        """While playing, show the frame the wall clock is at (``fps`` from where play started):
        when drawing cannot keep up, frames are skipped (counted in ``dropped``) rather than
        playback falling behind. The frames past the clock's are prepared in the background, and
        the newest of those up to the clock's that is ready is shown: while none is, the tab waits
        for them, up to :data:`MAX_LAG_S` behind the clock, rather than compute one beside the
        worker (which would then prepare frames no longer shown)."""
        if not self.playing.value:
            self._clock = None
            return
        fps = float(self.fps.value)
        if self._clock is None or self._clock[1] != fps:
            self._clock, self._advanced = (now, fps), 0
            self.view.prefetch(self._ahead(0))
            return
        behind = int((now - self._clock[0]) * fps) - self._advanced
        if behind < 1:
            return
        n = len(self.view.log)
        newest = next((k for k in range(behind, 0, -1) if self.view.ready((self.view.state.frame + k) % n)), None)
        if newest is not None:
            step = newest
        elif behind > max(1, int(fps * MAX_LAG_S)):
            step = behind  # nothing prepared in time: the clock's frame, drawn here
        else:
            self.view.prefetch(self._ahead(behind))
            return
        self._advanced += step
        self.dropped += step - 1
        self.shown += 1
        self.step(step)
        self.view.prefetch(self._ahead(behind - step))

    def _ahead(self, lag: int) -> list[int]:
        """The positions of the three frames after the clock's, which is ``lag`` past the shown one."""
        n = len(self.view.log)
        return [(self.view.state.frame + lag + k) % n for k in range(1, 4)]


class ModelPanel:
    """The variant (dropdown and one checkbox per prior), the decoder layer, the score threshold
    and the variant to compare with."""

    def __init__(self, gui, view: ClientView, variants: list[str]):
        self.view = view
        self.variant_dropdown = None
        with gui.add_folder("Model"):
            if not variants:
                gui.add_markdown("No decoder checkpoints: showing the logs only.")
                return
            labels = [variant_label(v) for v in variants]
            self.variant_of_label = dict(zip(labels, variants))
            self.variant_dropdown = gui.add_dropdown("Variant", labels, initial_value=variant_label(view.state.variant))
            on_user_change(
                self.variant_dropdown, lambda: view.set_variant(self.variant_of_label[self.variant_dropdown.value])
            )
            shown = shown_priors(view.state.variant)
            self.prior_boxes = {}
            for prior in PRIORS:
                box = gui.add_checkbox(prior.label, initial_value=prior.name in shown)
                on_user_change(box, lambda prior=prior: self.toggle_prior(prior))
                self.prior_boxes[prior.name] = box
            self.prior_note = gui.add_markdown("")
            layers = view.shared.inspection.model(view.state.variant).num_layers
            self.layer_slider = gui.add_slider("Decoder layer", min=1, max=layers, step=1, initial_value=layers)
            on_user_change(self.layer_slider, lambda: view.set_layer(int(self.layer_slider.value) - 1))
            self.score_slider = gui.add_slider("Score threshold", min=0.0, max=1.0, step=SCORE_STEP, initial_value=0.3)
            on_user_change(self.score_slider, lambda: view.set_min_score(float(self.score_slider.value)))
            self.nms_box = gui.add_checkbox(
                "Suppress duplicates",
                initial_value=view.state.nms,
                hint="rescoring along each ray and BEV non-maximum suppression; off shows the decoder's raw best pairs",
            )
            on_user_change(self.nms_box, lambda: view.set_nms(bool(self.nms_box.value)))
            self.compare_dropdown = gui.add_dropdown("Compare with", ["off", *labels], initial_value="off")
            self.compare_mode = gui.add_dropdown("Compare as", ["overlay", "side by side"], initial_value="overlay")
            on_user_change(self.compare_dropdown, self.compare_changed)
            on_user_change(self.compare_mode, self.compare_changed)

    def toggle_prior(self, prior: Prior) -> None:
        """One prior's checkbox flips that prior of the shown variant: switch to the variant it
        names, or say there is no checkpoint for it."""
        view = self.view
        shown = shown_priors(view.state.variant)
        on = self.prior_boxes[prior.name].value
        if on == (prior.name in shown):
            return  # the box already says what is shown
        name = name_of(shown | {prior.name} if on else shown - {prior.name})
        try:
            variant = name_of(prior_names(name))
        except ValueError as e:
            self.prior_note.content = literal(f"{e}".replace("--priors: ", ""))
            return
        if variant not in view.shared.inspection.variants:
            have = ", ".join(literal(variant_label(v)) for v in view.shared.inspection.variants)
            self.prior_note.content = f"No checkpoint for **{literal(variant)}**; available: {have}."
            return
        view.timed("prior toggle", lambda: view.set_variant(variant))

    def show_variant(self, variant: str) -> None:
        """The widgets follow the state (set quietly: no callback runs)."""
        shown = shown_priors(variant)
        for prior in PRIORS:
            set_quietly(self.prior_boxes[prior.name], prior.name in shown)
        set_quietly(self.variant_dropdown, variant_label(variant))
        self.prior_note.content = f"Showing **{literal(variant_label(variant))}**."
        layers = self.view.shared.inspection.model(variant).num_layers
        if self.layer_slider.max != layers:  # a detector of another depth (a results file has one block)
            at_last = self.layer_slider.value >= self.layer_slider.max
            self.layer_slider.max = layers
            if at_last or self.layer_slider.value > layers:  # the last block stays the last block
                self.view.state.layer = -1
                set_quietly(self.layer_slider, layers)

    def compare_changed(self) -> None:
        label = self.compare_dropdown.value
        self.view.set_compare("" if label == "off" else self.variant_of_label[label], self.compare_mode.value)


class Layers:
    """One checkbox per drawing (:data:`LAYERS`)."""

    def __init__(self, gui, view: ClientView):
        with gui.add_folder("Layers", expand_by_default=False):
            self.show = {k: gui.add_checkbox(label, initial_value=k != "paths") for k, label in LAYERS.items()}
            self.prior_min_score = gui.add_slider(
                "2D priors from score", min=0.0, max=1.0, step=0.05, initial_value=0.0,
                hint="draw only the 2D prior boxes of at least this score, and the rays through them; "
                "the decoder still sees them all",
            )  # fmt: skip
        for key, box in self.show.items():
            frame_layer = key in FRAME_LAYERS
            on_user_change(box, lambda f=frame_layer: view.draw_frame() if f else view.draw_model())
        on_user_change(self.prior_min_score, view.draw_model)
