"""Playback keeps time (frames are skipped, counted, when drawing cannot keep up) and the frames
ahead are prepared in the background without ever running while a user's action is handled."""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading

import numpy as np
import pytest
import torch

from inspector.prefetch import WORKER_NICE, Prefetcher
from inspector.tabs.view_tab import Playback
from model.data.log import read_log
from model.detector.inspection import Inspection
from model.detector.what_ifs import WhatIf
from model.detector.workers import FRAMES_SWITCH_INTERVAL_S
from tests.conftest import write_small_zoo, write_tiny_log


class _Handle:
    def __init__(self, value=None):
        self.value, self.callbacks = value, []

    def on_update(self, fn):
        self.callbacks.append(fn)

    on_click = on_update


class _Gui:
    """The few GUI calls Playback makes, as plain values."""

    def add_folder(self, _label):
        return contextlib.nullcontext()

    def add_slider(self, _label, min, max, step, initial_value):  # noqa: A002 (viser's names)
        return _Handle(initial_value)

    def add_button_group(self, _label, _options):
        return _Handle()

    def add_checkbox(self, _label, initial_value):
        return _Handle(initial_value)

    def add_markdown(self, content):
        return _Handle(content)


class _View:
    """A tab whose frame changes when the slider is set."""

    def __init__(self, frames: int):
        self.log = list(range(frames))
        self.shared = type("Shared", (), {"logs": [self.log], "names": ["log"]})()
        self.state = type("State", (), {"frame": 0})()
        self.asked: list[list[int]] = []
        self.prepared: set[int] | None = None  # the frames whose results are cached; None: all

    def prefetch(self, frames):
        self.asked.append(frames)

    def ready(self, position: int) -> bool:
        return self.prepared is None or position in self.prepared


def _playback(view: _View) -> Playback:
    playback = Playback(_Gui(), view)

    def step(delta):  # what the slider's callback does: set the frame (and draw)
        view.state.frame = (view.state.frame + delta) % len(view.log)

    playback.step = step
    return playback


def test_playback_shows_the_frame_the_clock_is_at_and_counts_the_skipped_ones():
    view = _View(frames=7)
    playback = _playback(view)
    playback.playing.value, playback.fps.value = True, 10
    playback.tick(0.0)  # play starts: the clock is set, the next frames are asked for
    assert view.state.frame == 0 and view.asked[-1] == [1, 2, 3]
    playback.tick(0.05)  # not yet a frame period
    assert view.state.frame == 0
    playback.tick(0.1)  # one period: the next frame
    assert view.state.frame == 1 and playback.dropped == 0
    playback.tick(0.45)  # 3.5 periods later: frame 4, two skipped to keep time
    assert view.state.frame == 4 and playback.dropped == 2 and playback.shown == 2
    assert view.asked[-1] == [5, 6, 0]  # the frames after the clock's
    playback.tick(0.9)  # round the end of the log: wraps, and keeps counting
    assert view.state.frame == 9 % 7 and playback.shown == 3 and playback.dropped == 6
    playback.fps.value = 2  # a new rate restarts the clock from where it is
    playback.tick(1.0)
    playback.tick(1.4)
    assert view.state.frame == 2
    playback.tick(1.5)
    assert view.state.frame == 3 and playback.dropped == 6
    playback.playing.value = False
    playback.tick(5.0)
    assert view.state.frame == 3


def test_playback_shows_the_newest_prepared_frame_and_waits_for_one_only_so_long():
    view = _View(frames=20)
    playback = _playback(view)
    playback.playing.value, playback.fps.value = True, 10
    view.prepared = set()
    playback.tick(0.0)
    playback.tick(0.1)  # frame 1 is due but not prepared: the tab waits for the worker
    assert view.state.frame == 0 and playback.shown == 0 and view.asked[-1] == [2, 3, 4]
    view.prepared = {1, 2}
    playback.tick(0.35)  # the clock is at 3: the newest prepared up to it, one skipped
    assert view.state.frame == 2 and playback.shown == 1 and playback.dropped == 1
    assert view.asked[-1] == [4, 5, 6]  # past the clock's frame, not past the one shown
    playback.tick(0.75)  # 5 frames behind, none prepared: still within half a second
    assert view.state.frame == 2
    playback.tick(0.85)  # 6 behind: the clock's frame, drawn by the tab itself
    assert view.state.frame == 8 and playback.shown == 2 and playback.dropped == 6


