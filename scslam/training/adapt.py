"""Self-supervised adaptation to the input itself: ``scslam adapt`` and ``scslam run --adapt``.

The weights a user has were trained on other footage (the shipped ones on synthetic streets).
Adaptation fine-tunes both networks on the sequence that is to be tracked, with the paper's losses
and the trainer and recipe of ``scslam train`` (:func:`frontend.train.train`), from the given
weights, within a budget of steps or minutes, on every frame but the blocks the judge holds back
(``adapt.holdout``; :mod:`scslam.training.judge`). The phases, each recorded:

1. the paper's losses (the depth and PoseNet's decoder) at the measured frame step;
2. the teacher pass: the input tracked with the refinement ``adapt.teacher`` (no map);
3. with ``adapt.teacher_weight`` > 0, the paper's losses plus the teacher's pose term;
4. PoseNet's decoder fitted to the teacher's smoothed frame-to-frame motion (encoder frozen);
5. the second teacher (``adapt.second_teacher``) from PoseNet as it is, and a fit to it;
6. the depth phase: the depth alone, warped with the last kept fit's teacher poses.

The judge scores phase 1 and undoes every later phase that makes the tracked trajectory of the
held-back frames agree worse with their epipolar geometry; an undone phase does not stop the
next. At the end the source weights are kept unless the adapted ones score better than they do
(:mod:`scslam.training.adapt_judge`). ``adapt.holdout: 0`` trains on every frame and judges by
the photometric loss of consecutive frames instead (:data:`TEACHER_TOLERANCE`).

The adapted weights are written with what they were adapted on (:data:`ADAPT_META_KEY` in the
file's meta, the whole record in ``adapted.json`` beside ``adapted.pth``): the input, the source
weights' SHA-256, the settings, every phase's figures. :func:`find_reusable` tells whether a
file can be reused for the same input, weights and settings.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from scslam.errors import ConfigError, DatasetError
from scslam.training import judge
from scslam.training.adapt_judge import start_judge, verdict
from scslam.training.adapt_recipe import snippets as _snippets
from scslam.training.adapt_recipe import teacher_slices
from scslam.training.adapt_recipe import train_options as _train_options
from scslam.training.adapt_record import (  # noqa: F401 - ADAPT_META_KEY re-exported
    ADAPT_META_KEY,
    ADAPT_RECORD_SUFFIX,
    AdaptResult,
    adapt_size,
    adaptation_record,
    file_sha256,
    find_reusable,
    write_adapted_weights,
)
from scslam.training.motion import (
    AUTO_SKIP_MAX,
    AUTO_SKIP_PARALLAX,
    auto_skip,
    frame_motions,
    frame_parallax,
    smooth_trajectory,
    teacher_trajectory,
)
from scslam.training.sources import FrameRange

#: Steps of a phase whose budget is minutes only (the time ends it long before).
UNLIMITED_STEPS = 100_000
#: File name of the adapted weights in a run folder (``scslam run --adapt``).
ADAPTED_WEIGHTS = "adapted.pth"
#: The teacher pass's trajectory (KITTI pose file) in the adaptation's work folder.
TEACHER_POSES = "teacher_poses.txt"
#: The second teacher's (``adapt.second_teacher``), from the fitted PoseNet.
SECOND_TEACHER_POSES = "second_teacher_poses.txt"


#: The teacher's phase is kept unless it raises the photometric loss (no augmentation, the same
#: snippets) by more than this fraction over the first phase's: a label-free check that its
#: poses explain the frames at least as well as PoseNet's own did.
TEACHER_TOLERANCE = 0.01


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _photo(metrics: dict) -> float:
    return float(metrics.get("photo", math.nan))


class _Adaptation:
    """One adaptation under way: the networks, the frames, the blocks held back from training
    and the judge's reference on them, the phases done so far (what the record keeps) and the
    notes for the user.

    With held-back blocks (``adapt.holdout`` > 0) every phase is judged by the trajectory the run
    would track on them (:mod:`scslam.training.judge`): it is undone (back to the networks it
    started from) where it raised the judge's error by more than :data:`JUDGE_TOLERANCE` over the
    last kept phase's. Without (``adapt.holdout: 0``), by the photometric loss on snippets of
    consecutive frames (:data:`TEACHER_TOLERANCE`). The photometric loss is recorded either way."""

    def __init__(self, cfg: Any, weights: Path, size: tuple[int, int], source: Any, work: Path,
                 progress: Callable[[Any], None] | None, device: str):
        from frontend.networks.checkpoints import load_depth_net, load_pose_net

        self.cfg, self.size, self.source, self.work = cfg, size, source, work
        self.progress, self.device, self.weights = progress, device, weights
        self.depth_net, self.depth_meta = load_depth_net(weights)
        self.pose_net, _ = load_pose_net(weights)
        self.depth_net.train()
        self.pose_net.train()
        self.parallax = math.nan
        self.skip = int(cfg.adapt.skip)
        n = len(source)
        #: Blocks of frames held back from training: the judge's, and the photometric validation's.
        self.blocks = judge.holdout_blocks(n, cfg.adapt.holdout) if cfg.adapt.holdout > 0 else []
        self.parts = [FrameRange(source, r) for r in judge.kept_ranges(n, self.blocks)] if self.blocks else [source]
        #: Which frames the phases train on (the fits' pairs, the snippets): all but the blocks.
        self.trained = np.ones(n, dtype=bool)
        for b in self.blocks:
            self.trained[b.start:b.stop] = False
        if self.skip == 0:
            self.parallax = frame_parallax(source, self.depth_net, self.pose_net, size)
            self.skip = auto_skip(self.parallax, min(len(p) for p in self.parts), cfg.train.sequence_length)
        held = [FrameRange(source, b) for b in self.blocks] or [source]
        #: Snippets of consecutive frames (no augmentation; what the tracker asks of PoseNet) of the
        #: held-back blocks, whatever the training step: every phase's photometric validation.
        self.judge_set = _snippets(cfg, held, 1, augment=False)
        #: The judge's reference pairs (:func:`scslam.training.judge.epipolar_reference`); None
        #: without held-back blocks.
        self.reference: list | None = None
        self.gap = 0
        self.native: Any = None  # the input at its own size (build_reference)
        #: PoseNet's encoder features of the consecutive pairs, kept for the next fit while no
        #: training phase changes the encoder (a fit trains the decoder only).
        self.pair_features = None
        self.phases: list[dict] = []
        self.notes: list[str] = []
        #: The judge's score of the networks as they are (after the last kept phase).
        self.score: Any = None
        #: What the record keeps of the judge (``adapted.json`` ``judge``).
        self.judge_record: dict | None = None
        #: The depth network's weights when the final verdict refused the adaptation (the map
        #: may still use them: :func:`scslam.training.adapt_record.write_adapted_weights`).
        self.depth_candidate: dict | None = None

    def state(self) -> list[dict]:
        """A copy of both networks' weights and buffers (depth, pose)."""
        return [{k: v.detach().clone() for k, v in net.state_dict().items()} for net in (self.depth_net, self.pose_net)]

    def restore(self, state: list[dict]) -> None:
        """Back to the networks of ``state`` (:meth:`state`)."""
        for net, sd in zip((self.depth_net, self.pose_net), state):
            net.load_state_dict(sd)

    def photo_now(self) -> float:
        """The photometric loss on the judge's snippets of the networks as they are: the last
        kept phase's, else the source networks'."""
        kept = [p for p in self.phases if p["kept"]]
        return kept[-1]["photo_after"] if kept else self.phases[0]["photo_before"]

    def build_reference(self, native: Any) -> None:
        """The judge's reference on the held-back blocks, from ``native`` (the input at its native
        resolution, the same frames as the adaptation's source)."""
        frames = {i: native[i].image for b in self.blocks for i in b}
        self.reference, self.gap = judge.epipolar_reference(frames, native.K, self.blocks)
        self.native = native  # the run's refinement sees these frames too

    def trajectory_score(self, depth_net: Any = None, pose_net: Any = None, size: tuple[int, int] | None = None):
        """The judge's score (:class:`scslam.training.judge.TrajectoryScore`) of the held-back
        blocks tracked as the run would, with the networks as they are (or the ones given, at
        ``size``)."""
        nets = (self.depth_net, self.pose_net) if depth_net is None else (depth_net, pose_net)
        was = [net.training for net in nets]
        fe = judge.network_front_end(*nets, size or self.size, max(1, self.cfg.tracker.window))
        try:
            poses = judge.track_blocks(self.cfg, self.source, self.blocks, fe, self.size, self.native)
        finally:
            for net, mode in zip(nets, was):
                net.train(mode)
        return judge.score_poses(poses, self.reference)

    def judge(self, state: list[dict], what: str, against: float | None = None) -> dict:
        """Undo the last phase (back to ``state``) when it made the networks worse; its record.

        With the trajectory judge: worse is a judge's error above the last kept phase's by more
        than :data:`JUDGE_TOLERANCE`. Without: a photometric loss of consecutive frames above the
        loss before the phase (or ``against``, when given) by more than :data:`TEACHER_TOLERANCE`."""
        last = self.phases[-1]
        if self.reference is not None:
            before, after = self.score, self.trajectory_score()
            last["judge_before"], last["judge_after"] = before.as_dict(), after.as_dict()
            if not after.error <= before.error * (1.0 + JUDGE_TOLERANCE):
                self.restore(state)
                last["kept"] = False
                self.notes.append(f"adapt: {what} made the tracked trajectory of held-back frames agree worse with "
                                  f"their epipolar geometry ({before.error:.3f} -> {after.error:.3f}), so it is undone")
            else:
                self.score = after
            return last
        ref = last["photo_before"] if against is None else against
        if against is not None:
            last["judged_against"] = against
        if last["photo_after"] > ref * (1.0 + TEACHER_TOLERANCE):
            self.restore(state)
            last["kept"] = False
            self.notes.append(f"adapt: {what} raised the photometric loss of consecutive frames from "
                              f"{ref:.4f} to {last['photo_after']:.4f}, so it is undone")
        return last

    def train_phase(self, name: str, dataset: Any, steps: int, minutes: float, record: dict,
                    teacher_weight: float = 0.0, teacher_in_warp: bool = False, freeze_pose_encoder: bool = False,
                    known_before: bool = False) -> dict:
        """Train (:func:`frontend.train.train`) for one phase, validated on the judge's snippets;
        its record (``record`` plus the steps and the loss before and after). ``known_before``:
        the loss before is :meth:`photo_now` (not measured again)."""
        from frontend.train import train

        folder = self.work / name
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        opts = _train_options(self.cfg, steps, minutes, teacher_weight, teacher_in_warp=teacher_in_warp,
                              validate_first=not known_before)
        frozen = list(self.pose_net.encoder.parameters()) if freeze_pose_encoder else []
        for p in frozen:
            p.requires_grad_(False)
        try:
            res = train(self.depth_net, self.pose_net, dataset, self.judge_set, folder, opts, self.device,
                        progress=self.progress, seed=self.cfg.runtime.seed,
                        meta={"width": self.size[0], "height": self.size[1]})
        finally:
            for p in frozen:
                p.requires_grad_(True)
        self.pair_features = None  # the encoder may have changed
        before = self.photo_now() if known_before else _photo(res.val_history[0])
        self.phases.append({"name": name, **record, "steps": res.steps, "photo_before": before,
                            "photo_after": _photo(res.val_history[-1]), "kept": True,
                            "seconds": round(time.perf_counter() - t0, 2)})
        return self.phases[-1]

    def photo(self, val_set: Any) -> float:
        """The photometric loss of the networks as they are on ``val_set`` (no augmentation)."""
        from torch.utils.data import DataLoader

        from frontend.train.model import SCDepthModel
        from frontend.train.validation import val_subset, validate

        optim = self.cfg.adapt.optim
        loader = DataLoader(val_subset(val_set, optim.val_samples), batch_size=optim.batch_size)
        opts = _train_options(self.cfg, 1, 0.0, 0.0)
        return _photo(validate(SCDepthModel(self.depth_net, self.pose_net), loader, opts, self.device))

    def fit_pose(self, poses: np.ndarray, teacher: str, against: float | None = None) -> dict:
        """Fit PoseNet's decoder to the frame-to-frame motion of the trajectory ``poses`` (of the
        refinement ``teacher``), smoothed over ``adapt.teacher_smoothing`` frames, on the pairs of
        frames it trains on (:func:`frontend.train.pose_fit.fit_pose_decoder`); judged
        (:meth:`judge`, against ``against`` when given). Its record."""
        import torch

        from frontend.inference import PosePredictor
        from frontend.train.pose_fit import encode_pairs, fit_pose_decoder

        a = self.cfg.adapt
        before = self.photo_now()
        state = self.state()
        if self.pair_features is None:  # the encoder is frozen in the fit: one pass serves every teacher
            pre = PosePredictor(self.pose_net, size=self.size, batch_size=8, bf16=False)
            frames = pre.preprocess([self.source[i][0] for i in range(len(self.source))])
            self.pair_features = encode_pairs(self.pose_net, frames)
        motions = frame_motions(smooth_trajectory(poses, a.teacher_smoothing))
        pairs = np.flatnonzero(self.trained[:-1] & self.trained[1:])  # pairs (t, t + 1) of training frames
        n = len(motions)
        features = self.pair_features[torch.from_numpy(np.concatenate([pairs, n + pairs]))]
        fit = fit_pose_decoder(self.pose_net, None, torch.from_numpy(motions[pairs]).float(), features=features,
                               epochs=a.pose_fit_epochs, seed=self.cfg.runtime.seed)
        self.phases.append({"name": "pose_fit", "teacher": teacher, "steps": 0, "epochs": a.pose_fit_epochs,
                            "pairs": fit.pairs, "fit_loss_before": fit.loss_before, "fit_loss_after": fit.loss_after,
                            "seconds": round(fit.seconds, 2), "photo_before": before,
                            "photo_after": self.photo(self.judge_set), "kept": True})
        return self.judge(state, f"fitting PoseNet to the {teacher} teacher", against)

    def depth_phase(self, poses: np.ndarray, teacher: str, steps: int, minutes: float) -> dict:
        """Train the depth alone with the paper's losses, warped with the teacher trajectory
        ``poses`` (PoseNet neither run nor trained), at the frame step; judged. Its record."""
        state = self.state()
        teachers = teacher_slices(self.parts, poses)
        self.train_phase("depth", _snippets(self.cfg, self.parts, self.skip, teachers), steps, minutes,
                         {"teacher": teacher}, teacher_in_warp=True, known_before=True)
        return self.judge(state, f"the depth phase with the {teacher} teacher's poses")


