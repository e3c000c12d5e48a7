"""The run folder of :func:`scslam.app.run.run_slam`: made ready for a run, the partial
trajectory rewritten while the run tracks, and the temporary files a killed run leaves.

What each way of ending leaves in the folder is listed in ``docs/running.md`` ("Interruptions").
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import numpy as np

from scslam.app.outputs import PARTIAL_FILES, RUN_FILES
from scslam.errors import OutputError
from scslam.io import prepare_run_dir, write_text
from scslam.trajectory import kitti_lines, tum_lines

#: Folder of the run that holds the spilled keyframes while the run lasts.
KEYFRAME_DIR = "keyframes"
#: What ``scslam run`` printed and warned, written by the command line when the run returns.
LOG_FILE = "log.txt"

#: Temporary files of the atomic writers (``.NAME.XXXXXXXX.tmp.EXT``) and of the map's PLY writer
#: (``.NAME.XXXXXXXX.vertex`` / ``.face``), which only a killed process leaves behind.
TEMPORARY = re.compile(r"^\.[^/]+\.[A-Za-z0-9_]{8}\.(tmp(\.\w+)?|vertex|face)$")


def prepare_folder(path: str | os.PathLike, overwrite: bool) -> Path:
    """The run folder ``path``, emptied of a previous run's outputs and temporary files, with an
    empty keyframe spill. Without ``overwrite`` a non-empty folder is refused; one a killed run
    left unfinished (its partial trajectory) is named as such."""
    from scslam.report import REPORT_FILES

    path = Path(path)
    partial = path / PARTIAL_FILES[0]
    if not overwrite and partial.is_file():
        with open(partial, "rb") as fh:
            rows = sum(1 for line in fh if line.strip())
        raise OutputError(f"{path}: holds a run that ended after {rows} frames without its outputs ({partial.name} "
                          "keeps their frame-to-frame poses); use --overwrite to run there again, or another --out")
    out = prepare_run_dir(path, overwrite=overwrite)
    for name in (*RUN_FILES, *REPORT_FILES, *PARTIAL_FILES, LOG_FILE):  # a rerun must not leave outputs of the last one behind
        (out / name).unlink(missing_ok=True)
    for p in out.iterdir():  # nor the temporary files of a killed one
        if TEMPORARY.match(p.name) and p.is_file():
            p.unlink(missing_ok=True)
    shutil.rmtree(out / KEYFRAME_DIR, ignore_errors=True)
    (out / KEYFRAME_DIR).mkdir()
    return out


class PartialTrajectory:
    """The run's partial trajectory (:data:`~scslam.app.outputs.PARTIAL_FILES` in ``out``): the
    frame-to-frame poses tracked so far, rewritten every ``every`` frames (0: never).

    Each file is rewritten whole and atomically (a kill leaves the last whole one), but only the
    frames new since the last write are formatted: the lines of the earlier ones are kept, as
    the frame-to-frame chain of a tracked frame does not change (formatting every frame at every
    write made a 4,500-frame run's rewrites cost ~90 ms each by the end).

    Args:
        timestamps: ``(N,)`` times of the sequence's frames, by position.
    """

    def __init__(self, out: Path, timestamps: np.ndarray, every: int):
        self.out, self.timestamps, self.every = Path(out), np.asarray(timestamps), int(every)
        self.rows = 0  # frames in the files written last
        self._lines: tuple[list[str], list[str]] = ([], [])  # KITTI and TUM lines of the frames formatted

    def due(self, tracked: int) -> bool:
        """Whether ``tracked`` frames are ``every`` more than the files hold."""
        return self.every > 0 and tracked - self.rows >= self.every

    def write(self, f2f: list[np.ndarray], positions: list[int]) -> None:
        """Write the first ``min(len(f2f), len(positions))`` frames: ``f2f`` ``(4, 4)``
        ``T_world_cam`` each, at the times of their ``positions`` in the sequence. Both lists
        only grow between calls (the frames written before are not formatted again)."""
        n = min(len(f2f), len(positions))
        if not n:
            return
        kitti, tum = self._lines
        if n < len(kitti):  # fewer frames than formatted: not a continuation, start over
            kitti.clear()
            tum.clear()
        done = len(kitti)
        if n > done:
            poses = np.stack(f2f[done:n])
            kitti.extend(kitti_lines(poses))
            tum.extend(tum_lines(self.timestamps[np.asarray(positions[done:n])], poses))
        for name, lines in zip(PARTIAL_FILES, (kitti, tum)):
            write_text(self.out / name, "\n".join(lines[:n]) + "\n")
        self.rows = n

    def remove(self) -> None:
        """Remove the files (the run's trajectories hold every frame they held)."""
        for name in PARTIAL_FILES:
            (self.out / name).unlink(missing_ok=True)
        self.rows = 0