@pytest.fixture(scope="module")
def inspection(tmp_path_factory):
    root = tmp_path_factory.mktemp("prefetch")
    zoo = write_small_zoo(root / "zoo", ("none", "feat,loc"))
    return Inspection(zoo / "backbone", zoo), read_log(write_tiny_log(root / "log", frames=3)), zoo


def test_the_prefetcher_fills_the_cache_but_never_while_a_user_action_runs(inspection):
    inspection, log, _ = inspection
    prefetch = Prefetcher(inspection, depth=2)
    try:
        with prefetch.user_action():
            held = prefetch.held
            prefetch.request(1, [(f, "none") for f in log.frames], WhatIf())
            assert prefetch.pending() == 2  # bounded: the third job is not kept
            assert prefetch.wait_for(lambda: prefetch.held > held, timeout=30)  # the worker saw them
            assert prefetch.done == 0 and not prefetch._running  # and starts none while the action runs
        assert prefetch.wait_settled(timeout=60)  # both jobs done, none running
        assert prefetch.done == 2 and prefetch.pending() == 0
        assert inspection.run(log.frames[0], "none").cached and inspection.run(log.frames[1], "none").cached
        assert not inspection.run(log.frames[2], "feat,loc").cached
        # A tab's new request replaces what it asked before; another tab's stays.
        with prefetch.user_action():
            prefetch.request(1, [(log.frames[2], "none")], WhatIf())
            prefetch.request(2, [(log.frames[0], "feat,loc")], WhatIf())
            prefetch.request(1, [(log.frames[1], "feat,loc")], WhatIf())
            assert [(j.owner, j.variant) for j in prefetch._jobs] == [(2, "feat,loc"), (1, "feat,loc")]
    finally:
        prefetch.stop()
    assert not prefetch._thread.is_alive()


def test_the_worker_runs_at_a_lower_cpu_priority_than_the_tabs(inspection):
    inspection, _, _ = inspection
    prefetch = Prefetcher(inspection)
    try:
        assert prefetch.ready.wait(timeout=30)  # the worker lowers its priority first thing
        worker = os.getpriority(os.PRIO_PROCESS, prefetch._thread.native_id)
        assert worker == os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICE or worker == 19
    finally:
        prefetch.stop()


