"""Application side of training: config -> frame sources, snippet datasets, networks, options,
and the two library entry points the CLI wires:

- :func:`run_training` (``scslam train --config FILE [--resume]``): SC-Depth's self-supervised
  training on any reader scslam has (``train.dataset``), with checkpoints and logs in
  ``output.dir/train.name``;
- :func:`prepare_dataset` (``scslam prepare``): write SC-Depth's prepared format (scene folders
  of jpg + ``cam.txt``, ``train.txt`` / ``val.txt``) from KITTI raw or odometry at a chosen size,
  dropping static frames.

Frame sources per ``train.dataset`` (each entry of ``train.train_sequences`` /
``train.val_sequences`` is one sequence, optionally with a frame range ``NAME[start:stop]``,
Python-style, e.g. ``7scenes_redkitchen[0:400]`` for training and ``[400:500]`` for validation):

==============  ===========================================================================
synth           synthetic streets rendered by :mod:`scslam.synth` into ``train.root`` (made
                when missing) along ``train.synth_poses/NAME.txt`` or ``synth.trajectory``;
                ground-truth depth (``depth_2``) gives depth metrics in validation
prepared        SC-Depth's prepared format at ``train.root`` (its own train.txt / val.txt)
kitti_odometry  KITTI odometry ids under ``train.root``, camera ``data.camera``
kitti_raw       DATE/DRIVE under ``train.root``; validation drives with LiDAR give depth metrics
folder / video  folders / video files (relative to ``train.root``), intrinsics ``data.intrinsics``
7scenes         7-Scenes sequence folders (relative to ``train.root``), colour images only
==============  ===========================================================================
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Callable
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from frontend.errors import FrontendError
from scslam.errors import ConfigError, DatasetError, OutputError

SYNTH_DEPTH_SCALE = 256.0


# --------------------------------------------------------------------------------------------
# Frame sources
# --------------------------------------------------------------------------------------------


class DepthPngSource:
    """A sequence with ground-truth depth from a folder of 16-bit PNGs (metres * 256, 0 = none),
    one per frame and named as the frames (scslam.synth's ``depth_2``), resized (nearest) to the
    sequence's output size. ``source[i]`` is the sequence's frame with ``depth`` filled in."""

    def __init__(self, seq: Any, depth_dir: Path):
        self.seq, self.depth_dir = seq, Path(depth_dir)
        self.name = getattr(seq, "name", str(depth_dir))
        if not self.depth_dir.is_dir():
            raise DatasetError(f"{self.depth_dir}: depth folder not found (16-bit PNG metres*256)")

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, i: int):
        frame = self.seq[i]
        path = self.depth_dir / f"{frame.name}.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise DatasetError(f"{path}: expected a 16-bit single-channel depth PNG")
        depth = raw.astype(np.float32) / SYNTH_DEPTH_SCALE
        h, w = frame.image.shape[:2]
        if depth.shape != (h, w):
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        frame.depth = depth
        return frame


def colour_only(seq: Any) -> Any:
    """Switch a reader (KittiRaw, SevenScenes) to colour only and return it: its frames are then
    read without ground-truth depth or poses (no LiDAR projection, no depth PNGs), which is all
    training needs."""
    for flag in ("has_depth", "has_poses"):
        if hasattr(seq, flag):
            setattr(seq, flag, False)
    return seq


class InMemory:
    """All frames of a sequence decoded once, in order (for videos, where random access seeks).

    Memory: ``N * H * W * 3`` bytes at the output size.
    """

    def __init__(self, seq: Any):
        self.name = getattr(seq, "name", "")
        self.frames = [(f.image, f.K) for f in seq]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int):
        return self.frames[i]


def _limit(seq: Any, max_frames: int) -> Any:
    from scslam.datasets import subsequence

    return subsequence(seq, 0, 1, max_frames) if max_frames and len(seq) > max_frames else seq


_FRAME_RANGE = re.compile(r"^(?P<name>.*\S)\s*\[(?P<start>\s*\d*\s*):(?P<stop>\s*\d*\s*)\]$")


def split_frame_range(entry: str, key: str = "train.train_sequences") -> tuple[str, int, int | None]:
    """``"NAME[start:stop]"`` -> ``(NAME, start, stop)``; a plain ``"NAME"`` -> ``(NAME, 0, None)``.

    Either bound may be left out (``[400:]``, ``[:400]``); ``stop`` is exclusive.

    Raises:
        ConfigError: a malformed or empty range (the message names ``key`` and the entry).
    """
    entry = str(entry)
    if "[" not in entry and "]" not in entry:
        return entry, 0, None
    m = _FRAME_RANGE.match(entry)
    if m is None:
        raise ConfigError(f"{key}: {entry!r}: expected NAME or NAME[start:stop] with whole numbers")
    start = int(m["start"]) if m["start"].strip() else 0
    stop = int(m["stop"]) if m["stop"].strip() else None
    if stop is not None and stop <= start:
        raise ConfigError(f"{key}: {entry!r}: the frame range is empty (stop <= start)")
    return m["name"], start, stop


def _select(seq: Any, start: int, stop: int | None, max_frames: int, key: str, entry: str) -> Any:
    """Frames ``start:stop`` of ``seq`` (then at most ``max_frames``)."""
    from scslam.datasets import subsequence

    if start or stop is not None:
        if start >= len(seq):
            raise ConfigError(f"{key}: {entry!r}: starts at frame {start} but the sequence has {len(seq)} frames")
        n = (min(stop, len(seq)) if stop is not None else len(seq)) - start
        seq = subsequence(seq, start, 1, n)
    return _limit(seq, max_frames)


def _resolve(root: str, entry: str) -> Path:
    p = Path(entry)
    return p if p.is_absolute() or not root else Path(root) / p


def synth_trajectory(cfg: Any, name: str) -> str:
    """The trajectory a synthetic sequence ``name`` follows: ``train.synth_poses/NAME.txt`` when
    ``train.synth_poses`` is set, else ``synth.trajectory``."""
    if cfg.train.synth_poses:
        path = Path(cfg.train.synth_poses) / f"{name}.txt"
        if not path.is_file():
            raise ConfigError(f"train.synth_poses: {path} not found (a KITTI pose file per synthetic sequence)")
        return str(path)
    return cfg.synth.trajectory


def render_synthetic(cfg: Any, names: Seq[str], progress: Callable[[str, int, int], None] | None = None) -> list[Path]:
    """Render the synthetic sequences ``names`` into ``train.root`` unless already there.

    Sequence ``k`` of ``train_sequences + val_sequences`` gets town seed ``synth.seed + k``;
    size, frames and moving objects come from the ``synth`` section.

    Returns:
        The sequence folders.
    """
    from scslam.synth import synthesize_sequence

    if not cfg.train.root:
        raise ConfigError("train.root: a folder for the synthetic sequences is required (train.dataset: synth)")
    root = Path(cfg.train.root)
    order = [split_frame_range(e, "train.train_sequences")[0] for e in cfg.train.train_sequences]
    order += [split_frame_range(e, "train.val_sequences")[0] for e in cfg.train.val_sequences]
    out = []
    for name in dict.fromkeys(split_frame_range(n)[0] for n in names):
        seq_dir = root / "sequences" / name
        if not (seq_dir / "image_2").is_dir() or not (root / "poses" / f"{name}.txt").is_file():
            root.mkdir(parents=True, exist_ok=True)
            cb = (lambda done, total, n=name: progress(n, done, total)) if progress else None
            synthesize_sequence(root, name, synth_trajectory(cfg, name), cfg.synth.frames or None,
                                (cfg.synth.width, cfg.synth.height), cfg.synth.moving_objects,
                                cfg.synth.seed + order.index(name), progress=cb, overwrite=True,
                                aliasing=cfg.synth.aliasing)
        out.append(seq_dir)
    return out


def frame_sources(cfg: Any, split: str) -> list:
    """Frame sources of ``split`` (``"train"`` or ``"val"``) as :mod:`frontend.data` expects.

    Training sources read colour only; validation sources keep ground-truth depth where the
    dataset has it (synthetic, KITTI raw with LiDAR, prepared folders with ``.npy``).
    """
    from scslam.datasets import ImageFolder, KittiOdometry, KittiRaw, SevenScenes, VideoFile, parse_raw_sequence

    t = cfg.train
    key = "train.train_sequences" if split == "train" else "train.val_sequences"
    entries = list(t.train_sequences if split == "train" else t.val_sequences)
    ranges = [split_frame_range(e, key) for e in entries]
    names = [r[0] for r in ranges]
    size = (t.width, t.height)
    training = split == "train"
    kind = t.dataset
    if kind == "prepared":
        from frontend.data import prepared_sources

        if not t.root:
            raise ConfigError("train.root: the prepared dataset folder is required (train.dataset: prepared)")
        try:
            scenes = prepared_sources(t.root, split)
        except FrontendError as exc:  # the user's dataset folder
            raise DatasetError(str(exc)) from None
        for s in scenes:
            if len(s):
                h, w = cv2.imread(str(s.files[0])).shape[:2]
                if (w, h) != size:
                    raise DatasetError(
                        f"{s.folder}: images are {w}x{h} but train.width x train.height is {size[0]}x{size[1]} "
                        "(prepare the data at the training size)"
                    )
        return scenes
    if not names:
        if training:
            raise ConfigError(f"train.train_sequences: list at least one sequence for train.dataset {kind}")
        return []
    if kind in ("kitti_odometry", "kitti_raw", "synth") and not t.root:
        raise ConfigError(f"train.root: the dataset root is required for train.dataset {kind}")
    if kind == "synth":
        render_synthetic(cfg, names)
    sources = []
    for entry, (name, start, stop) in zip(entries, ranges):

        def limit(seq: Any) -> Any:
            return _select(seq, start, stop, t.max_frames, key, entry)

        if kind == "synth":
            seq = limit(KittiOdometry(t.root, name, camera=2, size=size))
            src = seq if training else DepthPngSource(seq, Path(t.root) / "sequences" / name / "depth_2")
        elif kind == "kitti_odometry":
            src = limit(KittiOdometry(t.root, name, camera=cfg.data.camera, size=size))
        elif kind == "kitti_raw":
            date, drive = parse_raw_sequence(name)
            seq = KittiRaw(t.root, date, drive, camera=cfg.data.camera, size=size)
            src = limit(colour_only(seq) if training else seq)
        elif kind == "folder":
            src = limit(ImageFolder(_resolve(t.root, name), cfg.data.intrinsics or None, size=size))
        elif kind == "video":
            src = InMemory(limit(VideoFile(_resolve(t.root, name), cfg.data.intrinsics or None, size=size)))
        elif kind == "7scenes":
            # Validation keeps the sensor depth (depth metrics); training reads colour only.
            seq = SevenScenes(_resolve(t.root, name), size=size)
            src = limit(colour_only(seq) if training else seq)
        else:  # pragma: no cover - the config's choices prevent it
            raise ConfigError(f"train.dataset: unknown kind {kind!r}")
        sources.append(src)
    return sources


def _has_depth(sources: list) -> bool:
    if not sources:
        return False
    from frontend.data import frame_parts

    try:
        return frame_parts(sources[0][0])[2] is not None
    except (IndexError, DatasetError):
        return False


def build_datasets(cfg: Any):
    """``(train_set, val_set or None)`` :class:`frontend.data.SnippetDataset` of the config."""
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset

    from scslam.config import checked_section

    t = checked_section(cfg, "train")
    aug = AugmentConfig(scale_crop=t.scale_crop, max_scale=t.max_scale, flip=t.flip)
    prior = None
    if t.loss.rotation_weight > 0:
        from frontend.epipolar import EpipolarConfig

        prior = EpipolarConfig(chain=False, min_parallax=t.rotation_prior_min_parallax, max_rotation_deg=10.0)
    train_set = SnippetDataset(frame_sources(cfg, "train"), t.sequence_length, t.skip, aug, cfg.runtime.seed,
                               rotation_prior=prior)
    if len(train_set) == 0:
        raise DatasetError(
            f"train.train_sequences: no {t.sequence_length}-frame snippets (skip {t.skip}) in {t.train_sequences}"
        )
    val_sources = frame_sources(cfg, "val")
    val_set = None
    if val_sources:
        val_set = SnippetDataset(val_sources, t.sequence_length, t.skip, None, cfg.runtime.seed,
                                 with_depth=_has_depth(val_sources))
    return train_set, val_set


def chain_relative(rel: np.ndarray) -> np.ndarray:
    """``(N-1, 4, 4)`` ``T_{t+1}_t`` -> ``(N, 4, 4)`` ``T_world_t`` (world = the first frame)."""
    out = np.empty((len(rel) + 1, 4, 4))
    out[0] = np.eye(4)
    for i, r in enumerate(rel):
        out[i + 1] = out[i] @ np.linalg.inv(r)
    return out


def odometry_validator(cfg: Any, chunk: int = 256) -> Callable[[Any], dict] | None:
    """The ``odometry`` callable of :func:`frontend.train.train` for ``train.val_odometry``, or
    None when that list is empty.

    At every validation it chains the pose network frame to frame over each listed validation
    sequence (fp32, at the training size, as the paper's VO) and scores it against the sequence's
    ground-truth poses after 7-DoF alignment: ``odometry_t_err_NAME`` / ``r_err`` / ``ate`` per
    sequence and ``odometry_t_err``, their mean t_err (KITTI segments of 100-800 m; a sequence too
    short for them gives NaN and is left out of the mean). Frames are read ``chunk`` at a time.
    """
    from frontend.inference import PosePredictor
    from scslam.evaluation import evaluate_odometry

    t = cfg.train
    if not t.val_odometry:
        if t.select_by == "odometry":
            raise ConfigError("train.select_by: 'odometry' needs train.val_odometry (validation sequences with "
                              "ground-truth poses to chain the pose network over)")
        return None
    entries = list(t.val_sequences)
    names = [split_frame_range(e, "train.val_sequences")[0] for e in entries]
    sources = frame_sources(cfg, "val")
    seqs = []
    for want in t.val_odometry:
        if want in entries:
            k = entries.index(want)
        elif want in names:
            k = names.index(want)
        else:
            raise ConfigError(f"train.val_odometry: {want!r} is not one of train.val_sequences {entries}")
        seq = getattr(sources[k], "seq", sources[k])
        gt = getattr(seq, "gt_poses", None)
        if gt is None:
            raise ConfigError(f"train.val_odometry: validation sequence {want!r} has no ground-truth poses")
        if len(seq) < 2:
            raise ConfigError(f"train.val_odometry: validation sequence {want!r} has fewer than 2 frames")
        seqs.append((names[k], seq, np.asarray(gt, dtype=np.float64)))

    def odometry(pose_net: Any) -> dict:
        pred = PosePredictor(pose_net, size=(t.width, t.height), batch_size=8, bf16=False,
                             channels_last=t.channels_last)
        out: dict = {}
        t_errs = []
        for name, seq, gt in seqs:
            rel = []
            for s0 in range(0, len(seq) - 1, chunk):  # chunks overlap by one frame
                rel.append(pred.predict_sequence([seq[i].image for i in range(s0, min(s0 + chunk + 1, len(seq)))]))
            rep = evaluate_odometry(gt, chain_relative(np.concatenate(rel)), align="7dof")
            out[f"odometry_t_err_{name}"] = float(rep.kitti.t_err)
            out[f"odometry_r_err_{name}"] = float(rep.kitti.r_err)
            out[f"odometry_ate_{name}"] = float(rep.ate.rmse)
            if np.isfinite(rep.kitti.t_err):
                t_errs.append(float(rep.kitti.t_err))
        out["odometry_t_err"] = float(np.mean(t_errs)) if t_errs else float("nan")
        return out

    return odometry


# --------------------------------------------------------------------------------------------
# Networks and options
# --------------------------------------------------------------------------------------------


def build_networks(cfg: Any):
    """``(depth_net, pose_net)`` of ``train.depth_arch`` / ``train.pose_arch``, initialised from
    ``train.init_weights`` (any weights file the networks can read) when set."""
    from frontend.networks import build_depth_net, build_pose_net

    from scslam.config import checked_section

    t = checked_section(cfg, "train")
    if t.width % 32 or t.height % 32:
        raise ConfigError(f"train.width/train.height: must be multiples of 32, got {t.width}x{t.height}")
    enc = t.encoder_weights or None
    depth = build_depth_net(t.depth_arch, t.num_layers, t.decoder, enc if t.depth_arch == "dispresnet" else None)
    pose = build_pose_net(t.pose_arch, 18, t.decoder, enc if t.pose_arch == "poseresnet" else None)
    if t.init_weights:
        from frontend.networks.checkpoints import load_depth_net, load_pose_net

        d0, _ = load_depth_net(t.init_weights)
        p0, _ = load_pose_net(t.init_weights)
        depth, pose = d0.train(), p0.train()
    return depth, pose


def train_options(cfg: Any):
    """The ``train`` section as :func:`frontend.train.train`'s options (it is a
    :class:`frontend.config.TrainOptions`), range-checked, seeded by ``runtime.seed`` and with the
    training size and data set as the weights files' meta."""
    from scslam.config import checked_section

    t = checked_section(cfg, "train")
    return dataclasses.replace(t, seed=cfg.runtime.seed,
                               meta={"width": t.width, "height": t.height, "dataset": t.dataset})


def bf16_warning(cfg: Any, device: Any) -> str | None:
    """A one-line warning when ``train.bf16`` is on but ``device`` runs bf16 only by emulation
    (a CPU without AVX512-BF16 / AMX: about 10x slower a step than float32), else None."""
    import torch

    from frontend.inference import fast_bf16_available

    if not cfg.train.bf16 or torch.device(device).type != "cpu" or fast_bf16_available(torch.device(device)):
        return None
    return ("warning: train.bf16: this CPU has no native bfloat16 (AVX512-BF16 / AMX), so autocast is emulated "
            "and a step takes several times longer than in float32; --set train.bf16=false trains faster here")


def run_dir(cfg: Any) -> Path:
    """``output.dir / train.name``: where a training run writes."""
    return Path(cfg.output.dir) / cfg.train.name


def run_training(cfg: Any, resume: bool = False, progress: Callable | None = None,
                 device: str | None = None):
    """Train SC-Depth as the config says; what ``scslam train`` runs.

    Writes into :func:`run_dir`: ``config.yaml`` (resolved config), ``last.pth`` / ``best.pth``
    (both networks, loadable as ``--weights``), ``resume.pt``, ``log.csv``, ``val.csv``, ``tb/``.
    Under ``torchrun`` (``WORLD_SIZE > 1``) every process runs this; rank 0 writes.

    Args:
        cfg: a :class:`scslam.config.Config`.
        resume: continue the run in :func:`run_dir` from its ``resume.pt``.
        progress: called with a :class:`frontend.train.TrainProgress` after every step and
            validation (rank 0 only).
        device: torch device; None resolves ``runtime.device`` (``auto``: cuda, mps or cpu).

    Returns:
        :class:`frontend.train.TrainResult`.

    Raises:
        ConfigError, DatasetError, OutputError: bad config, data or run folder;
        FrontendError / CheckpointError: non-finite loss, unreadable resume state.
    """
    from frontend.train import init_distributed, local_device, train
    from scslam.config import write_resolved_config
    from scslam.io import prepare_run_dir
    from scslam.runtime import resolve_device, seed_everything, set_threads

    dev = local_device(device or resolve_device(cfg.runtime.device))
    rank, world = init_distributed(dev)
    set_threads(cfg.runtime.threads)
    seed_everything(cfg.runtime.seed)
    out = run_dir(cfg)
    if resume:
        if not (out / "resume.pt").is_file():
            raise OutputError(f"{out}: no resume.pt to resume from (run without --resume first)")
    elif rank == 0:
        prepare_run_dir(out, overwrite=cfg.output.overwrite)
    if cfg.train.dataset == "synth" and rank == 0:
        render_synthetic(cfg, list(cfg.train.train_sequences) + list(cfg.train.val_sequences))
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    if rank == 0:
        write_resolved_config(cfg, out / "config.yaml")
    train_set, val_set = build_datasets(cfg)
    odometry = odometry_validator(cfg)
    depth, pose = build_networks(cfg)
    return train(depth, pose, train_set, val_set, out, train_options(cfg), dev, resume=resume, progress=progress,
                 odometry=odometry)


# --------------------------------------------------------------------------------------------
# scslam prepare
# --------------------------------------------------------------------------------------------


def frame_motion(a: np.ndarray, b: np.ndarray, method: str = "flow") -> float:
    """How much two uint8 RGB frames differ: mean optical-flow magnitude in pixels (Farneback,
    ``method="flow"``) or mean absolute grey difference in [0, 1] (``"photometric"``)."""
    ga = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    gb = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)
    if method == "photometric":
        return float(np.abs(ga.astype(np.float32) - gb.astype(np.float32)).mean() / 255.0)
    if method != "flow":
        raise ConfigError(f"static_method: expected flow or photometric, got {method!r}")
    flow = cv2.calcOpticalFlowFarneback(ga, gb, None, 0.5, 3, 15, 3, 5, 1.2, 0)
    return float(np.linalg.norm(flow, axis=2).mean())


