"""metrics.json and the CLI say how many frames the input holds, beside how many were used."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scslam.cli import main

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def small_root(tmp_path_factory):
    from scslam.synth import synthesize_sequence

    root = tmp_path_factory.mktemp("synth")
    synthesize_sequence(root, "00", trajectory="straight", frames=8, size=(96, 32), seed=0)
    return root


def test_run_says_how_many_frames_it_found(small_root, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--config", str(REPO / "configs" / "run_synth.yaml"), "--kitti-root", str(small_root),
            "--sequence", "00", "--out", str(out), "--set", "data.width=96", "--set", "data.height=32",
            "--set", "data.stride=2", "--set", "tsdf.enabled=false", "--set", "loops.enabled=false"]
    assert main(args) == 0
    assert "input: 8 frames found, 4 used" in capsys.readouterr().out
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert (run["frames_found"], run["total_frames"]) == (8, 4)
