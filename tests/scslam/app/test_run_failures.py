"""A failure in a run's scoring or report costs the run only that part: everything else is
written, metrics.json and report.md name what failed, and ``scslam run`` exits 2 with one line.
Also the real 7-Scenes frames end to end (their KinectFusion rotations once ended the run in a
traceback before the report)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scslam.app.run import run_slam
from scslam.config import Config

REPO = Path(__file__).resolve().parents[3]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"
WRITTEN = ["trajectory_f2f.txt", "trajectory_opt.txt", "ground_truth.txt", "keyframes.json", "loops.json",
           "mesh.ply", "metrics.json", "report.md", "trajectory_top_view.png"]


def sevenscenes_config(shared_data: Path, frames: int = 40) -> Config:
    cfg = Config()
    cfg.data.kind, cfg.data.root = "7scenes", str(shared_data / "7scenes_redkitchen")
    cfg.data.width, cfg.data.height, cfg.data.max_frames = 160, 120, frames
    cfg.loops.enabled = False
    return cfg


@pytest.mark.slow
def test_real_sevenscenes_run_writes_its_report(shared_data, tmp_path):
    res = run_slam(sevenscenes_config(shared_data), tmp_path / "run", weights=SHIPPED)
    assert res.frames == 40 and res.failures == []
    for name in WRITTEN + ["segment_errors.png"]:
        assert (res.out_dir / name).stat().st_size > 0, name
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["failures"] == [] and metrics["trajectories"]["optimised"]["ate"]["rmse"] < 1.0
    assert "## Failed" not in (res.out_dir / "report.md").read_text()


def _broken_evaluation(*args, **kwargs):
    raise RuntimeError("matrix is not a valid SO(3) group element")


@pytest.mark.slow
def test_a_failed_evaluation_costs_the_run_only_its_scores(shared_data, tmp_path, monkeypatch):
    import scslam.report

    monkeypatch.setattr(scslam.report, "evaluate_run", _broken_evaluation)
    res = run_slam(sevenscenes_config(shared_data, 20), tmp_path / "run", weights=SHIPPED)
    assert res.failures == ["evaluation: RuntimeError: matrix is not a valid SO(3) group element"]
    for name in WRITTEN:
        assert (res.out_dir / name).stat().st_size > 0, name
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["failures"] == res.failures and metrics["trajectories"] is None
    report = (res.out_dir / "report.md").read_text()
    assert "## Failed" in report and "evaluation: RuntimeError" in report


@pytest.mark.slow
def test_a_failed_plot_is_named_and_the_rest_is_written(shared_data, tmp_path, monkeypatch):
    import scslam.report

    def broken_plot(*args, **kwargs):
        raise ValueError("no room left for the legend")

    monkeypatch.setattr(scslam.report, "plot_segment_errors", broken_plot)
    res = run_slam(sevenscenes_config(shared_data, 20), tmp_path / "run", weights=SHIPPED)
    assert res.failures == ["plot segment_errors.png: ValueError: no room left for the legend"]
    assert not (res.out_dir / "segment_errors.png").exists()
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["trajectories"]["optimised"]["ate"]["rmse"] > 0  # the scores survived
    assert "segment_errors.png: ValueError" in (res.out_dir / "report.md").read_text()


def test_cli_exits_2_with_one_line_when_the_evaluation_fails(shared_data, tmp_path, monkeypatch, capsys):
    import scslam.report
    from scslam.cli import main

    monkeypatch.setattr(scslam.report, "evaluate_run", _broken_evaluation)
    out = tmp_path / "cli"
    code = main(["run", "--weights", str(SHIPPED), "--out", str(out), "--set", "data.kind=7scenes",
                 "--set", f"data.root={shared_data / '7scenes_redkitchen'}", "--set", "data.max_frames=15",
                 "--set", "data.width=160", "--set", "data.height=120", "--set", "loops.enabled=false"])
    assert code == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and err[0].startswith("scslam run: error: evaluation: RuntimeError")
    assert str(out) in err[0]
    assert (out / "report.md").is_file() and (out / "trajectory_opt.txt").is_file()
    assert err[0] in (out / "log.txt").read_text()
