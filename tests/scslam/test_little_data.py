"""A result that rests on little or degenerate data says so, on the console and in the run's
warnings (``RunResult.warnings``, ``metrics.json``, ``report.md``): frames skipped as unreadable,
frames nearly black or flat, too few frames for a trajectory or an aligned ATE.

Runs use a tiny KITTI-layout sequence (64x32 pixels, constant depth) and the ground-truth front
end, with loops and the map off (as ``test_reliability.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.cli import main
from scslam.evaluation.odometry import MIN_ALIGNED_POSES, evaluate_odometry, format_odometry_table
from scslam.slam.data_checks import MIN_FRAMES, FrameStatistics, frame_statistics

W, H, N = 64, 32, 12
STEP = 0.3
P = [50.0, 0.0, 31.5, 0.0, 0.0, 50.0, 15.5, 0.0, 0.0, 0.0, 1.0, 0.0]
SETTINGS = [
    "run.front_end=ground_truth", f"data.width={W}", f"data.height={H}", "data.camera=2", "loops.enabled=false",
    "tsdf.enabled=false", "eval.segment_lengths=[1.0, 2.0]", "runtime.threads=1",
]


def make_sequence(root: Path, n: int = N, brightness: float = 1.0) -> Path:
    """A KITTI odometry layout of ``n`` frames of seeded noise, scaled by ``brightness``."""
    seq = root / "sequences" / "00"
    for sub in ("image_2", "depth_2"):
        (seq / sub).mkdir(parents=True)
    rng = np.random.default_rng(0)
    depth = np.full((H, W), 10 * 256, np.uint16)
    for i in range(n):
        img = np.round(rng.integers(0, 255, (H, W, 3)) * brightness).astype(np.uint8)
        assert cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), img)
        assert cv2.imwrite(str(seq / "depth_2" / f"{i:06d}.png"), depth)
    row = " ".join(f"{v:.6e}" for v in P)
    (seq / "calib.txt").write_text("".join(f"P{c}: {row}\n" for c in range(4)))
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (root / "poses").mkdir(exist_ok=True)
    (root / "poses" / "00.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {STEP * i:.6f}\n" for i in range(n)))
    return root


def run(capsys, root: Path, out: Path, *sets: str, code: int = 0) -> tuple[str, str, dict, str]:
    """``scslam run`` on ``root``, expecting exit ``code``; ``(stdout, stderr, metrics.json, report.md)``."""
    args = ["run", "--kitti-root", str(root), "--sequence", "00", "--out", str(out)]
    for s in SETTINGS + list(sets):
        args += ["--set", s]
    got = main(args)
    stdout, stderr = capsys.readouterr()
    assert got == code, stderr
    return stdout, stderr, json.loads((out / "metrics.json").read_text()), (out / "report.md").read_text()


def warned(stderr: str, metrics: dict, report: str, text: str) -> bool:
    """Whether a warning holding ``text`` is on the console, in metrics.json and in report.md."""
    console = [line for line in stderr.splitlines() if line.startswith("warning: ") and text in line]
    listed = [w for w in metrics["warnings"] if text in w]
    return len(console) == 1 and len(listed) == 1 and f"- {listed[0]}" in report


def test_a_sound_run_has_none_of_these_warnings(tmp_path, capsys):
    _, stderr, metrics, report = run(capsys, make_sequence(tmp_path / "kitti"), tmp_path / "run")
    assert metrics["warnings"] == [] and "warning:" not in stderr, stderr


def test_skipped_frames_are_warned_about_with_their_share(tmp_path, capsys):
    root = make_sequence(tmp_path / "kitti")
    broken = [1, 2, 3, 5, 7, 8, 10]
    for i in broken:
        path = root / "sequences" / "00" / "image_2" / f"{i:06d}.png"
        path.write_bytes(path.read_bytes()[:40])
    stdout, stderr, metrics, report = run(capsys, root, tmp_path / "run", "data.on_bad_frame=skip")
    assert f"{N - len(broken)} frames" in stdout
    assert warned(stderr, metrics, report, f"{len(broken)} of {N} frames (58%) were skipped as unreadable"), stderr


@pytest.mark.parametrize("brightness", [0.0, 0.03])
def test_black_or_very_dark_frames_are_warned_about(tmp_path, capsys, brightness):
    root = make_sequence(tmp_path / "kitti", brightness=brightness)
    # all-black frames are all alike: the estimate stands still and cannot be aligned (exit 2,
    # the evaluation named as failed); the warning says why
    _, stderr, metrics, report = run(capsys, root, tmp_path / "run", code=2 if brightness == 0 else 0)
    assert warned(stderr, metrics, report, f"{N} of {N} frames are nearly black or featureless"), stderr


def test_a_two_frame_run_reports_no_ate_of_zero(tmp_path, capsys):
    stdout, stderr, metrics, report = run(capsys, make_sequence(tmp_path / "kitti"), tmp_path / "run",
                                          "data.max_frames=2")
    assert warned(stderr, metrics, report, "only 2 frames tracked: too few for a meaningful trajectory or ATE")
    ate_rows = [line for line in stdout.splitlines() if line.startswith("ATE rmse")]
    assert len(ate_rows) == 1 and "0.0000" not in ate_rows[0] and "n/a (2 poses)" in ate_rows[0], stdout
    assert "ATE rmse" in report and "n/a (2 poses)" in report
    opt = metrics["trajectories"]["optimised"]
    assert any("not meaningful" in w for w in opt["warnings"])


def test_aligned_ate_needs_enough_poses():
    assert MIN_FRAMES == MIN_ALIGNED_POSES  # the run's warning and the evaluation's agree
    rng = np.random.default_rng(3)

    def path(n: int) -> tuple[np.ndarray, np.ndarray]:
        gt = np.tile(np.eye(4), (n, 1, 1))
        gt[:, :3, 3] = np.cumsum(rng.normal(size=(n, 3)), axis=0)
        est = gt.copy()
        est[:, :3, 3] += rng.normal(scale=0.1, size=(n, 3))
        return gt, est

    few = evaluate_odometry(*path(2), align="7dof", name="opt")
    assert few.ate.rmse < 1e-9  # the fit absorbs the error: the figure means nothing
    assert not few.meaningful and len(few.warnings) == 1 and "not meaningful" in few.warnings[0]
    assert "opt: ATE and RPE of 2 poses after a 7dof alignment" in few.warnings[0]
    rows = {line[:22].strip(): line[22:].strip() for line in format_odometry_table(few).splitlines()[1:]}
    assert rows["ATE rmse [m]"] == rows["ATE max [m]"] == rows["RPE trans rmse [m]"] == "n/a (2 poses)"
    enough = evaluate_odometry(*path(MIN_ALIGNED_POSES), align="7dof")
    assert enough.meaningful and enough.warnings == () and enough.ate.rmse > 1e-3
    assert "n/a (" not in format_odometry_table(enough)
    unaligned = evaluate_odometry(*path(2), align="none")
    assert unaligned.meaningful and unaligned.warnings == ()


def test_frame_statistics_flag_black_dark_and_flat_frames_only():
    rng = np.random.default_rng(0)
    normal = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    b, c = frame_statistics(normal)
    assert b == pytest.approx(normal.mean() / 255, abs=0.01) and c > 0.1
    stats = FrameStatistics()
    for img in (normal, np.zeros_like(normal), (normal * 0.03).astype(np.uint8), np.full_like(normal, 128)):
        stats.add(img)
    assert stats.degenerate().tolist() == [False, True, True, True]
    assert stats.warning(1) is None  # the normal frame alone
    assert stats.warning().startswith("3 of 4 frames are nearly black or featureless")
    stats = FrameStatistics()
    for img in [normal] * 4 + [np.zeros_like(normal)]:  # one frame in five: under a quarter
        stats.add(img)
    assert stats.warning() is None
