"""Seeing the run (``scslam.viz``): the observer hook, ``--record`` and ``scslam view`` recordings
that Rerun reads back (through the ``rerun rrd verify`` / ``rerun rrd print`` commands, stable
across SDK versions), the one-line error without rerun-sdk, and nothing of Rerun when off."""

from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scslam.app.run import run_slam
from scslam.app.settings import resolve_run_config
from scslam.cli import main
from scslam.config import load_config
from scslam.slam.observer import SlamObserver
from scslam.trajectory import write_kitti_poses

REPO = Path(__file__).resolve().parents[2]
SEQ, SIZE, FRAMES = "ring", (416, 128), 30

#: Entities every recording of a run holds (scslam.viz.observer).
RUN_ENTITIES = {
    "/world", "/world/camera", "/world/camera/image", "/world/keyframe", "/world/keyframes",
    "/world/trajectory/f2f/0", "/world/trajectory/optimised", "/world/trajectory/ground_truth",
    "/world/loops/accepted", "/world/loops/rejected", "/world/map", "/stats/frames_per_s",
}


def ring_poses(radius: float = 10.0, step: float = 2.5, frames: int = FRAMES) -> np.ndarray:
    """``T_world_cam`` round a circle in the x-z plane (y down), about 1.2 laps: the last frames
    revisit the first."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i, a in enumerate(np.arange(frames) * step / radius):
        fwd = np.array([-np.sin(a), 0.0, np.cos(a)])
        poses[i, :3, 0], poses[i, :3, 1], poses[i, :3, 2] = [fwd[2], 0.0, -fwd[0]], [0.0, 1.0, 0.0], fwd
        poses[i, :3, 3] = [radius * np.cos(a) - radius, 0.0, radius * np.sin(a)]
    return poses


@pytest.fixture(scope="module")
def ring_root(tmp_path_factory):
    from scslam.synth import synthesize_sequence

    root = tmp_path_factory.mktemp("synth")
    write_kitti_poses(root / "ring.txt", ring_poses())
    synthesize_sequence(root, SEQ, trajectory=str(root / "ring.txt"), size=SIZE, seed=1, moving_objects=0)
    return root


def run_args(root: Path, out: Path) -> list[str]:
    return ["-q", "run", "--config", str(REPO / "configs" / "run_synth.yaml"), "--sequence", SEQ,
            "--kitti-root", str(root), "--out", str(out), "--set", "runtime.threads=1"]


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    from scslam.viz.stream import rerun_env, rerun_executable

    return subprocess.run([rerun_executable(), *args], env=rerun_env(), capture_output=True, text=True, timeout=120,
                          check=False)


def entity_rows(rrd: Path) -> dict[str, int]:
    """Rows per entity path of a recording, from ``rerun rrd print``'s chunk summary lines."""
    out = rerun_cli("rrd", "print", str(rrd))
    assert out.returncode == 0, out.stderr[-2000:]
    rows: collections.Counter = collections.Counter()
    for line in out.stdout.splitlines():
        m = re.search(r"with (\d+) rows .* - (/\S+) - data columns", line)
        if m:
            rows[m.group(2)] += int(m.group(1))
    return dict(rows)


def verify(rrd: Path) -> None:
    out = rerun_cli("rrd", "verify", str(rrd))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]


@pytest.fixture(scope="module")
def recorded_run(ring_root, tmp_path_factory):
    """``scslam run --record`` on the ring, keeping its keyframes: ``(run folder, recording)``."""
    pytest.importorskip("rerun")
    tmp = tmp_path_factory.mktemp("viz")
    out, rrd = tmp / "run", tmp / "run.rrd"
    assert main(run_args(ring_root, out) + ["--record", str(rrd), "--set", "run.keep_keyframes=true"]) == 0
    return out, rrd


@pytest.mark.slow
def test_run_record_writes_a_recording_rerun_reads_back_with_every_frame(recorded_run):
    out, rrd = recorded_run
    assert rrd.is_file() and not rrd.with_name(rrd.name + ".part").exists()
    verify(rrd)
    rows = entity_rows(rrd)
    assert RUN_ENTITIES <= set(rows), sorted(RUN_ENTITIES - set(rows))
    assert rows["/world/camera"] == FRAMES  # one camera pose per frame
    assert rows["/world/camera/image"] == FRAMES // 2 + 1  # every 2nd frame's image (viz.image_every), the static Pinhole
    import json

    keyframes = json.loads((out / "keyframes.json").read_text())["count"]
    assert rows["/world/keyframe"] == keyframes  # one depth map per keyframe
    assert rows["/world/map"] == 1


