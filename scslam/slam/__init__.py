"""The SLAM system, the streaming library: the one package that wires :mod:`frontend` to
:mod:`backend`. It knows no command line, report, evaluation or training; running a whole job
(run folders, adaptation, metrics, reports, stop signals) is :mod:`scslam.app`, above it.

=================  ==========================================================================
``api``            :class:`Slam` (the public streaming API) and :class:`SlamResult`
``system``         :class:`SlamSystem`: tracker, loop detector and pose graph, frame by frame
``frontends``      :class:`NetworkFrontEnd`, :class:`GroundTruthFrontEnd`, ``build_front_end``
``keyframes``      :class:`KeyframeRecord`, :class:`KeyframeStore` (in memory, or spilled to npz)
``mapping``        TSDF map of the keyframes after the solve: PLY files or open3d in memory
``outputs``        what :meth:`SlamResult.save` writes: trajectories, ``keyframes.json``, ``loops.json``
``observer``       :class:`SlamObserver`: the hook an onlooker (``scslam.viz``) hears the run through
``settings``       the config's sections as the front end's and back end's dataclasses
``threads``        :class:`Prefetcher` (frames read ahead), ``heap_trimmer``
``data_checks``    warnings about the frames a run was given (skipped, dark, too few)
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
    "SlamObserver": "observer",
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
