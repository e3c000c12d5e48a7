"""``scslam compare`` (:mod:`scslam.compare`): runs against a ground truth, or with each other."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers.motion import path

from scslam.cli import main
from scslam.compare import compare_runs, short_names
from scslam.errors import EvaluationError
from scslam.trajectory import write_kitti_poses, write_tum

N = 30
GT = path(N, step=1.0, turn_deg=4.0)
STAMPS = 100.0 + np.arange(N) * 0.1


def scaled(poses: np.ndarray, s: float) -> np.ndarray:
    out = poses.copy()
    out[:, :3, 3] *= s
    return out


def drifted(poses: np.ndarray, metres_per_frame: float) -> np.ndarray:
    out = poses.copy()
    out[:, 0, 3] += metres_per_frame * np.arange(len(poses))
    return out


def fake_run(folder: Path, f2f: np.ndarray, opt: np.ndarray, gt: np.ndarray | None = None, keyframes: int = 7,
             loops: tuple[int, int] = (2, 1)) -> Path:
    """A run folder as ``scslam run`` leaves it: KITTI and TUM trajectories, metrics.json, maybe ground truth."""
    folder.mkdir(parents=True)
    write_kitti_poses(folder / "trajectory_f2f.txt", f2f)
    write_kitti_poses(folder / "trajectory_opt.txt", opt)
    write_tum(folder / "trajectory_f2f.tum", STAMPS, f2f)
    write_tum(folder / "trajectory_opt.tum", STAMPS, opt)
    if gt is not None:
        write_kitti_poses(folder / "ground_truth.txt", gt)
    metrics = {"run": {"frames": len(opt), "keyframes": keyframes}, "loops": {"accepted": loops[0], "used": loops[1]}}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


@pytest.fixture
def three_runs(tmp_path):
    """Three runs without ground truth, in network units: the second is the first at twice the
    scale, the third drifts sideways."""
    a = fake_run(tmp_path / "kitti09_loops_on_long_name", drifted(GT, 0.05), GT, keyframes=9, loops=(3, 2))
    b = fake_run(tmp_path / "kitti09_loops_off_long_name", scaled(drifted(GT, 0.05), 2), scaled(GT, 2.0),
                 keyframes=8, loops=(0, 0))
    c = fake_run(tmp_path / "kitti09_refine_long_name", drifted(GT, 0.1), drifted(GT, 0.05), keyframes=7)
    return [a, b, c]


def test_runs_without_ground_truth_are_compared_with_the_first(three_runs):
    cmp = compare_runs(three_runs)
    assert cmp.mode == "relative" and cmp.warnings == []
    a, b, c = (d.name for d in three_runs)
    assert list(cmp.reports) == [f"{n}/{k}" for n in (a, b, c) for k in ("f2f", "opt")]
    assert cmp.reports[f"{a}/opt"].ate.rmse == pytest.approx(0.0, abs=1e-9)  # the reference itself
    assert cmp.reports[f"{b}/opt"].ate.rmse == pytest.approx(0.0, abs=1e-6)  # the same path at twice the scale
    assert cmp.reports[f"{b}/opt"].alignment.scale == pytest.approx(0.5, rel=1e-6)
    assert cmp.reports[f"{c}/opt"].ate.rmse > 0.05
    assert cmp.runs[1].path_length["opt"] == pytest.approx(2 * cmp.runs[0].path_length["opt"])
    assert [(r.frames, r.keyframes, r.loops_accepted, r.loops_used) for r in cmp.runs] == [
        (N, 9, 3, 2), (N, 8, 0, 0), (N, 7, 2, 1)]
    lines = cmp.table.splitlines()
    assert "no ground truth" in lines[0] and f"{a}/opt" in lines[0]
    assert max(len(line) for line in lines[1:]) <= 100, cmp.table  # readable for three runs
    assert lines[1].split() == ["loops_on", "loops_off", "refine"] and lines[2].split() == ["f2f", "opt"] * 3
    for label in ("ATE rmse [ref]", "path length [own]", "keyframes", "loops used"):
        assert any(line.startswith(label) for line in lines), label
    assert all(f"  {d.name[8:-10]}: {d.name}" in lines for d in three_runs)  # the legend of the short names


def test_ground_truth_for_all_runs(three_runs, tmp_path):
    gt_file = write_kitti_poses(tmp_path / "gt.txt", GT)
    cmp = compare_runs(three_runs, gt=gt_file, align="7dof")
    assert cmp.mode == "ground_truth" and cmp.reference == str(gt_file)
    a, b, c = (d.name for d in three_runs)
    assert cmp.reports[f"{a}/opt"].ate.rmse == pytest.approx(0.0, abs=1e-6)
    assert cmp.reports[f"{b}/opt"].ate.rmse == pytest.approx(0.0, abs=1e-6)
    assert cmp.reports[f"{c}/opt"].ate.rmse > 0.05
    assert "KITTI t_err" in cmp.table and "ATE rmse [m]" in cmp.table
    # a TUM ground truth is matched by time to the runs' .tum files
    tum = write_tum(tmp_path / "gt.tum", STAMPS[5:], GT[5:])
    cmp = compare_runs(three_runs, gt=tum)
    assert cmp.reports[f"{a}/opt"].num_poses == N - 5
    assert len(cmp.warnings) == 6 and "only 25 of 30 poses matched a ground-truth time" in cmp.warnings[0]
    assert cmp.reports[f"{c}/opt"].ate.rmse > 0.01
    short = write_kitti_poses(tmp_path / "short.txt", GT[:10])
    with pytest.raises(EvaluationError, match="short.txt: holds 10 poses but .*trajectory_f2f.txt holds 30"):
        compare_runs(three_runs, gt=short)


def test_runs_with_their_own_ground_truth_and_a_mixed_set(tmp_path):
    a = fake_run(tmp_path / "a", drifted(GT, 0.05), GT, gt=GT)
    b = fake_run(tmp_path / "b", drifted(GT, 0.1), drifted(GT, 0.02), gt=GT)
    one = compare_runs([a])
    assert list(one.reports) == ["frame_to_frame", "optimised"] and one.mode == "ground_truth"
    both = compare_runs([a, b])
    assert list(both.reports) == ["a/f2f", "a/opt", "b/f2f", "b/opt"]
    c = fake_run(tmp_path / "c", GT, GT)  # no ground truth: all three are compared with each other
    mixed = compare_runs([a, b, c])
    assert mixed.mode == "relative" and "c: no ground_truth.txt" in mixed.warnings[0].replace(str(tmp_path) + "/", "")
    with pytest.raises(EvaluationError, match="ground_truth.txt: not found .*--gt FILE"):
        compare_runs([c])
    d = fake_run(tmp_path / "d", GT[:20], GT[:20])
    with pytest.raises(EvaluationError, match="holds 20 poses but the reference .*c/trajectory_opt.txt holds 30"):
        compare_runs([c, d])


def test_short_names():
    assert short_names(["a", "b"]) == ["a", "b"]
    long = ["kitti09_loops_on_long_name", "kitti09_loops_off_long_name"]
    short = short_names(long)
    assert all(len(s) <= 12 for s in short) and len(set(short)) == 2
    clash = short_names(["x" * 20 + "1", "y" * 20 + "1"])  # the same shortened: numbered instead
    assert len(set(clash)) == 2 and all(len(n) <= 12 for n in clash)


def test_cli_writes_table_json_and_plot(three_runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", *map(str, three_runs), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "no ground truth" in printed and "comparison.md" in printed
    data = json.loads((out / "comparison.json").read_text())
    assert data["mode"] == "relative" and len(data["runs"]) == 3 and len(data["trajectories"]) == 6
    md = (out / "comparison.md").read_text()
    assert "| ATE rmse [ref] |" in md and "comparison_top_view.png" in md
    assert (out / "comparison_top_view.png").stat().st_size > 1000
    assert main(["compare", *map(str, three_runs), "--out", str(out)]) == 2  # not over an earlier comparison
    assert "not empty" in capsys.readouterr().err
    gt_file = write_kitti_poses(tmp_path / "gt.txt", GT)
    assert main(["compare", *map(str, three_runs), "--gt", str(gt_file), "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "comparison.json").read_text())["mode"] == "ground_truth"
    fake_run(tmp_path / "with_gt", GT, GT, gt=GT)
    assert main(["compare", str(tmp_path / "with_gt"), *map(str, three_runs[:1])]) == 0
    assert "warning: " in capsys.readouterr().err


def test_runs_saved_from_python_show_their_keyframes_and_loops(tmp_path):
    """Issue 37.12: SlamResult.save writes keyframes.json and loops.json, no metrics.json; the
    table took keyframes and loops from metrics.json only (n/a)."""
    a = fake_run(tmp_path / "a", drifted(GT, 0.05), GT, keyframes=9, loops=(3, 2))
    b = fake_run(tmp_path / "b", drifted(GT, 0.1), GT)
    (b / "metrics.json").unlink()
    (b / "keyframes.json").write_text(json.dumps({"count": 6, "skipped_frames": [], "keyframes": []}))
    (b / "loops.json").write_text(json.dumps({"verified": 4, "accepted": 2, "used": 1, "loops": []}))
    cmp = compare_runs([a, b])
    assert [(r.keyframes, r.loops_accepted, r.loops_used) for r in cmp.runs] == [(9, 3, 2), (6, 2, 1)]
    kf_line = next(line for line in cmp.table.splitlines() if line.startswith("keyframes"))
    assert "n/a" not in kf_line and "6" in kf_line.split()
