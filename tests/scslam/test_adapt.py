"""Self-supervised adaptation to the input (``scslam adapt``, ``scslam run --adapt``): the
photometric loss goes down on a short synthetic clip and on the shared real KITTI frames, the
adapted weights round-trip and a rerun of the same input, weights and settings reuses them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from frontend.networks.checkpoints import load_depth_net, load_pose_net
from scslam.config import SHIPPED_WEIGHTS, Config
from scslam.errors import ConfigError
from scslam.synth import synthesize_sequence
from scslam.training.adapt import ADAPT_META_KEY, adapt_weights, find_reusable

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"
FRAMES = 16


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A short synthetic street clip (KITTI layout) the shipped weights were not trained on."""
    root = tmp_path_factory.mktemp("clip")
    synthesize_sequence(root, "00", trajectory="loop", frames=FRAMES, size=(224, 64), moving_objects=1, seed=11)
    return root


def clip_config(root: Path, steps: int = 6, teacher: str = "direct", teacher_weight: float = 0.0) -> Config:
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(root), "00", 2
    cfg.data.width, cfg.data.height = 224, 64
    cfg.adapt.steps, cfg.adapt.teacher, cfg.adapt.optim.batch_size, cfg.adapt.optim.val_samples = steps, teacher, 2, 6
    cfg.adapt.optim.lr, cfg.adapt.teacher_weight = 3e-4, teacher_weight
    cfg.adapt.skip = 0  # the step from the measured parallax (a street: 1)
    cfg.adapt.depth_steps = 0  # the depth phase has a test of its own
    cfg.adapt.holdout = 0.0  # 16 frames: too few to hold any back; the phases' photometric judge (the
    cfg.loops.enabled = False  # trajectory judge has tests of its own, tests/scslam/test_adapt_judge.py)
    return cfg


