"""KITTI raw reader on a tiny drive built in tmp_path, with LiDAR points placed at known pixels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.datasets import KittiRaw, open_sequence, parse_raw_sequence, project_velodyne, read_eigen_split
from scslam.errors import DatasetError

DATE = "2011_09_26"
W, H = 60, 20
K2 = np.array([[50.0, 0.0, 29.7], [0.0, 48.0, 9.4], [0.0, 0.0, 1.0]])
T2 = np.array([0.06, -0.0015, 0.004])  # P_rect_02 = K2 [I | T2]
ANG = np.deg2rad(1.5)
R_RECT = np.array([[1, 0, 0], [0, np.cos(ANG), -np.sin(ANG)], [0, np.sin(ANG), np.cos(ANG)]])
R_VELO = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # x fwd, y left, z up -> cam
T_VELO = np.array([0.01, -0.08, -0.27])


def _fmt(vals) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(vals, dtype=float).reshape(-1))


def velo_point_at(u: float, v: float, depth: float, offset: int = 1) -> np.ndarray:
    """The Velodyne point that the Eigen projection puts at pixel (u, v) with this depth."""
    x_rect2 = depth * np.linalg.solve(K2, [u + offset, v + offset, 1.0])
    x_rect0 = x_rect2 - T2
    x_cam0 = R_RECT.T @ x_rect0
    return R_VELO.T @ (x_cam0 - T_VELO)


# (u, v, depth): pixel targets; two points share pixel (10, 5) and the nearer must win.
POINTS = [(10, 5, 7.0), (10, 5, 4.5), (33, 12, 20.0), (0, 0, 3.0), (59, 19, 60.0), (41, 7, 11.25)]


def make_raw(root: Path, n: int = 3, velodyne: bool = True) -> Path:
    date_dir = root / DATE
    drive = date_dir / f"{DATE}_drive_0001_sync"
    img_dir = drive / "image_02" / "data"
    img_dir.mkdir(parents=True)
    rng = np.random.default_rng(1)
    for i in range(n):
        assert cv2.imwrite(str(img_dir / f"{i:010d}.png"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    ns = [25_964_389_445 + 103_700_000 * i for i in range(n)]
    stamps = [f"2011-09-26 13:02:{t // 10**9:02d}.{t % 10**9:09d}" for t in ns]
    (drive / "image_02" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    P = {
        k: np.hstack([K2, (K2 @ t)[:, None]])
        for k, t in (("00", np.zeros(3)), ("01", [-0.54, 0, 0]), ("02", T2), ("03", [-0.47, 0.002, 0.003]))
    }
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for cam in ("00", "01", "02", "03"):
        lines += [
            f"S_{cam}: 1.392000e+03 5.120000e+02",
            f"K_{cam}: {_fmt(K2)}",
            f"D_{cam}: -3.7e-01 2.0e-01 2.2e-03 1.4e-03 -7.2e-02",
            f"R_{cam}: {_fmt(np.eye(3))}",
            f"T_{cam}: {_fmt(np.zeros(3))}",
            f"S_rect_{cam}: {W:.6e} {H:.6e}",
            f"R_rect_{cam}: {_fmt(R_RECT if cam == '00' else np.eye(3))}",
            f"P_rect_{cam}: {_fmt(P[cam])}",
        ]
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    (date_dir / "calib_velo_to_cam.txt").write_text(
        "calib_time: 15-Mar-2012 11:37:16\n"
        f"R: {_fmt(R_VELO)}\nT: {_fmt(T_VELO)}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    )
    if velodyne:
        velo_dir = drive / "velodyne_points" / "data"
        velo_dir.mkdir(parents=True)
        pts = [velo_point_at(u, v, d) for u, v, d in POINTS]
        pts.append(velo_point_at(20, 10, 5.0) * [-1, 1, 1])  # behind the scanner: dropped
        pts.append(velo_point_at(200, 10, 8.0))  # outside the image: dropped
        pts.append(velo_point_at(-3, 4, 8.0))  # outside the image (left): dropped
        scan = np.hstack([np.array(pts), np.full((len(pts), 1), 0.3)]).astype(np.float32)
        for i in range(n):
            scan.tofile(velo_dir / f"{i:010d}.bin")
    return root


def test_reader_basics(tmp_path):
    seq = KittiRaw(make_raw(tmp_path), DATE, 1, camera=2)
    assert len(seq) == 3 and seq.image_size == (W, H)
    np.testing.assert_allclose(seq.K, K2)
    frame = seq[1]
    assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
    assert frame.name == "0000000001" and frame.pose is None and seq.gt_poses is None
    np.testing.assert_allclose(np.diff(seq.timestamps), [0.1037, 0.1037], atol=1e-6)
    assert seq.timestamps[0] == pytest.approx(1317042145.964389445, abs=1e-6)  # POSIX, read as UTC
    assert seq.index_of(2) == 2


def test_gt_depth_at_placed_pixels(tmp_path):
    seq = KittiRaw(make_raw(tmp_path), DATE, "0001")
    depth = seq.gt_depth(0)
    assert depth.shape == (H, W) and depth.dtype == np.float32
    expected = np.zeros((H, W), np.float32)
    for u, v, d in POINTS:
        expected[v, u] = d if expected[v, u] == 0 else min(expected[v, u], d)
    np.testing.assert_allclose(depth, expected, rtol=1e-5)
    assert depth[5, 10] == pytest.approx(4.5)  # nearest of the two points in that pixel
    np.testing.assert_allclose(seq[0].depth, depth)


def test_gt_depth_geometric_convention(tmp_path):
    seq = KittiRaw(make_raw(tmp_path), DATE, "0001", eigen_pixel_offset=False)
    depth = seq.gt_depth(0)
    # The points were placed for the Eigen offset: without it they land one pixel further.
    assert depth[13, 34] == pytest.approx(20.0, rel=1e-5) and depth[12, 33] == 0
    assert depth[0, 0] == 0 and depth[1, 1] == pytest.approx(3.0, rel=1e-5)


def test_resized_depth_is_reprojected_at_output_size(tmp_path):
    seq = KittiRaw(make_raw(tmp_path), DATE, "0001", size=(30, 10))
    assert seq.gt_depth(0).shape == (H, W)  # evaluation map stays native
    frame = seq[0]
    assert frame.depth.shape == (10, 30) and frame.image.shape == (10, 30, 3)
    K = seq.K
    for u, v, d in POINTS:
        # native projected position (u + 1, v + 1), scaled with the pixel-centre rule, offset 1
        uo = int(np.round((u + 1 + 0.5) * 0.5 - 0.5)) - 1
        vo = int(np.round((v + 1 + 0.5) * 0.5 - 0.5)) - 1
        if 0 <= uo < 30 and 0 <= vo < 10 and (u, v, d) != (10, 5, 7.0):
            assert frame.depth[vo, uo] == pytest.approx(d, rel=1e-5)
    assert K[0, 0] == pytest.approx(25.0)
    assert np.count_nonzero(frame.depth) == 4  # (0, 0) falls off the grid, (10, 5) is shared


def test_project_velodyne_drops_points_behind_camera():
    P = np.hstack([np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]]) @ R_VELO, np.zeros((3, 1))])
    pts = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    depth = project_velodyne(pts, P, (10, 10), pixel_offset=0)
    assert depth[5, 5] == pytest.approx(2.0) and np.count_nonzero(depth) == 1


def test_open_sequence_kitti_raw(tmp_path):
    root = make_raw(tmp_path)
    for name in (f"{DATE}/0001", f"{DATE}/{DATE}_drive_0001_sync", f"{DATE}_drive_0001"):
        seq = open_sequence("kitti_raw", root=root, sequence=name, camera=2)
        assert len(seq) == 3 and seq.name.endswith("image_02")
    assert parse_raw_sequence("2011_10_03/27") == ("2011_10_03", "0027")
    with pytest.raises(DatasetError, match="DATE/DRIVE"):
        parse_raw_sequence("drive 27")


def test_no_velodyne_means_no_depth(tmp_path):
    seq = KittiRaw(make_raw(tmp_path, velodyne=False), DATE, 1)
    assert not seq.has_depth and seq[0].depth is None
    with pytest.raises(DatasetError, match="no ground-truth depth"):
        seq.gt_depth(0)


def test_read_eigen_split(tmp_path):
    path = tmp_path / "eigen_test_files.txt"
    path.write_text(
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n"
        "2011_09_26/2011_09_26_drive_0002_sync 0000000054 r\n"
        "\n"
        "2011_10_03/2011_10_03_drive_0047_sync 0000000000 l\n"
    )
    samples = read_eigen_split(path)
    assert [tuple(s) for s in samples] == [
        ("2011_09_26", "0002", 69, 2),
        ("2011_09_26", "0002", 54, 3),
        ("2011_10_03", "0047", 0, 2),
    ]


@pytest.mark.parametrize(
    "line",
    [
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 x",
        "2011_09_26/2011_09_26_drive_0002_sync 69a l",
        "2011_09_26 0000000069 l",
        "2011_09_26/2011_09_28_drive_0002_sync 0000000069 l",
    ],
)
def test_eigen_split_bad_line(tmp_path, line):
    path = tmp_path / "split.txt"
    path.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n" + line + "\n")
    with pytest.raises(DatasetError, match=r"split\.txt:2: expected"):
        read_eigen_split(path)


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------


def test_missing_drive(tmp_path):
    with pytest.raises(DatasetError, match=r"drive_0002_sync: folder not found"):
        KittiRaw(make_raw(tmp_path), DATE, 2)


def test_missing_velodyne_scan_names_the_file(tmp_path):
    root = make_raw(tmp_path)
    scan = root / DATE / f"{DATE}_drive_0001_sync/velodyne_points/data/0000000002.bin"
    scan.unlink()
    seq = KittiRaw(root, DATE, 1)
    seq[1]
    with pytest.raises(DatasetError, match=r"0000000002\.bin: Velodyne scan not found"):
        seq[2]


def test_truncated_velodyne_scan(tmp_path):
    root = make_raw(tmp_path)
    scan = root / DATE / f"{DATE}_drive_0001_sync/velodyne_points/data/0000000000.bin"
    scan.write_bytes(scan.read_bytes()[:-6])
    with pytest.raises(DatasetError, match=r"0000000000\.bin: size is not a whole number"):
        KittiRaw(root, DATE, 1).gt_depth(0)


def test_malformed_projection_row(tmp_path):
    root = make_raw(tmp_path)
    calib = root / DATE / "calib_cam_to_cam.txt"
    lines = calib.read_text().splitlines()
    idx = next(i for i, line in enumerate(lines) if line.startswith("P_rect_02:"))
    lines[idx] = " ".join(lines[idx].split()[:-1])
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"calib_cam_to_cam\.txt:{idx + 1}: 'P_rect_02:' row needs 12"):
        KittiRaw(root, DATE, 1, camera=2)


def test_missing_rect_row(tmp_path):
    root = make_raw(tmp_path)
    calib = root / DATE / "calib_cam_to_cam.txt"
    calib.write_text("\n".join(x for x in calib.read_text().splitlines() if not x.startswith("R_rect_00")))
    with pytest.raises(DatasetError, match=r"calib_cam_to_cam\.txt: no 'R_rect_00:' row"):
        KittiRaw(root, DATE, 1)


def test_bad_velo_calib(tmp_path):
    root = make_raw(tmp_path)
    calib = root / DATE / "calib_velo_to_cam.txt"
    calib.write_text(calib.read_text().replace("T: ", "T: nan "))
    with pytest.raises(DatasetError, match=r"calib_velo_to_cam\.txt:3: 'T:' row holds NaN"):
        KittiRaw(root, DATE, 1)


def test_timestamps_count_and_format(tmp_path):
    root = make_raw(tmp_path)
    stamps = root / DATE / f"{DATE}_drive_0001_sync/image_02/timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DatasetError, match=r"timestamps\.txt: 2 timestamps for 3 images"):
        KittiRaw(root, DATE, 1)
    stamps.write_text("\n".join([lines[0], "yesterday", lines[2]]) + "\n")
    with pytest.raises(DatasetError, match=r"timestamps\.txt:2: expected 'YYYY-MM-DD"):
        KittiRaw(root, DATE, 1)
