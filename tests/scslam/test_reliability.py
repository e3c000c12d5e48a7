"""Bad input through the command line: exit code 2, one line on stderr naming the file or key,
no traceback; unreadable frames in the middle of a sequence (``data.on_bad_frame``); network
outputs that are not finite, listed in the run outputs; outputs that cannot be written.

Runs use a tiny KITTI-layout sequence (64x32 pixels, 12 frames, constant depth) and the
ground-truth front end, with loops and the map off, so each one takes a fraction of a second.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.app.run import read_frames, run_slam
from scslam.app.settings import resolve_run_config
from scslam.cli import main
from scslam.config import load_config
from scslam.datasets import ImageFolder
from scslam.errors import DatasetError, OutputError
from scslam.io import prepare_run_dir, write_text
from scslam.slam.frontends import GroundTruthFrontEnd
from scslam.trajectory import read_kitti_poses, read_tum

W, H, N = 64, 32, 12
STEP = 0.3  # metres per frame, straight ahead
DEPTH = 10.0  # metres, everywhere
P = [50.0, 0.0, 31.5, 0.0, 0.0, 50.0, 15.5, 0.0, 0.0, 0.0, 1.0, 0.0]


def _row(key: str, vals) -> str:
    return f"{key}: " + " ".join(f"{v:.6e}" for v in vals)


def make_sequence(root: Path, n: int = N, name: str = "00") -> Path:
    """A KITTI odometry layout under ``root``: ``sequences/NAME/{image_2, depth_2, calib.txt,
    times.txt}`` and ``poses/NAME.txt``; frames of seeded noise (each one different)."""
    seq = root / "sequences" / name
    for sub in ("image_2", "depth_2"):
        (seq / sub).mkdir(parents=True)
    rng = np.random.default_rng(0)
    depth = np.full((H, W), round(DEPTH * 256), np.uint16)
    for i in range(n):
        assert cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        assert cv2.imwrite(str(seq / "depth_2" / f"{i:06d}.png"), depth)
    (seq / "calib.txt").write_text("\n".join(_row(f"P{c}", P) for c in range(4)) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (root / "poses").mkdir(exist_ok=True)
    (root / "poses" / f"{name}.txt").write_text(
        "".join(f"1 0 0 0 0 1 0 0 0 0 1 {STEP * i:.6f}\n" for i in range(n))
    )
    return root


SETTINGS = [
    "run.front_end=ground_truth", f"data.width={W}", f"data.height={H}", "data.camera=2", "loops.enabled=false",
    "tsdf.enabled=false", "eval.segment_lengths=[1.0, 2.0]", "runtime.threads=1",
]


def run_args(root: Path, out: Path, *sets: str, sequence: str = "00") -> list[str]:
    args = ["run", "--kitti-root", str(root), "--sequence", sequence, "--out", str(out)]
    for s in SETTINGS + list(sets):
        args += ["--set", s]
    return args


#: A progress bar's line on stderr (tqdm), e.g. ``run:  42%|####      | 5/12 [00:01<00:01, 3.80frame/s]``.
PROGRESS = re.compile(r"^\w[\w :-]*: +(\d+%\||\d+\w* \[)")


def one_line_error(capsys, argv: list[str]) -> str:
    """Run the CLI, expect exit code 2 and exactly one line on stderr besides progress bars;
    return that line."""
    code = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and not PROGRESS.match(line)]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"scslam {argv[0]}: error: "), err
    return lines[0]


@pytest.fixture
def root(tmp_path) -> Path:
    return make_sequence(tmp_path / "kitti")


def image(root: Path, i: int) -> Path:
    return root / "sequences" / "00" / "image_2" / f"{i:06d}.png"


# ----------------------------------------------------------------------------------------------
# A good run first: the fixture sequence is sound


def test_the_tiny_sequence_runs(root, tmp_path, capsys):
    assert main(run_args(root, tmp_path / "run")) == 0
    assert f"{N} frames" in capsys.readouterr().out
    assert read_kitti_poses(tmp_path / "run" / "trajectory_opt.txt").shape == (N, 4, 4)


# ----------------------------------------------------------------------------------------------
# Sequence folders and frames


def test_missing_sequence_folder(root, tmp_path, capsys):
    line = one_line_error(capsys, run_args(root, tmp_path / "run", sequence="07"))
    assert str(root / "sequences" / "07") in line and "not found" in line
    assert not (tmp_path / "run").exists()  # nothing is created before the input is known good


def test_empty_sequence_folder(root, tmp_path, capsys):
    for p in (root / "sequences" / "00" / "image_2").iterdir():
        p.unlink()
    line = one_line_error(capsys, run_args(root, tmp_path / "run"))
    assert "image_2" in line and "no images found" in line


def test_own_footage_folder_missing_or_empty(tmp_path, capsys):
    cam = tmp_path / "cam.yaml"
    cam.write_text("fx: 50\nfy: 50\ncx: 31.5\ncy: 15.5\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    line = one_line_error(capsys, ["run", "--input", str(empty), "--intrinsics", str(cam), "--out", str(tmp_path / "r")])
    assert str(empty) in line and "no images found" in line
    line = one_line_error(capsys, ["run", "--input", str(tmp_path / "nope"), "--intrinsics", str(cam)])
    assert "nope" in line and "no such video file or image folder" in line


def _break_png(path: Path, how: str) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if how == "truncated" else data[:40] + b"\0" * (len(data) - 40))


@pytest.mark.parametrize("how", ["truncated", "corrupt"])
def test_bad_frame_in_the_middle_stops_naming_it_and_keeps_the_frames_before(root, tmp_path, capsys, how):
    _break_png(image(root, 5), how)
    out = tmp_path / "run"
    line = one_line_error(capsys, run_args(root, out))
    assert "000005.png" in line and "(frame 5 of 12)" in line and "data.on_bad_frame" in line
    assert ("truncated PNG" if how == "truncated" else "PNG") in line
    # the five frames before it were tracked, solved and written
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (5, 4, 4)
    assert read_kitti_poses(out / "ground_truth.txt").shape == (5, 4, 4)
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["frames"] == 5 and "000005.png" in run["stopped_at"] and run["skipped_frames"] == []
    assert "stopped at a frame that cannot be read" in (out / "report.md").read_text()


def test_skipped_frames_are_recorded_and_the_trajectory_has_one_row_per_good_frame(root, tmp_path, capsys):
    _break_png(image(root, 5), "truncated")
    _break_png(image(root, 8), "corrupt")
    out = tmp_path / "run"
    exact = ["run.gt_rotation_noise_deg=0", "run.gt_translation_noise=0", "run.gt_scale_drift=0"]
    assert main(run_args(root, out, "data.on_bad_frame=skip", *exact)) == 0, capsys.readouterr().err
    good = [i for i in range(N) if i not in (5, 8)]
    stamps, poses = read_tum(out / "trajectory_opt.tum")
    np.testing.assert_allclose(stamps, 0.1 * np.array(good), atol=1e-6)  # the gap shows in the times
    gt = read_kitti_poses(out / "ground_truth.txt")
    np.testing.assert_allclose(gt[:, 2, 3], STEP * np.array(good), atol=1e-6)  # rows are the good frames
    assert read_kitti_poses(out / "trajectory_f2f.txt").shape == (len(good), 4, 4)
    metrics = json.loads((out / "metrics.json").read_text())
    skipped = metrics["run"]["skipped_frames"]
    assert [s["index"] for s in skipped] == [5, 8]
    assert "000005.png: truncated PNG" in skipped[0]["reason"] and "000008.png" in skipped[1]["reason"]
    assert metrics["run"]["frames"] == len(good) and metrics["run"]["total_frames"] == N
    keyframes = json.loads((out / "keyframes.json").read_text())
    assert [s["index"] for s in keyframes["skipped_frames"]] == [5, 8]
    # without noise the ground-truth front end chains exactly across the gaps: it was handed each
    # frame's position in the sequence, not its count
    assert metrics["trajectories"]["optimised"]["ate"]["rmse"] < 1e-6
    np.testing.assert_allclose(poses[:, 2, 3], STEP * np.array(good), atol=1e-6)


def test_truncated_jpeg_is_caught_and_skippable(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i in range(4):
        img = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (5, 5), 1.0)
        assert cv2.imwrite(str(folder / f"{i:03d}.jpg"), img)
    bad = folder / "002.jpg"
    bad.write_bytes(bad.read_bytes()[:-300])  # OpenCV alone decodes this with a grey bottom
    cam = tmp_path / "cam.yaml"
    cam.write_text("fx: 50\nfy: 50\ncx: 31.5\ncy: 15.5\n")
    seq = ImageFolder(folder, cam)
    with pytest.raises(DatasetError, match=r"002\.jpg: truncated JPEG .*\(frame 2 of 4\)"):
        list(read_frames(seq, "stop"))
    skipped: list[dict] = []
    assert [i for i, _ in read_frames(seq, "skip", skipped)] == [0, 1, 3]
    assert skipped[0]["index"] == 2 and "truncated JPEG" in skipped[0]["reason"]


def test_image_of_another_size_in_the_middle(root, tmp_path, capsys):
    assert cv2.imwrite(str(image(root, 4)), np.zeros((H, W + 2, 3), np.uint8))
    line = one_line_error(capsys, run_args(root, tmp_path / "run"))
    assert "000004.png" in line and f"image is {W + 2}x{H} but the sequence's images are {W}x{H}" in line
    # skipping applies to it too
    assert main(run_args(root, tmp_path / "run2", "data.on_bad_frame=skip")) == 0
    assert read_kitti_poses(tmp_path / "run2" / "trajectory_opt.txt").shape == (N - 1, 4, 4)


# ----------------------------------------------------------------------------------------------
# Calibration, poses, intrinsics


@pytest.mark.parametrize(
    "calib, expected",
    [
        (None, "calib.txt: calibration file not found"),
        ("P0 and P1 only", "calib.txt: no 'P2:' row, needed for camera 2"),
        ("short P2", "calib.txt:3: 'P2:' row needs 12 numbers, got 11"),
        ("word in P2", "calib.txt:3: 'P2:' row holds a value that is not a number"),
        ("NaN in P2", "calib.txt:3: 'P2:' row holds NaN or Inf"),
        ("no colon", "calib.txt:2: expected 'KEY: values'"),
        ("fx 0", "calib.txt: 'P2:' row has fx or fy <= 0"),
    ],
)
def test_bad_calibration(root, tmp_path, capsys, calib, expected):
    path = root / "sequences" / "00" / "calib.txt"
    rows = [_row(f"P{c}", P) for c in range(4)]
    if calib is None:
        path.unlink()
    else:
        if calib == "P0 and P1 only":
            rows = rows[:2]
        elif calib == "short P2":
            rows[2] = _row("P2", P[:11])
        elif calib == "word in P2":
            rows[2] = rows[2].replace("5.000000e+01", "fifty", 1)
        elif calib == "NaN in P2":
            rows[2] = rows[2].replace("5.000000e+01", "nan", 1)
        elif calib == "no colon":
            rows[1] = rows[1].replace(":", "")
        elif calib == "fx 0":
            rows[2] = _row("P2", [0.0] + P[1:])
        path.write_text("\n".join(rows) + "\n")
    line = one_line_error(capsys, run_args(root, tmp_path / "run"))
    assert expected in line, line


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda r: r.replace(" 0.300000", " nan", 1), "00.txt:2: KITTI pose line holds NaN or Inf"),
        (lambda r: r.replace(" 0.600000", " inf", 1), "00.txt:3: KITTI pose line holds NaN or Inf"),
        (lambda r: r.replace("1 0 0 0 0 1 0 0 0 0 1 0.900000", "1 0 0 0 0 1 0 0 0 0 1", 1),
         "00.txt:4: expected 12 numbers per KITTI pose line, got 11"),
        (lambda r: "\n".join(r.splitlines()[:-2]) + "\n", "00.txt: 10 poses for 12 images"),
    ],
)
def test_bad_pose_file(root, tmp_path, capsys, edit, expected):
    path = root / "poses" / "00.txt"
    path.write_text(edit(path.read_text()))
    line = one_line_error(capsys, run_args(root, tmp_path / "run"))
    assert expected in line, line


def _footage(tmp_path: Path, intrinsics: str) -> tuple[Path, Path]:
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(2)
    for i in range(3):
        assert cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    cam = tmp_path / "cam.yaml"
    cam.write_text(intrinsics)
    return folder, cam


@pytest.mark.parametrize(
    "text, expected",
    [
        ("fx: 0\nfy: 50\ncx: 31.5\ncy: 15.5\n", "cam.yaml: 'fx' must be > 0, got 0"),
        ("fx: -50\nfy: 50\ncx: 31.5\ncy: 15.5\n", "cam.yaml: 'fx' must be > 0, got -50"),
        ("fx: 50\nfy: 50\ncx: 31.5\n", "cam.yaml: missing key 'cy'"),
        ("fx: 50\nfy: 50\ncx: 31.5\ncy: 15.5\nfov: 90\n", "cam.yaml: unknown key 'fov'"),
    ],
)
def test_bad_intrinsics(tmp_path, capsys, text, expected):
    folder, cam = _footage(tmp_path, text)
    line = one_line_error(capsys, ["run", "--input", str(folder), "--intrinsics", str(cam), "--out", str(tmp_path / "r")])
    assert expected in line, line
    assert not (tmp_path / "r").exists()


def test_seven_scenes_intrinsics_with_fx_not_positive(tmp_path):
    from scslam.datasets import SevenScenes

    folder = tmp_path / "seq-01"
    folder.mkdir()
    assert cv2.imwrite(str(folder / "frame-000000.color.png"), np.zeros((H, W, 3), np.uint8))
    (folder / "camera-intrinsics.txt").write_text("-585 0 320\n0 585 240\n0 0 1\n")
    with pytest.raises(DatasetError, match=r"camera-intrinsics.txt: fx and fy must be > 0"):
        SevenScenes(folder)


# ----------------------------------------------------------------------------------------------
# Config files


@pytest.mark.parametrize(
    "text, override, expected",
    [
        ("tracker:\n  windw: 8\n", None, "c.yaml: tracker.windw: unknown key"),
        ("trackers:\n  window: 8\n", None, "c.yaml: unknown section 'trackers'"),
        ("tracker:\n  window: eight\n", None, "c.yaml: tracker.window: expected int, got 'eight'"),
        ("data:\n  on_bad_frame: ignore\n", None, "c.yaml: data.on_bad_frame: expected one of stop, skip"),
        ("tsdf: [1, 2]\n", None, "c.yaml: section 'tsdf' must be a mapping"),
        ("data: {width: 64\n", None, "c.yaml"),
        ("", "data.width=wide", "--set data.width: expected int, got 'wide'"),
        ("", "data.widht=64", "--set data.widht: unknown key"),
    ],
)
@pytest.mark.parametrize("command", ["config", "run", "train"])
def test_bad_config(tmp_path, capsys, text, override, expected, command):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    argv = {"config": ["config", "show"], "run": ["run", "--sequence", "00", "--kitti-root", str(tmp_path)],
            "train": ["train"]}[command] + ["--config", str(f)]
    if override:
        argv += ["--set", override]
    line = one_line_error(capsys, argv)
    assert expected in line, line


# ----------------------------------------------------------------------------------------------
# Weights files


@pytest.fixture(scope="module")
def pose_only_weights(tmp_path_factory):
    """A small valid scslam weights file holding only a PoseExpNet pose network."""
    import torch

    from frontend.networks import build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("w") / "pose.pth", build_pose_net("posenet"))


def test_truncated_weights(root, tmp_path, capsys, pose_only_weights):
    bad = tmp_path / "cut.pth"
    data = pose_only_weights.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    line = one_line_error(capsys, ["weights", "inspect", str(bad)])
    assert f"{bad}: corrupt, truncated or not a torch weights file" in line
    line = one_line_error(capsys, run_args(root, tmp_path / "run", "run.front_end=network") + ["--weights", str(bad)])
    assert f"{bad}: corrupt, truncated or not a torch weights file" in line
    assert not (tmp_path / "run").exists()


def test_weights_of_the_wrong_architecture(root, tmp_path, capsys, pose_only_weights):
    import torch

    # a plain image classifier's state dict is no depth network
    foreign = tmp_path / "classifier.pth"
    torch.save({"fc.weight": torch.zeros(10, 4), "fc.bias": torch.zeros(10)}, foreign)
    line = one_line_error(capsys, run_args(root, tmp_path / "run", "run.front_end=network") + ["--weights", str(foreign)])
    assert f"{foreign}: not a known depth or pose network (first keys: fc.bias, fc.weight)" in line
    # a file with a pose network but no depth network
    line = one_line_error(capsys, run_args(root, tmp_path / "run", "run.front_end=network")
                          + ["--weights", str(pose_only_weights)])
    assert f"{pose_only_weights}: holds a pose network, not a depth network" in line
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------------------------
# Output folders


def test_existing_output_folder_is_refused_unless_overwrite(root, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    line = one_line_error(capsys, run_args(root, out))
    assert str(out) in line and "exists and is not empty (use --overwrite)" in line
    assert (out / "notes.txt").read_text() == "keep me" and not (out / "trajectory_opt.txt").exists()
    assert main(run_args(root, out) + ["--overwrite"]) == 0
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (N, 4, 4)


def _root_ignores_permissions(folder: Path) -> bool:
    probe = folder / ".probe"
    try:
        probe.write_text("x")
    except PermissionError:
        return False
    probe.unlink()
    return True


def test_output_folder_that_cannot_be_written(root, tmp_path, capsys):
    # a path under a file: the folder cannot be created, whoever runs the test
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    line = one_line_error(capsys, run_args(root, blocker / "run"))
    assert str(blocker / "run") in line and "cannot create output folder" in line
    # a read-only folder (root is not stopped by permissions: only that part is skipped)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if _root_ignores_permissions(ro):
            pytest.skip("running as root: a read-only folder does not stop writes (the path-under-a-file case passed)")
        line = one_line_error(capsys, run_args(root, ro / "run"))
        assert str(ro / "run") in line and "cannot create output folder" in line
        line = one_line_error(capsys, run_args(root, ro))
        assert str(ro) in line and "not writable" in line
    finally:
        ro.chmod(0o700)


def test_a_write_that_fails_midway_keeps_the_old_file_and_names_it(tmp_path, monkeypatch):
    import errno

    path = write_text(tmp_path / "metrics.json", "old")

    def full_disk(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full_disk)
    with pytest.raises(OutputError, match=r"metrics\.json: cannot write \(No space left on device\)"):
        write_text(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_prepare_run_dir_under_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputError, match="cannot create output folder"):
        prepare_run_dir(tmp_path / "f" / "run")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        prepare_run_dir(tmp_path / "f")


# ----------------------------------------------------------------------------------------------
# A full disk (a small filesystem as --out), simulated: the k-th write of a kind raises ENOSPC
# after writing part of its bytes, as a full disk does


def _no_space() -> OSError:
    import errno

    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _leftovers(out: Path) -> list[str]:
    """Temporary files and the keyframe spill: what a run must not leave."""
    return sorted(p.name for p in out.iterdir() if p.name.startswith(".") or p.name == "keyframes")


def test_a_disk_filled_by_the_keyframes_names_the_file_and_keeps_the_trajectory_so_far(tmp_path, capsys,
                                                                                      monkeypatch):
    root = make_sequence(tmp_path / "kitti", n=24)
    settings = ("tracker.keyframe_mode=every", "tracker.keyframe_every=2", "tsdf.enabled=true",
                "run.partial_every=4")
    assert main(run_args(root, tmp_path / "reference", *settings)) == 0
    reference = read_kitti_poses(tmp_path / "reference" / "trajectory_f2f.txt")
    capsys.readouterr()
    savez, calls = np.savez, []

    def full_disk(file, **arrays):  # keyframe 6 (frame 12, in the tracker's second window) fills the disk
        calls.append(file)
        if len(calls) == 7:
            Path(file).write_bytes(b"part of a keyframe")
            raise _no_space()
        return savez(file, **arrays)

    monkeypatch.setattr(np, "savez", full_disk)
    out = tmp_path / "run"
    line = one_line_error(capsys, run_args(root, out, *settings))
    assert line == (f"scslam run: error: {out / 'keyframes' / 'kf_000006.npz'}: cannot write (No space left on "
                    "device); the run stopped after 12 frames tracked: keyframes/ is removed, "
                    "trajectory_f2f.partial.txt holds the frame-to-frame poses of the first 12 frames")
    assert _leftovers(out) == []  # the spill that filled the disk is gone, no temporary file stays
    np.testing.assert_allclose(read_kitti_poses(out / "trajectory_f2f.partial.txt"), reference[:12], atol=1e-8)
    stamps, _ = read_tum(out / "trajectory_f2f.partial.tum")
    np.testing.assert_allclose(stamps, 0.1 * np.arange(12), atol=1e-6)
    assert sorted(p.name for p in out.iterdir()) == [
        "config.yaml", "trajectory_f2f.partial.tum", "trajectory_f2f.partial.txt"]


def test_a_disk_filled_by_the_map_costs_the_run_only_its_map(root, tmp_path, capsys, monkeypatch):
    import tempfile

    named = tempfile.NamedTemporaryFile

    def full_disk(*args, **kwargs):  # the mesh's parts, written beside mesh.ply while the map is fused
        part = named(*args, **kwargs)

        def write(data):
            part.file.write(bytes(memoryview(data))[:100])
            raise _no_space()

        part.write = write
        return part

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", full_disk)
    out = tmp_path / "run"
    line = one_line_error(capsys, run_args(root, out, "tracker.keyframe_mode=every", "tracker.keyframe_every=2",
                                           "tsdf.enabled=true"))
    failure = f"map: BackendError: {out / 'mesh.ply'}: cannot write (No space left on device)"
    assert line == (f"scslam run: error: {failure}; everything else is written to {out} "
                    "(report.md, metrics.json name what failed)")
    assert _leftovers(out) == []  # neither the map's parts nor the spill
    assert not (out / "mesh.ply").exists() and not (out / "cloud.ply").exists()
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (N, 4, 4)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["failures"] == [failure] and metrics["trajectories"] is not None
    assert failure in (out / "report.md").read_text() and (out / "log.txt").is_file()


# ----------------------------------------------------------------------------------------------
# Non-finite network outputs: the tracker falls back, the run outputs list the frames


class _NonFinite(GroundTruthFrontEnd):
    """Ground truth, except NaN poses for the pairs ending at ``bad_pose`` and Inf depth for the
    frames in ``bad_depth``."""

    def __init__(self, *args, bad_pose=(), bad_depth=(), **kwargs):
        super().__init__(*args, **kwargs)
        self.bad_pose, self.bad_depth = set(bad_pose), set(bad_depth)

    def pose_fn(self, tgt, ref):
        out = super().pose_fn(tgt, ref)
        for k, img in enumerate(ref):
            if self._lookup(img) in self.bad_pose:
                out[k] = np.nan
        return out

    def depth_fn(self, images):
        depth, desc = super().depth_fn(images)
        for k, img in enumerate(images):
            if self._lookup(img) in self.bad_depth:
                depth[k] = np.inf
        return depth, desc


def test_non_finite_network_outputs_are_replaced_and_listed_in_the_outputs(root, tmp_path):
    cfg = resolve_run_config(load_config([], SETTINGS + ["tracker.keyframe_mode=every", "tracker.keyframe_every=3"]),
                             sequence="00", kitti_root=root)
    gt = read_kitti_poses(root / "poses" / "00.txt")
    front = _NonFinite(gt, (W, H), root / "sequences" / "00" / "depth_2", rotation_noise_deg=0.0,
                       translation_noise=0.0, scale_drift=0.0, bad_pose=[4], bad_depth=[6])
    res = run_slam(cfg, tmp_path / "run", front_end=front)
    assert res.frames == N
    run = json.loads((tmp_path / "run" / "metrics.json").read_text())["run"]
    assert run["fallbacks"] == [[4, "pose"], [6, "depth"]]
    keyframes = json.loads((tmp_path / "run" / "keyframes.json").read_text())["keyframes"]
    assert {k["frame"]: k["fallback"] for k in keyframes} == {0: [], 3: [], 6: ["depth"], 9: []}
    assert keyframes[2]["median_depth"] == pytest.approx(DEPTH)  # the previous keyframe's depth
    assert "network outputs replaced (NaN/Inf): 2" in (tmp_path / "run" / "report.md").read_text()
    # constant velocity through the NaN pose: the straight, even motion is still exact
    opt = read_kitti_poses(tmp_path / "run" / "trajectory_f2f.txt")
    assert np.all(np.isfinite(opt))
    np.testing.assert_allclose(opt[:, 2, 3], STEP * np.arange(N), atol=1e-6)


def test_messages_with_line_breaks_are_printed_on_one_line(tmp_path, capsys):
    odd = tmp_path / "two\nlines.yaml"  # a file name may hold a line break
    line = one_line_error(capsys, ["config", "show", "--config", str(odd)])
    assert line == f"scslam config: error: {tmp_path}/two lines.yaml: config file not found"
