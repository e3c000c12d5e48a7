"""The adaptation's label-free judge (:mod:`scslam.training.judge`): the blocks it holds back, its
epipolar reference (known values on a rendered clip), its score, and that it undoes an adaptation
which makes a clip's trajectory worse, and keeps the source weights, so that the run with
``--adapt`` is then the run without it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from scslam.config import Config
from scslam.synth import synthesize_sequence
from scslam.training import judge

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"
FRAMES = 64


def test_holdout_blocks_spread_over_the_input_and_leave_the_rest_to_train_on():
    blocks = judge.holdout_blocks(500)  # a fifth, in four blocks of 25 at the ends of the quarters
    assert blocks == [range(100, 125), range(225, 250), range(350, 375), range(475, 500)]
    assert judge.kept_ranges(500, blocks) == [range(0, 100), range(125, 225), range(250, 350), range(375, 475)]
    assert judge.holdout_blocks(51) == [range(41, 51)]  # a short road: one block of 10
    assert judge.holdout_blocks(200, 0.2) == [range(40, 50), range(90, 100), range(140, 150), range(190, 200)]
    assert judge.holdout_blocks(16) == [] and judge.holdout_blocks(500, 0.0) == []
    for n in (32, 51, 64, 200, 333, 1000, 5000):
        blocks = judge.holdout_blocks(n)
        kept = judge.kept_ranges(n, blocks)
        frames = sorted(i for r in blocks + kept for i in r)
        assert frames == list(range(n))  # every frame once, held back or trained on
        assert all(len(b) >= judge.BLOCK_MIN for b in blocks)


def _turn(deg: float, t=(0.0, 0.0, 1.0)) -> np.ndarray:
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    T[:3, 3] = t
    return T


def test_score_is_zero_on_the_reference_and_grows_with_rotation_and_heading_errors():
    poses = [np.eye(4)]
    for _ in range(9):
        poses.append(poses[-1] @ _turn(1.0))
    ref = []
    for i in range(9):
        T = np.linalg.inv(poses[i + 1]) @ poses[i]
        ref.append(judge.ReferencePair(i, i + 1, T[:3, :3], T[:3, 3] / np.linalg.norm(T[:3, 3]), 100, 10.0))
    exact = judge.score_poses(dict(enumerate(poses)), ref)
    assert (exact.rotation_deg, exact.direction_deg, exact.pairs) == (pytest.approx(0, abs=1e-6),
                                                                      pytest.approx(0, abs=1e-5), 9)
    scaled = [P.copy() for P in poses]
    for P in scaled:
        P[:3, 3] *= 3.0  # the scale: what the judge cannot see
    assert judge.score_poses(dict(enumerate(scaled)), ref).error == pytest.approx(0, abs=1e-5)
    over = [np.eye(4)]  # every turn 1.5 degrees instead of 1, heading 10 degrees off
    for _ in range(9):
        over.append(over[-1] @ _turn(1.5, (math.sin(0.1745), 0.0, math.cos(0.1745))))
    bad = judge.score_poses(dict(enumerate(over)), ref)
    assert bad.rotation_deg == pytest.approx(0.5, abs=1e-6)
    assert 9.0 < bad.direction_deg < 11.0
    assert bad.error == pytest.approx(0.5 + judge.DIRECTION_WEIGHT * bad.direction_deg)
    assert judge.score_poses({0: np.eye(4)}, ref).pairs == 0  # pairs without both poses are left out


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A rendered street clip (KITTI layout, 416x128) long enough to hold a block back."""
    root = tmp_path_factory.mktemp("judged_clip")
    synthesize_sequence(root, "00", trajectory="loop", frames=FRAMES, size=(416, 128), moving_objects=0, seed=11)
    return root


@pytest.mark.slow
def test_the_epipolar_reference_recovers_the_true_relative_rotations(clip):
    from scslam.datasets import open_sequence

    seq = open_sequence("kitti_odometry", clip, "00", camera=2)
    blocks = judge.holdout_blocks(len(seq))
    ref, gap = judge.epipolar_reference({i: seq[i].image for b in blocks for i in b}, seq.K, blocks)
    assert gap in judge.GAPS and len(ref) >= 8
    assert all(p.j - p.i in (gap, 2 * gap) for p in ref)
    truth = judge.score_poses(dict(enumerate(seq.gt_poses)), ref)  # the ground truth agrees with it
    assert truth.rotation_deg < 0.3 and truth.direction_deg < 3.0, truth
    assert truth.direction_pairs >= len(ref) // 2


