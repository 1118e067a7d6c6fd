"""Giving evicted cache memory back to the system: when, and how often."""

from __future__ import annotations

import numpy as np

from inspector.memory import MemoryReturner, _malloc_trim
from model.detector.lru import BoundedLRU


def test_the_caches_count_what_they_evict():
    lru = BoundedLRU(2, max_bytes=10**9)
    for i in range(4):
        lru.put(i, np.zeros(1000, "uint8"))
    assert len(lru) == 2 and lru.evicted == 2000 and lru.bytes == 2000


def test_memory_goes_back_once_enough_was_evicted_and_not_too_often():
    calls = []
    returner = MemoryReturner(after_bytes=100, interval_s=5.0, trim=lambda pad: calls.append(pad) or 1)
    assert not returner.tick(99, now=0.0)  # not enough evicted yet
    assert returner.tick(100, now=1.0) and calls == [0]
    assert not returner.tick(150, now=10.0)  # 50 more since the last trim
    assert not returner.tick(300, now=3.0)  # enough, but too soon after the last
    assert returner.tick(300, now=6.0) and returner.trims == 2


def test_glibc_trim_is_found_here_or_the_returner_does_nothing():
    trim = _malloc_trim()
    returner = MemoryReturner(after_bytes=1, interval_s=0.0)
    assert returner.tick(10, now=0.0) == (trim is not None)
    if trim is not None:
        assert trim(0) in (0, 1)  # 1: memory was released, 0: there was none to release