#: A phase is kept unless the judge's error (:attr:`scslam.training.judge.TrajectoryScore.error`)
#: after it exceeds the last kept phase's by more than this fraction.
JUDGE_TOLERANCE = 0.0


def adapt_weights(
    cfg: Any,
    weights: str | os.PathLike,
    out: str | os.PathLike,
    *,
    work_dir: str | os.PathLike | None = None,
    reuse: bool = True,
    progress: Callable[[Any], None] | None = None,
    stage: Callable[[str], None] | None = None,
    device: str = "cpu",
) -> AdaptResult:
    """Adapt the networks of ``weights`` to the sequence ``cfg.data`` describes; write ``out``.

    Each phase is kept only where it does not raise the photometric loss on the validation
    snippets (label-free): a teacher whose poses explain the frames worse than PoseNet's own is
    undone, and so is an adaptation that leaves the loss above the source weights' (the source
    networks are written then, and the record says so).

    Args:
        cfg: resolved config; ``data`` picks the frames, ``adapt`` the budget and teacher,
            ``train`` the recipe (loss weights, augmentation zoom), ``tracker`` the teacher's
            refinement settings.
        weights: the weights to start from.
        out: the adapted weights file to write (its record goes beside it, ``.json``).
        work_dir: folder for the training logs of both phases (default: ``out``'s folder /
            ``adapt``).
        reuse: return an earlier adaptation at ``out`` of the same input, weights and settings
            instead of adapting again.
        progress: called with each :class:`frontend.train.TrainProgress` (loss per step).
        stage: called with a line when a phase starts.

    Raises:
        ConfigError: bad settings; DatasetError: an input too short for one snippet; OutputError:
        ``out``'s folder or ``work_dir`` cannot be made or written (said before any work).
    """
    from scslam.io import make_folder, write_json

    say = stage or (lambda line: None)
    weights, out = Path(weights), Path(out)
    earlier = _check_or_reuse(cfg, weights, out, reuse)
    if earlier is not None:
        return earlier
    work = Path(work_dir) if work_dir is not None else out.parent / "adapt"
    make_folder(out.parent, "the folder of the adapted weights")  # before the minutes of work, not after
    make_folder(work, "the adaptation's work folder")
    t0 = time.perf_counter()
    job, seq = _start(cfg, weights, work, progress, device, say)
    source_state = job.state()
    source_score = start_judge(job, cfg, say)
    if job.reference is not None or not job.blocks and cfg.adapt.holdout <= 0:
        _phases(job, seq, t0, say)
    verdict(job, source_score, source_state)
    seconds = time.perf_counter() - t0
    record = adaptation_record(job, cfg, weights, seq, seconds)
    write_adapted_weights(job, record, weights, out)
    record["weights_sha256"] = file_sha256(out)
    write_json(out.with_suffix(ADAPT_RECORD_SUFFIX), record)
    before, after = record["photo_before"], record["photo_after"]
    return AdaptResult(out, record, photo_before=math.nan if before is None else before,
                       photo_after=math.nan if after is None else after, steps=record["steps"], seconds=seconds,
                       warnings=list(job.notes))


