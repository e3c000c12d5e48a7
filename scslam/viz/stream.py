"""rerun-sdk behind one door: imported only here, and streams opened without usage data.

Usage data: Rerun's *viewer* (the ``rerun`` executable) collects anonymous usage data unless it is
turned off. rerun-sdk (0.41 and 0.47 checked) reads no environment variable of its own for that (the binaries check
only ``FORCE_RERUN_ANALYTICS``, to turn it on, and ``CI``, under which the analytics pipeline is
never created); the SDK inside this process sends none when it writes recordings. So every
``rerun`` process scslam starts (the viewer of ``--viz``, ``rerun rrd`` in the tests) gets
:func:`rerun_env`: the environment with ``CI=1``. ``rerun analytics disable`` turns it off for
every use of Rerun on the machine. Nothing here talks to anything but 127.0.0.1.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from scslam.errors import DependencyError

#: What to install for --viz, --record and scslam view.
INSTALL_HINT = 'pip install "scslam[viz]"'
#: Port of the viewer --viz starts or finds (Rerun's default).
VIEWER_PORT = 9876
#: Seconds --viz waits for the viewer it started to listen.
VIEWER_START_TIMEOUT_S = 20.0


class VizError(DependencyError):
    """rerun-sdk is missing, or no viewer can be shown (no display)."""


def import_rerun(what: str = "--viz/--record") -> Any:
    """The ``rerun`` module.

    Raises:
        VizError: rerun-sdk is not installed (one line naming :data:`INSTALL_HINT`).
    """
    try:
        import rerun
    except ImportError as exc:
        raise VizError(f"{what}: needs rerun-sdk, which is not installed ({exc}); {INSTALL_HINT}") from None
    return rerun


def rerun_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a ``rerun`` process started by scslam: ``base`` (default
    ``os.environ``) with ``CI=1``, under which Rerun creates no usage-data pipeline."""
    env = dict(os.environ if base is None else base)
    env["CI"] = "1"
    return env


def rerun_executable() -> str:
    """The ``rerun`` executable of the installed rerun-sdk (beside this Python, else on PATH)."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise VizError(f"--viz: the 'rerun' viewer executable is not found beside {sys.executable} nor on PATH; "
                       f"{INSTALL_HINT}")
    return found


def has_display() -> bool:
    """A window can be opened: always on macOS and Windows; on Linux when DISPLAY or
    WAYLAND_DISPLAY is set."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def start_viewer(port: int = VIEWER_PORT, memory_limit: str = "25%") -> subprocess.Popen | None:
    """Start a Rerun viewer on ``port`` (with :func:`rerun_env`) unless one listens there already;
    waits until it listens. Returns the process it started (None: one was running).

    Raises:
        VizError: no display, or the viewer did not start.
    """
    if _listening(port):
        return None
    if not has_display():
        raise VizError("--viz: no display (DISPLAY and WAYLAND_DISPLAY are unset); write the stream with "
                       "--record FILE.rrd and open it later with: rerun FILE.rrd")
    cmd = [rerun_executable(), "--port", str(port), "--memory-limit", memory_limit, "--hide-welcome-screen"]
    proc = subprocess.Popen(cmd, env=rerun_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + VIEWER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if _listening(port):
            return proc
        if proc.poll() is not None:
            raise VizError(f"--viz: the Rerun viewer exited at start (code {proc.returncode}); it needs a GPU or "
                           "OpenGL/Vulkan driver: use --record FILE.rrd instead")
        time.sleep(0.1)
    raise VizError(f"--viz: the Rerun viewer did not listen on port {port} within {VIEWER_START_TIMEOUT_S:.0f} s")


class VizStream:
    """A ``rerun.RecordingStream`` (:attr:`rec`) and how it ends: :meth:`close` flushes it and
    moves the recording, written as ``FILE.rrd.part``, onto ``FILE.rrd`` (so a file of that name
    is always a whole recording)."""

    def __init__(self, rec: Any, record: Path | None):
        self.rec, self.record = rec, record
        self._closed = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()
        if self.record is not None:
            os.replace(self.record.with_name(self.record.name + ".part"), self.record)


def open_stream(app_id: str, record: str | os.PathLike | None = None, viewer: bool = False,
                memory_limit: str = "25%", port: int = VIEWER_PORT, blueprint: Any = None) -> VizStream:
    """A recording stream writing to ``record`` (an ``.rrd`` file) and/or streaming to a viewer on
    127.0.0.1 (``viewer``: one is started when none listens); close it with :meth:`VizStream.close`.
    ``blueprint``: the viewer layout the recording starts with (a ``rerun.blueprint.Blueprint``).

    Raises:
        VizError: rerun-sdk missing, neither sink asked for, no display for the viewer.
        OutputError: ``record``'s folder does not exist or cannot be written.
    """
    from scslam.errors import OutputError

    rr = import_rerun()
    if record is None and not viewer:
        raise VizError("open_stream: give record=FILE.rrd, viewer=True or both")
    path = None if record is None else Path(record)
    part = None if path is None else path.with_name(path.name + ".part")
    if path is not None:
        if not path.parent.is_dir():
            raise OutputError(f"--record {path}: folder {path.parent} does not exist")
        try:  # the SDK says a file it cannot create with a RuntimeError: ask the folder first
            part.open("wb").close()
        except OSError as exc:
            raise OutputError(f"--record {path}: cannot write there ({exc.strerror or exc})") from None
    sinks = []
    if viewer:
        start_viewer(port, memory_limit)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
    if part is not None:
        sinks.append(rr.FileSink(str(part)))
    # a recording id of its own: the SDK's default is one per process (run and view in one process
    # would write two files of one recording)
    rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except RuntimeError as exc:
        if part is not None:
            part.unlink(missing_ok=True)
        where = f"--record {path}" if path is not None else "--viz"
        raise OutputError(f"{where}: {' '.join(str(exc).split())}") from None
    return VizStream(rec, path)
