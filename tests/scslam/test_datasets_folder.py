"""Image folder and video readers, the intrinsics YAML, undistortion, and laziness."""

from __future__ import annotations

import inspect
import weakref
from pathlib import Path

import cv2
import numpy as np
import pytest

import scslam.datasets.folder as folder_mod
from scslam.datasets import CameraIntrinsics, ImageFolder, VideoFile, open_sequence, read_intrinsics_yaml
from scslam.errors import DatasetError

W, H = 64, 48


def write_yaml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def make_folder(root: Path, names=("img1", "img2", "img10", "img3"), grey: bool = False) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for name in names:
        level = int(name[3:]) * 20
        img = np.full((H, W) if grey else (H, W, 3), level, np.uint8)
        if not grey:
            img[..., 0] = 7  # blue in OpenCV's BGR
        assert cv2.imwrite(str(root / f"{name}.png"), img)
    return root


@pytest.fixture
def yaml_path(tmp_path) -> Path:
    return write_yaml(tmp_path / "cam.yaml", "fx: 50.0\nfy: 52\ncx: 31.5\ncy: 23.5\nfps: 4\n")


# ----------------------------------------------------------------------------------------------
# Intrinsics YAML
# ----------------------------------------------------------------------------------------------


def test_read_intrinsics_yaml(tmp_path):
    path = write_yaml(
        tmp_path / "c.yaml",
        "fx: 500\nfy: 501.5\ncx: 320\ncy: 240\nwidth: 640\nheight: 480\nfps: 30\n"
        "distortion: [-0.1, 0.01, 0.001, -0.002, 0.0]\n",
    )
    cam = read_intrinsics_yaml(path)
    assert cam == CameraIntrinsics(
        500.0, 501.5, 320.0, 240.0, 640, 480, 30.0, (-0.1, 0.01, 0.001, -0.002, 0.0)
    )
    np.testing.assert_allclose(cam.K, [[500, 0, 320], [0, 501.5, 240], [0, 0, 1]])


@pytest.mark.parametrize(
    "text, message",
    [
        ("fx: 0\nfy: 1\ncx: 1\ncy: 1\n", r"c\.yaml: 'fx' must be > 0"),
        ("fx: 1\nfy: -2\ncx: 1\ncy: 1\n", r"c\.yaml: 'fy' must be > 0"),
        ("fx: 1\nfy: 1\ncx: 1\n", r"c\.yaml: missing key 'cy'"),
        ("fx: 1\nfy: 1\ncx: 1\ncy: 1\nfocal: 3\n", r"c\.yaml: unknown key 'focal'"),
        ("fx: one\nfy: 1\ncx: 1\ncy: 1\n", r"c\.yaml: 'fx' must be a finite number"),
        ("fx: 1\nfy: 1\ncx: .nan\ncy: 1\n", r"c\.yaml: 'cx' must be a finite number"),
        ("fx: 1\nfy: 1\ncx: 1\ncy: 1\nwidth: 640\n", r"c\.yaml: give both 'width' and 'height'"),
        (
            "fx: 1\nfy: 1\ncx: 1\ncy: 1\nwidth: 64.5\nheight: 2\n",
            r"c\.yaml: 'width' must be a positive integer",
        ),
        ("fx: 1\nfy: 1\ncx: 1\ncy: 1\nfps: 0\n", r"c\.yaml: 'fps' must be > 0"),
        (
            "fx: 1\nfy: 1\ncx: 1\ncy: 1\ndistortion: [0.1, 0.2, 0.3]\n",
            r"c\.yaml: 'distortion' must be a list of 4, 5",
        ),
        ("- 1\n- 2\n", r"c\.yaml: expected a mapping"),
        ("fx: [1\n", r"c\.yaml(:\d+)?: not valid YAML"),
    ],
)
def test_bad_intrinsics_yaml_names_file_and_key(tmp_path, text, message):
    with pytest.raises(DatasetError, match=message):
        read_intrinsics_yaml(write_yaml(tmp_path / "c.yaml", text))


def test_missing_intrinsics(tmp_path):
    with pytest.raises(DatasetError, match=r"nope\.yaml: intrinsics file not found"):
        read_intrinsics_yaml(tmp_path / "nope.yaml")
    with pytest.raises(DatasetError, match="intrinsics YAML .* is required"):
        ImageFolder(make_folder(tmp_path / "f"), None)


# ----------------------------------------------------------------------------------------------
# Image folder
# ----------------------------------------------------------------------------------------------