def _check_or_reuse(cfg: Any, weights: Path, out: Path, reuse: bool) -> AdaptResult | None:
    """Refuse missing weights or no budget (ConfigError); with ``reuse``, the result of an earlier
    adaptation at ``out`` of the same input, weights and settings, else None."""
    if not weights.is_file():
        raise ConfigError(f"{weights}: weights file not found (the weights to adapt)")
    a = cfg.adapt
    if a.steps <= 0 and a.minutes <= 0:
        raise ConfigError("adapt.steps / adapt.minutes: give a budget (steps > 0 or minutes > 0)")
    if not reuse:
        return None
    record = find_reusable(out, cfg, weights)
    if record is None:
        return None
    return AdaptResult(out, record, reused=True, photo_before=_number(record["photo_before"]),
                       photo_after=_number(record["photo_after"]), steps=record["steps"])


def _start(cfg: Any, weights: Path, work: Path, progress: Callable[[Any], None] | None, device: str,
           say: Callable[[str], None]) -> tuple[_Adaptation, Any]:
    """Read the input at the adaptation's size into memory and set up the adaptation (the frame
    step measured where ``adapt.skip`` is 0); ``(job, sequence)``. DatasetError: too few frames."""
    from scslam.datasets import open_from_config
    from scslam.training.sources import InMemory

    a = cfg.adapt
    size = adapt_size(cfg, weights)
    seq = open_from_config(dataclasses.replace(cfg.data, width=size[0], height=size[1]))
    say(f"adapt: reading {len(seq)} frames of {seq.name} at {size[0]}x{size[1]}")
    source = InMemory(seq)
    if len(source) < 1 + (cfg.train.sequence_length - 1) * max(1, a.skip):
        raise DatasetError(f"{seq.name}: {len(source)} frames are too few to adapt on "
                           f"({cfg.train.sequence_length}-frame snippets, adapt.skip {a.skip})")
    job = _Adaptation(cfg, weights, size, source, work, progress, device)
    if a.skip == 0:
        say(f"adapt: frame step {job.skip} (parallax {job.parallax:.4f} a frame; adapt.skip 0 takes the smallest "
            f"step reaching {AUTO_SKIP_PARALLAX:g}, at most {AUTO_SKIP_MAX})")
    return job, seq


