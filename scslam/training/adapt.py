"""Self-supervised adaptation to the input itself: ``scslam adapt`` and ``scslam run --adapt``.

The weights a user has were trained on other footage (the shipped ones on synthetic streets).
Adaptation fine-tunes both networks on the very sequence that is to be tracked, with the paper's
losses and the trainer and recipe of ``scslam train`` (:func:`frontend.train.train`, the
``train`` section's loss and optimiser settings), from the given weights, within a budget of
steps or minutes. It needs no labels: the frames are all it reads.

The photometric loss teaches the depth well, but it teaches PoseNet little where the motion
is small and mostly rotation (hand-held video at 30 Hz), while the tracker's geometric refinement
(``tracker.refine``), given that adapted depth, tracks such footage well. So:

1. the paper's losses (depth and pose): the whole budget, or ``adapt.teacher_from`` of it when
   ``adapt.teacher_weight`` > 0 asks for step 3;
2. the teacher pass: the sequence is tracked with the adapted networks and the refinement
   ``adapt.teacher`` (loop closure as ``loops`` says, no map), giving a pose for every frame
   (:func:`scslam.training.motion.teacher_trajectory`);
3. only with ``adapt.teacher_weight`` > 0, the rest of the budget: the paper's losses plus the
   teacher term (:func:`frontend.losses.teacher_pose_loss`), which pulls PoseNet's relative
   poses of each snippet towards the teacher's;
4. with ``adapt.pose_fit_epochs`` > 0, PoseNet's decoder is fitted to the teacher's
   frame-to-frame motion (:func:`frontend.train.pose_fit.fit_pose_decoder`, encoder frozen:
   seconds, not minutes).

Steps 3 and 4 are undone where they raise the photometric loss (by more than
:data:`TEACHER_TOLERANCE`; step 4 on snippets of consecutive frames, which is what the tracker
asks of PoseNet): the teacher's poses then explain the frames worse than PoseNet's own, and the
record says so.

Before the first step and after the last, the photometric loss is measured on the same
``adapt.val_samples`` snippets of consecutive frames (no augmentation): the before and after a run
reports. It is also the label-free judge: a phase that raises it is undone (the source weights
are kept when nothing lowered it). Each training phase also records its own validation at its
frame step.

The adapted weights are written with what they were adapted on (:data:`ADAPT_META_KEY` in the
file's meta, and the whole record as JSON beside it: ``adapted.pth`` -> ``adapted.json``): the input, its frames, the source weights' SHA-256,
the settings, the losses. :func:`find_reusable` tells whether a file can be reused for the same
input, weights and settings, so a rerun does not adapt again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scslam.errors import ConfigError, DatasetError
from scslam.training.motion import (
    AUTO_SKIP_MAX,
    AUTO_SKIP_PARALLAX,
    auto_skip,
    frame_motions,
    frame_parallax,
    smooth_trajectory,
    teacher_trajectory,
)

#: Key of the adaptation record in the adapted weights file's meta.
ADAPT_META_KEY = "adapted"
#: Suffix of the record beside the adapted weights (``adapted.pth`` -> ``adapted.json``).
ADAPT_RECORD_SUFFIX = ".json"
#: Steps of a phase whose budget is minutes only (the time ends it long before).
UNLIMITED_STEPS = 100_000
#: File name of the adapted weights in a run folder (``scslam run --adapt``).
ADAPTED_WEIGHTS = "adapted.pth"
#: The teacher pass's trajectory (KITTI pose file) in the adaptation's work folder.
TEACHER_POSES = "teacher_poses.txt"


@dataclass
class AdaptResult:
    """What :func:`adapt_weights` did.

    Attributes:
        weights: the adapted weights file.
        record: the adaptation record (what ``adapted.json`` holds).
        reused: True when an earlier adaptation of the same input, weights and settings was
            found and nothing was trained.
        photo_before / photo_after: photometric loss on snippets of consecutive frames (no
            augmentation; what the tracker asks of the networks) before the first step and
            after the last.
        steps: optimisation steps taken; seconds: wall-clock seconds of the whole adaptation.
    """

    weights: Path
    record: dict
    reused: bool = False
    photo_before: float = math.nan
    photo_after: float = math.nan
    steps: int = 0
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """What a run reports of it (``metrics.json`` ``run.adaptation``)."""
        rec = self.record
        return {"weights": str(self.weights), "reused": self.reused, "source_weights": rec.get("source_weights"),
                "frames": rec.get("frames"), "steps": rec.get("steps"), "seconds": rec.get("seconds"),
                "photo_before": self.photo_before, "photo_after": self.photo_after,
                "teacher": rec.get("settings", {}).get("teacher"), "phases": rec.get("phases")}


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def adapt_size(cfg: Any, weights: str | os.PathLike) -> tuple[int, int]:
    """``(W, H)`` the networks adapt (and then run) at: ``run.network_size`` when set, else the
    weights' training size, else ``data.width`` x ``data.height``; multiples of 32.

    Raises:
        ConfigError: a size that is not a multiple of 32.
    """
    from frontend.networks.checkpoints import load_depth_net
    from scslam.slam.frontends import network_size_setting

    size = network_size_setting(cfg.run.network_size)
    if size is None:
        _, meta = load_depth_net(weights)
        if meta.get("width") and meta.get("height"):
            size = (int(meta["width"]), int(meta["height"]))
        else:
            size = (int(cfg.data.width), int(cfg.data.height))
    if size[0] % 32 or size[1] % 32 or min(size) < 64:
        raise ConfigError(f"run.network_size: adaptation trains the networks at {size[0]}x{size[1]}, which must be "
                          "multiples of 32 and at least 64 (set run.network_size, e.g. [160, 128])")
    return size


def input_identity(cfg: Any) -> dict:
    """What names the adapted-on input: the ``data`` settings that pick the frames."""
    d = cfg.data
    return {"kind": d.kind, "root": str(Path(d.root).resolve()) if d.root else "", "sequence": str(d.sequence),
            "camera": d.camera, "pattern": d.pattern, "start": d.start, "stride": d.stride,
            "max_frames": d.max_frames}


def adapt_settings(cfg: Any, size: tuple[int, int]) -> dict:
    """The settings an adaptation depends on (a rerun with others adapts again)."""
    return {"size": list(size), **dataclasses.asdict(cfg.adapt), "loss": dataclasses.asdict(cfg.train.loss),
            "seed": cfg.runtime.seed}


def find_reusable(path: str | os.PathLike, cfg: Any, weights: str | os.PathLike) -> dict | None:
    """The record of the adapted weights at ``path`` when they were adapted from ``weights`` on
    the same input with the same settings as ``cfg`` says, else None."""
    path = Path(path)
    record_file = path.with_suffix(ADAPT_RECORD_SUFFIX)
    if not path.is_file() or not record_file.is_file():
        return None
    try:
        record = json.loads(record_file.read_text())
    except (OSError, ValueError):
        return None
    want = {"input": input_identity(cfg), "source_sha256": file_sha256(weights),
            "settings": adapt_settings(cfg, adapt_size(cfg, weights))}
    if any(record.get(k) != v for k, v in want.items()):
        return None
    if record.get("weights_sha256") != file_sha256(path):  # the weights file was replaced since
        return None
    return record


def _train_options(cfg: Any, steps: int, minutes: float, teacher_weight: float, val_samples: int):
    """The ``train`` recipe (loss weights, optimiser) with the adaptation's budget and data."""
    from scslam.training.run import train_options

    a = cfg.adapt
    base = train_options(cfg)
    loss = dataclasses.replace(base.loss, teacher_weight=teacher_weight, rotation_weight=0.0)
    return dataclasses.replace(
        base, epochs=1, epoch_size=max(1, steps), batch_size=a.batch_size, lr=a.lr, lr_milestones=(),
        val_samples=val_samples, validate_first=True, tensorboard=False, keep_epochs=False, average_from=0,
        select_by="score", max_minutes=minutes, checkpoint_every=0, loss=loss, workers=0, freeze_bn=a.freeze_bn,
        warmup_steps=a.warmup_steps,
    )