def test_folder_order_timestamps_and_colour(tmp_path, yaml_path):
    seq = ImageFolder(make_folder(tmp_path / "f"), yaml_path)
    assert [f.name for f in seq] == ["img1", "img2", "img3", "img10"]
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.25, 0.5, 0.75])  # fps 4 from the YAML
    frame = seq[3]
    assert frame.timestamp == 0.75 and frame.pose is None and frame.depth is None
    assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
    assert (frame.image[..., 2] == 7).all() and (frame.image[..., 0] == 200).all()  # RGB order
    np.testing.assert_allclose(seq.K, [[50, 0, 31.5], [0, 52, 23.5], [0, 0, 1]])


def test_folder_default_fps_grey_and_resize(tmp_path):
    cam = write_yaml(tmp_path / "c.yaml", "fx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\n")
    seq = ImageFolder(make_folder(tmp_path / "f", grey=True), cam, size=(32, 24))
    np.testing.assert_allclose(seq.timestamps, np.arange(4) / 10.0)
    img = seq[1].image
    assert img.shape == (24, 32, 3) and (img == 40).all()
    np.testing.assert_allclose(seq.K, [[25, 0, 15.5], [0, 25, 11.5], [0, 0, 1]])


def test_folder_size_must_match_yaml(tmp_path):
    cam = write_yaml(tmp_path / "c.yaml", "fx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\nwidth: 640\nheight: 480\n")
    with pytest.raises(DatasetError, match=r"img1\.png: frames are 64x48 but the intrinsics are for 640x480"):
        ImageFolder(make_folder(tmp_path / "f"), cam)


