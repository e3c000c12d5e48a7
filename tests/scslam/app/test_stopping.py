"""Stop signals: recorded while a run tracks and finishes, raised as Ctrl-C outside it; ignored
signals and other handlers left alone; the previous handlers back afterwards."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from scslam.app.stopping import Interrupted, StopSignals, raise_on_stop_signals, signal_of

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGHUP"), reason="POSIX signals")


def _deliver(sig: int, until) -> None:
    """Send ``sig`` to this process and give the main thread the moment its handler runs in."""
    os.kill(os.getpid(), sig)
    t0 = time.monotonic()
    while not until() and time.monotonic() - t0 < 5:
        time.sleep(0.001)


def test_signals_are_recorded_in_order_and_the_handlers_come_back():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    assert before[signal.SIGINT] is signal.default_int_handler and before[signal.SIGTERM] == signal.SIG_DFL
    with StopSignals() as stop:
        assert signal.getsignal(signal.SIGTERM) != signal.SIG_DFL  # taken over: the test process survives
        assert not stop.requested and stop.first is None
        _deliver(signal.SIGTERM, lambda: stop.requested)
        assert stop.requested and not stop.hurry and stop.first == "SIGTERM"
        _deliver(signal.SIGINT, lambda: stop.hurry)  # no KeyboardInterrupt
        assert stop.hurry and stop.signals == [signal.SIGTERM, signal.SIGINT]
    assert {s: signal.getsignal(s) for s in before} == before


def test_two_signals_during_one_native_call_count_as_two():
    # Python runs a handler once for any number of its signals that came while the main thread
    # was inside one C call: a second Ctrl-C 0.5 s after the first, while the run waited in
    # native code, went unnoticed. Here the main thread blocks SIGINT and waits (a native call
    # that does not wake up for it): both signals go to the other thread, one after the other.
    go = threading.Event()

    def send_twice():
        go.wait()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    with StopSignals() as stop:
        sender = threading.Thread(target=send_twice)
        sender.start()  # before the mask: a new thread inherits its creator's
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            go.set()
            sender.join()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        _deliver(signal.SIGTERM, lambda: signal.SIGTERM in stop.signals)  # the handler has run since
        assert stop.signals == [signal.SIGINT, signal.SIGINT, signal.SIGTERM] and stop.hurry


def test_an_ignored_signal_stays_ignored():
    # nohup ignores SIGHUP: the run must not make it stop the run
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with StopSignals() as stop:
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
            assert not stop.requested
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_outside_a_run_sigterm_raises_as_ctrl_c_does_and_names_itself():
    with pytest.raises(KeyboardInterrupt) as caught, raise_on_stop_signals():
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Ctrl-C as it was
        _deliver(signal.SIGTERM, lambda: False)
    assert isinstance(caught.value, Interrupted) and signal_of(caught.value) == signal.SIGTERM
    assert signal_of(KeyboardInterrupt()) == signal.SIGINT
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_run_inside_a_command_takes_the_commands_handlers_over():
    with raise_on_stop_signals(), StopSignals() as stop:
        _deliver(signal.SIGHUP, lambda: stop.requested)
        assert stop.first == "SIGHUP"
    assert signal.getsignal(signal.SIGHUP) == signal.SIG_DFL


def test_off_the_main_thread_nothing_is_installed():
    seen = {}

    def run():
        with StopSignals() as stop:
            seen["handler"], seen["requested"] = signal.getsignal(signal.SIGTERM), stop.requested

    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert seen == {"handler": signal.SIG_DFL, "requested": False}