@pytest.fixture(scope="module")
def adapted(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("adapted") / "adapted.pth"
    seen = []
    # every step of the recipe: the paper's losses, the teacher pass, the phase with the teacher
    # term (teacher_weight > 0; off by default) and the fit of PoseNet to the teacher's motion
    res = adapt_weights(clip_config(clip, teacher_weight=0.1), SHIPPED, out, progress=seen.append, stage=seen.append)
    return res, seen


@pytest.mark.slow
def test_adaptation_lowers_the_photometric_loss_on_a_synthetic_clip(adapted):
    res, seen = adapted
    assert not res.reused and res.steps == 6
    assert res.photo_after < res.photo_before, (res.photo_before, res.photo_after)
    phases = res.record["phases"]
    # the second teacher's pass and fit follow whether or not the first fit was kept
    assert [p["name"] for p in phases] == ["photometric", "teacher", "pose_fit", "pose_fit"]
    assert [p["steps"] for p in phases] == [3, 3, 0, 0]
    assert phases[1]["teacher_weight"] == pytest.approx(0.1)
    fit = phases[2]  # both directions of every consecutive pair, fitted closer to the teacher
    assert fit["pairs"] == 2 * (FRAMES - 1) and fit["epochs"] == 30
    assert fit["fit_loss_after"] < fit["fit_loss_before"], fit
    steps = [p for p in seen if getattr(p, "phase", None) == "train"]
    assert len(steps) == 6 and all(p.loss > 0 for p in steps)  # what the bar shows, step by step
    assert any(isinstance(line, str) and "teacher pass" in line for line in seen)
    log = (res.weights.parent / "adapt" / "teacher" / "log.csv").read_text().splitlines()
    assert "teacher" in log[0].split(",") and len(log) == 4


@pytest.mark.slow
def test_adapted_weights_round_trip_and_say_what_they_were_adapted_on(adapted, clip):
    res, _ = adapted
    depth, meta = load_depth_net(res.weights)
    pose, _ = load_pose_net(res.weights)
    assert (meta["width"], meta["height"]) == (224, 64)
    assert meta[ADAPT_META_KEY]["frames"] == FRAMES and meta[ADAPT_META_KEY]["steps"] == 6
    record = json.loads(res.weights.with_suffix(".json").read_text())
    assert record["input"]["sequence"] == "00" and record["frames"] == FRAMES
    assert record["photo_after"] == pytest.approx(res.photo_after)
    # the same input, weights and settings: reused, nothing trained
    again = adapt_weights(clip_config(clip, teacher_weight=0.1), SHIPPED, res.weights,
                          progress=lambda p: pytest.fail("trained again"))
    assert again.reused and again.photo_after == pytest.approx(res.photo_after)
    assert find_reusable(res.weights, clip_config(clip, steps=7, teacher_weight=0.1), SHIPPED) is None  # other settings
    assert find_reusable(res.weights, clip_config(clip), SHIPPED) is None
    other = clip_config(clip, teacher_weight=0.1)
    other.data.max_frames = 10
    assert find_reusable(res.weights, other, SHIPPED) is None  # other frames


@pytest.mark.slow
def test_adaptation_on_real_kitti_frames_lowers_the_loss(shared_data, tmp_path):
    cfg = Config()
    cfg.data.root, cfg.data.sequence, cfg.data.camera = str(shared_data / "kitti_odometry"), "06", 0
    cfg.data.max_frames = 20
    cfg.data.width, cfg.data.height = 224, 64  # the weights' size, where the learning rate below was measured
    cfg.adapt.holdout = 0.0  # the training alone (20 frames are too few to judge; the judge has tests of its own)
    # the default learning rate (1e-4); with the input's own batch-norm statistics (the default)
    # 3e-4 overshoots in 5 steps here (1.042 -> 1.054 at batch 4), 1e-4 lowers it (1.047 -> 1.025)
    cfg.adapt.steps, cfg.adapt.teacher, cfg.adapt.optim.batch_size, cfg.adapt.optim.val_samples = 5, "none", 2, 6
    res = adapt_weights(cfg, SHIPPED, tmp_path / "kitti06.pth")
    assert res.steps == 5 and [p["name"] for p in res.record["phases"]] == ["photometric"]
    assert res.photo_after < res.photo_before, (res.photo_before, res.photo_after)


@pytest.mark.slow
def test_a_run_with_adapt_reports_before_and_after_and_a_rerun_reuses(clip, tmp_path):
    from scslam.app.run import run_slam

    cfg = clip_config(clip, steps=2, teacher="none")
    first = run_slam(cfg, tmp_path / "run", weights=SHIPPED, adapt=True)
    a = first.adaptation
    assert a is not None and not a["reused"] and a["steps"] == 2 and a["photo_after"] < a["photo_before"]
    assert first.outputs["adapted_weights"] == tmp_path / "run" / "adapted.pth"
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["run"]["adaptation"]["photo_before"] == pytest.approx(a["photo_before"])
    assert metrics["run"]["weights"] == str(tmp_path / "run" / "adapted.pth")
    assert "adapted to this input (2 steps" in (tmp_path / "run" / "report.md").read_text()
    second = run_slam(cfg, tmp_path / "run", weights=SHIPPED, adapt=True, overwrite=True)
    assert second.adaptation["reused"] and second.adaptation["photo_after"] == pytest.approx(a["photo_after"])


@pytest.mark.slow
def test_cli_adapt_writes_weights_and_refuses_what_it_must_not_replace(clip, tmp_path, capsys):
    from scslam.cli import main

    out = tmp_path / "w" / "clip.pth"
    base = ["adapt", "--kitti-root", str(clip), "--weights", str(SHIPPED), "--out", str(out), "--steps", "2",
            "--set", "adapt.teacher=none", "--set", "adapt.optim.batch_size=2", "--set", "adapt.optim.val_samples=4",
            "--set", "data.width=224", "--set", "data.height=64", "--set", "data.camera=2",
            "--set", "adapt.holdout=0"]  # 16 frames: too few to judge (tests/scslam/test_adapt_judge.py)
    assert main([*base[:1], str(clip / "missing"), *base[1:]]) == 2
    assert "no such video file or image folder, nor a KITTI sequence number" in capsys.readouterr().err
    assert main([*base[:1], "clip", *base[1:]]) == 2  # neither a path nor a sequence number
    capsys.readouterr()
    cfg_args = [*base[:1], "00", *base[1:]]
    assert main(cfg_args) == 0
    printed = capsys.readouterr().out
    assert "adapted: 2 steps" in printed and "photometric loss" in printed
    assert out.is_file() and out.with_suffix(".json").is_file() and (tmp_path / "w" / "clip_adapt").is_dir()
    assert main(cfg_args) == 0 and "reused" in capsys.readouterr().out
    assert main([*cfg_args, "--steps", "3"]) == 2  # other settings: not replaced without --overwrite
    assert "--overwrite replaces it" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["adapt", "0"])  # --out is required


