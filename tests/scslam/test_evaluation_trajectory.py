"""ATE / RPE (evo), snippet ATE, file-level odometry evaluation, its JSON, plots and table."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from scslam.errors import EvaluationError, OutputError
from scslam.evaluation import (
    absolute_trajectory_error,
    evaluate_odometry,
    evaluate_odometry_files,
    format_odometry_table,
    plot_trajectories_top_view,
    read_trajectory_pair,
    relative_pose_error,
    snippet_ate,
    window_scale_factors,
    write_odometry_report,
)
from scslam.trajectory import read_kitti_poses, write_kitti_poses

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def kitti_gt(shared_data):
    """``kitti_gt(seq)``: the KITTI ground-truth poses of sequence ``seq`` from the shared data."""

    def read(seq: str) -> np.ndarray:
        return read_kitti_poses(shared_data / "kitti_gt_poses" / f"{seq}.txt")

    return read


def rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def chain(gt: np.ndarray, local: np.ndarray) -> np.ndarray:
    """gt's relative motions each followed by the fixed local motion ``local`` (4x4)."""
    rel = np.linalg.inv(gt[:-1]) @ gt[1:] @ local
    out = [gt[0].copy()]
    for r in rel:
        out.append(out[-1] @ r)
    return np.stack(out)


def drifted(gt: np.ndarray, seed: int, rot_sigma=2e-3, trans_sigma=0.02) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    out = [gt[0].copy()]
    for r, w, t in zip(rel, rng.normal(0, rot_sigma, (len(rel), 3)), rng.normal(0, trans_sigma, (len(rel), 3))):
        n = np.eye(4)
        n[:3, :3] = rot(0, w[0]) @ rot(1, w[1]) @ rot(2, w[2])
        n[:3, 3] = t
        out.append(out[-1] @ r @ n)
    return np.stack(out)