def _phases(job: _Adaptation, seq: Any, t0: float, say: Callable[[str], None]) -> None:
    """Phase 1, the paper's losses (scored, never undone: the final verdict weighs it with the rest),
    then the teacher phases the settings ask for."""
    a = job.cfg.adapt
    teacher_term = a.teacher != "none" and a.teacher_weight > 0
    pose_fit = a.teacher != "none" and a.pose_fit_epochs > 0
    share = a.teacher_from if teacher_term else 1.0
    say("adapt: phase 1, the paper's losses" + (" (then the teacher pass)" if teacher_term or pose_fit else ""))
    job.train_phase("photometric", _snippets(job.cfg, job.parts, job.skip),
                    max(1, round(a.steps * share)) if a.steps > 0 else UNLIMITED_STEPS, a.minutes * share,
                    {"teacher_weight": 0.0}, freeze_pose_encoder=a.freeze_pose_encoder)
    if job.reference is not None:  # not undone: a PoseNet trained at the frame step is not meant to track
        # alone (the fits repair its consecutive-frame motion), and what it is for, the depth, the
        # teacher and the fits build on; its score is the one the fits must then improve on
        job.phases[-1]["judge_before"] = job.score.as_dict()
        job.score = job.trajectory_score()
        job.phases[-1]["judge_after"] = job.score.as_dict()
    if teacher_term or pose_fit:
        _teacher_phases(job, seq, t0, say, teacher_term, pose_fit)


