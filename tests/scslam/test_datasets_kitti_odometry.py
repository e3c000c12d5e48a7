"""KITTI odometry reader: the real sample of sequence 06 and broken copies built in tmp_path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.datasets import KittiOdometry, open_sequence
from scslam.errors import DatasetError
from scslam.trajectory import read_kitti_poses

# KITTI 04-12 calibration (P2 as in the data README; P3 from the same calib file family).
P0 = [707.0912, 0, 601.8873, 0, 0, 707.0912, 183.1104, 0, 0, 0, 1, 0]
P1 = [707.0912, 0, 601.8873, -379.8145, 0, 707.0912, 183.1104, 0, 0, 0, 1, 0]
P2 = [707.0912, 0, 601.8873, 46.88783, 0, 707.0912, 183.1104, 0.1178601, 0, 0, 1, 0.006203223]
P3 = [707.0912, 0, 601.8873, -334.1081, 0, 707.0912, 183.1104, 2.33066, 0, 0, 1, 0.003201153]


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def make_poses(n: int) -> np.ndarray:
    """cam0 poses turning and driving forward, first pose the identity."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        poses[i, :3, :3] = _rot_y(0.15 * i)
        poses[i, :3, 3] = [0.3 * i, 0.02 * i, 1.1 * i]
    return poses


def _row(key: str, vals) -> str:
    return f"{key}: " + " ".join(f"{v:.12e}" for v in vals)


def make_kitti(root: Path, n: int = 4, wh=(40, 12), cameras=(0, 2), poses: bool = True) -> Path:
    """A tiny KITTI odometry layout (sequence 06) with grey image_0/1 and colour image_2/3."""
    seq = root / "sequences" / "06"
    rng = np.random.default_rng(0)
    for cam in cameras:
        d = seq / f"image_{cam}"
        d.mkdir(parents=True)
        for i in range(n):
            shape = (wh[1], wh[0]) if cam < 2 else (wh[1], wh[0], 3)
            assert cv2.imwrite(str(d / f"{i:06d}.png"), rng.integers(0, 255, shape, dtype=np.uint8))
    rows = [_row("P0", P0), _row("P1", P1), _row("P2", P2), _row("P3", P3)]
    (seq / "calib.txt").write_text("\n".join(rows) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1037 * i:.6e}\n" for i in range(n)))
    if poses:
        (root / "poses").mkdir()
        lines = [" ".join(f"{v:.9e}" for v in p[:3].reshape(-1)) for p in make_poses(n)]
        (root / "poses" / "06.txt").write_text("\n".join(lines) + "\n")
    return root


# ----------------------------------------------------------------------------------------------
# Real sample
# ----------------------------------------------------------------------------------------------


def test_real_sequence_06_native(shared_data):
    root = shared_data / "kitti_odometry"
    seq = KittiOdometry(root, 6, camera=0)
    assert len(seq) == 51
    assert seq.image_size == (1226, 370)
    np.testing.assert_allclose(seq.K, np.array(P0).reshape(3, 4)[:, :3])
    frame = seq[10]
    assert frame.image.shape == (370, 1226, 3) and frame.image.dtype == np.uint8
    # grey camera replicated to three equal channels, and really the file's pixels
    grey = cv2.imread(str(root / "sequences/06/image_0/000010.png"), cv2.IMREAD_UNCHANGED)
    for c in range(3):
        np.testing.assert_array_equal(frame.image[..., c], grey)
    assert frame.index == 10 and frame.name == "000010"
    times = np.loadtxt(root / "sequences/06/times.txt")
    np.testing.assert_allclose(seq.timestamps, times)
    assert frame.timestamp == pytest.approx(times[10])
    # camera 0 is the pose file's own camera: poses unchanged
    poses = seq.gt_poses
    assert poses.shape == (51, 4, 4)
    np.testing.assert_allclose(poses, read_kitti_poses(root / "poses/06.txt"), atol=1e-9)
    np.testing.assert_allclose(frame.pose, poses[10])