def test_view_replays_a_finished_run_into_a_recording(recorded_run, tmp_path, capsys):
    out, _ = recorded_run
    rrd = tmp_path / "view.rrd"
    assert main(["view", str(out), "--record", str(rrd)]) == 0
    assert f"logged {FRAMES} frames" in capsys.readouterr().out
    verify(rrd)
    rows = entity_rows(rrd)
    assert rows["/world/camera"] == FRAMES
    assert rows["/world/camera/image"] == FRAMES // 2 + 1  # the images, read from the sequence again
    assert {"/world/trajectory/optimised", "/world/trajectory/ground_truth", "/world/map",
            "/world/loops/accepted"} <= set(rows)
    import json

    keyframes = json.loads((out / "keyframes.json").read_text())["count"]
    assert rows["/world/keyframe"] == keyframes  # the depth of each kept keyframe (run.keep_keyframes)
    assert "/stats/frames_per_s" not in rows  # a replay has no rate to show
    # an existing recording is not replaced without --overwrite
    assert main(["view", str(out), "--record", str(rrd)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_view_of_a_folder_that_is_no_run_is_one_line(tmp_path, capsys):
    pytest.importorskip("rerun")
    assert main(["view", str(tmp_path), "--record", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a run folder" in err


@pytest.mark.parametrize("argv", [
    ["view", "RUN", "--record", "X.rrd"],
    ["run", "--config", "CFG", "--record", "X.rrd"],
    ["train", "--viz", "--set", "train.dataset=folder"],
])
def test_without_rerun_sdk_the_flags_fail_with_one_line_naming_the_extra(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    (tmp_path / "RUN").mkdir()
    (tmp_path / "CFG").write_text("data:\n  kind: folder\n  root: .\n")
    monkeypatch.chdir(tmp_path)
    if argv[0] == "train":  # fails on the extra before any data is looked at
        argv = argv + ["--set", f"output.dir={tmp_path / 'runs'}"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert 'pip install "scslam[viz]"' in err


def test_record_needs_an_rrd_name(ring_root, tmp_path, capsys):
    assert main(run_args(ring_root, tmp_path / "run") + ["--record", str(tmp_path / "run.txt")]) == 2
    assert "expected a .rrd file name" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_run_that_fails_before_its_first_frame_leaves_no_recording(ring_root, tmp_path, capsys):
    pytest.importorskip("rerun")
    rrd = tmp_path / "run.rrd"
    args = run_args(ring_root, tmp_path / "run") + ["--record", str(rrd), "--set", "data.start=100000"]
    assert main(args) == 2
    assert "error" in capsys.readouterr().err
    assert not rrd.exists() and not rrd.with_name("run.rrd.part").exists()


class Counting(SlamObserver):
    """Records the order and the arguments of the hook's calls."""

    def __init__(self):
        self.calls: list[str] = []
        self.frames: list[tuple[int, float]] = []
        self.residuals: list = []
        self.keyframes: list[int] = []
        self.loops: list = []
        self.graphs = 0
        self.result = None
        self.map_paths = None

    def start(self, K, size, timestamps, gt):
        self.calls.append("start")
        self.size, self.gt = size, gt

    def frame(self, index, t, image, T_world_tracked, *, T_world_posenet, keyframe, residual):
        self.calls.append("frame")
        assert image.shape == (SIZE[1], SIZE[0], 3) and T_world_tracked.shape == T_world_posenet.shape == (4, 4)
        self.frames.append((index, t))
        self.residuals.append(residual)

    def keyframe(self, kf_id, index, image, depth, T_world_tracked):
        self.keyframes.append(kf_id)
        assert depth.dtype == np.float32 and depth.ndim == 2

    def loop(self, record):
        self.loops.append(record)

    def graph(self, poses):
        self.graphs += 1
        assert all(T.shape == (4, 4) for T in poses.values())

    def solved(self, result):
        self.calls.append("solved")
        self.result = result

    def map(self, mesh_path, cloud_path):
        self.calls.append("map")
        self.map_paths = (mesh_path, cloud_path)

    def close(self):
        self.calls.append("close")


@pytest.mark.slow
def test_the_observer_hears_every_frame_keyframe_loop_and_update_in_order(ring_root, tmp_path):
    cfg = resolve_run_config(load_config([REPO / "configs" / "run_synth.yaml"]), sequence=SEQ, kitti_root=ring_root)
    cfg.runtime.threads, cfg.tracker.refine = 1, "direct"
    seen = Counting()
    run = run_slam(cfg, tmp_path / "run", observer=seen)
    assert seen.calls[0] == "start" and seen.calls[-2:] == ["solved", "map"]  # run_slam's caller closes it
    assert seen.calls.count("start") == 1
    assert [i for i, _ in seen.frames] == list(range(run.frames))
    from scslam.trajectory import read_tum

    stamps, _ = read_tum(run.outputs["trajectory_f2f_tum"])
    assert np.allclose([t for _, t in seen.frames], stamps)  # the sequence's times
    assert seen.keyframes == list(range(run.keyframes))
    assert len(seen.loops) == run.loops_verified and run.loops_accepted >= 1
    assert seen.graphs == run.keyframes  # pose_graph.online: an iSAM2 update per keyframe
    assert seen.result.opt.shape == (run.frames, 4, 4)
    assert seen.gt is not None and seen.map_paths == (run.outputs["mesh"], run.outputs["cloud"])
    # every frame after the first keyframe is refined against a keyframe: its photometric cost
    refined = [r for r in seen.residuals[1:] if r is not None]
    assert len(refined) == run.frames - 1, seen.residuals
    assert all(name == "photometric_residual" and 0 <= value < 1 for name, value in refined)


@pytest.mark.slow
def test_observer_off_imports_nothing_of_rerun():
    """A Slam without an observer never imports rerun nor scslam.viz (in a fresh interpreter)."""
    code = """
import sys, numpy as np, scslam
from scslam.config import Config
from scslam.slam.frontends import GroundTruthFrontEnd
sys.path.insert(0, {tests!r})
from helpers.motion import K, W, H, path
class Front(GroundTruthFrontEnd):
    def _depth(self, index):
        return np.full((H, W), 5.0, np.float32)
cfg = Config(); cfg.loops.enabled = False; cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every = "every", 3
slam = scslam.Slam(Front(path(8), (W, H), seed=0), K, config=cfg)
for i in range(8):
    slam.track(np.random.default_rng(i).integers(0, 256, (H, W, 3), dtype=np.uint8), 0.1 * i)
assert slam.system.observer is None
result = slam.finish()
assert result.opt.shape == (8, 4, 4)
bad = sorted(m for m in sys.modules if m.split(".")[0] in ("rerun", "rerun_bindings") or m.startswith("scslam.viz"))
print("imported:", bad)
assert not bad
"""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code.format(tests=str(REPO / "tests"))], capture_output=True, text=True,
                         timeout=120, cwd=REPO, env=env, check=False)
    assert out.returncode == 0, out.stdout[-1500:] + out.stderr[-1500:]


@pytest.mark.slow
def test_train_record_logs_loss_curves_and_sample_depth(tmp_path, capsys):
    pytest.importorskip("rerun")
    rrd = tmp_path / "train.rrd"
    sets = [
        f"output.dir={tmp_path / 'runs'}", "runtime.threads=1", "train.dataset=synth", f"train.root={tmp_path / 'data'}",
        "train.train_sequences=['a']", "train.val_sequences=['a']", "synth.trajectory=straight", "synth.frames=5",
        "synth.width=64", "synth.height=64", "synth.moving_objects=0", "train.width=64", "train.height=64",
        "train.epochs=1", "train.epoch_size=2", "train.optim.batch_size=1", "train.loss.min_valid=0",
        "train.tensorboard=false", "train.name=viz", "viz.train_samples=2",
    ]
    assert main(["-q", "train", "--record", str(rrd)] + [a for s in sets for a in ("--set", s)]) == 0
    verify(rrd)
    rows = entity_rows(rrd)
    assert rows["/train/loss"] == 2 and rows["/train/photo"] == 2  # every step, the terms from log.csv
    assert rows["/samples/0/depth"] == rows["/samples/1/depth"] == 1  # after the epoch
    assert rows["/train/smooth"] == rows["/train/geometry"] == 2
    assert rows["/val/abs_rel"] == 1  # the one validation, after the epoch


def test_viz_without_a_display_says_to_record_instead(ring_root, tmp_path, monkeypatch, capsys):
    pytest.importorskip("rerun")
    from scslam.viz import stream

    monkeypatch.setattr(stream, "_listening", lambda port: False)  # no viewer running
    monkeypatch.setattr(stream.sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(run_args(ring_root, tmp_path / "run") + ["--viz"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no display" in err and "--record FILE.rrd" in err
    assert not (tmp_path / "run").exists()  # nothing was run


def test_rerun_processes_scslam_starts_get_no_usage_data_pipeline():
    from scslam.viz.stream import rerun_env

    env = rerun_env({"PATH": "/usr/bin"})
    assert env == {"PATH": "/usr/bin", "CI": "1"}
