"""Interruptions of real processes: a training run killed with SIGKILL mid-epoch resumes from its
last checkpoint to the same losses as an uninterrupted run, and ``scslam run`` stopped with
Ctrl-C (SIGINT) writes every output of the frames so far, says so and exits 130.

The child processes run the command line with one change: each training step (or each frame)
sleeps a little (the training child, after its checkpoint, a long time), so that the signal
surely lands in the middle of the work.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from scslam.cli import main
from scslam.trajectory import read_kitti_poses
from test_reliability import make_sequence, run_args  # tests/scslam/test_reliability.py

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

REPO = Path(__file__).resolve().parents[2]

#: Runs ``scslam.cli.main(argv)`` after slowing down ``attr`` of ``module``: its k-th call sleeps
#: ``delays[k]`` seconds (the last one for all later calls) first.
CHILD = """
import json, sys, time, importlib, signal
# A shell starts background jobs with SIGINT ignored (and Python then keeps it ignored): act as
# a command started from a terminal, whatever launched the tests.
signal.signal(signal.SIGINT, signal.default_int_handler)
module, attr, delays, argv = json.loads(sys.argv[1])
mod = importlib.import_module(module)
owner = mod
*path, name = attr.split(".")
for p in path:
    owner = getattr(owner, p)
slow = getattr(owner, name)
calls = []
def wrapped(*args, **kwargs):
    time.sleep(delays[min(len(calls), len(delays) - 1)])
    calls.append(1)
    return slow(*args, **kwargs)
setattr(owner, name, wrapped)
from scslam.cli import main
sys.exit(main(argv))
"""


def start_child(target: tuple[str, str], delays: list[float], argv: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, json.dumps([*target, delays, argv])], cwd=REPO, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def wait_for(condition, child: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not condition():
        if child.poll() is not None:
            out, err = child.communicate()
            pytest.fail(f"the child ended (code {child.returncode}) before the signal:\n{out}\n{err}")
        if time.monotonic() - t0 > timeout:
            child.kill()
            pytest.fail("the child did not get far enough in time")
        time.sleep(0.01)


# ----------------------------------------------------------------------------------------------
# SIGKILL during training, resume


def write_frames(folder: Path, n: int = 10) -> None:
    """Frames of a blurred texture sliding 3 pixels per frame (a camera panning), 96x64."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (64, 96 + 3 * n, 3), dtype=np.uint8), (5, 5), 1.5)
    for i in range(n):
        assert cv2.imwrite(str(folder / f"{i:03d}.png"), tex[:, 3 * i : 3 * i + 96])


def train_args(root: Path, name: str) -> list[str]:
    sets = [
        f"output.dir={root / 'runs'}", "runtime.threads=1", "runtime.seed=3", "train.dataset=folder",
        f"train.root={root}", "train.train_sequences=['frames']", f"data.intrinsics={root / 'cam.yaml'}",
        "train.width=64", "train.height=64", "train.epochs=1", "train.epoch_size=6", "train.batch_size=1",
        "train.checkpoint_every=3", "train.loss.min_valid=0", "train.tensorboard=false", f"train.name={name}",
        "train.pose_arch=posenet",  # the small pose network: checkpoints of a sixth of the size
    ]
    return ["train"] + [a for s in sets for a in ("--set", s)]


def losses(run: Path) -> list[tuple[int, list[float]]]:
    with open(run / "log.csv", newline="") as fh:
        return [(int(r["step"]), [float(r[k]) for k in ("total", "photo", "smooth", "geometry", "lr")])
                for r in csv.DictReader(fh)]


def test_training_killed_mid_epoch_resumes_to_the_same_losses(tmp_path, capsys):
    import torch

    from frontend.train import load_resume_state

    write_frames(tmp_path / "frames")
    (tmp_path / "cam.yaml").write_text("fx: 80\nfy: 80\ncx: 47.5\ncy: 31.5\n")
    runs = tmp_path / "runs"
    resume_pt = runs / "killed" / "resume.pt"
    # steps 1-3 as usual; step 4, after the mid-epoch checkpoint, waits until the process is killed
    child = start_child(("frontend.train", "compute_loss"), [0.0, 0.0, 0.0, 600.0], train_args(tmp_path, "killed"))
    try:
        assert main(train_args(tmp_path, "reference")) == 0  # meanwhile: the uninterrupted run
        capsys.readouterr()
        wait_for(resume_pt.is_file, child)  # the mid-epoch checkpoint (after step 3) is in place
    finally:
        child.send_signal(signal.SIGKILL)
        child.communicate()
    assert child.returncode == -signal.SIGKILL
    state = load_resume_state(resume_pt)  # whole: written atomically
    assert (state["epoch"], state["batch"], state["step"]) == (0, 3, 3)
    assert not (runs / "killed" / "last.pth").exists()  # the epoch never ended

    assert main(train_args(tmp_path, "killed") + ["--resume"]) == 0
    assert "trained 1 epochs (6 steps)" in capsys.readouterr().out

    resumed, reference = losses(runs / "killed"), losses(runs / "reference")
    assert [s for s, _ in resumed] == list(range(1, 7)) == [s for s, _ in reference]
    np.testing.assert_allclose([v for _, v in resumed], [v for _, v in reference], rtol=0, atol=1e-6)
    a = torch.load(runs / "killed" / "last.pth", weights_only=True)["nets"]["depth"]["state_dict"]
    b = torch.load(runs / "reference" / "last.pth", weights_only=True)["nets"]["depth"]["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


# ----------------------------------------------------------------------------------------------
# SIGINT during scslam run


def test_run_stopped_with_ctrl_c_writes_the_outputs_so_far_and_exits_130(tmp_path):
    n = 40
    root = make_sequence(tmp_path / "kitti", n=n)
    out = tmp_path / "run"
    child = start_child(("scslam.slam.frontends", "GroundTruthFrontEnd.register"), [0.1],
                        run_args(root, out, "tracker.keyframe_mode=every", "tracker.keyframe_every=2",
                                 "tsdf.enabled=true"))
    # keyframe 4 is frame 8, the first of the tracker's second window: the first window is done
    wait_for((out / "keyframes" / "kf_000004.npz").is_file, child)
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=120)
    assert child.returncode == 130, stderr
    assert "Traceback" not in stderr
    line = next(s for s in stdout.splitlines() if s.startswith("interrupted"))
    done = int(line.split()[2])
    assert line == f"interrupted after {done} of {n} frames; the outputs hold the frames tracked so far"
    assert 8 <= done < n  # the first window of the tracker at least, not all of them
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (done, 4, 4)
    assert read_kitti_poses(out / "trajectory_f2f.txt").shape == (done, 4, 4)
    assert read_kitti_poses(out / "ground_truth.txt").shape == (done, 4, 4)
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["interrupted"] is True and run["frames"] == done
    assert not (out / "keyframes").exists()  # the spilled keyframes are cleaned up
    for name in ("mesh.ply", "cloud.ply", "mesh_top_view.png", "trajectory_top_view.png", "report.md"):
        assert (out / name).stat().st_size > 0, name  # the map, plots and report of those frames
    assert line in (out / "log.txt").read_text()


