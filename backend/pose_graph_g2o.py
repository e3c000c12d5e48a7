"""Reading 3-D g2o / TORO pose graph files with gtsam."""

from __future__ import annotations

import os
from pathlib import Path

import gtsam

from backend.errors import BackendError


def read_g2o(path: str | os.PathLike):
    """Read a 3-D g2o / TORO file with gtsam.

    Returns:
        (poses, edges): ``poses`` {id: (4, 4) ``T_world_i``} of the file's vertices (possibly
        empty), ``edges`` a list of ``(i, j, T_i_j (4, 4), gtsam noise model)``.
    """
    path = Path(path)
    if not path.is_file():
        raise BackendError(f"{path}: g2o file not found")
    try:
        graph, values = gtsam.readG2o(str(path), True)
    except RuntimeError as exc:
        raise BackendError(f"{path}: cannot parse as a 3-D g2o file ({exc})") from None
    poses = {int(key): values.atPose3(key).matrix() for key in values.keys()}
    edges = []
    for k in range(graph.size()):
        f = graph.at(k)
        if not isinstance(f, gtsam.BetweenFactorPose3):
            continue
        i, j = (int(x) for x in f.keys())
        edges.append((i, j, f.measured().matrix(), f.noiseModel()))
    if not edges and not poses:
        raise BackendError(f"{path}: no 3-D vertices or edges found (expected g2o EDGE_SE3:QUAT)")
    return poses, edges
