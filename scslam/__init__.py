"""scslam: monocular SLAM with a self-supervised, scale-consistent learned front end (SC-Depth).

The Python API (imported on first use, so ``import scslam`` stays light)::

    import scslam

    slam = scslam.Slam.from_weights("weights.pth", K, size=(416, 128))
    for t, image in frames:          # image: (H, W, 3) uint8 RGB; t: seconds
        for f in slam.track(image, t):   # scslam.FramePose of the frames placed by this one
            print(f.index, f.T_world_cam[:3, 3])
    result = slam.finish()           # result.f2f, result.opt: (N, 4, 4); result.timestamps: (N,)
    mesh = result.mesh()             # open3d.geometry.TriangleMesh; result.save(folder) writes files

``scslam.run_slam(cfg, out_dir)`` runs a configured data set into a run folder (``scslam run``).
"""

from __future__ import annotations

import importlib
from typing import Any

from scslam.openmp import prefer_passive_wait as _prefer_passive_wait

__version__ = "0.1.0"

# before anything loads torch: its OpenMP threads then sleep instead of spinning against the
# networks' other threads, in a Python script as on the command line (scslam.openmp)
_prefer_passive_wait()

#: Public name -> module that defines it.
_EXPORTS = {
    "Slam": "scslam.slam.api",
    "SlamResult": "scslam.slam.api",
    "FramePose": "scslam.slam.api",
    "SlamObserver": "scslam.slam.observer",
    "SlamStateError": "scslam.errors",
    "SlamInputError": "scslam.errors",
    "KeyframeStore": "scslam.slam.keyframes",
    "RunResult": "scslam.app.run",
    "run_slam": "scslam.app.run",
    "Config": "scslam.config",
    "load_config": "scslam.config",
    "ScslamError": "scslam.errors",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'scslam' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