def similarity(poses: np.ndarray, scale: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = poses.copy()
    out[:, :3, :3] = R @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ R.T + t
    return out


# --- ATE against the evo_ape command line -----------------------------------------------------


def evo_ape_stats(tmp_path: Path, fmt: str, gt: Path, est: Path, flags: list[str]) -> dict:
    exe = Path(sys.executable).parent / "evo_ape"
    if not exe.exists():
        found = shutil.which("evo_ape")
        if found is None:
            msg = "evo_ape command not installed"
            if os.environ.get("CI") == "true":
                pytest.fail(msg)
            pytest.skip(msg)
        exe = Path(found)
    out = tmp_path / f"ape_{fmt}_{'_'.join(f.strip('-') for f in flags) or 'none'}.zip"
    proc = subprocess.run(
        [str(exe), fmt, str(gt), str(est), *flags, "--save_results", str(out), "--no_warnings"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(out) as z:
        return json.loads(z.read("stats.json"))


@pytest.fixture(scope="module")
def kitti_files(kitti_gt, tmp_path_factory):
    d = tmp_path_factory.mktemp("kitti09")
    gt = kitti_gt("09")
    est = similarity(drifted(gt, 11), 0.6, rot(1, 0.3), np.array([5.0, -2.0, 30.0]))
    write_kitti_poses(d / "gt.txt", gt)
    write_kitti_poses(d / "est.txt", est)
    return d / "gt.txt", d / "est.txt"


@pytest.mark.parametrize("align,flags", [("7dof", ["-as"]), ("6dof", ["-a"])])
def test_ate_equals_evo_ape_kitti(tmp_path, kitti_files, align, flags):
    gt_path, est_path = kitti_files
    ref = evo_ape_stats(tmp_path, "kitti", gt_path, est_path, flags)
    ate = absolute_trajectory_error(read_kitti_poses(gt_path), read_kitti_poses(est_path), align)
    assert ate.alignment == align and ate.unit == "m" and ate.count == 1591
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert getattr(ate, key) == pytest.approx(ref[key], rel=1e-9), key


def test_ate_equals_evo_ape_tum(shared_data, tmp_path):
    root = shared_data / "trajectories"
    gt_path, est_path = root / "freiburg1_xyz-groundtruth.txt", root / "freiburg1_xyz-rgbdslam.txt"
    ref = evo_ape_stats(tmp_path, "tum", gt_path, est_path, ["-as"])
    report = evaluate_odometry_files(gt_path, est_path, fmt="tum", align="7dof")
    assert report.ate.rmse == pytest.approx(ref["rmse"], rel=1e-9)
    assert report.ate.max == pytest.approx(ref["max"], rel=1e-9)
    assert report.num_poses == len(report.timestamps) > 700
    assert report.kitti.num_segments == 0  # an 8 m handheld path: no 100 m segment
    assert report.sources["format"] == "tum"


def test_ate_removes_the_matching_transform(kitti_gt):
    gt = kitti_gt("09")[:400]
    est = similarity(gt, 3.0, rot(2, 1.0), np.array([1.0, 2.0, 3.0]))
    assert absolute_trajectory_error(gt, est, "7dof").rmse < 1e-8
    assert absolute_trajectory_error(gt, est, "6dof").rmse > 1.0
    rigid = similarity(gt, 1.0, rot(2, 1.0), np.array([1.0, 2.0, 3.0]))
    assert absolute_trajectory_error(gt, rigid, "6dof").rmse < 1e-8
    scaled = gt.copy()
    scaled[:, :3, 3] *= 0.1
    assert absolute_trajectory_error(gt, scaled, "scale").rmse < 1e-9
    none = absolute_trajectory_error(gt, scaled, "none")
    np.testing.assert_allclose(none.max, np.max(np.linalg.norm(0.9 * gt[:, :3, 3], axis=1)), rtol=1e-12)


def test_ate_of_a_straight_drive_falls_back_to_own_alignment():
    n = 30
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n, dtype=float)
    est = gt.copy()
    est[:, 2, 3] *= 0.5
    assert absolute_trajectory_error(gt, est, "7dof").rmse < 1e-9


# --- RPE --------------------------------------------------------------------------------------


def test_rpe_of_identical_trajectories_is_zero(kitti_gt):
    gt = kitti_gt("09")[:300]
    rpe = relative_pose_error(gt, gt.copy(), align="none")
    assert rpe.translation.rmse < 1e-9 and rpe.rotation.rmse < 1e-5
    assert rpe.translation.count == 299


def test_rpe_recovers_a_constant_per_frame_error(kitti_gt):
    gt = kitti_gt("09")[:300]
    local = np.eye(4)
    local[:3, :3] = rot(1, math.radians(0.2))
    local[:3, 3] = [0.03, 0.0, 0.04]  # 5 cm
    est = chain(gt, local)
    rpe = relative_pose_error(gt, est, delta=1, align="none")
    # Each frame-to-frame error pose is exactly `local`.
    assert rpe.translation.rmse == pytest.approx(0.05, rel=1e-6)
    assert rpe.translation.std == pytest.approx(0.0, abs=1e-7)
    assert rpe.rotation.rmse == pytest.approx(0.2, rel=1e-6)
    assert rpe.rotation.unit == "deg" and rpe.delta == 1 and rpe.delta_unit == "frames"
    # A rigid change of world frame leaves the RPE unchanged.
    moved = similarity(est, 1.0, rot(0, 0.7), np.array([10.0, 0.0, -4.0]))
    assert relative_pose_error(gt, moved, align="none").translation.rmse == pytest.approx(0.05, rel=1e-6)
    # Longer pairs accumulate more error.
    assert relative_pose_error(gt, est, delta=10, align="none").translation.mean > 0.4
    assert relative_pose_error(gt, est, delta=20.0, delta_unit="m", align="none").translation.count > 0


def test_rpe_input_errors(kitti_gt):
    gt = kitti_gt("09")[:20]
    with pytest.raises(EvaluationError, match="delta unit"):
        relative_pose_error(gt, gt, delta_unit="s")
    with pytest.raises(EvaluationError, match="no pose pairs"):
        relative_pose_error(gt, gt, delta=50)


# --- snippet ATE ------------------------------------------------------------------------------


def reference_snippet_errors(gt: np.ndarray, est: np.ndarray, k: int = 5):
    """SfMLearner's test_pose loop: gt compensated by the first pose, prediction chained from
    frame-to-frame motions as PoseNet outputs would be, per-snippet scale, mean angle error."""
    ates, res = [], []
    for s in range(len(gt) - k + 1):
        poses = gt[s : s + k, :3, :].copy()
        first = poses[0].copy()
        poses[:, :, -1] -= first[:, -1]
        gt_snip = np.linalg.inv(first[:, :3]) @ poses
        pose, pred = np.eye(4), [np.eye(4)[:3]]
        for i in range(s, s + k - 1):
            T_next_cur = np.linalg.inv(est[i + 1]) @ est[i]  # what the pose network predicts
            pose = pose @ np.linalg.inv(T_next_cur)
            pred.append(pose[:3])
        pred = np.stack(pred)
        scale = np.sum(gt_snip[:, :, -1] * pred[:, :, -1]) / np.sum(pred[:, :, -1] ** 2)
        ates.append(np.linalg.norm((gt_snip[:, :, -1] - scale * pred[:, :, -1]).reshape(-1)) / k)
        angle = 0.0
        for g, p in zip(gt_snip, pred):
            R = g[:, :3] @ np.linalg.inv(p[:, :3])
            sin = np.linalg.norm([R[0, 1] - R[1, 0], R[1, 2] - R[2, 1], R[0, 2] - R[2, 0]])
            angle += np.arctan2(sin, np.trace(R) - 1)
        res.append(angle / k)
    return np.array(ates), np.array(res)


def test_snippet_ate_matches_the_sfmlearner_loop(kitti_gt):
    gt = kitti_gt("09")[:300]
    est = drifted(gt, 12, rot_sigma=5e-3, trans_sigma=0.05)
    res = snippet_ate(gt, est)
    ates, res_ref = reference_snippet_errors(gt, est)
    assert res.num_snippets == 296 and res.snippet_length == 5
    assert res.ate_mean == pytest.approx(ates.mean(), rel=1e-9)
    assert res.ate_std == pytest.approx(ates.std(), rel=1e-9)
    assert res.re_mean == pytest.approx(res_ref.mean(), rel=1e-9)
    assert res.re_std == pytest.approx(res_ref.std(), rel=1e-9)
    assert res.ate_mean > 1e-3


def test_snippet_ate_is_zero_for_a_scaled_ground_truth(kitti_gt):
    gt = kitti_gt("09")[:300]
    est = similarity(gt, 0.03, rot(0, 0.4), np.array([3.0, 1.0, -2.0]))
    res = snippet_ate(gt, est)
    assert res.ate_mean < 1e-12 and res.re_mean < 1e-7
    with pytest.raises(EvaluationError, match="at least 5 poses"):
        snippet_ate(gt[:4], est[:4])


def scale_drifted(gt: np.ndarray, rate: float) -> np.ndarray:
    """gt's relative motions with translations scaled by ``exp(rate * frame)`` (growing scale drift)."""
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    out = [gt[0].copy()]
    for i, r in enumerate(rel):
        r = r.copy()
        r[:3, 3] *= math.exp(rate * i)
        out.append(out[-1] @ r)
    return np.stack(out)


def test_window_scales_of_a_similarity_are_constant(kitti_gt):
    gt = kitti_gt("09")[:1000]
    est = similarity(gt, 0.03, rot(1, 0.7), np.array([2.0, -1.0, 4.0]))
    res = window_scale_factors(gt, est, window=100)
    assert len(res.scales) == 10 and list(res.starts[:3]) == [0, 100, 200]
    np.testing.assert_allclose(res.scales, 1 / 0.03, rtol=1e-9)
    assert res.spread < 1e-9 and res.ratio == pytest.approx(1.0)
    assert res.to_dict()["num_windows"] == 10


def test_window_scales_follow_scale_drift(kitti_gt):
    gt = kitti_gt("09")[:1000]
    rate = math.log(2.0) / 1000  # the estimate's scale doubles along the drive
    res = window_scale_factors(gt, scale_drifted(gt, rate), window=100)
    # est -> gt scale of the window starting at frame s is ~ exp(-rate * (s + 50))
    expected = np.exp(-rate * (res.starts + 49.5))
    np.testing.assert_allclose(res.scales, expected, rtol=0.02)
    assert res.ratio == pytest.approx(math.exp(rate * 900), rel=0.03)
    assert res.spread > 0.15


def test_window_scales_skip_standing_still_and_check_input(kitti_gt):
    gt = kitti_gt("09")[:300].copy()
    gt[100:200] = gt[100]  # stands still for a window
    res = window_scale_factors(gt, gt.copy(), window=100)
    assert list(res.starts) == [0, 200]
    with pytest.raises(EvaluationError, match="at least 100 poses"):
        window_scale_factors(gt[:50], gt[:50], window=100)
    with pytest.raises(EvaluationError, match="scale window"):
        window_scale_factors(gt, gt, window=1)


# --- files, reports, plots, table -------------------------------------------------------------


def test_evaluate_odometry_files_kitti(kitti_files):
    gt_path, est_path = kitti_files
    report = evaluate_odometry_files(gt_path, est_path, fmt="kitti", align="7dof")
    assert report.name == "est" and report.num_poses == 1591
    assert report.alignment.mode == "7dof"
    assert report.alignment.scale == pytest.approx(1 / 0.6, rel=0.05)
    assert report.kitti.num_segments == 958 and report.kitti.t_err > 0
    assert report.path_length == pytest.approx(1705.05, abs=0.1)
    d = report.to_dict()
    assert d["alignment"]["mode"] == "7dof" and d["ate"]["alignment"] == "7dof"
    assert d["sources"] == {"ground_truth": str(gt_path), "estimate": str(est_path), "format": "kitti"}
    json.dumps(d, allow_nan=False)
    # The aligned poses in the report are what the KITTI metric scored.
    direct = evaluate_odometry(read_kitti_poses(gt_path), read_kitti_poses(est_path), align="7dof")
    assert direct.kitti.t_err == pytest.approx(report.kitti.t_err, rel=1e-12)
    # 'scale' (about the origin) and '7dof' fit different scales, hence different t_err.
    scaled = evaluate_odometry_files(gt_path, est_path, align="scale")
    assert scaled.alignment.mode == "scale" and scaled.kitti.t_err != pytest.approx(report.kitti.t_err)


def test_file_errors_name_the_files(shared_data, tmp_path, kitti_files):
    gt_path, _ = kitti_files
    short = tmp_path / "short.txt"
    write_kitti_poses(short, read_kitti_poses(gt_path)[:100])
    with pytest.raises(EvaluationError, match=r"short\.txt: holds 100 poses but .*gt\.txt holds 1591"):
        evaluate_odometry_files(gt_path, short)
    with pytest.raises(EvaluationError, match="trajectory format 'euroc'"):
        read_trajectory_pair(gt_path, short, fmt="euroc")
    tum = shared_data / "trajectories" / "freiburg1_xyz-groundtruth.txt"
    shifted = tmp_path / "shifted.txt"
    shifted.write_text("".join(
        f"{float(line.split()[0]) + 1e4:.6f} {' '.join(line.split()[1:])}\n"
        for line in tum.read_text().splitlines() if line and not line.startswith("#")
    ))
    with pytest.raises(EvaluationError, match=r"shifted\.txt: no timestamp within 0.01 s"):
        evaluate_odometry_files(tum, shifted, fmt="tum")


def test_write_odometry_report(tmp_path, kitti_files):
    gt_path, est_path = kitti_files
    report = evaluate_odometry_files(gt_path, est_path)
    paths = write_odometry_report(tmp_path, report)
    assert set(paths) == {"metrics", "trajectory_plot", "segment_errors_plot"}
    assert paths["metrics"] == tmp_path / "metrics.json"
    metrics = json.loads(paths["metrics"].read_text())
    assert metrics["alignment"]["mode"] == "7dof"
    assert metrics["kitti"]["t_err_percent"] == pytest.approx(report.kitti.t_err)
    assert len(metrics["kitti"]["per_length"]) == 8
    for key in ("trajectory_plot", "segment_errors_plot"):
        assert paths[key].read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "metrics.json", "segment_errors.png", "trajectory_top_view.png",
    ]  # no temporary files left behind

    # Several estimates against one ground truth: one JSON, both drawn in the same plots.
    other = evaluate_odometry(report.gt_poses, report.gt_poses, align="none", name="perfect")
    paths = write_odometry_report(tmp_path, {"f2f": report, "perfect": other}, prefix="cmp_")
    metrics = json.loads(paths["metrics"].read_text())
    assert set(metrics) == {"f2f", "perfect"} and metrics["perfect"]["ate"]["rmse"] < 1e-9
    assert paths["trajectory_plot"].name == "cmp_trajectory_top_view.png"

    with pytest.raises(OutputError):
        write_odometry_report(tmp_path / "missing", report)


def test_short_sequences_report_without_kitti_segments(kitti_gt, tmp_path):
    gt = kitti_gt("09")[:40]
    report = evaluate_odometry(gt, drifted(gt, 13), align="7dof", name="short")
    assert report.kitti.num_segments == 0
    d = report.to_dict()
    assert d["kitti"]["t_err_percent"] is None
    json.dumps(d, allow_nan=False)
    paths = write_odometry_report(tmp_path, report)
    assert paths["segment_errors_plot"].read_bytes()[:8] == PNG_MAGIC
    table = format_odometry_table(report)
    assert "KITTI t_err [%]" in table and "n/a" in table


def test_format_odometry_table(kitti_files):
    gt_path, est_path = kitti_files
    report = evaluate_odometry_files(gt_path, est_path)
    table = format_odometry_table(report)
    lines = table.splitlines()
    assert lines[0].split() == ["est"]
    row = {line[:24].strip(): line[24:].strip() for line in lines[1:]}
    assert row["alignment"] == "7dof"
    assert row["KITTI t_err [%]"] == f"{report.kitti.t_err:.4f}"
    assert row["ATE rmse [m]"] == f"{report.ate.rmse:.4f}"
    assert row["KITTI segments"] == "958"
    two = format_odometry_table({"a": report, "b": report})
    assert two.splitlines()[0].split() == ["a", "b"]


def test_top_view_plot_of_several_estimates(kitti_gt, tmp_path):
    gt = kitti_gt("09")[:200]
    path = plot_trajectories_top_view(tmp_path / "top.png", gt, {"a": gt, "b": drifted(gt, 14)})
    assert path.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(EvaluationError, match="plot plane"):
        plot_trajectories_top_view(tmp_path / "bad.png", gt, {}, plane=(0, 0))


# ----------------------------------------------------------------------------------------------
# TUM association: too few poses associated is warned; the format follows the extension


def _tum_pair(tmp_path: Path, est_name: str = "est.tum") -> tuple[Path, Path]:
    """A 25 Hz ground truth and a 10 fps estimate of the same 5 s: every other estimated stamp
    falls 0.02 s from the nearest ground-truth stamp, so half the poses associate."""
    from scslam.trajectory import write_tum

    def path_at(t: np.ndarray) -> np.ndarray:
        poses = np.tile(np.eye(4), (len(t), 1, 1))
        poses[:, 0, 3], poses[:, 2, 3] = np.sin(t), t
        return poses

    t_gt, t_est = np.arange(126) * 0.04, np.arange(51) * 0.1
    gt_path, est_path = tmp_path / "groundtruth.txt", tmp_path / est_name
    write_tum(gt_path, t_gt, path_at(t_gt))
    write_tum(est_path, t_est, path_at(t_est))
    return gt_path, est_path


def test_tum_with_few_poses_associated_warns(tmp_path):
    gt_path, est_path = _tum_pair(tmp_path)
    report = evaluate_odometry_files(gt_path, est_path, fmt="tum")
    assert report.associated == {"poses": 26, "estimate_poses": 51, "ground_truth_poses": 126,
                                 "fraction": pytest.approx(26 / 51)}
    assert len(report.warnings) == 1 and "only 26 of 51 estimated poses (51%)" in report.warnings[0]
    assert "data.timestamps" in report.warnings[0] and "\n" not in report.warnings[0]
    metrics = report.to_dict()
    assert metrics["associated"]["poses"] == 26 and metrics["warnings"] == list(report.warnings)
    full = evaluate_odometry_files(gt_path, gt_path, fmt="tum")
    assert full.warnings == () and full.to_dict()["warnings"] == [] and full.associated["fraction"] == 1.0
    assert "associated" not in evaluate_odometry(full.gt_poses, full.gt_poses).to_dict()


def test_format_follows_the_estimate_file(tmp_path):
    from scslam.evaluation import trajectory_format_of

    gt_path, est_path = _tum_pair(tmp_path)
    assert trajectory_format_of(est_path) == "tum"
    assert trajectory_format_of(gt_path) == "tum"  # .txt: told from its 8 columns
    kitti = write_kitti_poses(tmp_path / "poses.txt", np.tile(np.eye(4), (3, 1, 1)))
    assert trajectory_format_of(kitti) == "kitti"
    assert evaluate_odometry_files(gt_path, est_path, fmt=None).sources["format"] == "tum"


def test_cli_eval_odom_warns_on_stderr_and_picks_the_format(tmp_path, capsys):
    from scslam.cli import main

    gt_path, est_path = _tum_pair(tmp_path)
    out = tmp_path / "out"
    assert main(["eval-odom", "--gt", str(gt_path), "--est", str(est_path), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "format: tum" in captured.out and "26 of 51 estimated poses" in captured.out
    assert captured.err.startswith("warning: only 26 of 51 estimated poses")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["associated"]["poses"] == 26 and len(metrics["warnings"]) == 1
    assert metrics["sources"]["format"] == "tum"
    # --format still overrides: a TUM file read as KITTI is refused, naming the file
    assert main(["eval-odom", "--gt", str(gt_path), "--est", str(est_path), "--format", "kitti"]) == 2
    assert "expected 12 numbers per KITTI pose line" in capsys.readouterr().err