def _config(root: Path) -> Config:
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(root), "00", 2
    cfg.data.width, cfg.data.height = 224, 64
    cfg.adapt.steps, cfg.adapt.optim.batch_size, cfg.adapt.optim.val_samples, cfg.adapt.optim.lr = 2, 2, 4, 3e-4
    cfg.adapt.skip, cfg.adapt.depth_steps = 1, 0
    cfg.loops.enabled = False
    return cfg


@pytest.mark.slow
def test_the_judge_undoes_a_fit_that_makes_the_trajectory_worse_and_keeps_the_source(clip, tmp_path, monkeypatch,
                                                                                   wild_teacher):
    from scslam.training import adapt as adapt_module
    from scslam.training import adapt_judge

    monkeypatch.setattr(adapt_module, "teacher_trajectory", wild_teacher(0.1, 0.5))  # a few degrees a frame
    cfg = _config(clip)
    # a run that trusts PoseNet near its pose: the wild fit makes its trajectory worse (the default
    # hybrid refinement would take the native frames' epipolar pose where PoseNet is that far off)
    cfg.tracker.refine = "direct"
    res = adapt_module.adapt_weights(cfg, SHIPPED, tmp_path / "a.pth")
    phases = {p["name"] + ("" if p.get("teacher") is None else "/" + p["teacher"]): p for p in res.record["phases"]}
    for name in ("pose_fit/direct", "pose_fit/epipolar"):  # both fits learnt the wild teacher ...
        fit = phases[name]
        assert fit["fit_loss_after"] < fit["fit_loss_before"]
        # ... which the held-back frames' epipolar geometry disagrees with: undone
        assert fit["judge_after"]["error"] > fit["judge_before"]["error"] and fit["kept"] is False
    verdict = res.record["judge"]
    assert verdict["pairs"] >= adapt_judge.MIN_REFERENCE_PAIRS and verdict["blocks"] == [[51, 64]]
    assert any("agree worse with their epipolar geometry" in w for w in res.warnings)
    if res.record["source_kept"]:  # nothing helped: the source file itself is written
        assert res.weights.read_bytes() == SHIPPED.read_bytes()
        assert any("the source weights are kept" in w for w in res.warnings)
    else:
        assert verdict["adapted"]["error"] < verdict["source"]["error"] * (1 - adapt_judge.JUDGE_MARGIN)


