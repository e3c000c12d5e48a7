"""Work beside the frame loop (:mod:`scslam.slam.threads`): frames read ahead on a thread, and the
OpenMP threads of the command line."""

from __future__ import annotations

import time

import pytest

from scslam.errors import ConfigError
from scslam.slam.threads import Prefetcher


def test_prefetcher_keeps_order_and_raises_the_source_error_in_turn():
    assert list(Prefetcher(range(50), 3)) == list(range(50))

    def failing():
        yield from range(5)
        raise ValueError("frame 5: unreadable")

    frames = Prefetcher(failing(), 2)
    assert [next(frames) for _ in range(5)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="frame 5"):
        next(frames)
    with pytest.raises(StopIteration):  # and it stays finished
        next(frames)


def test_prefetcher_reads_ahead_at_most_its_depth_and_close_stops_it():
    produced = []

    def endless():
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    pre = Prefetcher(endless(), 4)
    assert next(pre) == 0
    time.sleep(0.3)
    # one item consumed, four queued, at most one more read while the thread waits to queue it
    assert 5 <= len(produced) <= 6
    pre.close()
    assert not pre._thread.is_alive()
    stopped = len(produced)
    time.sleep(0.1)
    assert len(produced) == stopped
    with pytest.raises(StopIteration):
        next(pre)
    with pytest.raises(ConfigError, match="runtime.prefetch"):
        Prefetcher([], 0)


def test_command_line_lets_openmp_threads_sleep_unless_told_otherwise(monkeypatch):
    import os

    from scslam.cli import main

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
