"""Torch's CPU threads around another inference engine: the tensor work a predictor does around
an OpenVINO network (resize, normalise, copies) on the caller's chosen number of threads, so
torch's idle OpenMP threads do not spin against the engine's own (``OMP_WAIT_POLICY`` is read
once, when torch loads: :mod:`scslam.openmp`)."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any

import torch


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run torch's CPU work on ``n`` intra-op threads inside the ``with`` block (the calling
    thread's setting: OpenMP keeps one per thread), and restore the count after it."""
    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def torch_work_on_caller(method: Callable) -> Callable:
    """With an engine other than torch and ``engine_torch_threads`` set: the engine built first
    (it takes torch's thread count for its own threads), then ``method``'s torch work (resizing,
    normalising, copies) on that many threads."""

    @functools.wraps(method)
    def run(self: Any, *args: Any, **kwargs: Any) -> Any:
        if self.engine == "torch" or not self.engine_torch_threads:
            return method(self, *args, **kwargs)
        self.engine_runner()
        with torch_threads(self.engine_torch_threads):
            return method(self, *args, **kwargs)

    return run