@pytest.mark.slow
def test_a_refused_adaptation_gives_the_run_without_adaptation(clip, tmp_path, monkeypatch):
    from scslam.app.run import run_slam
    from scslam.training import adapt_judge

    monkeypatch.setattr(adapt_judge, "JUDGE_MARGIN", 1.0)  # no adaptation can be shown to help
    cfg = _config(clip)
    cfg.adapt.teacher = "none"
    cfg.data.width, cfg.data.height = 0, 128  # as a user's run: the size from the input
    plain = run_slam(cfg, tmp_path / "plain", weights=SHIPPED)
    lines = []
    adapted = run_slam(cfg, tmp_path / "adapted", weights=SHIPPED, adapt={"stage": lines.append})
    assert adapted.adaptation["source_kept"] is True
    assert (tmp_path / "adapted" / "adapted.pth").read_bytes() == SHIPPED.read_bytes()
    assert any("the source weights are kept" in w for w in adapted.warnings)
    for name in ("trajectory_f2f.txt", "trajectory_opt.txt"):
        np.testing.assert_array_equal(np.loadtxt(tmp_path / "plain" / name), np.loadtxt(tmp_path / "adapted" / name))
    assert plain.metrics["run"]["network_size"] == adapted.metrics["run"]["network_size"] == [224, 64]
    # the refused depth network stays beside it for the map alone, which takes it only where the
    # held-back keyframes' triangulated points say its shape is better (scslam.app.map_depth)
    candidate = tmp_path / "adapted" / "adapted.map_depth.pth"
    assert adapted.adaptation["map_depth"] == str(candidate) and candidate.is_file()
    from frontend.inference import DepthPredictor

    assert DepthPredictor.from_weights(candidate).size == (416, 128)  # the adaptation's size: the frames' own
    choice = adapted.adaptation["map_depth_choice"]
    assert choice["source"] in ("run", "adaptation") and choice["why"]
    assert adapted.metrics["run"]["adaptation"]["map_depth_choice"] == choice
    if choice["source"] == "run":  # the map is then the run's without adaptation, too
        assert (tmp_path / "plain" / "mesh.ply").read_bytes() == (tmp_path / "adapted" / "mesh.ply").read_bytes()
    # a rerun reuses the adaptation and its depth network; with a verdict that always takes the
    # candidate, its map is fused from the candidate's depth and the trajectory stays the same
    from scslam.app import map_depth

    monkeypatch.setattr(map_depth, "MARGIN", -1e9)
    monkeypatch.setattr(map_depth, "MIN_PAIRS", 1)
    again = run_slam(cfg, tmp_path / "adapted", weights=SHIPPED, overwrite=True, adapt={"stage": lines.append})
    assert again.adaptation["reused"] is True and again.adaptation["map_depth_choice"]["source"] == "adaptation"
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "plain" / "trajectory_opt.txt"),
                                  np.loadtxt(tmp_path / "adapted" / "trajectory_opt.txt"))
    assert (tmp_path / "plain" / "mesh.ply").read_bytes() != (tmp_path / "adapted" / "mesh.ply").read_bytes()
    assert "map depth: the refused adaptation's depth network" in (tmp_path / "adapted" / "report.md").read_text()


@pytest.mark.slow
def test_too_short_an_input_to_judge_keeps_the_source_weights(tmp_path):
    from scslam.training import adapt as adapt_module

    root = tmp_path / "short"
    synthesize_sequence(root, "00", trajectory="loop", frames=12, size=(224, 64), moving_objects=0, seed=3)
    res = adapt_module.adapt_weights(_config(root), SHIPPED, tmp_path / "a.pth")
    assert res.record["source_kept"] is True and res.steps == 0 and res.record["phases"] == []
    assert res.weights.read_bytes() == SHIPPED.read_bytes()
    assert any("too few to hold" in w and "the source weights are kept" in w for w in res.warnings)


def _score(rotation: float, direction: float, pairs: int = 40) -> judge.TrajectoryScore:
    return judge.TrajectoryScore(rotation, direction, pairs, pairs)


@pytest.mark.parametrize("source, adapted, kept, why", [
    (_score(0.73, 14.6), _score(0.78, 10.6), True, None),              # the kitchen: better, and tracking
    (_score(0.73, 14.6), _score(0.75, 14.4), False, "does not agree better"),  # within the margin
    (_score(8.6, 107.4), _score(9.2, 57.6), False, "do not track the input"),   # better, but both lost
    (_score(0.3, 0.2), _score(0.2, 0.1, pairs=3), False, "do not track the input"),  # too few headings
])
def test_the_final_verdict_needs_a_better_score_and_a_trajectory_that_tracks(source, adapted, kept, why):
    from types import SimpleNamespace

    import torch

    from scslam.training import adapt_judge

    restored = []
    depth_net = torch.nn.Linear(2, 1)
    job = SimpleNamespace(score=adapted, judge_record={}, notes=[], phases=[{"kept": True}],
                          restore=restored.append, depth_net=depth_net, depth_candidate=None)
    adapt_judge.final_judgement(job, source, ["source state"])
    assert job.judge_record["kept"] is kept and job.phases[0]["kept"] is kept
    assert restored == ([] if kept else [["source state"]])
    # a refused adaptation's depth network is kept aside (for the map alone), before the restore
    if kept:
        assert job.depth_candidate is None
    else:
        assert set(job.depth_candidate) == {"weight", "bias"}
        assert torch.equal(job.depth_candidate["weight"], depth_net.weight.detach())
    if why:
        assert len(job.notes) == 1 and why in job.notes[0] and "the source weights are kept" in job.notes[0]
