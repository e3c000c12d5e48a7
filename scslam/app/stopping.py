"""Stop signals: SIGINT (Ctrl-C), SIGTERM (``kill``, ``timeout``, a container stop, a job
scheduler's time limit) and SIGHUP (the terminal closed) ask a run to stop; they do not kill it.

While a run tracks frames and writes its outputs, :class:`StopSignals` records these signals
instead of raising ``KeyboardInterrupt`` wherever the main thread happens to be (in the middle of
a frame, of the map's fusion, of a plot or an import: a second Ctrl-C there cost the run its
metrics, report and log, and SIGTERM its every output). The frame loop polls
:attr:`StopSignals.requested` and stops after the frame at hand; the steps after the loop ask
:attr:`StopSignals.hurry` (a second signal) and skip what is slow (the map, the plots). (The
segmentation fault a second Ctrl-C caused was OpenVINO's freed signal stack:
:mod:`frontend.engines.signal_stack`.)

Outside a run, :func:`raise_on_stop_signals` makes SIGTERM and SIGHUP raise :class:`Interrupted`
(a ``KeyboardInterrupt``) as Ctrl-C does, so every command stops the same way; its ``signum``
gives the exit status ``128 + signum`` (130, 143, 129).

Example::

    with StopSignals() as stop:
        for frame in frames:
            track(frame)
            if stop.requested:
                break
        write_trajectories()
        if not stop.hurry:
            write_map()
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from types import FrameType
from typing import Any, Self

#: The signals that ask a run to stop, where the platform has them.
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A stop signal raised as ``KeyboardInterrupt`` (:func:`raise_on_stop_signals`); ``signum``."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def signal_of(exc: BaseException) -> int:
    """The signal number behind a ``KeyboardInterrupt``: :class:`Interrupted`'s, else SIGINT."""
    return getattr(exc, "signum", int(signal.SIGINT))


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def raise_on_stop_signals() -> Iterator[None]:
    """While the ``with`` block runs, SIGTERM and SIGHUP raise :class:`Interrupted` in the main
    thread, as SIGINT raises ``KeyboardInterrupt``. A signal with a handler of its own or
    ignored (``nohup`` ignores SIGHUP) keeps it; nothing changes outside the main thread."""
    previous: dict[int, Any] = {}
    if _in_main_thread():
        for signum in STOP_SIGNALS:
            if signum != signal.SIGINT and signal.getsignal(signum) == signal.SIG_DFL:
                previous[signum] = signal.signal(signum, _raise_interrupted)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _takes_over(signum: int, handler: Any) -> bool:
    """Whether :class:`StopSignals` replaces ``handler`` of ``signum``: Python's Ctrl-C, the
    default action (ending the process) or :func:`raise_on_stop_signals`'s; never an ignored
    signal or someone else's handler."""
    if handler is _raise_interrupted:
        return True
    if signum == signal.SIGINT:
        return handler is signal.default_int_handler
    return handler == signal.SIG_DFL


class StopSignals:
    """Record the stop signals while the ``with`` block runs, instead of their usual action.

    Only in the main thread (elsewhere signals are not delivered to the caller; nothing is
    installed and nothing is ever requested). The previous handlers come back on leaving the block.

    Python runs a signal's handler once however often the signal came while the main thread was
    inside one native call (a second Ctrl-C 0.5 s after the first, while the thread waits for the
    loop detector, is one call), so the signals are counted from the wakeup file descriptor
    (:func:`signal.set_wakeup_fd`), which gets a byte for every one; the previous descriptor comes
    back on leaving. Where it cannot be set, the handler's calls are counted.
    """

    def __init__(self) -> None:
        self._signals: list[int] = []
        self._previous: dict[int, Any] = {}
        self._pipe: tuple[int, int] | None = None
        self._old_wakeup = -1

    def _record(self, signum: int, frame: FrameType | None) -> None:
        if self._pipe is None:
            self._signals.append(int(signum))

    def _drain(self) -> None:
        if self._pipe is None:
            return
        while True:
            try:
                data = os.read(self._pipe[0], 512)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                return
            self._signals.extend(b for b in data if b in self._previous)

    @property
    def signals(self) -> list[int]:
        """The stop signals received, in order."""
        self._drain()
        return list(self._signals)

    @property
    def requested(self) -> bool:
        """A stop signal came: stop tracking."""
        return bool(self.signals)

    @property
    def hurry(self) -> bool:
        """A second stop signal came: finish quickly (skip the slow steps)."""
        return len(self.signals) >= 2

    @property
    def first(self) -> str | None:
        """The name of the first signal received (``"SIGTERM"``), None before one."""
        signals = self.signals
        return signal.Signals(signals[0]).name if signals else None

    def __enter__(self) -> Self:
        if not _in_main_thread():
            return self
        for signum in STOP_SIGNALS:
            handler = signal.getsignal(signum)
            if _takes_over(signum, handler):
                self._previous[signum] = handler
        if not self._previous:
            return self
        r, w = os.pipe()
        try:
            os.set_blocking(r, False)
            os.set_blocking(w, False)
            self._old_wakeup = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
            self._pipe = (r, w)
        except (OSError, ValueError):
            os.close(r)
            os.close(w)
        for signum in self._previous:
            signal.signal(signum, self._record)
        return self

    def __exit__(self, *exc: Any) -> None:
        self._drain()
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        if self._pipe is not None:
            signal.set_wakeup_fd(self._old_wakeup)
            for fd in self._pipe:
                os.close(fd)
            self._pipe = None
        self._previous.clear()


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for ``signal.SIGTERM``."""
    return signal.Signals(signum).name
