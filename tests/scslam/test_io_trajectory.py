import os

import numpy as np
import pytest

from scslam.errors import DatasetError, OutputError
from scslam.io import prepare_run_dir, write_json
from scslam.trajectory import (
    quat_xyzw_to_rot,
    read_kitti_poses,
    read_tum,
    rot_to_quat_xyzw,
    write_kitti_poses,
    write_tum,
)


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = quat_xyzw_to_rot(q)
    poses[:, :3, 3] = rng.normal(scale=10, size=(n, 3))
    return poses


def test_write_json_numpy(tmp_path):
    import json

    write_json(tmp_path / "m.json", {"a": np.float32(1.5), "b": np.arange(3)})
    assert json.loads((tmp_path / "m.json").read_text()) == {"a": 1.5, "b": [0, 1, 2]}


def test_prepare_run_dir_refuses_existing(tmp_path):
    run = prepare_run_dir(tmp_path / "run")
    (run / "x").write_text("1")
    with pytest.raises(OutputError, match="exists and is not empty"):
        prepare_run_dir(run)
    assert prepare_run_dir(run, overwrite=True) == run


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores folder permissions")
def test_prepare_run_dir_read_only(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    with pytest.raises(OutputError):
        prepare_run_dir(ro / "run")


def test_kitti_round_trip(tmp_path):
    poses = random_poses(20)
    write_kitti_poses(tmp_path / "p.txt", poses)
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "p.txt"), poses, atol=1e-8)


def test_tum_round_trip(tmp_path):
    poses = random_poses(20, seed=1)
    t = np.arange(20) * 0.1
    write_tum(tmp_path / "p.tum", t, poses)
    t2, p2 = read_tum(tmp_path / "p.tum")
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(p2, poses, atol=1e-8)


def test_quaternion_known_value_and_round_trip():
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    R = quat_xyzw_to_rot(np.array([[0, 0, np.sqrt(0.5), np.sqrt(0.5)]]))[0]
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    Rs = random_poses(200, seed=2)[:, :3, :3]
    # include near-180-degree rotations, where the trace pivot fails
    Rs[0] = np.diag([1.0, -1.0, -1.0])
    Rs[1] = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(quat_xyzw_to_rot(rot_to_quat_xyzw(Rs)), Rs, atol=1e-9)


@pytest.mark.parametrize(
    "content, message",
    [
        ("1 0 0 0 0 1 0 0 0 0 1\n", r"p\.txt:1: expected 12 numbers per KITTI pose line, got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 nan\n", r"p\.txt:2: KITTI pose line holds NaN"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", r"p\.txt:1: KITTI pose line holds a value that is not a number"),
        ("\n", r"p\.txt: KITTI pose file is empty"),
    ],
)
def test_bad_kitti_pose_files(tmp_path, content, message):
    (tmp_path / "p.txt").write_text(content)
    with pytest.raises(DatasetError, match=message):
        read_kitti_poses(tmp_path / "p.txt")


def test_missing_pose_file(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        read_kitti_poses(tmp_path / "none.txt")


def test_real_kitti_ground_truth(shared_data):
    poses = read_kitti_poses(shared_data / "kitti_gt_poses" / "09.txt")
    assert poses.shape == (1591, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-6)
    R = poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-4)
    length = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()
    assert 1690 < length < 1720  # 09 is a 1,705 m drive


def test_binary_pose_file_is_refused_with_one_line(tmp_path):
    (tmp_path / "p.txt").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01")
    with pytest.raises(DatasetError, match=r"p\.txt: KITTI pose file is not text"):
        read_kitti_poses(tmp_path / "p.txt")