def test_bad_budgets_and_outputs_are_refused(clip, tmp_path):
    cfg = clip_config(clip)
    cfg.adapt.steps = 0
    with pytest.raises(ConfigError, match="adapt.steps / adapt.minutes"):
        adapt_weights(cfg, SHIPPED, tmp_path / "a.pth")
    with pytest.raises(ConfigError, match="not found"):
        adapt_weights(clip_config(clip), tmp_path / "none.pth", tmp_path / "a.pth")
    cfg = clip_config(clip)
    cfg.run.network_size = [100, 64]
    with pytest.raises(ConfigError, match="multiples of 32"):
        adapt_weights(cfg, SHIPPED, tmp_path / "a.pth")


@pytest.mark.slow
def test_a_minutes_budget_ends_phase_one_and_skips_the_phases_it_leaves_no_time_for(clip, tmp_path, monkeypatch):
    from scslam.training import adapt as adapt_module

    monkeypatch.setattr(adapt_module._Adaptation, "photo", lambda self, val_set: self.phases[0]["photo_after"])
    cfg = clip_config(clip, steps=0)
    cfg.adapt.minutes, cfg.adapt.depth_steps = 0.02, 3  # 1.2 s: over before the teacher pass ends
    res = adapt_weights(cfg, SHIPPED, tmp_path / "a.pth")
    phases = res.record["phases"]
    assert [p["name"] for p in phases] == ["photometric", "pose_fit"]
    assert 1 <= phases[0]["steps"] < adapt_module.UNLIMITED_STEPS
    assert any("no time left for the second teacher" in w for w in res.warnings)
    assert any("no time left for the depth phase" in w for w in res.warnings)


@pytest.mark.slow
def test_a_fit_to_a_teacher_that_explains_the_frames_worse_is_undone(clip, tmp_path, monkeypatch, wild_teacher):
    from scslam.training import adapt as adapt_module

    monkeypatch.setattr(adapt_module, "teacher_trajectory", wild_teacher(0.3, 2.0))
    stages = []
    res = adapt_weights(clip_config(clip, steps=2), SHIPPED, tmp_path / "a.pth", stage=stages.append)
    first, fit, second = res.record["phases"]
    assert fit["name"] == "pose_fit" and fit["fit_loss_after"] < fit["fit_loss_before"]  # it did learn the teacher
    assert (fit["teacher"], second["teacher"]) == ("direct", "epipolar")
    assert fit["photo_after"] > fit["photo_before"] and fit["kept"] is False
    assert second["kept"] is False  # the second (wild) teacher as well
    assert res.photo_after == pytest.approx(first["photo_after"])  # the first phase's networks are kept
    assert any("raised the photometric loss of consecutive frames" in w for w in res.warnings)
    # an undone fit does not stop the next phase: the second teacher runs from the unfitted PoseNet
    assert (tmp_path / "adapt" / "second_teacher_poses.txt").is_file()
    assert any("from PoseNet (the first fit was undone)" in line for line in stages)


@pytest.mark.slow
def test_the_second_teacher_starts_from_the_fitted_posenet_and_is_judged_alike(clip, tmp_path, monkeypatch):
    from scslam.training import adapt as adapt_module

    real, calls = adapt_module.teacher_trajectory, []

    def recorded(cfg, seq, source, depth_net, pose_net, *args, refine=None, **kwargs):
        calls.append((refine, {k: v.clone() for k, v in pose_net.decoder.state_dict().items()}))
        return real(cfg, seq, source, depth_net, pose_net, *args, refine=refine, **kwargs)

    # the judge of the fits, scripted as fractions of the loss after the first phase (the real
    # judge is tested above): the first fit lowers the photometric loss of consecutive frames,
    # the second raises it again, above the loss PoseNet had before any teacher
    judged = iter([0.5, 1.05])
    monkeypatch.setattr(adapt_module, "teacher_trajectory", recorded)
    monkeypatch.setattr(adapt_module._Adaptation, "photo",
                        lambda self, val_set: next(judged) * self.phases[0]["photo_after"])
    res = adapt_weights(clip_config(clip, steps=2), SHIPPED, tmp_path / "a.pth")
    untaught = res.record["phases"][0]["photo_after"]
    assert [c[0] for c in calls] == ["direct", "epipolar"]
    first_fit, second_fit = res.record["phases"][1:]
    assert (first_fit["teacher"], first_fit["kept"], second_fit["teacher"]) == ("direct", True, "epipolar")
    fitted = calls[1][1]  # the decoder the second teacher pass ran with: the first fit's
    assert any(not torch.equal(v, fitted[k]) for k, v in calls[0][1].items())
    assert second_fit["photo_before"] == pytest.approx(0.5 * untaught)
    assert (second_fit["judged_against"], second_fit["kept"]) == (pytest.approx(untaught), False)
    assert res.photo_after == pytest.approx(0.5 * untaught) and any("epipolar teacher raised" in w for w in res.warnings)
    pose, _ = load_pose_net(res.weights)  # the second fit undone: the first fit's PoseNet is written
    assert all(torch.equal(v, fitted[k]) for k, v in pose.decoder.state_dict().items())
    assert (tmp_path / "adapt" / "second_teacher_poses.txt").is_file()
    # a second fit above the first's loss but not above the untaught PoseNet's is kept: the
    # photometric loss favours the direct teacher (a photometric minimiser itself)
    judged = iter([0.5, 0.9])
    res = adapt_weights(clip_config(clip, steps=2), SHIPPED, tmp_path / "c.pth")
    second_fit = res.record["phases"][2]
    assert second_fit["kept"] and res.photo_after == pytest.approx(0.9 * res.record["phases"][0]["photo_after"])
    cfg = clip_config(clip, steps=2)
    cfg.adapt.second_teacher = "none"
    calls.clear()
    judged = iter([0.5])
    assert [p["name"] for p in adapt_weights(cfg, SHIPPED, tmp_path / "b.pth").record["phases"]] == \
        ["photometric", "pose_fit"]
    assert [c[0] for c in calls] == ["direct"]


