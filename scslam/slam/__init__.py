"""The SLAM system: the one package that wires :mod:`frontend` to :mod:`backend`.

=================  ==========================================================================
``api``            :class:`Slam` (the public streaming API) and :class:`SlamResult`
``system``         :class:`SlamSystem`: tracker, loop detector and pose graph, frame by frame
``frontends``      :class:`NetworkFrontEnd`, :class:`GroundTruthFrontEnd`, ``build_front_end``
``keyframes``      :class:`KeyframeRecord`, :class:`KeyframeStore` (in memory, or spilled to npz)
``mapping``        TSDF map of the keyframes after the solve: PLY files or open3d in memory
``outputs``        trajectories, ``keyframes.json``, ``loops.json``, synthetic map scoring
``run``            :func:`run_slam`: a data set through :class:`Slam` into a run folder
``observer``       :class:`SlamObserver`: the hook an onlooker (``scslam.viz``) hears the run through
``settings``       the app's config onto the library dataclasses, ``scslam run``'s options
``threads``        :class:`Prefetcher` (frames read ahead), ``heap_trimmer``
``frame_loop``     the frames of a run through :class:`Slam`, then the solve
``run_folder``     the run folder made ready, the partial trajectory written while tracking
``stopping``       :class:`StopSignals`: SIGINT, SIGTERM, SIGHUP recorded while a run lasts
``timing``         :class:`StageTimer`: seconds per stage, ``with timer.stage("map"):``
=================  ==========================================================================

The names below are imported from their modules on first use, so ``import scslam.slam`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Slam": "api", "SlamResult": "api", "FramePose": "api",
    "SlamSystem": "system", "Solution": "system", "LoopRecord": "system",
    "FrontEnd": "frontends", "NetworkFrontEnd": "frontends", "GroundTruthFrontEnd": "frontends",
    "build_front_end": "frontends",
    "KeyframeRecord": "keyframes", "KeyframeStore": "keyframes",
    "MapSummary": "mapping", "InMemoryMap": "mapping", "build_map": "mapping",
    "RunResult": "run", "run_slam": "run", "read_frames": "run", "default_run_dir": "run",
    "SlamObserver": "observer",
    "resolve_run_config": "settings",
    "StageTimer": "timing",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'scslam.slam' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"scslam.slam.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
