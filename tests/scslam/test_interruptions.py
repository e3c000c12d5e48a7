"""Interruptions of real processes: a training run killed with SIGKILL mid-epoch resumes from its
last checkpoint to the same losses as an uninterrupted run; ``scslam run`` stopped with Ctrl-C
(SIGINT), SIGTERM or SIGHUP writes every output of the frames so far, says so and exits 128 + the
signal; a second Ctrl-C while it finishes ends it promptly with its trajectories and report and
nothing half written; killed with SIGKILL, it leaves the frame-to-frame trajectory so far.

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
from test_reliability import make_sequence, run_args  # tests/scslam/test_reliability.py

from scslam.cli import main
from scslam.trajectory import read_kitti_poses, read_tum

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

REPO = Path(__file__).resolve().parents[2]

#: Runs ``scslam.cli.main(argv)`` after slowing down each ``(module, attr, delays)`` of a list:
#: the k-th call of ``attr`` of ``module`` sleeps ``delays[k]`` seconds (the last one for all later
#: calls) first.
CHILD = """
import json, sys, time, importlib, signal
# A shell starts background jobs with SIGINT ignored (and Python then keeps it ignored): act as
# a command started from a terminal, whatever launched the tests.
signal.signal(signal.SIGINT, signal.default_int_handler)
targets, argv = json.loads(sys.argv[1])
def slowed(owner, name, delays):
    slow = getattr(owner, name)
    calls = []
    def wrapped(*args, **kwargs):
        time.sleep(delays[min(len(calls), len(delays) - 1)])
        calls.append(1)
        return slow(*args, **kwargs)
    setattr(owner, name, wrapped)
for module, attr, delays in targets:
    owner = importlib.import_module(module)
    *path, name = attr.split(".")
    for p in path:
        owner = getattr(owner, p)
    slowed(owner, name, delays)
from scslam.cli import main
sys.exit(main(argv))
"""


def start_child(target: tuple[str, str], delays: list[float], argv: list[str],
                more: list[tuple[str, str, list[float]]] = ()) -> subprocess.Popen:
    """The command line ``argv`` in a child process, ``target`` (and each of ``more``) slowed down."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    targets = [[*target, delays], *[list(t) for t in more]]
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, json.dumps([targets, argv])], cwd=REPO, env=env,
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
        "train.width=64", "train.height=64", "train.epochs=1", "train.epoch_size=6", "train.optim.batch_size=1",
        "train.checkpoint_every=3", "train.loss.min_valid=0", "train.tensorboard=false", f"train.name={name}",
        "train.pose_arch=posenet",  # the small pose network: checkpoints of a sixth of the size
    ]
    return ["train"] + [a for s in sets for a in ("--set", s)]


def losses(run: Path) -> list[tuple[int, list[float]]]:
    with open(run / "log.csv", newline="") as fh:
        return [(int(r["step"]), [float(r[k]) for k in ("total", "photo", "smooth", "geometry", "lr")])
                for r in csv.DictReader(fh)]


@pytest.mark.slow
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


def start_slow_run(tmp_path: Path, n: int):
    """``scslam run`` in a child on ``n`` frames of a rendered sequence, a keyframe every 2 frames,
    slowed to 0.1 s a frame, TSDF on; ``(child, run folder)``."""
    root = make_sequence(tmp_path / "kitti", n=n)
    out = tmp_path / "run"
    child = start_child(("scslam.slam.frontends", "GroundTruthFrontEnd.register"), [0.1],
                        run_args(root, out, "tracker.keyframe_mode=every", "tracker.keyframe_every=2",
                                 "tsdf.enabled=true"))
    return child, out


@pytest.mark.slow
def test_run_stopped_with_ctrl_c_writes_the_outputs_so_far_and_exits_130(tmp_path):
    n = 40
    child, out = start_slow_run(tmp_path, n)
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