def _teacher_phases(job: _Adaptation, seq: Any, t0: float, say: Callable[[str], None], teacher_term: bool,
                    pose_fit: bool) -> None:
    """The teacher pass, then the phase with the teacher term (with what is left of the budget)
    and the fit of PoseNet's decoder to the teacher's motion, as the settings ask; then the second
    teacher's pass from PoseNet as it is (fitted where the fit was kept) and its fit, then the
    depth phase with the last kept fit's teacher poses (the first teacher's where no fit was kept).
    Each is judged on its own: an undone phase does not stop the next."""
    a = job.cfg.adapt
    poses = _teacher_pass(job, seq, a.teacher, TEACHER_POSES, say)
    if teacher_term:
        left_steps = a.steps - job.phases[0]["steps"] if a.steps > 0 else UNLIMITED_STEPS
        if a.steps > 0 and left_steps < 1:
            job.notes.append("adapt: no steps left for the phase with the teacher term")
        elif (minutes := _time_for(a, t0, job, "the phase with the teacher term")) is not None:
            say(f"adapt: phase 2, the paper's losses + the {a.teacher} teacher (weight {a.teacher_weight:g})")
            state = job.state()
            teachers = teacher_slices(job.parts, poses)
            job.train_phase("teacher", _snippets(job.cfg, job.parts, job.skip, teachers), left_steps,
                            minutes, {"teacher_weight": a.teacher_weight},
                            teacher_weight=a.teacher_weight, freeze_pose_encoder=a.freeze_pose_encoder,
                            known_before=True)
            job.judge(state, f"the {a.teacher} teacher")
    if not pose_fit:
        return
    say(f"adapt: fitting PoseNet's decoder to the {a.teacher} teacher's motion ({a.pose_fit_epochs} epochs)")
    untaught = job.photo_now()
    fitted = job.fit_pose(poses, a.teacher)["kept"]
    taught = a.teacher
    if a.second_teacher != "none" and _time_for(a, t0, job, "the second teacher") is not None:
        second = _teacher_pass(job, seq, a.second_teacher, SECOND_TEACHER_POSES, say,
                               "from the fitted PoseNet" if fitted else "from PoseNet (the first fit was undone)")
        say(f"adapt: fitting PoseNet's decoder to the {a.second_teacher} teacher's motion ({a.pose_fit_epochs} epochs)")
        # the photometric judge compares it, like the first fit, with PoseNet before any teacher:
        # the direct refinement minimises that loss itself, so the first fit's figure would favour
        # a direct teacher over any other
        if job.fit_pose(second, a.second_teacher, against=untaught)["kept"]:
            poses, taught = second, a.second_teacher
    minutes = _time_for(a, t0, job, "the depth phase") if a.depth_steps > 0 else None
    if minutes is not None:
        say(f"adapt: depth phase, the paper's losses for the depth alone with the {taught} teacher's poses "
            f"({a.depth_steps} steps)")
        job.depth_phase(smooth_trajectory(poses, a.teacher_smoothing), taught, a.depth_steps, minutes)