def test_real_sequence_06_resized_intrinsics(shared_data):
    root = shared_data / "kitti_odometry"
    seq = KittiOdometry(root, "06", camera=0, size=(416, 128))
    sx, sy = 416 / 1226, 128 / 370
    expected = np.array(
        [
            [707.0912 * sx, 0, (601.8873 + 0.5) * sx - 0.5],
            [0, 707.0912 * sy, (183.1104 + 0.5) * sy - 0.5],
            [0, 0, 1],
        ]
    )
    np.testing.assert_allclose(seq.K, expected, rtol=1e-12)
    frame = seq[0]
    assert frame.image.shape == (128, 416, 3)
    np.testing.assert_allclose(frame.K, expected, rtol=1e-12)
    native = KittiOdometry(root, "06", camera=0)[0].image
    area = cv2.resize(native, (416, 128), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(frame.image, area)
    assert seq.gt_poses.shape == (51, 4, 4)


def test_real_sample_has_no_colour_camera(shared_data):
    root = shared_data / "kitti_odometry"
    with pytest.raises(DatasetError, match="image_2"):
        KittiOdometry(root, "06", camera=2)


def test_open_sequence_kitti_odometry_with_subsequence(shared_data):
    root = shared_data / "kitti_odometry"
    seq = open_sequence(
        "kitti_odometry", root=root, sequence="06", camera=0, size=(208, 64), start=5, stride=10, max_frames=3
    )
    assert len(seq) == 3
    assert [f.index for f in seq] == [5, 15, 25]
    assert seq.gt_poses.shape == (3, 4, 4)


# ----------------------------------------------------------------------------------------------
# Camera 2 ground truth
# ----------------------------------------------------------------------------------------------


def test_camera2_poses_keep_static_points_static(tmp_path):
    n = 5
    root = make_kitti(tmp_path, n=n)
    seq = KittiOdometry(root, "06", camera=2)
    poses2 = seq.gt_poses
    np.testing.assert_allclose(poses2[0], np.eye(4), atol=1e-12)
    # A static world point, observed by cam0 and (through the calibration) by cam2 at each
    # frame, must map back to one fixed point of camera 2's world with the exposed poses.
    K = np.array(P2).reshape(3, 4)[:, :3]
    t2 = np.linalg.solve(K, np.array(P2).reshape(3, 4)[:, 3])
    X_world0 = np.array([2.0, -1.0, 15.0, 1.0])
    back = []
    for T_w0_c0, T_w2_c2 in zip(make_poses(n), poses2):
        X_c0 = np.linalg.solve(T_w0_c0, X_world0)
        X_c2 = X_c0 + np.r_[t2, 0.0]
        back.append(T_w2_c2 @ X_c2)
    back = np.array(back)
    np.testing.assert_allclose(back, np.repeat(back[:1], n, axis=0), atol=1e-9)
    # ... and the point differs from the one cam0's poses give (the baseline matters).
    assert np.abs(back[0, :3] - X_world0[:3]).max() > 0.05
    # rotations are those of cam0
    np.testing.assert_allclose(poses2[:, :3, :3], make_poses(n)[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(seq[3].pose, poses2[3])
    assert seq.K[0, 2] == pytest.approx(601.8873)


def test_colour_and_grey_cameras(tmp_path):
    root = make_kitti(tmp_path, cameras=(0, 2))
    grey = KittiOdometry(root, "06", camera=0)[1].image
    colour = KittiOdometry(root, "06", camera=2)[1].image
    assert (grey[..., 0] == grey[..., 1]).all() and (grey[..., 1] == grey[..., 2]).all()
    assert not (colour[..., 0] == colour[..., 1]).all()
    bgr = cv2.imread(str(root / "sequences/06/image_2/000001.png"))
    np.testing.assert_array_equal(colour, bgr[..., ::-1])


def test_no_pose_file_means_no_ground_truth(tmp_path):
    seq = KittiOdometry(make_kitti(tmp_path, poses=False), "06", camera=0)
    assert seq.gt_poses is None and seq[0].pose is None


def test_tr_row_is_read(tmp_path):
    root = make_kitti(tmp_path)
    calib = root / "sequences/06/calib.txt"
    tr = [0, -1, 0, 0.1, 0, 0, -1, 0.2, 1, 0, 0, 0.3]
    calib.write_text(calib.read_text() + _row("Tr", tr) + "\n")
    seq = KittiOdometry(root, "06", camera=0)
    np.testing.assert_allclose(seq.T_cam0_velo[:3], np.array(tr).reshape(3, 4))
    np.testing.assert_allclose(seq.T_cam0_velo[3], [0, 0, 0, 1])


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------


def test_missing_sequence_folder(tmp_path):
    make_kitti(tmp_path)
    with pytest.raises(DatasetError, match=r"sequences/07: folder not found"):
        KittiOdometry(tmp_path, 7, camera=0)


def test_empty_image_folder(tmp_path):
    root = make_kitti(tmp_path)
    for p in (root / "sequences/06/image_0").iterdir():
        p.unlink()
    with pytest.raises(DatasetError, match=r"image_0: no images found"):
        KittiOdometry(root, "06", camera=0)


def test_bad_camera_index(tmp_path):
    with pytest.raises(DatasetError, match="camera"):
        KittiOdometry(make_kitti(tmp_path), "06", camera=4)


def test_corrupt_png_names_the_file(tmp_path):
    root = make_kitti(tmp_path)
    bad = root / "sequences/06/image_0/000002.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    seq = KittiOdometry(root, "06", camera=0)
    seq[1]  # the others still read
    with pytest.raises(DatasetError, match=r"000002\.png: truncated PNG \(no IEND chunk\)"):
        seq[2]


def test_differing_image_size_names_the_file(tmp_path):
    root = make_kitti(tmp_path)
    odd = root / "sequences/06/image_0/000003.png"
    cv2.imwrite(str(odd), np.zeros((12, 41), np.uint8))
    seq = KittiOdometry(root, "06", camera=0)
    with pytest.raises(DatasetError, match=r"000003\.png: image is 41x12 but .* 40x12"):
        list(seq)


def test_missing_calib_row_for_chosen_camera(tmp_path):
    root = make_kitti(tmp_path)
    calib = root / "sequences/06/calib.txt"
    calib.write_text("\n".join(_row(k, v) for k, v in (("P0", P0), ("P1", P1))) + "\n")
    assert len(KittiOdometry(root, "06", camera=0)) == 4  # P2 is not needed for camera 0
    with pytest.raises(DatasetError, match=r"calib\.txt: no 'P2:' row"):
        KittiOdometry(root, "06", camera=2)


def test_missing_calib_file(tmp_path):
    root = make_kitti(tmp_path)
    (root / "sequences/06/calib.txt").unlink()
    with pytest.raises(DatasetError, match=r"calib\.txt: calibration file not found"):
        KittiOdometry(root, "06", camera=0)


@pytest.mark.parametrize(
    "row, message",
    [
        (_row("P1", P1[:11]), r"calib\.txt:2: 'P1:' row needs 12 numbers, got 11"),
        ("P1: 1 2 3 x 5 6 7 8 9 10 11 12", r"calib\.txt:2: 'P1:' row holds a value that is not a number"),
        ("P1 707 0 601", r"calib\.txt:2: expected 'KEY: values'"),
    ],
)
def test_malformed_calib_row_names_file_and_line(tmp_path, row, message):
    root = make_kitti(tmp_path)
    calib = root / "sequences/06/calib.txt"
    lines = calib.read_text().splitlines()
    lines[1] = row
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=message):
        KittiOdometry(root, "06", camera=0)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda vals: vals[:5] + ["nan"] + vals[6:], r"06\.txt:3: KITTI pose line holds NaN"),
        (lambda vals: vals[:10], r"06\.txt:3: expected 12 numbers per KITTI pose line, got 10"),
    ],
)
def test_bad_pose_line_names_file_and_line(tmp_path, edit, message):
    root = make_kitti(tmp_path)
    path = root / "poses/06.txt"
    lines = path.read_text().splitlines()
    lines[2] = " ".join(edit(lines[2].split()))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=message):
        KittiOdometry(root, "06", camera=0)