def hidden_files(folder: Path) -> list[str]:
    """Temporary files (``.NAME.XXXXXXXX.tmp.EXT``, the map's ``.mesh.XXXXXXXX.vertex``...) left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_the_run_as_ctrl_c_does(tmp_path, sig):
    # kill, timeout, a container stop, a scheduler's time limit: the process used to die at once,
    # leaving config.yaml and keyframes/ only
    n = 40
    child, out = start_slow_run(tmp_path, n)
    wait_for((out / "keyframes" / "kf_000004.npz").is_file, child)
    child.send_signal(sig)
    stdout, stderr = child.communicate(timeout=120)
    name = signal.Signals(sig).name
    assert child.returncode == 128 + sig, stderr  # the shell's convention: 143 for SIGTERM, 129 for SIGHUP
    assert "Traceback" not in stderr
    line = next(s for s in stdout.splitlines() if s.startswith("interrupted"))
    done = int(line.split()[4])
    assert line == f"interrupted by {name} after {done} of {n} frames; the outputs hold the frames tracked so far"
    assert 8 <= done < n
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (done, 4, 4)
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["interrupted"] is True and run["signal"] == name and run["second_signal"] is None
    assert run["frames"] == done
    for name_ in ("mesh.ply", "cloud.ply", "mesh_top_view.png", "trajectory_top_view.png", "report.md", "log.txt"):
        assert (out / name_).stat().st_size > 0, name_
    assert f"**Interrupted** ({name}) after {done} of {n} frames" in (out / "report.md").read_text()
    assert not (out / "keyframes").exists() and hidden_files(out) == []
    assert not (out / "trajectory_f2f.partial.txt").exists()  # the trajectories hold its frames


@pytest.mark.slow
def test_a_second_ctrl_c_while_the_run_finishes_ends_it_promptly_and_cleanly(tmp_path):
    # The networks' front end on OpenVINO (the default engine where it is installed), as in the
    # report: after the frame loop released the networks, a signal handled on the main thread
    # was written into a freed signal stack (SIGSEGV: 3 of 4 tries, exit 139); without OpenVINO
    # the torch engine runs and the rest still holds. The map is slowed to 0.5 s a keyframe so
    # that the second Ctrl-C lands in it.
    n = 40
    root = make_sequence(tmp_path / "kitti", n=n)
    out = tmp_path / "run"
    child = start_child(
        ("scslam.slam.frontends", "NetworkFrontEnd.register"), [0.05],
        run_args(root, out, "run.front_end=network", "run.weights=shipped", "runtime.engine=auto",
                 "tracker.keyframe_mode=every", "tracker.keyframe_every=2", "tsdf.enabled=true"),
        more=[("scslam.slam.mapping", "SubmapFusion.integrate", [0.5])])
    wait_for((out / "keyframes" / "kf_000004.npz").is_file, child)
    child.send_signal(signal.SIGINT)
    # the map under way: its parts are written beside mesh.ply, after the trajectories
    wait_for(lambda: (out / "trajectory_opt.txt").is_file() and any(".vertex" in f for f in hidden_files(out)),
             child)
    child.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    stdout, stderr = child.communicate(timeout=120)
    assert child.returncode == 130, (child.returncode, stderr)  # not -11 (SIGSEGV) nor -2
    assert time.monotonic() - t0 < 30  # promptly: no map, no plots
    assert "Traceback" not in stderr
    line = next(s for s in stdout.splitlines() if s.startswith("interrupted"))
    done = int(line.split()[2])
    assert 8 <= done < n
    for name in ("trajectory_f2f.txt", "trajectory_opt.txt", "ground_truth.txt"):
        assert read_kitti_poses(out / name).shape == (done, 4, 4), name
    metrics = json.loads((out / "metrics.json").read_text())
    run = metrics["run"]
    assert run["interrupted"] is True and run["signal"] == run["second_signal"] == "SIGINT"
    assert "SIGINT while the run was finishing: the map, the plots skipped to end promptly" in metrics["warnings"]
    assert metrics["trajectories"] is not None  # the scores against the ground truth are there
    report = (out / "report.md").read_text()
    assert "**Interrupted** (SIGINT)" in report and "a second signal (SIGINT) skipped what Warnings lists" in report
    for name in ("mesh.ply", "cloud.ply", "mesh_top_view.png", "trajectory_top_view.png"):
        assert not (out / name).exists(), name  # skipped, not half written
    assert hidden_files(out) == []  # nor the map's parts
    assert not (out / "keyframes").exists()
    assert line in (out / "log.txt").read_text()


@pytest.mark.slow
def test_a_killed_run_keeps_its_trajectory_so_far(tmp_path, capsys):
    # SIGKILL or a power cut: no handler runs. The frame-to-frame poses so far are rewritten
    # (atomically) every run.partial_every frames; a rerun names what is there.
    n = 40
    root = make_sequence(tmp_path / "kitti", n=n)
    out = tmp_path / "run"
    settings = ("tracker.keyframe_mode=every", "tracker.keyframe_every=2", "run.partial_every=5")
    child = start_child(("scslam.slam.frontends", "GroundTruthFrontEnd.register"), [0.0] * 20 + [600.0],
                        run_args(root, out, *settings))
    try:
        assert main(run_args(root, tmp_path / "reference", *settings)) == 0  # meanwhile: the whole run
        assert not (tmp_path / "reference" / "trajectory_f2f.partial.txt").exists()  # removed at the end
        # frame 20 waits: the tracker's windows of 8 frames up to frame 16 are through
        wait_for(lambda: (out / "trajectory_f2f.partial.tum").is_file()
                 and len((out / "trajectory_f2f.partial.tum").read_text().splitlines()) >= 16, child)
    finally:
        child.send_signal(signal.SIGKILL)
        child.communicate()
    assert child.returncode == -signal.SIGKILL
    reference = read_kitti_poses(tmp_path / "reference" / "trajectory_f2f.txt")
    kitti = read_kitti_poses(out / "trajectory_f2f.partial.txt")  # whole files: written atomically
    stamps, tum = read_tum(out / "trajectory_f2f.partial.tum")
    assert len(kitti) == len(tum) == 16
    np.testing.assert_allclose(kitti, reference[:16], atol=1e-8)
    np.testing.assert_allclose(tum[:, :3, 3], reference[:16, :3, 3], atol=1e-8)
    np.testing.assert_allclose(stamps, 0.1 * np.arange(16), atol=1e-6)
    capsys.readouterr()
    assert main(run_args(root, out, *settings)) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (f"scslam run: error: {out}: holds a run that ended after 16 frames without its outputs "
                   "(trajectory_f2f.partial.txt keeps their frame-to-frame poses); use --overwrite to run there "
                   "again, or another --out")
    assert main(run_args(root, out, *settings) + ["--overwrite"]) == 0
    assert not (out / "trajectory_f2f.partial.txt").exists() and not (out / "trajectory_f2f.partial.tum").exists()
    np.testing.assert_allclose(read_kitti_poses(out / "trajectory_f2f.txt"), reference, atol=1e-8)


# ----------------------------------------------------------------------------------------------
# Non-finite network outputs during training


@pytest.mark.slow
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
