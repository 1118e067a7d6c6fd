"""The inputs' callbacks are the user's: code that sets a widget to follow the state does not
run them (inspector.widgets), while a change handled meanwhile in another thread does."""

from __future__ import annotations

import threading

import viser

from inspector.widgets import on_user_change, set_quietly
from tests.conftest import free_port


def test_a_widget_set_from_code_runs_no_user_callback_and_a_change_beside_it_does():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        box = server.gui.add_checkbox("Query priors", initial_value=True)
        slider = server.gui.add_slider("Decoder layer", min=1, max=6, step=1, initial_value=6)
        calls = []
        on_user_change(box, lambda: calls.append(("box", box.value)))
        on_user_change(slider, lambda: calls.append(("slider", slider.value)))
        set_quietly(box, False)
        set_quietly(slider, 2)
        assert (box.value, slider.value, calls) == (False, 2, [])  # set, and no callback ran
        box.value = True  # what viser does for a change from the page: the callback runs
        assert calls == [("box", True)]
        # A callback that sets another widget quietly: the user's change runs, the follower's not.
        on_user_change(box, lambda: set_quietly(slider, 6 if box.value else 1))
        calls.clear()
        box.value = False
        assert calls == [("box", False)] and slider.value == 1
        # Quiet in the setting thread only: another thread's change meanwhile runs its callback.
        inside, release = threading.Event(), threading.Event()
        on_user_change(slider, lambda: (inside.set(), release.wait(timeout=30)) if slider.value == 3 else None)
        setter = threading.Thread(target=lambda: set_quietly(slider, 3))
        calls.clear()
        box.value = True  # sets the slider to 6 quietly, in this thread
        setter.start()  # sets it to 3 quietly in its own thread: no callback there either
        setter.join(timeout=30)
        assert not inside.is_set() and calls == [("box", True)] and slider.value == 3
        other = threading.Thread(target=lambda: setattr(slider, "value", 4))  # a change from the page
        other.start()
        other.join(timeout=30)
        assert calls == [("box", True), ("slider", 4)]
    finally:
        server.stop()