@dataclass
class PreparedSceneInfo:
    """One scene written by :func:`prepare_dataset`."""

    name: str
    split: str
    frames_in: int
    frames_kept: int
    written: bool


@dataclass
class PrepareSummary:
    """What :func:`prepare_dataset` wrote: the folder and its scenes (``written`` False for
    scenes left out with fewer than 3 kept frames)."""

    out_dir: Path
    scenes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"out_dir": str(self.out_dir), "scenes": [vars(s) for s in self.scenes]}


def prepare_dataset(
    kind: str,
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    sequences: Seq[str],
    size: tuple[int, int] = (416, 128),
    val_sequences: Seq[str] = (),
    cameras: Seq[int] = (2, 3),
    static_threshold: float = 0.5,
    static_method: str = "flow",
    with_depth: bool = False,
    max_frames: int = 0,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> PrepareSummary:
    """Write SC-Depth's prepared training format from KITTI raw or odometry; ``scslam prepare``.

    Every (sequence, camera) becomes a scene folder ``NAME_CC`` (KITTI raw: the drive's folder
    name, odometry: the sequence id) holding ``NNNNNN.jpg`` frames at ``size``, ``cam.txt`` (the
    scaled 3x3 K), ``poses.txt`` when ground-truth poses exist (12 numbers per kept frame) and,
    with ``with_depth``, ``NNNNNN.npy`` ground-truth depth for frames that have it. Static
    frames are dropped: a frame is kept only when its motion (:func:`frame_motion`) relative to
    the last kept frame is at least ``static_threshold`` (0 keeps every frame). Scenes of fewer
    than 3 kept frames are left out. ``train.txt`` lists the scenes of ``sequences``,
    ``val.txt`` those of ``val_sequences``.

    Args:
        kind: ``"kitti_raw"`` or ``"kitti_odometry"``.
        root: the dataset root (as ``data.root``).
        out_dir: the prepared folder (created; must be empty unless ``overwrite``).
        sequences: training sequences (odometry ids or raw ``DATE/DRIVE``).
        size: ``(W, H)`` of the written frames.
        val_sequences: validation sequences.
        cameras: KITTI cameras to use (0/1 grey are written as RGB).
        static_threshold: minimum motion to keep a frame (pixels of flow, or grey difference).
        static_method: ``"flow"`` or ``"photometric"``.
        with_depth: also write ground-truth depth (KITTI raw LiDAR) as ``.npy``.
        max_frames: read at most this many frames per sequence (0 = all).
        overwrite: write into an existing, non-empty ``out_dir``.
        progress: ``progress(done, total)`` over all frames read.

    Returns:
        :class:`PrepareSummary`.

    Raises:
        ConfigError: unknown kind or method; DatasetError: reader errors; OutputError: the
            folder exists and is not empty.
    """
    from scslam.datasets import KittiOdometry, KittiRaw, parse_raw_sequence
    from scslam.io import prepare_run_dir, write_text, write_with

    if kind not in ("kitti_raw", "kitti_odometry"):
        raise ConfigError(f"prepare: kind must be kitti_raw or kitti_odometry, got {kind!r}")
    if static_method not in ("flow", "photometric"):
        raise ConfigError(f"prepare: static_method must be flow or photometric, got {static_method!r}")
    if static_threshold < 0:
        raise ConfigError(f"prepare: static_threshold must be >= 0, got {static_threshold}")
    jobs = [(s, "train") for s in sequences] + [(s, "val") for s in val_sequences]
    if not jobs:
        raise ConfigError("prepare: give at least one sequence")

    def open_seq(name: str, cam: int):
        if kind == "kitti_odometry":
            seq = KittiOdometry(root, name, camera=cam, size=size)
            return seq, f"{seq.name.split('/')[1]}_{cam:02d}"
        date, drive = parse_raw_sequence(name)
        seq = KittiRaw(root, date, drive, camera=cam, size=size)
        if not with_depth:
            seq.has_depth = False
        return seq, f"{seq.drive_dir.name}_{cam:02d}"

    opened = [(open_seq(name, cam), split) for name, split in jobs for cam in cameras]
    out = prepare_run_dir(out_dir, overwrite=overwrite)
    total = sum(min(len(s), max_frames) if max_frames else len(s) for (s, _), _ in opened)
    done = 0
    summary = PrepareSummary(out)
    lists: dict[str, list[str]] = {"train": [], "val": []}
    for (seq, scene), split in opened:
        n = min(len(seq), max_frames) if max_frames else len(seq)
        folder = out / scene
        folder.mkdir(exist_ok=True)
        poses_all = seq.gt_poses
        kept_poses, last, kept = [], None, 0
        for i in range(n):
            frame = seq[i]
            done += 1
            if progress is not None:
                progress(done, total)
            if last is not None and static_threshold > 0 and frame_motion(last, frame.image, static_method) < static_threshold:
                continue
            last = frame.image
            stem = f"{kept:06d}"
            bgr = np.ascontiguousarray(frame.image[:, :, ::-1])
            write_with(folder / f"{stem}.jpg", lambda p, im=bgr: cv2.imwrite(str(p), im, [cv2.IMWRITE_JPEG_QUALITY, 95]))
            if with_depth and frame.depth is not None:
                write_with(folder / f"{stem}.npy", lambda p, d=frame.depth: np.save(p, d.astype(np.float32)))
            if poses_all is not None:
                kept_poses.append(poses_all[i][:3].reshape(-1))
            kept += 1
        written = kept >= 3
        if written:
            write_text(folder / "cam.txt", "".join(" ".join(f"{v:.9e}" for v in row) + "\n" for row in seq.K))
            if kept_poses:
                write_text(folder / "poses.txt", "".join(" ".join(f"{v:.9e}" for v in p) + "\n" for p in kept_poses))
            lists[split].append(scene)
        else:
            for p in folder.iterdir():
                p.unlink()
            folder.rmdir()
        summary.scenes.append(PreparedSceneInfo(scene, split, n, kept, written))
    write_text(out / "train.txt", "".join(f"{s}\n" for s in lists["train"]))
    write_text(out / "val.txt", "".join(f"{s}\n" for s in lists["val"]))
    return summary
