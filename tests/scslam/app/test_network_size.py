"""``run.network_size``: the size the networks run at, reported and warned about (issue 27 item 1),
and the run's two speed figures (frames/s overall and of the frame loop alone)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frontend.inference import aspect_change, aspect_warning
from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.checkpoints import save_checkpoint
from scslam.app.run import run_slam
from scslam.app.settings import resolve_run_config
from scslam.config import Config, load_config
from scslam.errors import ConfigError
from scslam.slam.frontends import front_end_warnings, network_front_end
from scslam.synth import synthesize_sequence

REPO = Path(__file__).resolve().parents[3]
FRAMES = (160, 128)  # 4:3-ish frames (aspect 1.25), as 7-Scenes at 160x128


@pytest.fixture(scope="module")
def trained_at_224x64(tmp_path_factory):
    """Random networks in a file that records a training size of 224x64 (aspect 3.5), as the
    shipped weights do."""
    import torch

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "w.pth"
    return save_checkpoint(path, {"depth": build_depth_net(), "pose": build_pose_net()}, {"width": 224, "height": 64})


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    synthesize_sequence(root, "s", trajectory="straight", frames=6, size=FRAMES, seed=1)
    return root


def _cfg(root, weights, **run) -> Config:
    cfg = resolve_run_config(load_config([REPO / "configs" / "run_synth.yaml"]), sequence="s", kitti_root=root)
    cfg.data.width, cfg.data.height = FRAMES
    cfg.run.front_end, cfg.run.weights = "network", str(weights)
    cfg.loops.enabled = cfg.tsdf.enabled = False
    for key, value in run.items():
        setattr(cfg.run, key, value)
    return cfg


def test_aspect_change_and_warning():
    assert aspect_change((160, 128), (160, 128)) == 0.0
    assert aspect_change((160, 128), (224, 64)) == pytest.approx(3.5 / 1.25 - 1)
    assert aspect_change((224, 64), (160, 128)) == pytest.approx(3.5 / 1.25 - 1)  # symmetric
    assert aspect_warning((416, 128), (448, 128), "run.network_size") is None  # 7.7 %: tolerated
    warning = aspect_warning((160, 128), (224, 64), "run.network_size")
    assert "224x64" in warning and "160x128" in warning and "run.network_size" in warning and "\n" not in warning


@pytest.mark.slow
def test_network_size_setting_overrides_the_training_size(root, trained_at_224x64):
    front = network_front_end(_cfg(root, trained_at_224x64), FRAMES)
    assert front.network_size == (224, 64) and front.pose.size == (224, 64)  # [] = the file's training size
    assert len(front_end_warnings(front, FRAMES)) == 1
    front = network_front_end(_cfg(root, trained_at_224x64, network_size=[160, 128]), FRAMES)
    assert front.network_size == (160, 128) and front.pose.size == (160, 128)
    assert front.depth.meta["width"] == 224  # what the file says stays known
    assert front_end_warnings(front, FRAMES) == []
    for bad in ([160], [160, 0], [160, 128, 3]):
        with pytest.raises(ConfigError, match=r"run\.network_size: expected \[\] or \[width, height\]"):
            network_front_end(_cfg(root, trained_at_224x64, network_size=bad), FRAMES)
    with pytest.raises(ConfigError, match=r"run\.network_size: .*multiples of 32"):
        network_front_end(_cfg(root, trained_at_224x64, network_size=[150, 128]), FRAMES)


@pytest.mark.slow
def test_a_run_reports_the_network_size_warns_and_gives_both_speeds(root, trained_at_224x64, tmp_path):
    res = run_slam(_cfg(root, trained_at_224x64), tmp_path / "run")
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["run"]["image_size"] == [160, 128] and metrics["run"]["network_size"] == [224, 64]
    stretched = [w for w in res.warnings if "stretched" in w]
    assert len(stretched) == 1 and stretched[0] in metrics["warnings"]
    report = (res.out_dir / "report.md").read_text()
    assert "160x128 pixels; the networks ran at 224x64" in report
    timing = metrics["timing"]
    assert res.fps == timing["frames_per_s"] and res.tracking_fps == timing["tracking_frames_per_s"]
    assert 0 < timing["tracking_s"] < timing["elapsed_s"] and res.tracking_fps > res.fps > 0
    assert f"{res.fps:.1f} frames/s overall (tracking {res.tracking_fps:.1f} frames/s" in report

    res = run_slam(_cfg(root, trained_at_224x64, network_size=[160, 128]), tmp_path / "run2")
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["run"]["network_size"] == [160, 128]
    assert not [w for w in res.warnings if "stretched" in w]
