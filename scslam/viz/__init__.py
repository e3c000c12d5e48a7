"""Seeing a run: its stream logged to the Rerun viewer, live or into a recording (``.rrd``).

=================  ==========================================================================
``stream``         rerun-sdk, imported only here (one-line error without it); recording streams
                   to a file and/or a viewer this process starts, without usage data
``observer``       :class:`RerunObserver`: a :class:`~scslam.slam.observer.SlamObserver` that
                   logs frames, depth, trajectories, keyframes, loops, the map and scalars
``replay``         :func:`replay_run`: a finished run folder logged again from its files
``training``       :class:`TrainingViz`: loss curves and sample depth predictions of training
=================  ==========================================================================

Nothing here is imported by the rest of scslam unless ``--viz``/``--record``/``scslam view`` asks
for it; rerun-sdk is the optional extra ``pip install "scslam[viz]"``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "RerunObserver": "observer",
    "replay_run": "replay",
    "TrainingViz": "training",
    "VizError": "stream", "VizStream": "stream", "open_stream": "stream", "import_rerun": "stream",
    "INSTALL_HINT": "stream",
}

__all__ = ["INSTALL_HINT", "RerunObserver", "TrainingViz", "VizError", "VizStream", "import_rerun", "open_stream",
           "replay_run"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'scslam.viz' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"scslam.viz.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
