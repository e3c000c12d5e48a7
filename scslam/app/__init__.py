"""The application: a whole job run through the streaming library (:mod:`scslam.slam`).

It sits above the library and below the command line (:mod:`scslam.cli`, its one caller besides
the lazy re-exports of :mod:`scslam`): it prepares run folders, adapts the weights to the input
(:mod:`scslam.training.adapt`), runs the frames through :class:`scslam.slam.Slam`, then writes
the evaluation, ``metrics.json`` and the report (:mod:`scslam.report`).

=================  ==========================================================================
``run``            :func:`run_slam`: a data set through :class:`~scslam.slam.Slam` into a run folder
``frame_loop``     the frames of a run through :class:`~scslam.slam.Slam`, then the solve
``run_folder``     the run folder made ready, the partial trajectory written while tracking
``outputs``        a run folder's file names, the partial trajectory, the map's score, solver figures
``settings``       ``scslam run``'s options onto the config (``--input``, ``KITTI_ODOMETRY_ROOT``)
``stopping``       :class:`StopSignals`: SIGINT, SIGTERM, SIGHUP recorded while a run lasts
``demo``           :func:`run_demo`: ``scslam demo``, a rendered loop through :func:`run_slam`
=================  ==========================================================================

The names below are imported from their modules on first use, so ``import scslam.app`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "RunResult": "run", "run_slam": "run", "read_frames": "run", "default_run_dir": "run",
    "resolve_run_config": "settings",
    "StopSignals": "stopping",
    "run_demo": "demo",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'scslam.app' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"scslam.app.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