# ----------------------------------------------------------------------------------------------
# Non-finite network outputs during training


def test_training_stops_at_a_non_finite_loss_and_keeps_the_last_good_checkpoint(tmp_path, capsys, monkeypatch):
    import torch

    import frontend.train
    import scslam.training.run
    from frontend.train import load_resume_state

    write_frames(tmp_path / "frames")
    (tmp_path / "cam.yaml").write_text("fx: 80\nfy: 80\ncx: 47.5\ncy: 31.5\n")
    nan_from_step = 5
    build, compute = scslam.training.run.build_networks, frontend.train.compute_loss
    calls = {"steps": 0}

    def networks_that_break(cfg):
        depth, pose = build(cfg)
        disparities = depth.disparities

        def broken(x):
            out = disparities(x)
            return [d * float("nan") for d in out] if calls["steps"] >= nan_from_step else out

        depth.disparities = broken
        return depth, pose

    def counting(*args, **kwargs):
        calls["steps"] += 1
        return compute(*args, **kwargs)

    monkeypatch.setattr(scslam.training.run, "build_networks", networks_that_break)
    monkeypatch.setattr(frontend.train, "compute_loss", counting)
    run = tmp_path / "runs" / "nan"
    assert main(train_args(tmp_path, "nan")) == 2
    err = [s for s in capsys.readouterr().err.splitlines() if "error" in s]
    assert len(err) == 1, err
    assert "training stopped at epoch 1, step 5: the loss is not finite (total=nan" in err[0]
    assert err[0].endswith(f"weights not updated; last good checkpoint: {run / 'resume.pt'}")
    state = load_resume_state(run / "resume.pt")
    assert (state["epoch"], state["batch"], state["step"]) == (0, 3, 3)  # the checkpoint after step 3
    for net in ("depth", "pose"):
        assert all(torch.isfinite(v).all() for v in state[net].values() if v.is_floating_point())
    assert [s for s, _ in losses(run)] == [1, 2, 3, 4] and not (run / "last.pth").exists()
    # the networks mended, the run resumes from that checkpoint and finishes
    monkeypatch.undo()
    assert main(train_args(tmp_path, "nan") + ["--resume"]) == 0
    assert "trained 1 epochs (6 steps)" in capsys.readouterr().out
    assert [s for s, _ in losses(run)] == list(range(1, 7))  # step 4 again, once


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    import errno

    import torch

    from frontend.errors import CheckpointError
    from frontend.train.state import save_training_state

    path = tmp_path / "resume.pt"
    save_training_state({"step": 1}, path)

    def disk_full(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"half a file")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(CheckpointError, match=r"resume\.pt: cannot write the training state \(No space left"):
        save_training_state({"step": 2}, path)
    monkeypatch.undo()
    assert torch.load(path, weights_only=True) == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["resume.pt"]


def test_resume_drops_a_log_row_cut_short_by_a_kill(tmp_path):
    from frontend.train.logs import TrainLogs as _Logs

    log = tmp_path / "log.csv"
    header = "epoch,step,total,photo,smooth,geometry,lr,sec_per_step\n"
    rows = "".join(f"1,{s},0.5,0.4,0.1,0.2,0.0001,0.25\n" for s in (1, 2, 3, 4))
    for cut in ("1,5,0.5,0.4", "1,", "1,1"):  # the row of step 5 as a kill left it
        log.write_text(header + rows + cut)
        _Logs._truncate(log, 3)
        assert log.read_text() == header + "".join(f"1,{s},0.5,0.4,0.1,0.2,0.0001,0.25\n" for s in (1, 2, 3)), cut
    log.write_text("epoch,st")  # killed while writing the header
    _Logs._truncate(log, 3)
    assert not log.exists()