def _time_for(a: Any, t0: float, job: _Adaptation, what: str) -> float | None:
    """The minutes ``adapt.minutes`` leaves for ``what`` (0.0: no time budget, as
    :class:`frontend.config.TrainOptions` ``max_minutes`` takes it), or None, with a note, when
    none are left."""
    if a.minutes <= 0:
        return 0.0
    left = a.minutes - (time.perf_counter() - t0) / 60.0
    if left <= 0:
        job.notes.append(f"adapt: no time left for {what}")
        return None
    return left


def _teacher_pass(job: _Adaptation, seq: Any, refine: str, name: str, say: Callable[[str], None],
                  why: str = "") -> np.ndarray:
    """Track the frames with the networks as they are and the refinement ``refine`` (direct and
    epipolar at the reading size, as the recipe was chosen; hybrid on the native frames); the
    trajectory, also written to the work folder as ``name``."""
    from scslam.trajectory import write_kitti_poses

    say(f"adapt: teacher pass, tracking the {len(job.source)} frames with tracker.refine={refine}" + (f" {why}" if why else ""))
    poses = teacher_trajectory(job.cfg, seq, job.source, job.depth_net, job.pose_net, job.size, job.device,
                               refine=refine, native=job.native if refine == "hybrid" else None)
    write_kitti_poses(job.work / name, poses)  # what PoseNet is taught, for inspection
    return poses
