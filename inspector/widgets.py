"""GUI inputs whose callbacks are the user's: they run when the user changes a widget in the page,
never when the inspector's code sets it to follow the state (:func:`set_quietly`).

viser runs a handle's update callbacks both for a change from the page and, at once and in the
setting thread, for an assignment to ``handle.value`` from code. Code that sets a widget to show
the state (the prior checkboxes after a variant change, the frame slider after a step) would run
the user's action a second time: a second draw, or a jump the caller did not ask for. Each input's
callbacks are registered through :func:`on_user_change`, and code sets values through
:func:`set_quietly`, which the callbacks then see and skip. The skip is per thread: a change from
the page that another thread handles meanwhile still runs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

_setting = threading.local()  # .handles: ids of the handles this thread sets now


def on_user_change(handle, callback: Callable[[], object]) -> None:
    """Run ``callback()`` when the user changes ``handle`` in the page (not when code sets it)."""

    def run(_event) -> None:
        if id(handle) not in getattr(_setting, "handles", ()):
            callback()

    handle.on_update(run)


def set_quietly(handle, value) -> None:
    """Set ``handle.value`` to ``value`` from code: the page shows it, and the callbacks registered
    with :func:`on_user_change` do not run."""
    handles = _setting.__dict__.setdefault("handles", set())
    if id(handle) in handles:  # already being set by this thread, further up
        handle.value = value
        return
    handles.add(id(handle))
    try:
        handle.value = value
    finally:
        handles.discard(id(handle))