def test_a_frame_asked_for_by_two_threads_is_computed_once_and_other_frames_beside_it(inspection):
    _, log, zoo = inspection
    fresh = Inspection(zoo / "backbone", zoo)
    calls, waited = [], []
    source = fresh.source
    guard = threading.Lock()
    both = threading.Barrier(2, timeout=30)  # passed only while frames 0 and 1 compute at once
    asked = threading.Event()
    fresh.on_wait = asked.set  # a thread waits for another's computation

    def slow(frame):
        with guard:
            calls.append(frame.index)
        both.wait()
        if frame.index == 0:  # the second asker of frame 0 waits for this computation
            waited.append(asked.wait(timeout=30) and fresh.awaited(threading.get_ident()))
        return source(frame)

    fresh.source = slow
    frames = [log.frames[0], log.frames[0], log.frames[1]]
    got = [None] * 3
    threads = [
        threading.Thread(target=lambda i=i: got.__setitem__(i, fresh.backbone_priors(frames[i]))) for i in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert sorted(calls) == [0, 1]  # frame 0 once, although two threads asked for it
    assert waited == [True]  # while the other asker waited for it
    assert got[0] is got[1] and got[2] is not got[0]  # and frames 0 and 1 computed at once (the barrier)


def test_exports_compute_the_next_frames_beside_the_current_one_once_each_in_order(inspection):
    _, log, zoo = inspection
    fresh = Inspection(zoo / "backbone", zoo)
    source, threads = fresh.source, []

    def counted(frame):
        threads.append((frame.index, threading.current_thread().name, torch.get_num_threads()))
        switches.append(sys.getswitchinterval())
        return source(frame)

    fresh.source = counted
    before, switches, interval = torch.get_num_threads(), [], sys.getswitchinterval()
    seen = []
    for frame, results in fresh.ahead(log.frames, ["none", "feat,loc"], workers=2):
        seen.append(frame.index)
        assert sorted(results) == ["feat,loc", "none"]
        again = fresh.run(frame, "none")  # what the background thread computed, recomputed here
        assert np.array_equal(results["none"].predictions["scores"], again.predictions["scores"])
    assert seen == [f.index for f in log.frames]
    assert sorted(i for i, _, _ in threads) == seen  # each frame's backbone ran once for both variants
    assert all(name.startswith("priorlens-ahead") for _, name, _ in threads)
    assert {n for _, _, n in threads} == {1}  # one thread per operation while frames run side by side
    # The threads hand Python's lock over quickly meanwhile.
    assert set(switches) == {min(interval, FRAMES_SWITCH_INTERVAL_S)} and FRAMES_SWITCH_INTERVAL_S < 0.005
    assert torch.get_num_threads() == before and sys.getswitchinterval() == interval  # restored afterwards


def test_an_export_that_stops_early_restores_the_thread_count(inspection):
    _, log, zoo = inspection
    fresh = Inspection(zoo / "backbone", zoo)
    before, interval = torch.get_num_threads(), sys.getswitchinterval()
    for _ in fresh.ahead(log.frames, ["none"], workers=1):
        assert torch.get_num_threads() == 1 and sys.getswitchinterval() <= FRAMES_SWITCH_INTERVAL_S
        break
    gc.collect()
    assert torch.get_num_threads() == before and sys.getswitchinterval() == interval


def test_a_running_job_pauses_within_a_module_while_a_user_action_runs(inspection):
    """The worker stops between two modules of the job it runs while a tab handles a click, and
    goes on after it; a click that waits for the very frame the worker computes gets it."""
    _, log, zoo = inspection
    fresh = Inspection(zoo / "backbone", zoo)
    ticks = []
    entered, clicked = threading.Event(), threading.Event()

    class Tick(torch.nn.Module):
        def forward(self, x):
            ticks.append(threading.get_ident())
            if len(ticks) == 4:  # the fourth module runs when the click comes
                entered.set()
                clicked.wait(timeout=30)
            return x

    steps, source = torch.nn.Sequential(*[Tick() for _ in range(25)]), fresh.source
    fresh.source = lambda frame: (steps(torch.zeros(1)), source(frame))[1]
    prefetch = Prefetcher(fresh, depth=2)
    try:
        for frame, pauses in ((log.frames[0], 1), (log.frames[1], 2)):
            ticks.clear()
            entered.clear(), clicked.clear()
            prefetch.request(1, [(frame, "none")], WhatIf())
            assert entered.wait(timeout=30)
            with prefetch.user_action():
                clicked.set()  # the fourth module ends; the worker pauses before the fifth
                assert prefetch.wait_for(lambda p=pauses: prefetch.paused == p, timeout=30)
                assert len(ticks) == 4
                if frame.index == 1:  # this click needs the frame the worker computes: it goes on
                    got = []
                    asking = threading.Thread(target=lambda f=frame, got=got: got.append(fresh.backbone_priors(f)))
                    asking.start()
                    asking.join(timeout=30)
                    assert got and len(ticks) == 25  # computed once, by the worker
            assert prefetch.wait_settled(timeout=60) and len(ticks) == 25  # the job went on to its end
            assert set(ticks) == {prefetch._thread.ident}
    finally:
        prefetch.stop()
