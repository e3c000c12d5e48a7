"""Self-supervised adaptation to the input itself: ``scslam adapt`` and ``scslam run --adapt``.

The weights a user has were trained on other footage (the shipped ones on synthetic streets).
Adaptation fine-tunes both networks on the very sequence that is to be tracked, with the paper's
losses and the trainer and recipe of ``scslam train`` (:func:`frontend.train.train`, the
``train`` section's loss and optimiser settings), from the given weights, within a budget of
steps or minutes. It needs no labels: the frames are all it reads.

It runs in two phases. The photometric loss teaches the depth well, but it teaches PoseNet
little where the motion is mostly rotation (handheld video), while the tracker's geometric
refinement (``tracker.refine``), given that adapted depth, tracks such footage well. So:

1. ``adapt.teacher_from`` of the budget: the paper's losses alone (depth and pose);
2. the teacher pass: the sequence is tracked with the adapted networks and the refinement
   ``adapt.teacher`` (no loops, no map), giving a pose for every frame;
3. the rest of the budget: the paper's losses plus the teacher term
   (:func:`frontend.losses.teacher_pose_loss`, ``adapt.teacher_weight``), which pulls PoseNet's
   relative poses of each snippet towards the teacher's. Where that raises the photometric loss
   (by more than :data:`TEACHER_TOLERANCE`: the teacher's poses explain the frames worse than
   PoseNet's own), the networks of the first phase are kept, and the record says so.

Before the first step and after the last, the photometric loss is measured on the same
``adapt.val_samples`` snippets (no augmentation): the before and after a run reports.

The adapted weights are written with what they were adapted on (:data:`ADAPT_META_KEY` in the
file's meta, and the whole record as JSON beside it: ``adapted.pth`` -> ``adapted.json``): the input, its frames, the source weights' SHA-256,
the settings, the losses. :func:`find_reusable` tells whether a file can be reused for the same
input, weights and settings, so a rerun does not adapt again.
"""

from __future__ import annotations

import copy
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

#: Key of the adaptation record in the adapted weights file's meta.
ADAPT_META_KEY = "adapted"
#: Suffix of the record beside the adapted weights (``adapted.pth`` -> ``adapted.json``).
ADAPT_RECORD_SUFFIX = ".json"
#: Steps of a phase whose budget is minutes only (the time ends it long before).
UNLIMITED_STEPS = 100_000
#: File name of the adapted weights in a run folder (``scslam run --adapt``).
ADAPTED_WEIGHTS = "adapted.pth"


