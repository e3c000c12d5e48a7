"""The calling thread's alternate signal stack, kept as it was across OpenVINO's compile and release.

OpenVINO's CPU plug-in (seen with 2026.5) gives the thread that compiles a model an alternate
signal stack of its own (``sigaltstack``, 11.5 kB) and, when the model goes, frees it; it puts
back the stack it found only while its own is still the thread's. With two models (the front
end's depth and pose networks) released in the order they were compiled, the second puts back
the first one's stack, which the first has just freed. The thread is left with freed memory as
its signal stack, and Python installs its signal handlers with ``SA_ONSTACK``: the next signal
handled on that thread (a second Ctrl-C, a SIGTERM while a run writes its map or report) writes
its frame into that memory, a segmentation fault or a corrupt heap.

:func:`keep_signal_stack` puts the caller's stack back after each compile and release, so the
plug-in never sees its own stack installed and only frees it.
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
from collections.abc import Iterator

_SS_ONSTACK = 1


class _StackT(ctypes.Structure):
    """Linux ``stack_t``."""

    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]


def _libc():
    if not sys.platform.startswith("linux"):  # the layout above is Linux's
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.sigaltstack
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.POINTER(_StackT), ctypes.POINTER(_StackT)], ctypes.c_int
    return fn


_sigaltstack = _libc()


def signal_stack() -> tuple[int | None, int, int] | None:
    """The calling thread's alternate signal stack as ``(address, flags, size)`` (flags 2,
    ``SS_DISABLE``: none); None where it cannot be asked (not Linux)."""
    if _sigaltstack is None:
        return None
    current = _StackT()
    if _sigaltstack(None, ctypes.byref(current)) != 0:
        return None
    return current.ss_sp, current.ss_flags, current.ss_size


def _set(stack: tuple[int | None, int, int]) -> None:
    sp, flags, size = stack
    if _sigaltstack is not None:
        _sigaltstack(ctypes.byref(_StackT(sp, flags & ~_SS_ONSTACK, size)), None)


@contextlib.contextmanager
def keep_signal_stack() -> Iterator[None]:
    """Run the block, then give the calling thread back the alternate signal stack it had
    before (see the module's note); nothing where it cannot be asked."""
    before = signal_stack()
    try:
        yield
    finally:
        if before is not None and signal_stack() != before:
            _set(before)