def _snippets(cfg: Any, source: Any, skip: int, teacher: np.ndarray | None = None, augment: bool = True):
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset

    t = cfg.train
    aug = AugmentConfig(scale_crop=t.scale_crop, max_scale=t.max_scale, flip=False) if augment else None
    return SnippetDataset([source], t.sequence_length, skip, aug, cfg.runtime.seed,
                          teacher=None if teacher is None else [teacher])


#: The teacher's phase is kept unless it raises the photometric loss (no augmentation, the same
#: snippets) by more than this fraction over the first phase's: a label-free check that its
#: poses explain the frames at least as well as PoseNet's own did.
TEACHER_TOLERANCE = 0.01


def _state(*nets: Any) -> list[dict]:
    return [{k: v.detach().clone() for k, v in net.state_dict().items()} for net in nets]


def _restore(*nets_and_state: Any) -> None:
    *nets, state = nets_and_state
    for net, sd in zip(nets, state):
        net.load_state_dict(sd)


def _photo(metrics: dict) -> float:
    return float(metrics.get("photo", math.nan))


class _Adaptation:
    """One adaptation under way: the networks, the frames, the validation snippets, the phases
    done so far (what the record keeps) and the notes for the user."""

    def __init__(self, cfg: Any, weights: Path, size: tuple[int, int], source: Any, work: Path,
                 progress: Callable[[Any], None] | None, device: str):
        from frontend.networks.checkpoints import load_depth_net, load_pose_net

        self.cfg, self.size, self.source, self.work = cfg, size, source, work
        self.progress, self.device = progress, device
        self.depth_net, self.depth_meta = load_depth_net(weights)
        self.pose_net, _ = load_pose_net(weights)
        self.depth_net.train()
        self.pose_net.train()
        self.parallax = math.nan
        self.skip = int(cfg.adapt.skip)
        if self.skip == 0:
            self.parallax = frame_parallax(source, self.depth_net, self.pose_net, size)
            self.skip = auto_skip(self.parallax, len(source), cfg.train.sequence_length)
        self.val_set = _snippets(cfg, source, self.skip, augment=False)
        #: Snippets of consecutive frames (what the tracker asks of PoseNet): the judge of the fit
        #: and, when the frame step is not 1, the set the before and after are measured on.
        self.judge_set = self.val_set if self.skip == 1 else _snippets(cfg, source, 1, augment=False)
        self.consecutive_before = self.consecutive_after = math.nan
        self.phases: list[dict] = []
        self.notes: list[str] = []

    def state(self) -> list[dict]:
        return _state(self.depth_net, self.pose_net)

    def restore(self, state: list[dict]) -> None:
        _restore(self.depth_net, self.pose_net, state)

    def phase(self, name: str, dataset: Any, steps: int, minutes: float, weight: float) -> dict:
        """Train both networks (:func:`frontend.train.train`) for one phase; its record."""
        from frontend.train import train

        folder = self.work / name
        folder.mkdir(parents=True, exist_ok=True)
        opts = _train_options(self.cfg, steps, minutes, weight, self.cfg.adapt.val_samples)
        res = train(self.depth_net, self.pose_net, dataset, self.val_set, folder, opts, self.device,
                    progress=self.progress, seed=self.cfg.runtime.seed,
                    meta={"width": self.size[0], "height": self.size[1]})
        self.phases.append({"name": name, "steps": res.steps, "photo_before": _photo(res.val_history[0]),
                            "photo_after": _photo(res.val_history[-1]), "teacher_weight": weight, "kept": True})
        self.consecutive_after = math.nan  # the networks changed
        return self.phases[-1]

    def keep_if_better(self, state: list[dict], than: float, what: str) -> None:
        """Undo the last phase (back to ``state``) when it left the photometric loss above ``than``
        (by more than :data:`TEACHER_TOLERANCE`)."""
        last = self.phases[-1]
        if last["photo_after"] > than * (1.0 + TEACHER_TOLERANCE):
            self.restore(state)
            last["kept"] = False
            self.notes.append(f"adapt: {what} raised the photometric loss from {than:.4f} to "
                              f"{last['photo_after']:.4f}, so it is undone")

    def photo(self, val_set: Any) -> float:
        """The photometric loss of the networks as they are on ``val_set`` (no augmentation)."""
        from torch.utils.data import DataLoader

        from frontend.train.model import SCDepthModel
        from frontend.train.validation import val_subset, validate

        opts = _train_options(self.cfg, 1, 0.0, 0.0, self.cfg.adapt.val_samples)
        loader = DataLoader(val_subset(val_set, opts.val_samples), batch_size=opts.batch_size)
        return _photo(validate(SCDepthModel(self.depth_net, self.pose_net), loader, opts, self.device))

    def fit_pose(self, poses: np.ndarray) -> dict:
        """Fit PoseNet's decoder to the frame-to-frame motion of the teacher's trajectory,
        smoothed over ``adapt.teacher_smoothing`` frames
        (:func:`frontend.train.pose_fit.fit_pose_decoder`); undone where it raises the
        photometric loss of consecutive frames (what the tracker asks of PoseNet) by more than
        :data:`TEACHER_TOLERANCE`. Its record."""
        import torch

        from frontend.inference import PosePredictor
        from frontend.train.pose_fit import fit_pose_decoder

        a = self.cfg.adapt
        judge_set = self.judge_set
        before = self.val_photo()  # measured on these networks by the last kept phase
        judge_before = before if self.skip == 1 else self.photo(judge_set)
        state = self.state()
        pre = PosePredictor(self.pose_net, size=self.size, batch_size=8, bf16=False)
        frames = pre.preprocess([self.source[i][0] for i in range(len(self.source))])
        motions = frame_motions(smooth_trajectory(poses, a.teacher_smoothing))
        fit = fit_pose_decoder(self.pose_net, frames, torch.from_numpy(motions).float(),
                               epochs=a.pose_fit_epochs, seed=self.cfg.runtime.seed)
        judge_after = self.photo(judge_set)
        after = judge_after if self.skip == 1 else self.photo(self.val_set)
        self.phases.append({"name": "pose_fit", "steps": 0, "epochs": a.pose_fit_epochs, "pairs": fit.pairs,
                            "fit_loss_before": fit.loss_before, "fit_loss_after": fit.loss_after,
                            "seconds": round(fit.seconds, 2), "photo_before": before, "photo_after": after,
                            "photo_consecutive_before": judge_before, "photo_consecutive_after": judge_after,
                            "kept": True})
        self.consecutive_after = judge_after
        if judge_after > judge_before * (1.0 + TEACHER_TOLERANCE):
            self.restore(state)
            self.phases[-1]["kept"] = False
            self.consecutive_after = judge_before
            self.notes.append(f"adapt: fitting PoseNet to the {a.teacher} teacher raised the photometric loss of "
                              f"consecutive frames from {judge_before:.4f} to {judge_after:.4f}, so it is undone")
        return self.phases[-1]

    def val_photo(self) -> float:
        """The photometric loss on the validation snippets of the networks as they are: the last
        kept phase's, else the source networks'."""
        kept = [p for p in self.phases if p["kept"]]
        return kept[-1]["photo_after"] if kept else self.phases[0]["photo_before"]

    @property
    def photo_before(self) -> float:
        """The photometric loss of the source networks on consecutive frames (the validation
        snippets when the frame step is 1)."""
        return self.phases[0]["photo_before"] if self.skip == 1 else self.consecutive_before

    @property
    def photo_after(self) -> float:
        """The same of the networks as they are now (measured by :meth:`measure_after` when the
        frame step is not 1)."""
        return self.val_photo() if self.skip == 1 else self.consecutive_after

    def measure_before(self) -> None:
        if self.skip != 1:
            self.consecutive_before = self.photo(self.judge_set)

    def measure_after(self) -> None:
        """Measure :attr:`photo_after` unless the fit already did on these networks."""
        if self.skip != 1 and math.isnan(self.consecutive_after):
            self.consecutive_after = self.photo(self.judge_set)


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
        ConfigError: bad settings; DatasetError: an input too short for one snippet.
    """
    from frontend.networks.checkpoints import save_checkpoint
    from scslam.datasets import open_from_config
    from scslam.io import write_json
    from scslam.training.sources import InMemory

    say = stage or (lambda line: None)
    weights, out = Path(weights), Path(out)
    if not weights.is_file():
        raise ConfigError(f"{weights}: weights file not found (the weights to adapt)")
    a = cfg.adapt
    if a.steps <= 0 and a.minutes <= 0:
        raise ConfigError("adapt.steps / adapt.minutes: give a budget (steps > 0 or minutes > 0)")
    if reuse:
        record = find_reusable(out, cfg, weights)
        if record is not None:
            return AdaptResult(out, record, reused=True, photo_before=record["photo_before"],
                               photo_after=record["photo_after"], steps=record["steps"])
    t0 = time.perf_counter()
    size = adapt_size(cfg, weights)
    seq = open_from_config(dataclasses.replace(cfg.data, width=size[0], height=size[1]))
    say(f"adapt: reading {len(seq)} frames of {seq.name} at {size[0]}x{size[1]}")
    source = InMemory(seq)
    if len(source) < 1 + (cfg.train.sequence_length - 1) * max(1, a.skip):
        raise DatasetError(f"{seq.name}: {len(source)} frames are too few to adapt on "
                           f"({cfg.train.sequence_length}-frame snippets, adapt.skip {a.skip})")
    job = _Adaptation(cfg, weights, size, source, Path(work_dir) if work_dir is not None else out.parent / "adapt",
                      progress, device)
    if a.skip == 0:
        say(f"adapt: frame step {job.skip} (parallax {job.parallax:.4f} a frame; adapt.skip 0 takes the smallest "
            f"step reaching {AUTO_SKIP_PARALLAX:g}, at most {AUTO_SKIP_MAX})")
    source_state = job.state()
    teacher_term = a.teacher != "none" and a.teacher_weight > 0
    pose_fit = a.teacher != "none" and a.pose_fit_epochs > 0
    share = a.teacher_from if teacher_term else 1.0
    job.measure_before()
    say("adapt: phase 1, the paper's losses" + (" (then the teacher pass)" if teacher_term or pose_fit else ""))
    job.phase("photometric", _snippets(cfg, source, job.skip), max(1, round(a.steps * share)) if a.steps > 0 else UNLIMITED_STEPS,
              a.minutes * share, 0.0)
    if teacher_term or pose_fit:
        _teacher_phases(job, seq, t0, say, teacher_term, pose_fit)
    job.measure_after()
    if job.photo_after > job.photo_before:  # nothing the frames could tell made them better explained
        job.notes.append(f"adapt: the photometric loss did not go down ({job.photo_before:.4f} -> "
                         f"{job.photo_after:.4f}); the source weights are kept")
        job.restore(source_state)
        for p in job.phases:
            p["kept"] = False
        job.consecutive_after = job.consecutive_before
    seconds = time.perf_counter() - t0
    before, after = job.photo_before, job.photo_after
    record = {
        "input": input_identity(cfg), "sequence": seq.name, "frames": len(source),
        "source_weights": str(weights.resolve()), "source_sha256": file_sha256(weights),
        "settings": adapt_settings(cfg, size), "skip": job.skip, "photo_measured_on": "consecutive frames",
        "parallax": None if math.isnan(job.parallax) else round(job.parallax, 6),
        "steps": sum(p["steps"] for p in job.phases),
        "seconds": round(seconds, 2), "phases": job.phases, "photo_before": before, "photo_after": after,
        "notes": job.notes,
    }
    meta = {"width": size[0], "height": size[1], "mean": job.depth_meta.get("mean"), "std": job.depth_meta.get("std"),
            ADAPT_META_KEY: {k: record[k] for k in ("sequence", "frames", "source_sha256", "steps",
                                                    "photo_before", "photo_after")}}
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, {"depth": job.depth_net, "pose": job.pose_net}, {k: v for k, v in meta.items() if v is not None})
    record["weights_sha256"] = file_sha256(out)
    write_json(out.with_suffix(ADAPT_RECORD_SUFFIX), record)
    return AdaptResult(out, record, photo_before=before, photo_after=after, steps=record["steps"], seconds=seconds,
                       warnings=list(job.notes))


def _teacher_phases(job: _Adaptation, seq: Any, t0: float, say: Callable[[str], None], teacher_term: bool,
                    pose_fit: bool) -> None:
    """The teacher pass, then the phase with the teacher term (with what is left of the budget)
    and the fit of PoseNet's decoder to the teacher's motion, as the settings ask."""
    a = job.cfg.adapt
    say(f"adapt: teacher pass, tracking the {len(job.source)} frames with tracker.refine={a.teacher}")
    poses = teacher_trajectory(job.cfg, seq, job.source, job.depth_net, job.pose_net, job.size, job.device)
    from scslam.trajectory import write_kitti_poses

    write_kitti_poses(job.work / TEACHER_POSES, poses)  # what PoseNet is taught, for inspection
    if teacher_term:
        left_steps = a.steps - job.phases[0]["steps"] if a.steps > 0 else UNLIMITED_STEPS
        left_minutes = a.minutes - (time.perf_counter() - t0) / 60.0 if a.minutes > 0 else 0.0
        if (a.steps > 0 and left_steps < 1) or (a.minutes > 0 and left_minutes <= 0):
            job.notes.append("adapt: no budget left after the teacher pass")
        else:
            say(f"adapt: phase 2, the paper's losses + the {a.teacher} teacher (weight {a.teacher_weight:g})")
            state = job.state()
            job.phase("teacher", _snippets(job.cfg, job.source, job.skip, poses), left_steps, max(left_minutes, 0.0),
                      a.teacher_weight)
            job.keep_if_better(state, job.phases[0]["photo_after"], f"the {a.teacher} teacher")
    if pose_fit:
        say(f"adapt: fitting PoseNet's decoder to the {a.teacher} teacher's motion ({a.pose_fit_epochs} epochs)")
        job.fit_pose(poses)
