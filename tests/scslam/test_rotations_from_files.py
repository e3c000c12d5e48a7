"""Rotations read from files: KinectFusion-grade (orthonormal to ~3e-4) rotations are projected
onto SO(3) by every reader, so evo's metrics (which check 1e-6) accept them; a 3x3 block that is
no rotation at all is still an error naming the file and line."""

from __future__ import annotations

import numpy as np
import pytest

from scslam.datasets import SevenScenes
from scslam.datasets.sevenscenes import read_pose_txt
from scslam.errors import DatasetError, EvaluationError
from scslam.evaluation import evaluate_odometry
from scslam.evaluation.alignment import check_pose_pair
from scslam.trajectory import (
    ORTHONORMAL_TOLERANCE,
    project_rotations,
    read_kitti_poses,
    rotation_deviation,
    write_kitti_poses,
)


def kinectfusion_grade(n: int = 40, deviation: float = 3e-4, seed: int = 0) -> np.ndarray:
    """A smooth handheld-like path whose rotations are perturbed off SO(3) by about ``deviation``."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 0.05 * i
        c, s = np.cos(a), np.sin(a)
        poses[i, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        poses[i, :3, 3] = [0.1 * i, 0.02 * np.sin(i), 0.05 * i]
        poses[i, :3, :3] += rng.uniform(-deviation, deviation, (3, 3))
    return poses


def write_rows(path, poses: np.ndarray) -> None:
    path.write_text("".join(" ".join(f"{v:.9f}" for v in p[:3, :4].ravel()) + "\n" for p in poses))


def test_projection_gives_the_nearest_rotation():
    poses = kinectfusion_grade()
    assert rotation_deviation(poses[:, :3, :3]).max() > 1e-4
    out = project_rotations(poses)
    assert rotation_deviation(out[:, :3, :3]).max() < 1e-12
    assert np.all(np.linalg.det(out[:, :3, :3]) > 0.999)
    np.testing.assert_array_equal(out[:, :3, 3], poses[:, :3, 3])
    np.testing.assert_allclose(out[:, :3, :3], poses[:, :3, :3], atol=2e-3)  # nearby, not some other rotation
    exact = project_rotations(out)
    np.testing.assert_allclose(exact, out, atol=1e-12)  # a rotation is its own projection


def test_kitti_reader_projects_and_names_a_line_that_is_no_rotation(tmp_path):
    path = tmp_path / "gt.txt"
    write_rows(path, kinectfusion_grade())
    poses = read_kitti_poses(path)
    assert rotation_deviation(poses[:, :3, :3]).max() < 1e-12
    bad = kinectfusion_grade(5)
    bad[3, :3, :3] *= 2.0
    write_rows(path, bad)
    with pytest.raises(DatasetError, match=r"gt\.txt:4: .*not a rotation matrix"):
        read_kitti_poses(path)


def test_sevenscenes_pose_files_are_projected(tmp_path):
    for i, T in enumerate(kinectfusion_grade(3)):
        np.savetxt(tmp_path / f"frame-{i:06d}.pose.txt", T, fmt="%.7f")
    for i in range(3):
        T = read_pose_txt(tmp_path / f"frame-{i:06d}.pose.txt")
        assert rotation_deviation(T[:3, :3]) < 1e-12


def test_real_redkitchen_poses_are_rotations_after_reading(shared_data):
    raw = np.stack([np.loadtxt(shared_data / "7scenes_redkitchen" / f"frame-{i:06d}.pose.txt") for i in range(0, 500, 50)])
    assert rotation_deviation(raw[:, :3, :3]).max() > 1e-6  # what evo refuses
    gt = SevenScenes(shared_data / "7scenes_redkitchen").gt_poses
    assert rotation_deviation(gt[:, :3, :3]).max() < 1e-12
    np.testing.assert_allclose(gt[::50], raw, atol=1e-3)


def test_evaluation_accepts_kinectfusion_grade_rotations_and_refuses_others():
    gt = kinectfusion_grade(60)
    est = kinectfusion_grade(60, seed=1)
    est[:, :3, 3] *= 1.1
    report = evaluate_odometry(gt, est, align="7dof", lengths=(1.0, 2.0), step=5)
    assert np.isfinite(report.ate.rmse) and np.isfinite(report.rpe.rotation.rmse)
    bad = est.copy()
    bad[7, :3, :3] = 0.0
    with pytest.raises(EvaluationError, match="estimate pose 7"):
        check_pose_pair(gt, bad)


def test_written_trajectories_read_back_as_they_were_written(tmp_path):
    """A file written from exact rotations (9 significant digits) reads back as written: rotations
    within ORTHONORMAL_TOLERANCE are kept, so the SVD adds no round-off of its own."""
    path = write_kitti_poses(tmp_path / "t.txt", project_rotations(kinectfusion_grade()))
    back = read_kitti_poses(path)
    assert rotation_deviation(back[:, :3, :3]).max() < ORTHONORMAL_TOLERANCE
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    np.testing.assert_array_equal(back[:, :3, :4], rows)
