"""7-Scenes reader: the real redkitchen sample and small broken copies built in tmp_path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.datasets import SevenScenes, open_sequence
from scslam.errors import DatasetError


def _is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return (
        T.shape == (4, 4)
        and np.allclose(T[3], [0, 0, 0, 1])
        and np.allclose(R.T @ R, np.eye(3), atol=1e-3)
        and np.linalg.det(R) > 0.99
    )


def test_real_redkitchen(shared_data):
    path = shared_data / "7scenes_redkitchen"
    seq = SevenScenes(path)
    assert len(seq) == 500 and seq.image_size == (640, 480)
    np.testing.assert_allclose(seq.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    frame = seq[123]
    assert frame.name == "frame-000123" and frame.index == 123
    assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
    assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.float32
    valid = frame.depth[frame.depth > 0]
    assert valid.size > 0.5 * frame.depth.size
    assert 0.3 < valid.min() and valid.max() < 8.0  # a kitchen seen by a Kinect, in metres
    assert 0.5 < np.median(valid) < 4.0
    raw = cv2.imread(str(path / "frame-000123.depth.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(frame.depth[raw == 1000], 1.0)
    assert _is_rigid(frame.pose)
    # the file's KinectFusion rotation projected onto SO(3): within its 2-4e-4 of the file, exactly orthonormal
    np.testing.assert_allclose(frame.pose, np.loadtxt(path / "frame-000123.pose.txt"), atol=1e-3)
    np.testing.assert_allclose(frame.pose[:3, :3].T @ frame.pose[:3, :3], np.eye(3), atol=1e-12)
    poses = seq.gt_poses
    assert poses.shape == (500, 4, 4) and all(_is_rigid(T) for T in poses)
    np.testing.assert_allclose(poses[123], frame.pose)
    # consecutive handheld frames at 30 Hz: small motion
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.1
    np.testing.assert_allclose(seq.timestamps[:3], [0, 1 / 30, 2 / 30])


def test_real_redkitchen_resized_depth_is_nearest(shared_data):
    path = shared_data / "7scenes_redkitchen"
    native = SevenScenes(path)[7]
    seq = open_sequence("7scenes", root=path, size=(320, 240), start=7, max_frames=2)
    frame = seq[0]
    assert frame.image.shape == (240, 320, 3) and frame.depth.shape == (240, 320)
    assert frame.index == 7
    # nearest sampling invents no depth: every value is one of the native ones
    assert set(np.unique(frame.depth)) <= set(np.unique(native.depth))
    np.testing.assert_allclose(seq.K, [[292.5, 0, 159.75], [0, 292.5, 119.75], [0, 0, 1]])


def make_scenes(root: Path, n: int = 3, ext: str = "png", intrinsics: bool = False) -> Path:
    root.mkdir(parents=True)
    rng = np.random.default_rng(2)
    for i in range(n):
        stem = root / f"frame-{i:06d}"
        cv2.imwrite(f"{stem}.color.{ext}", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
        depth = np.full((24, 32), 1500, np.uint16)
        depth[0, :4] = 0
        depth[1, :4] = 65535
        depth[2, 0] = 250
        cv2.imwrite(f"{stem}.depth.png", depth)
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.0, -0.05 * i]
        np.savetxt(f"{stem}.pose.txt", T)
    if intrinsics:
        np.savetxt(root / "camera-intrinsics.txt", [[30.0, 0, 16], [0, 31.0, 12], [0, 0, 1]])
    return root


def test_depth_invalid_values_and_default_intrinsics(tmp_path):
    seq = SevenScenes(make_scenes(tmp_path / "s"))
    np.testing.assert_allclose(seq.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])  # published values
    d = seq[1].depth
    assert (d[0, :4] == 0).all() and (d[1, :4] == 0).all()
    assert d[2, 0] == pytest.approx(0.25) and d[5, 5] == pytest.approx(1.5)
    np.testing.assert_allclose(seq[2].pose[:3, 3], [0.2, 0.0, -0.1])


def test_intrinsics_file_and_jpg(tmp_path):
    seq = SevenScenes(make_scenes(tmp_path / "s", ext="jpg", intrinsics=True))
    np.testing.assert_allclose(seq.K, [[30, 0, 16], [0, 31, 12], [0, 0, 1]])
    assert len(seq) == 3 and seq[0].image.shape == (24, 32, 3)


def test_no_depth_no_pose(tmp_path):
    root = make_scenes(tmp_path / "s")
    for p in list(root.glob("*.depth.png")) + list(root.glob("*.pose.txt")):
        p.unlink()
    seq = SevenScenes(root)
    assert seq.gt_poses is None and seq[0].depth is None and seq[0].pose is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", r"frame-000001\.pose\.txt:3: pose line holds NaN"),
        (
            "1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n",
            r"frame-000001\.pose\.txt:2: pose line needs 4 numbers, got 3",
        ),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", r"frame-000001\.pose\.txt: pose needs 4 lines of 4 numbers, got 3"),
        ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", r"frame-000001\.pose\.txt: pose rotation part is not"),
    ],
)
def test_bad_pose_file(tmp_path, text, message):
    root = make_scenes(tmp_path / "s")
    (root / "frame-000001.pose.txt").write_text(text)
    seq = SevenScenes(root)
    seq[0]
    with pytest.raises(DatasetError, match=message):
        seq[1]
    with pytest.raises(DatasetError, match=message):
        _ = seq.gt_poses


def test_bad_files(tmp_path):
    root = make_scenes(tmp_path / "s")
    (root / "frame-000001.depth.png").write_bytes(b"broken")
    cv2.imwrite(str(root / "frame-000002.depth.png"), np.zeros((24, 32), np.uint8))
    seq = SevenScenes(root)
    with pytest.raises(DatasetError, match=r"frame-000001\.depth\.png: cannot decode depth"):
        seq[1]
    with pytest.raises(DatasetError, match=r"frame-000002\.depth\.png: expected a single-channel uint16"):
        seq[2]
    (root / "frame-000000.color.png").write_bytes(b"broken")
    with pytest.raises(DatasetError, match=r"frame-000000\.color\.png: cannot decode image"):
        SevenScenes(root)


def test_missing_and_empty_folder(tmp_path):
    with pytest.raises(DatasetError, match=r"nothing: folder not found"):
        SevenScenes(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"empty: no frame-NNNNNN\.color"):
        SevenScenes(tmp_path / "empty")


def test_missing_pose_of_a_later_frame(tmp_path):
    root = make_scenes(tmp_path / "s")
    (root / "frame-000002.pose.txt").unlink()
    with pytest.raises(DatasetError, match=r"frame-000002\.pose\.txt: pose file not found"):
        SevenScenes(root)[2]


def test_differing_size(tmp_path):
    root = make_scenes(tmp_path / "s")
    cv2.imwrite(str(root / "frame-000001.color.png"), np.zeros((25, 32, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"frame-000001\.color\.png: image is 32x25"):
        SevenScenes(root)[1]