@pytest.mark.slow
def test_the_depth_phase_trains_the_depth_alone_with_the_last_teachers_poses(clip, tmp_path, monkeypatch):
    from scslam.training import adapt as adapt_module

    # every phase kept (the judge is tested above): the fits' figures scripted, the depth's real
    monkeypatch.setattr(adapt_module, "TEACHER_TOLERANCE", float("inf"))
    monkeypatch.setattr(adapt_module._Adaptation, "photo", lambda self, val_set: self.phases[0]["photo_after"])
    seen = {}
    depth_phase = adapt_module._Adaptation.depth_phase

    def recorded(self, poses, teacher, steps, minutes):
        def nets():
            return [{k: v.clone() for k, v in n.state_dict().items()} for n in (self.depth_net, self.pose_net)]

        seen["before"], seen["poses"] = nets(), poses
        rec = depth_phase(self, poses, teacher, steps, minutes)
        seen["after"] = nets()
        return rec

    monkeypatch.setattr(adapt_module._Adaptation, "depth_phase", recorded)
    cfg = clip_config(clip, steps=2)
    cfg.adapt.depth_steps = 3
    stale = tmp_path / "a.map_depth.pth"  # an earlier refused adaptation's, at the same place
    stale.write_bytes(b"stale")
    res = adapt_weights(cfg, SHIPPED, tmp_path / "a.pth")
    assert not stale.exists() and res.map_depth is None and res.record["map_depth"] is None  # kept: no candidate
    phases = res.record["phases"]
    assert [p["name"] for p in phases] == ["photometric", "pose_fit", "pose_fit", "depth"]
    depth = phases[-1]
    assert (depth["teacher"], depth["steps"]) == ("epipolar", 3) and res.steps == 5  # both training phases count
    assert depth["photo_before"] == pytest.approx(phases[0]["photo_after"])  # the fits' (scripted) figure
    assert depth["photo_after"] != pytest.approx(depth["photo_before"])  # measured after the phase
    log = (tmp_path / "adapt" / "depth" / "log.csv").read_text().splitlines()
    assert len(log) == 4 and "photo" in log[0]
    (depth_before, pose_before), (depth_after, pose_after) = seen["before"], seen["after"]
    assert all(torch.equal(v, pose_after[k]) for k, v in pose_before.items())  # PoseNet not trained
    assert any(not torch.equal(v, depth_after[k]) for k, v in depth_before.items())
    # the poses it warps with: the second teacher's trajectory, smoothed as for the fits
    from scslam.training.motion import smooth_trajectory
    from scslam.trajectory import read_kitti_poses

    second = read_kitti_poses(tmp_path / "adapt" / "second_teacher_poses.txt")
    np.testing.assert_allclose(seen["poses"], smooth_trajectory(second, cfg.adapt.teacher_smoothing), atol=1e-5)