def test_folder_errors(tmp_path, yaml_path):
    with pytest.raises(DatasetError, match=r"missing: folder not found"):
        ImageFolder(tmp_path / "missing", yaml_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no images")
    with pytest.raises(DatasetError, match=r"empty: no images found"):
        ImageFolder(tmp_path / "empty", yaml_path)
    root = make_folder(tmp_path / "f")
    cv2.imwrite(str(root / "img2.png"), np.zeros((H + 1, W, 3), np.uint8))
    (root / "img3.png").write_bytes(b"not a png at all")
    seq = ImageFolder(root, yaml_path, mixed_images=True)  # a folder of sizes that differ is refused
    with pytest.raises(DatasetError, match=r"img2\.png: image is 64x49"):
        seq[1]
    with pytest.raises(DatasetError, match=r"img3\.png: cannot decode image"):
        seq[2]


def make_7scenes_like(root: Path, n: int = 3) -> Path:
    """``frame-NNNNNN.color.jpg`` (RGB) beside ``frame-NNNNNN.depth.png`` (16-bit) and a pose file."""
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        assert cv2.imwrite(str(root / f"frame-{i:06d}.color.jpg"), np.full((H, W, 3), 60 + i, np.uint8))
        assert cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), np.full((H, W), 1000 + i, np.uint16))
        (root / f"frame-{i:06d}.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    return root


def test_folder_of_mixed_images_is_refused_with_a_pattern_to_use(tmp_path, yaml_path):
    root = make_7scenes_like(tmp_path / "kitchen")
    with pytest.raises(DatasetError) as err:
        ImageFolder(root, yaml_path)
    msg = str(err.value)
    assert "\n" not in msg and str(root) in msg
    assert "3 x .jpg 64x48 3-channel 8-bit" in msg and "3 x .png 64x48 1-channel 16-bit" in msg
    assert "data.pattern" in msg and "'*.color.*'" in msg and "data.mixed_images" in msg
    seq = ImageFolder(root, yaml_path, pattern="*.color.*")
    assert [f.name for f in seq] == [f"frame-{i:06d}.color" for i in range(3)] and seq.found == 3
    assert len(ImageFolder(root, yaml_path, mixed_images=True)) == 6


def test_folder_refuses_images_of_another_size(tmp_path, yaml_path):
    root = make_folder(tmp_path / "f")
    cv2.imwrite(str(root / "img4.png"), np.zeros((H, W + 2, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"4 x \.png 64x48 3-channel 8-bit, 1 x \.png 66x48 3-channel"):
        ImageFolder(root, yaml_path)
    with pytest.raises(DatasetError, match=r"f: no image file matches data.pattern '\*\.color\.\*' \(5 images"):
        ImageFolder(root, yaml_path, pattern="*.color.*")
    with pytest.raises(DatasetError, match=r"data\.pattern: a glob on file names"):
        ImageFolder(root, yaml_path, pattern="sub/*.png")


def test_image_kind_reads_headers(tmp_path):
    from scslam.datasets.image_kinds import ImageKind, image_kind

    cv2.imwrite(str(tmp_path / "a.jpeg"), np.zeros((5, 7), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((5, 7, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "c.bmp"), np.zeros((5, 7, 3), np.uint8))
    assert image_kind(tmp_path / "a.jpeg") == ImageKind(".jpg", 1, 8, 7, 5)
    assert image_kind(tmp_path / "b.png") == ImageKind(".png", 4, 8, 7, 5)
    assert image_kind(tmp_path / "c.bmp") == ImageKind(".bmp", 3, 8, 7, 5)


def test_folder_and_video_timestamps_file(tmp_path, yaml_path):
    root = make_folder(tmp_path / "f")
    times = write_yaml(tmp_path / "times.txt", "100.5\n100.53\n100.6\n100.71\n")
    seq = open_sequence("folder", root=root, intrinsics=yaml_path, timestamps=times, start=1)
    np.testing.assert_allclose(seq.timestamps, [100.53, 100.6, 100.71])
    assert seq[2].timestamp == pytest.approx(100.71)
    short = write_yaml(tmp_path / "short.txt", "1\n2\n")
    with pytest.raises(DatasetError, match=r"short\.txt: 2 timestamps for 4 images in .*f$"):
        ImageFolder(root, yaml_path, timestamps=short)
    with pytest.raises(DatasetError, match=r"nope\.txt: file not found \(data\.timestamps"):
        ImageFolder(root, yaml_path, timestamps=tmp_path / "nope.txt")
    back = write_yaml(tmp_path / "back.txt", "1\n2\n1.5\n3\n")
    with pytest.raises(DatasetError, match=r"back\.txt: timestamp 3 \(1\.5\) is before"):
        ImageFolder(root, yaml_path, timestamps=back)
    video = make_video(tmp_path / "clip.avi", n=4)
    seq = VideoFile(video, yaml_path, timestamps=times)
    np.testing.assert_allclose(seq.timestamps, [100.5, 100.53, 100.6, 100.71])
    assert seq[1].timestamp == pytest.approx(100.53)
    with pytest.raises(DatasetError, match=r"short\.txt: 2 timestamps for 4 frames of .*clip\.avi"):
        VideoFile(video, yaml_path, timestamps=short)


def test_folder_and_video_ground_truth_file(tmp_path, yaml_path):
    """data.ground_truth: one camera-to-world pose per frame, 12 (KITTI) or 16 (4x4) numbers."""
    root = make_folder(tmp_path / "f")
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 0, 3] = np.arange(4) * 0.5
    c, s_ = np.cos(0.3), np.sin(0.3)
    poses[2, :3, :3] = [[c, -s_, 0], [s_, c, 0], [0, 0, 1]]
    full = write_yaml(tmp_path / "poses16.txt", "".join(" ".join(f"{v:.9f}" for v in P.ravel()) + "\n" for P in poses))
    kitti = write_yaml(tmp_path / "poses12.txt",
                       "".join(" ".join(f"{v:.9f}" for v in P[:3].ravel()) + "\n" for P in poses))
    for path in (full, kitti):
        seq = open_sequence("folder", root=root, intrinsics=yaml_path, ground_truth=path, start=1)
        np.testing.assert_allclose(seq.gt_poses, poses[1:], atol=1e-8)
        np.testing.assert_allclose(seq[1].pose, poses[2], atol=1e-8)
    assert ImageFolder(root, yaml_path).gt_poses is None and ImageFolder(root, yaml_path)[0].pose is None
    short = write_yaml(tmp_path / "short.txt", "".join(" ".join(f"{v:.9f}" for v in P[:3].ravel()) + "\n"
                                                        for P in poses[:3]))
    with pytest.raises(DatasetError, match=r"short\.txt: 3 poses for the 4 images in .*f \(data\.ground_truth"):
        ImageFolder(root, yaml_path, ground_truth=short)
    bottom = write_yaml(tmp_path / "bottom.txt", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1\n" * 4)
    with pytest.raises(DatasetError, match=r"bottom\.txt:1: pose line's last row is not 0 0 0 1"):
        ImageFolder(root, yaml_path, ground_truth=bottom)
    with pytest.raises(DatasetError, match=r"nope\.txt: file not found \(data\.ground_truth"):
        ImageFolder(root, yaml_path, ground_truth=tmp_path / "nope.txt")
    video = make_video(tmp_path / "clip.avi", n=4)
    np.testing.assert_allclose(VideoFile(video, yaml_path, ground_truth=kitti).gt_poses, poses, atol=1e-8)


def test_opencv_style_distortion_keys(tmp_path):
    cam = read_intrinsics_yaml(write_yaml(tmp_path / "c.yaml", "fx: 5\nfy: 5\ncx: 2\ncy: 2\nk1: -0.2\np2: 0.01\n"))
    assert cam.distortion == (-0.2, 0.0, 0.0, 0.01, 0.0)
    with pytest.raises(DatasetError, match=r"c2\.yaml: give the distortion either .* not both"):
        read_intrinsics_yaml(write_yaml(tmp_path / "c2.yaml", "fx: 5\nfy: 5\ncx: 2\ncy: 2\nk1: 1\ndistortion: [1, 0, 0, 0]\n"))
    with pytest.raises(DatasetError, match=r"c3\.yaml: 'k2' must be a finite number"):
        read_intrinsics_yaml(write_yaml(tmp_path / "c3.yaml", "fx: 5\nfy: 5\ncx: 2\ncy: 2\nk2: x\n"))


def test_camera_example_file_loads():
    path = Path(__file__).resolve().parents[2] / "configs" / "cameras" / "example.yaml"
    cam = read_intrinsics_yaml(path)
    assert (cam.width, cam.height, cam.fps) == (640, 480, 30.0) and cam.fx > 0
    assert cam.distortion is not None and len(cam.distortion) == 5
    text = path.read_text()
    for key in ("fx", "fy", "cx", "cy", "width", "height", "fps", "k1", "k2", "p1", "p2", "k3", "distortion"):
        assert f"{key}:" in text and all("#" in line for line in text.splitlines() if line.startswith(f"{key}:")), key


def _blob_image(center, sigma=1.2) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    g = np.exp(-((xx - center[0]) ** 2 + (yy - center[1]) ** 2) / (2 * sigma**2))
    return np.repeat((g * 250).astype(np.uint8)[..., None], 3, axis=2)


def _centroid(img: np.ndarray) -> np.ndarray:
    g = img[..., 0].astype(np.float64)
    g[g < 30] = 0
    yy, xx = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    return np.array([(g * xx).sum() / g.sum(), (g * yy).sum() / g.sum()])


def test_folder_removes_distortion(tmp_path):
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
    dist = np.array([-0.3, 0.08, 0.002, -0.001, 0.0])
    ideal = np.array([52.0, 38.0])  # where an undistorted camera sees the point
    ray = np.linalg.solve(K, [*ideal, 1.0])
    distorted, _ = cv2.projectPoints(ray[None], np.zeros(3), np.zeros(3), K, dist)
    distorted = distorted.reshape(2)
    assert np.linalg.norm(distorted - ideal) > 2.0  # the test only means something if this moves
    root = tmp_path / "f"
    root.mkdir()
    cv2.imwrite(str(root / "000.png"), _blob_image(distorted))
    text = "fx: 40\nfy: 40\ncx: 31.5\ncy: 23.5\ndistortion: [-0.3, 0.08, 0.002, -0.001, 0.0]\n"
    seq = ImageFolder(root, write_yaml(tmp_path / "d.yaml", text))
    np.testing.assert_allclose(seq.K, K)  # K unchanged by undistortion
    np.testing.assert_allclose(_centroid(seq[0].image), ideal, atol=0.4)
    plain = ImageFolder(root, write_yaml(tmp_path / "p.yaml", "fx: 40\nfy: 40\ncx: 31.5\ncy: 23.5\n"))
    np.testing.assert_allclose(_centroid(plain[0].image), distorted, atol=0.4)


def test_iteration_is_lazy(tmp_path, yaml_path, monkeypatch):
    seq = ImageFolder(make_folder(tmp_path / "f"), yaml_path)
    reads = []
    real = folder_mod.read_rgb
    monkeypatch.setattr(folder_mod, "read_rgb", lambda p: reads.append(p) or real(p))
    it = iter(seq)
    assert inspect.isgenerator(it) and reads == []
    first = next(it)
    assert len(reads) == 1
    ref = weakref.ref(first.image)
    del first
    second = next(it)
    assert ref() is None  # the sequence keeps no reference to frames it has handed out
    assert len(reads) == 2 and second.name == "img2"


# ----------------------------------------------------------------------------------------------
# Video
# ----------------------------------------------------------------------------------------------


def make_video(path: Path, n: int = 12, fps: float = 15.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert writer.isOpened()
    for i in range(n):
        img = np.full((H, W, 3), 10 + 20 * i, np.uint8)
        img[:, :8] = (0, 0, 255)  # a red band on the left, in BGR
        writer.write(img)
    writer.release()
    return path


def test_video_frames_timestamps_and_seek(tmp_path, yaml_path):
    seq = VideoFile(make_video(tmp_path / "clip.avi"), yaml_path)
    assert len(seq) == 12 and seq.image_size == (W, H)
    np.testing.assert_allclose(seq.timestamps, np.arange(12) / 15.0)  # the container's rate
    frames = list(seq)
    for i, f in enumerate(frames):
        assert abs(float(f.image[:, 16:].mean()) - (10 + 20 * i)) < 3, i
        assert f.timestamp == pytest.approx(i / 15.0) and f.name == f"{i:06d}"
    assert frames[0].image[:, :4, 0].mean() > 200 and frames[0].image[:, :4, 2].mean() < 50  # RGB
    np.testing.assert_array_equal(seq[7].image, frames[7].image)  # random access
    np.testing.assert_array_equal(seq[2].image, frames[2].image)  # backwards
    np.testing.assert_array_equal(seq[-1].image, frames[11].image)
    seq.close()
    np.testing.assert_array_equal(seq[5].image, frames[5].image)  # reopens after close


def test_video_resize_and_open_sequence(tmp_path, yaml_path):
    path = make_video(tmp_path / "clip.avi", n=4)
    seq = open_sequence("video", root=path, intrinsics=yaml_path, size=(32, 24), max_frames=3)
    assert len(seq) == 3 and seq[0].image.shape == (24, 32, 3)
    np.testing.assert_allclose(seq.K, [[25, 0, 15.5], [0, 26, 11.5], [0, 0, 1]])


def test_video_errors(tmp_path, yaml_path):
    with pytest.raises(DatasetError, match=r"none\.avi: video file not found"):
        VideoFile(tmp_path / "none.avi", yaml_path)
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"RIFF" + b"\x00" * 200)
    with pytest.raises(DatasetError, match=r"bad\.avi: cannot (open video|decode the first video frame)"):
        VideoFile(bad, yaml_path)


def test_frames_found_counts_the_input_before_the_selection(tmp_path, yaml_path):
    from scslam.datasets import frames_found

    root = make_7scenes_like(tmp_path / "kitchen", n=5)
    seq = open_sequence("folder", root=root, intrinsics=yaml_path, pattern="*.color.*", start=1, stride=2)
    assert len(seq) == 2 and frames_found(seq) == 5


def test_training_folder_source_takes_data_pattern(tmp_path, yaml_path):
    from scslam.config import load_config
    from scslam.training.sources import frame_sources

    make_7scenes_like(tmp_path / "kitchen", n=4)
    base = ["train.dataset=folder", f"train.root={tmp_path}", "train.train_sequences=['kitchen']",
            f"data.intrinsics={yaml_path}", "train.width=64", "train.height=48", "runtime.threads=1"]
    with pytest.raises(DatasetError, match="data.pattern"):
        frame_sources(load_config([], base), "train")
    (src,) = frame_sources(load_config([], [*base, "data.pattern='*.color.*'"]), "train")
    assert len(src) == 4


@pytest.mark.parametrize("kind", ["grey8", "grey16", "bgr", "bgra"])
def test_read_rgb_gives_the_general_decoders_pixels(tmp_path, kind):
    """8-bit grey PNGs (KITTI's frames) are decoded as grey and replicated, at half the decoding;
    every kind of PNG reads as OpenCV's colour decoding gives it, converted to RGB."""
    from scslam.datasets.image_files import _is_grey8_png, read_rgb

    rng = np.random.default_rng(3)
    grey = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    img = {"grey8": grey, "grey16": (grey.astype(np.uint16) * 257 + 3),
           "bgr": rng.integers(0, 256, (37, 53, 3), dtype=np.uint8),
           "bgra": rng.integers(0, 256, (37, 53, 4), dtype=np.uint8)}[kind]
    path = tmp_path / f"{kind}.png"
    assert cv2.imwrite(str(path), img)
    general = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION), cv2.COLOR_BGR2RGB)
    out = read_rgb(path)
    assert out.dtype == np.uint8 and out.shape == (37, 53, 3)
    np.testing.assert_array_equal(out, general)
    assert _is_grey8_png(path.read_bytes()) == (kind == "grey8")
    if kind == "grey8":
        np.testing.assert_array_equal(out, np.dstack([grey] * 3))
        data = path.read_bytes()  # the same header saying grey with alpha (colour type 4): not the grey path
        assert not _is_grey8_png(data[:25] + b"\x04" + data[26:])
