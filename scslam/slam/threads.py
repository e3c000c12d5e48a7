"""Work beside the frame loop: frames read ahead on a thread, and freed heap memory handed back."""

from __future__ import annotations

import contextlib
import ctypes
import queue
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Self

from scslam.errors import ConfigError

#: Frames tracked between two trims of the heap in the frame loop (:func:`window_trimmer`).
TRIM_EVERY_FRAMES = 32


def heap_trimmer() -> Callable[[], Any] | None:
    """glibc's ``malloc_trim(0)``: hand the free pages of the C heap back to the system; None
    where the C library has none (not Linux, musl).

    Long runs interleave the networks' short-lived buffers with long-lived small allocations
    (loop-closure features, pose-graph factors), so freed heap pages stay resident and the RSS
    creeps up by ~80 kB per frame at 416x128; trimming now and then keeps it flat (in the frame
    loop: :func:`window_trimmer`).
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: trim(0)


def window_trimmer(window: int) -> Callable[[], Any] | None:
    """The frame loop's trimmer, called after every window of ``window`` frames: it trims the
    heap (:func:`heap_trimmer`) on every ``TRIM_EVERY_FRAMES // window``-th call (at least every
    call), None where there is no ``malloc_trim``.

    Not after every window: a trim hands back the pages of the window's own freed buffers (the
    batch of frames, the network inputs: ~80 MB at 832x256), which the next window faults in
    again, each page zeroed. Trimming every window cost 2.3 ms per frame at 832x256 in the trim
    and about 1,900 more page faults per frame than trimming every 32 frames, which keeps the
    creep bounded all the same (32 frames of it, ~2.5 MB).
    """
    trim = heap_trimmer()
    if trim is None:
        return None
    return every_nth(trim, max(1, TRIM_EVERY_FRAMES // max(1, int(window))))


def every_nth(fn: Callable[[], Any], n: int) -> Callable[[], Any]:
    """``fn``, run on the ``n``-th, ``2n``-th, ... call only (its result then; None otherwise)."""
    calls = 0

    def call():
        nonlocal calls
        calls += 1
        return fn() if calls % n == 0 else None

    return call


class Prefetcher:
    """Iterate ``source`` on a background thread, up to ``depth`` items ahead of the consumer.

    Frames are read and decoded (OpenCV and file reads release the GIL) while the networks run.
    Items come out in order; an exception raised by ``source`` is raised by ``next`` in the
    consumer's thread, after the items before it. :meth:`close` (also on leaving a ``with``
    block) stops the thread.

    Example::

        with Prefetcher(sequence, 16) as frames:
            for frame in frames:
                ...
    """

    _END = object()

    def __init__(self, source: Iterable, depth: int):
        if depth < 1:
            raise ConfigError(f"runtime.prefetch: expected 0 (off) or a positive number of frames, got {depth}")
        self._queue: queue.Queue = queue.Queue(maxsize=int(depth))
        self._stop = threading.Event()
        self._finished = False
        self._thread = threading.Thread(target=self._run, args=(source,), name="scslam-prefetch", daemon=True)
        self._thread.start()

    def _run(self, source: Iterable) -> None:
        try:
            for item in source:
                if not self._put((item, None)):
                    return
            self._put((self._END, None))
        except Exception as exc:  # noqa: BLE001 - any reading error is handed to the consumer, which raises it
            self._put((self._END, exc))

    def _put(self, entry: tuple) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator:
        return self

    def __next__(self):
        if self._finished:
            raise StopIteration
        item, exc = self._queue.get()
        if item is self._END:
            self._finished = True
            self._thread.join()
            if exc is not None:
                raise exc
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop reading ahead and wait for the thread (it finishes the item it is reading)."""
        self._stop.set()
        self._finished = True
        while self._thread.is_alive():
            with contextlib.suppress(queue.Empty):
                self._queue.get(timeout=0.05)
        self._thread.join()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