def test_run_without_weights_uses_the_shipped_ones_and_says_so_once(shared_data, tmp_path, capsys):
    from scslam.cli import main

    out = tmp_path / "run06"
    assert main(["run", "--sequence", "06", "--kitti-root", str(shared_data / "kitti_odometry"), "--camera", "0",
                 "--out", str(out), "--set", "data.max_frames=8", "--set", "loops.enabled=false",
                 "--set", "tsdf.enabled=false"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("trained on synthetic streets") == 1
    assert json.loads((out / "metrics.json").read_text())["run"]["weights"] == str(SHIPPED_WEIGHTS)


def test_auto_skip_takes_the_smallest_step_with_enough_parallax():
    from scslam.training.motion import AUTO_SKIP_MAX, AUTO_SKIP_PARALLAX, auto_skip

    assert auto_skip(0.066, 51, 3) == 1  # a 10 Hz car: one frame step is plenty
    assert auto_skip(AUTO_SKIP_PARALLAX / 3.5, 500, 3) == 4  # a 30 Hz hand-held camera: 3.5 steps -> 4
    assert auto_skip(AUTO_SKIP_PARALLAX / 2.0, 500, 3) == 2
    assert auto_skip(1e-6, 500, 3) == AUTO_SKIP_MAX  # a still camera: capped
    assert auto_skip(1e-6, 5, 3) == 2  # 5 frames hold one 3-frame snippet at step 2, not more
    assert auto_skip(float("nan"), 500, 3) == 1 and auto_skip(0.0, 500, 3) == 1


@pytest.mark.slow
def test_auto_skip_is_measured_and_recorded(adapted, clip):
    from scslam.training.motion import AUTO_SKIP_PARALLAX, auto_skip

    res, seen = adapted
    rec = res.record
    assert rec["settings"]["skip"] == 0 and rec["parallax"] > 0
    assert rec["skip"] == auto_skip(rec["parallax"], FRAMES, 3)
    # the synthetic street moves like a car: one step of a 10 Hz camera
    assert rec["parallax"] > AUTO_SKIP_PARALLAX and rec["skip"] == 1
    assert any(isinstance(line, str) and f"frame step {rec['skip']}" in line for line in seen)


def test_frame_motions_are_what_posenet_gives_and_chain_back_to_the_trajectory():
    import numpy as np

    from frontend.geometry import pose_vec2mat
    from scslam.training.motion import frame_motions

    g = np.random.default_rng(1)
    steps = pose_vec2mat(torch.tensor(np.concatenate([g.normal(0, 0.1, (6, 3)), g.normal(0, 0.05, (6, 3))], 1),
                                      dtype=torch.float64)).numpy()
    poses = [np.eye(4)]
    for M in steps:  # the tracker's chain: T_world_t+1 = T_world_t @ inv(T_t+1_t)
        poses.append(poses[-1] @ np.linalg.inv(M))
    np.testing.assert_allclose(frame_motions(np.stack(poses)), steps, atol=1e-12)


def test_smoothing_the_teacher_removes_jitter_and_keeps_rotations_rotations():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from scslam.training.motion import smooth_trajectory

    n = 80
    t = np.arange(n) * 0.01
    clean = np.tile(np.eye(4), (n, 1, 1))
    clean[:, :3, :3] = Rotation.from_rotvec(np.stack([0.2 * t, 0.5 * t, 0 * t], 1)).as_matrix()
    clean[:, :3, 3] = np.stack([t, 0.3 * t, 0.5 * t ** 2], 1)
    g = np.random.default_rng(0)
    noisy = clean.copy()
    noisy[:, :3, 3] += g.normal(0, 0.003, (n, 3))
    noisy[:, :3, :3] = Rotation.from_rotvec(g.normal(0, 0.003, (n, 3))).as_matrix() @ clean[:, :3, :3]
    smooth = smooth_trajectory(noisy, 4.0)

    def pos_err(P):
        return float(np.sqrt(np.mean(np.sum((P[5:-5, :3, 3] - clean[5:-5, :3, 3]) ** 2, axis=1))))

    def rot_err(P):
        return float(np.mean((Rotation.from_matrix(P[5:-5, :3, :3]).inv() * Rotation.from_matrix(clean[5:-5, :3, :3])).magnitude()))

    assert pos_err(smooth) < 0.5 * pos_err(noisy) and rot_err(smooth) < 0.5 * rot_err(noisy)
    np.testing.assert_allclose(smooth[:, :3, :3] @ smooth[:, :3, :3].transpose(0, 2, 1), np.tile(np.eye(3), (n, 1, 1)),
                               atol=1e-9)
    np.testing.assert_array_equal(smooth_trajectory(noisy, 0.0), noisy)