@dataclass
class AdaptResult:
    """What :func:`adapt_weights` did.

    Attributes:
        weights: the adapted weights file.
        record: the adaptation record (what ``adapted.json`` holds).
        reused: True when an earlier adaptation of the same input, weights and settings was
            found and nothing was trained.
        photo_before / photo_after: photometric loss on the validation snippets before the
            first step and after the last.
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
        select_by="score", max_minutes=minutes, checkpoint_every=0, loss=loss, workers=0,
    )


def _snippets(cfg: Any, source: Any, teacher: np.ndarray | None = None, augment: bool = True):
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset

    t = cfg.train
    aug = AugmentConfig(scale_crop=t.scale_crop, max_scale=t.max_scale, flip=False) if augment else None
    return SnippetDataset([source], t.sequence_length, cfg.adapt.skip, aug, cfg.runtime.seed,
                          teacher=None if teacher is None else [teacher])


def teacher_trajectory(cfg: Any, seq: Any, source: Any, depth_net: Any, pose_net: Any, size: tuple[int, int],
                       device: Any = "cpu") -> np.ndarray:
    """``(N, 4, 4)`` ``T_world_cam`` of every frame of ``source`` tracked with the networks and
    the refinement ``adapt.teacher`` (no loops, no map): the optimised trajectory of that run,
    whose odometry is the refined chain."""
    from frontend.inference import DepthPredictor, PosePredictor
    from scslam.slam.api import Slam
    from scslam.slam.frontends import NetworkFrontEnd

    run_cfg = copy.deepcopy(cfg)
    run_cfg.tracker.refine = cfg.adapt.teacher
    run_cfg.loops.enabled, run_cfg.tsdf.enabled = False, False
    depth_net.eval()
    pose_net.eval()
    batch = max(1, cfg.tracker.window)
    front_end = NetworkFrontEnd(DepthPredictor(depth_net, size=size, batch_size=batch, bf16=False),
                                PosePredictor(pose_net, size=size, batch_size=batch, bf16=False))
    K = np.asarray(source[0][1], dtype=np.float64)
    with Slam(K, front_end, run_cfg, size=size) as slam:
        for i in range(len(source)):
            slam.track(source[i][0], float(i))
        result = slam.finish()
    depth_net.train()
    pose_net.train()
    return np.asarray(result.opt, dtype=np.float64)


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
    from frontend.networks.checkpoints import load_depth_net, load_pose_net, save_checkpoint
    from frontend.train import train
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
    data = dataclasses.replace(cfg.data, width=size[0], height=size[1])
    seq = open_from_config(data)
    say(f"adapt: reading {len(seq)} frames of {seq.name} at {size[0]}x{size[1]}")
    source = InMemory(seq)
    if len(source) < 1 + (cfg.train.sequence_length - 1) * a.skip:
        raise DatasetError(f"{seq.name}: {len(source)} frames are too few to adapt on "
                           f"({cfg.train.sequence_length}-frame snippets, adapt.skip {a.skip})")
    depth_net, depth_meta = load_depth_net(weights)
    pose_net, _ = load_pose_net(weights)
    depth_net.train()
    pose_net.train()
    val_set = _snippets(cfg, source, augment=False)
    work = Path(work_dir) if work_dir is not None else out.parent / "adapt"
    teacher = a.teacher != "none" and a.teacher_weight > 0
    first_share = a.teacher_from if teacher else 1.0
    steps1 = max(1, round(a.steps * first_share)) if a.steps > 0 else UNLIMITED_STEPS
    minutes1 = a.minutes * first_share if a.minutes > 0 else 0.0
    phases: list[dict] = []

    def phase(name: str, dataset: Any, steps: int, minutes: float, weight: float) -> Any:
        folder = work / name
        folder.mkdir(parents=True, exist_ok=True)
        opts = _train_options(cfg, steps, minutes, weight, a.val_samples)
        res = train(depth_net, pose_net, dataset, val_set, folder, opts, device, progress=progress,
                    seed=cfg.runtime.seed, meta={"width": size[0], "height": size[1]})
        phases.append({"name": name, "steps": res.steps, "photo_before": _photo(res.val_history[0]),
                       "photo_after": _photo(res.val_history[-1]), "teacher_weight": weight})
        return res

    say("adapt: phase 1, the paper's losses" + (" (then the teacher pass)" if teacher else ""))
    phase("photometric", _snippets(cfg, source), steps1, minutes1, 0.0)
    teacher_note = None
    if teacher:
        say(f"adapt: teacher pass, tracking the {len(source)} frames with tracker.refine={a.teacher}")
        poses = teacher_trajectory(cfg, seq, source, depth_net, pose_net, size, device)
        left_steps = a.steps - phases[0]["steps"] if a.steps > 0 else UNLIMITED_STEPS
        left_minutes = a.minutes - (time.perf_counter() - t0) / 60.0 if a.minutes > 0 else 0.0
        if (a.steps > 0 and left_steps < 1) or (a.minutes > 0 and left_minutes <= 0):
            teacher_note = "no budget left after the teacher pass"
        else:
            say(f"adapt: phase 2, the paper's losses + the {a.teacher} teacher (weight {a.teacher_weight:g})")
            state = _state(depth_net, pose_net)
            phase("teacher", _snippets(cfg, source, poses), left_steps, max(left_minutes, 0.0), a.teacher_weight)
            if phases[-1]["photo_after"] > phases[0]["photo_after"] * (1.0 + TEACHER_TOLERANCE):
                # the teacher disagreed with the frames: its poses explain them worse than PoseNet's own
                _restore(depth_net, pose_net, state)
                phases[-1]["kept"] = False
                teacher_note = (f"adapt: the {a.teacher} teacher raised the photometric loss from "
                                f"{phases[0]['photo_after']:.4f} to {phases[-1]['photo_after']:.4f}; the networks "
                                "of the first phase are kept")
            else:
                phases[-1]["kept"] = True
    seconds = time.perf_counter() - t0
    kept = [p for p in phases if p.get("kept", True)]
    before, after = phases[0]["photo_before"], kept[-1]["photo_after"]
    record = {
        "input": input_identity(cfg), "sequence": seq.name, "frames": len(source),
        "source_weights": str(weights.resolve()), "source_sha256": file_sha256(weights),
        "settings": adapt_settings(cfg, size), "steps": sum(p["steps"] for p in phases),
        "seconds": round(seconds, 2), "phases": phases, "photo_before": before, "photo_after": after,
        "teacher_note": teacher_note,
    }
    meta = {"width": size[0], "height": size[1], "mean": depth_meta.get("mean"), "std": depth_meta.get("std"),
            ADAPT_META_KEY: {k: record[k] for k in ("sequence", "frames", "source_sha256", "steps",
                                                    "photo_before", "photo_after")}}
    meta = {k: v for k, v in meta.items() if v is not None}
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, {"depth": depth_net, "pose": pose_net}, meta)
    record["weights_sha256"] = file_sha256(out)
    write_json(out.with_suffix(ADAPT_RECORD_SUFFIX), record)
    return AdaptResult(out, record, photo_before=before, photo_after=after, steps=record["steps"], seconds=seconds,
                       warnings=[teacher_note] if teacher_note else [])
