"""Shared test fixtures: the real data in ../shared/data and the CPU-only torch settings."""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared real-data folder; skipped when absent, a failure under CI (CI=true).

    Session-scoped, so module-scoped fixtures can use it too; every test that needs it
    (directly or through another fixture) is skipped, or fails, on its own.
    """
    path = shared_data_dir()
    if not path.is_dir():
        msg = f"real data folder {path} is absent (set SCSLAM_SHARED_DATA)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session", autouse=True)
def _engine_cache(tmp_path_factory):
    """Converted networks (frontend.engines) go to a folder of the session, not the user's cache."""
    before = os.environ.get("SCSLAM_CACHE_DIR")
    os.environ["SCSLAM_CACHE_DIR"] = str(tmp_path_factory.mktemp("engine_cache"))
    yield
    if before is None:
        os.environ.pop("SCSLAM_CACHE_DIR", None)
    else:
        os.environ["SCSLAM_CACHE_DIR"] = before


@pytest.fixture
def one_torch_thread():
    """Small tensors: one thread avoids the cost of thread hand-offs on a shared CPU."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def redkitchen_frame(shared_data):
    """Loader of the shared 7-Scenes redkitchen frames: ``redkitchen_frame(i)`` is frame ``i`` as
    (RGB uint8 (480, 640, 3), depth metres float32 (0 invalid), T_world_cam)."""
    import cv2
    import numpy as np

    folder = shared_data / "7scenes_redkitchen"

    @cache
    def load(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        bgr = cv2.imread(str(folder / f"frame-{i:06d}.color.jpg"), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(folder / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) / 1000.0
        depth[(raw == 0) | (raw == 65535)] = 0.0
        return (
            cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
            depth,
            np.loadtxt(folder / f"frame-{i:06d}.pose.txt"),
        )

    return load


@pytest.fixture
def wild_teacher():
    """A factory of teacher trajectories far off the true motion, for adaptation's judges:
    ``wild_teacher(rotation_sigma, translation_sigma)`` is a stand-in for
    ``scslam.training.motion.teacher_trajectory`` whose every frame-to-frame motion is random
    (Euler angles and translation drawn with those sigmas, seeded)."""
    import numpy as np
    import torch

    from frontend.geometry import pose_vec2mat

    def make(rotation_sigma: float, translation_sigma: float):
        def teacher(cfg, seq, source, *args, **kwargs):
            g = np.random.default_rng(0)
            n = len(source) - 1
            vec = np.concatenate([g.normal(0, translation_sigma, (n, 3)), g.normal(0, rotation_sigma, (n, 3))], 1)
            poses = [np.eye(4)]
            for M in pose_vec2mat(torch.tensor(vec)).numpy():
                poses.append(poses[-1] @ np.linalg.inv(M))
            return np.stack(poses)

        return teacher

    return make
