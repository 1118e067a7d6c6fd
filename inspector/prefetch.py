"""Frames prepared ahead of playback, in the background, without ever delaying a click.

While a tab plays, the frames it will show next are computed by one worker thread into the
:class:`Inspection`'s caches (the backbone's priors, then the decoder's result), so that the step
finds them ready. The work is bounded and yields:

- at most ``depth`` jobs wait; a tab's new request replaces what it asked for before;
- a job starts only when no tab is handling a user's action (:meth:`Prefetcher.user_action`),
  and a job already running pauses while one is: the worker checks before each torch module it
  runs (a convolution of the backbone, a block of the decoder), so that a click has the cores to
  itself within one module's time, unless the click waits for the very value the worker computes
  (``Inspection.awaited``), which then goes on;
- a result is prepared with the cheap trace, as the view draws it by default;
- the worker runs at a lower CPU priority (nice +10, where the system allows it), so that a
  click's own computation and the browser's drawing get the cores first.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass

import torch

from model.data.log import Frame
from model.detector.inspection import Inspection
from model.detector.what_ifs import WhatIf
from model.detector.workers import SharedSetting

#: How much lower the worker's CPU priority is than the tabs' (a nice increment).
WORKER_NICE = 10


# The pause point of the thread that runs a hook (a worker's; None elsewhere).
_local = threading.local()


def _before_module(module, args) -> None:
    point = getattr(_local, "pause_point", None)
    if point is not None:
        point()


#: Within: each torch module's forward first calls the pause point of its thread (a thread-local;
#: threads without one pay an attribute lookup), while some Prefetcher runs.
_pause_points = SharedSetting(
    lambda: torch.nn.modules.module.register_module_forward_pre_hook(_before_module), lambda hook: hook.remove()
)


@dataclass(frozen=True)
class Job:
    owner: int  # the tab that asked
    frame: Frame
    variant: str
    what: WhatIf


class Prefetcher:
    """One background worker that fills ``inspection``'s caches with the frames tabs will show."""

    def __init__(self, inspection: Inspection, depth: int = 6):
        if depth < 1:
            raise ValueError(f"depth: expected at least 1, got {depth}")
        self.inspection = inspection
        self.depth = depth
        self.done = 0  # jobs completed, for tests and benchmarks
        self._jobs: deque[Job] = deque()
        self._busy = 0  # user actions in progress
        self._running = False  # a job is being computed
        self._cond = threading.Condition()
        self._stopped = False
        self.paused = 0  # times a running job paused for a user's action, for tests and benchmarks
        self.held = 0  # times the worker saw jobs waiting and held them back for a user's action
        self.ready = threading.Event()  # set once the worker has lowered its priority and runs
        inspection.on_wait = self._wake
        self._thread = threading.Thread(target=self._work, name="priorlens-prefetch", daemon=True)
        self._thread.start()

    @contextmanager
    def user_action(self):
        """Wrap the handling of a user's action: no prefetch job starts while one runs."""
        with self._cond:
            self._busy += 1
        try:
            yield
        finally:
            with self._cond:
                self._busy -= 1
                self._cond.notify_all()

    def request(self, owner: int, jobs: list[tuple[Frame, str]], what: WhatIf) -> None:
        """Prepare the (frame, variant) pairs of ``jobs`` (in order) under ``what`` for the tab
        ``owner``, dropping what that tab asked for before; at most ``depth`` jobs wait in all."""
        with self._cond:
            kept = [j for j in self._jobs if j.owner != owner]
            new = [Job(owner, f, v, what) for f, v in jobs[: self.depth]]
            self._jobs = deque((kept + new)[-self.depth :])
            self._cond.notify_all()

    def busy(self) -> bool:
        """Whether some tab is handling a user's action now."""
        with self._cond:
            return self._busy > 0

    def pending(self) -> int:
        with self._cond:
            return len(self._jobs)

    def wait_for(self, predicate, timeout: float) -> bool:
        """Wait until ``predicate()`` holds (checked each time the worker's state changes); False
        on ``timeout``."""
        with self._cond:
            return self._cond.wait_for(predicate, timeout)

    def wait_settled(self, timeout: float) -> bool:
        """Wait until no job waits or runs (what was asked for is ready); False on ``timeout``."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._jobs and not self._running, timeout)

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._jobs.clear()
            self._cond.notify_all()
        self._thread.join(timeout=5)

    def _next(self) -> Job | None:
        """The next job once no user action runs; None when stopped."""
        with self._cond:
            while not self._stopped and (not self._jobs or self._busy):
                if self._jobs:  # held back by a user's action: say so (tests wait on it)
                    self.held += 1
                    self._cond.notify_all()
                self._cond.wait()
            if self._stopped:
                return None
            self._running = True
            return self._jobs.popleft()

    def _idle(self) -> bool:
        """Wait until no user action runs; False when stopped."""
        with self._cond:
            while not self._stopped and self._busy:
                self._cond.wait()
            return not self._stopped

    def _wake(self) -> None:
        """A thread waits for a computation: the paused worker looks whether it is its own."""
        with self._cond:
            self._cond.notify_all()

    def _pause(self) -> None:
        """The worker's pause point (before each module): wait while a user's action runs, unless
        some thread waits for what the worker computes."""
        me = threading.get_ident()
        with self._cond:
            if not self._busy or self._stopped or self.inspection.awaited(me):
                return
            self.paused += 1
            self._cond.notify_all()  # (tests wait on it)
            while self._busy and not self._stopped and not self.inspection.awaited(me):
                self._cond.wait()

    def _work(self) -> None:
        # This thread only (Linux threads have their own nice value); its torch threads inherit
        # it. Where the system refuses, the worker still yields between jobs.
        with contextlib.suppress(AttributeError, OSError):
            lower = min(19, os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICE)  # below the thread that started it
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), lower)
        _local.pause_point = self._pause
        self.ready.set()
        with _pause_points():
            while (job := self._next()) is not None:
                try:
                    self.inspection.backbone_priors(job.frame)
                    if self._idle():
                        result = self.inspection.run(job.frame, job.variant, job.what)
                        for k in range(len(result.trace.layers)):  # what a tab's per-block nodes show
                            if not self._idle():
                                break
                            result.layer_predictions(k)
                except Exception:  # noqa: BLE001 (the tab computes it again when shown, and reports then)
                    pass
                with self._cond:
                    self.done += 1
                    self._running = False
                    self._cond.notify_all()