def test_non_rigid_pose_is_rejected(tmp_path):
    root = make_kitti(tmp_path)
    path = root / "poses/06.txt"
    lines = path.read_text().splitlines()
    vals = lines[1].split()
    vals[0] = "2.0"
    lines[1] = " ".join(vals)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"06\.txt:2: .*not a rotation matrix"):
        KittiOdometry(root, "06", camera=0)


def test_pose_count_mismatch(tmp_path):
    root = make_kitti(tmp_path)
    path = root / "poses/06.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:3]) + "\n")
    with pytest.raises(DatasetError, match=r"06\.txt: 3 poses for 4 images"):
        KittiOdometry(root, "06", camera=0)


def test_times_count_mismatch(tmp_path):
    root = make_kitti(tmp_path)
    path = root / "sequences/06/times.txt"
    path.write_text(path.read_text() + "1.0\n")
    with pytest.raises(DatasetError, match=r"times\.txt: 5 timestamps for 4 images"):
        KittiOdometry(root, "06", camera=0)


def test_bad_times_line(tmp_path):
    root = make_kitti(tmp_path)
    path = root / "sequences/06/times.txt"
    lines = path.read_text().splitlines()
    lines[2] = "0.2 0.3"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"times\.txt:3: timestamp line needs 1 number, got 2"):
        KittiOdometry(root, "06", camera=0)


@pytest.mark.parametrize("size", [(416, 128), (832, 256), (1226, 370)])
def test_grey_frames_resized_as_one_channel_give_the_rgb_paths_pixels(shared_data, size):
    """KITTI's grey frames are resized as one channel and replicated after (a third of the
    resizing): the frames and the full-size images are those of resizing the RGB frame."""
    from scslam.datasets.base import read_rgb, resize_image

    seq = KittiOdometry(shared_data / "kitti_odometry", 6, camera=0, size=size)
    for i in (0, 25, 50):
        frame = seq[i]
        rgb = read_rgb(seq._files[i])
        assert frame.image.shape == (size[1], size[0], 3) and frame.image.flags.c_contiguous
        np.testing.assert_array_equal(frame.image, resize_image(rgb, size))
        if size == (1226, 370):
            assert frame.full_image is None
        else:
            np.testing.assert_array_equal(frame.full_image, rgb)
