"""Wall-clock seconds per stage of a run, measured with a context manager.

Example::

    timer = StageTimer()
    with timer.stage("map"):
        build_the_map()
    pose_fn = timer.wrap(("networks", "pose_net"), pose_fn)   # every call is counted
    timer.seconds["map"]
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import ParamSpec, TypeVar

#: Stage names of :attr:`scslam.app.run.RunResult.timings`, in pipeline order: wall-clock seconds
#: of the main thread, so they add up to the run's time. ``read`` and ``loops`` count only the
#: waits for the background reader and loop detector (``runtime.prefetch``, ``loops.background``).
STAGES = ("setup", "read", "networks", "tracker", "memory", "loops", "graph", "map", "write", "report")
#: Further keys of the timings, not part of the sum: ``networks`` split into PoseNet
#: (``pose_net``) and DispResNet (``depth_net``), and the seconds the loop detector worked
#: (``loops_work``; on the background thread, overlapped with the rest, when ``loops.background``),
#: and the part of ``tracker`` spent on pose refinement (``refine``, ``tracker.refine``).
SUBSTAGES = ("pose_net", "depth_net", "loops_work", "refine")

P = ParamSpec("P")
R = TypeVar("R")


class StageTimer:
    """Seconds per stage (:data:`STAGES` and :data:`SUBSTAGES`), in :attr:`seconds`."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(STAGES + SUBSTAGES, 0.0)
        self._start = time.perf_counter()

    def elapsed(self) -> float:
        """Seconds since the timer was made (the run's time so far)."""
        return time.perf_counter() - self._start

    @contextlib.contextmanager
    def stage(self, *names: str, minus: str | None = None) -> Iterator[None]:
        """Add the seconds the ``with`` block takes to each stage of ``names`` (also when it
        raises); ``minus``: less what stage ``minus`` gained meanwhile (time counted there, e.g.
        the networks called by the tracker)."""
        t0 = time.perf_counter()
        before = self.seconds[minus] if minus is not None else 0.0
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            if minus is not None:
                dt -= self.seconds[minus] - before
            for name in names:
                self.seconds[name] += dt

    def wrap(self, stages: tuple[str, ...], fn: Callable[P, R]) -> Callable[P, R]:
        """``fn``, its every call timed into ``stages``."""

        def timed(*args: P.args, **kwargs: P.kwargs) -> R:
            with self.stage(*stages):
                return fn(*args, **kwargs)

        return timed
