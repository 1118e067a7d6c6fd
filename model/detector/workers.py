"""Frames computed side by side for a caller that takes them in order: on threads of this process
(each torch operation on the thread that calls it), or in forked worker processes of one torch
thread each. Also the process-wide settings that overlapping users share (:class:`SharedSetting`).
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from contextlib import contextmanager

import torch


class SharedSetting:
    """A process-wide change that the first of overlapping users makes (``make()``, which returns
    what ``undo`` needs) and the last one to leave undoes: ``with setting(): ...``."""

    def __init__(self, make: Callable[[], object], undo: Callable[[object], None]):
        self._make, self._undo = make, undo
        self._lock = threading.Lock()
        self._users = 0
        self._saved = None

    @contextmanager
    def __call__(self):
        with self._lock:
            if self._users == 0:
                self._saved = self._make()
            self._users += 1
        try:
            yield
        finally:
            with self._lock:
                self._users -= 1
                if self._users == 0:
                    self._undo(self._saved)


#: Python's thread switch interval while frames are computed on threads (its default is 5 ms).
#: Each torch operation gives up the interpreter lock and takes it back; with the default, a
#: thread that runs Python meanwhile (the export's drawing and logging) keeps the others waiting
#: for up to the whole interval each time, and the cores idle (docs/performance.md).
FRAMES_SWITCH_INTERVAL_S = 0.001


def _one_thread() -> tuple[int, float]:
    saved = torch.get_num_threads(), sys.getswitchinterval()
    torch.set_num_threads(1)
    sys.setswitchinterval(min(saved[1], FRAMES_SWITCH_INTERVAL_S))
    return saved


def _threads_back(saved: tuple[int, float]) -> None:
    torch.set_num_threads(saved[0])
    sys.setswitchinterval(saved[1])


#: Within: ``torch.set_num_threads(1)`` and a thread switch interval of at most
#: :data:`FRAMES_SWITCH_INTERVAL_S`; both are restored when the last of the callers that overlap leaves.
one_thread_per_op = SharedSetting(_one_thread, _threads_back)


def in_order(submit, items: Iterable, most: int) -> Iterator[tuple]:
    """``(item, its result)`` for ``items`` in order, where ``submit(item)`` starts the work and
    returns its future: at most ``most`` are started ahead of the one waited for, and those not
    yet running are cancelled when the caller stops early."""
    pending: deque = deque()
    upcoming = iter(items)
    try:
        for item in upcoming:
            pending.append((item, submit(item)))
            if len(pending) >= most:
                break
        while pending:
            item, job = pending.popleft()
            for more in upcoming:
                pending.append((more, submit(more)))
                break
            yield item, job.result()
    finally:
        for _, job in pending:
            job.cancel()


def threaded_frames(compute: Callable, frames: list, workers: int) -> Iterator[tuple]:
    """``(frame, compute(frame))`` in order, computed by ``workers`` threads at most
    ``2 * workers + 1`` frames ahead, each torch operation on its own thread (:data:`one_thread_per_op`)."""
    with one_thread_per_op(), ThreadPoolExecutor(workers, thread_name_prefix="priorlens-ahead") as pool:
        yield from in_order(lambda frame: pool.submit(compute, frame), frames, 2 * workers + 1)


#: Whether this system forks worker processes: Linux. Elsewhere the frames are computed on threads.
FORKS = sys.platform.startswith("linux")
#: What a forked worker computes from: (compute, frames), set before the fork.
_FORKED: tuple | None = None


def can_fork() -> bool:
    """Whether :func:`forked_frames` may fork now: on Linux, with no other thread running (a child
    inherits every lock another thread holds at the fork) and no forked computation already."""
    return FORKS and threading.active_count() == 1 and _FORKED is None


def _forked_start() -> None:
    torch.set_num_threads(1)  # one core a worker, as the threads of threaded_frames
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the workers


def _forked_frame(i: int) -> bytes:
    """In a worker: ``compute`` of frame ``i``, pickled for the parent (our own objects, from
    process to process; never a file)."""
    compute, frames = _FORKED
    return pickle.dumps(compute(frames[i]), protocol=pickle.HIGHEST_PROTOCOL)


def forked_frames(compute: Callable, frames: list, workers: int) -> Iterator[tuple]:
    """``(frame, compute(frame))`` in order, computed by ``workers`` forked processes of one torch
    thread each, at most ``2 * workers + 1`` frames ahead (only where :func:`can_fork`). What
    ``compute`` needs must be loaded before (the workers inherit it); its results come back pickled."""
    global _FORKED
    _FORKED = (compute, frames)
    pool = None
    try:
        fork = multiprocessing.get_context("fork")
        pool = ProcessPoolExecutor(workers, mp_context=fork, initializer=_forked_start)
        for i, results in in_order(lambda i: pool.submit(_forked_frame, i), range(len(frames)), 2 * workers + 1):
            yield frames[i], pickle.loads(results)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        _FORKED = None
