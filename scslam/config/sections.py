"""The configuration's sections: the app's own (``data``, ``eval``, ``synth``, ``output``,
``runtime``, ``run``) and subclasses of the libraries' settings dataclasses (``train``,
``tracker``, ``pose_graph``, ``loops``, ``tsdf``), which own those defaults and range checks."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.config import LoopClosureConfig, PoseGraphConfig, TSDFConfig
from frontend.config import AlignConfig, EpipolarConfig, OptimOptions, TrackerConfig, TrainOptions
from scslam.errors import ConfigError


def _choice(default: Any, choices: Iterable[Any]) -> Any:
    return field(default=default, metadata={"choices": tuple(choices)})


#: The weights scslam ships, inside the package (``scslam/weights``: in a checkout a link to the
#: top-level ``weights/``, in an installed scslam a copy); the value ``shipped`` of a weights key
#: (``run.weights``, ``train.init_weights``) names this file.
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "scslam-synth-r18-224x64.pth"


def _path(weights: bool = False) -> Any:
    """A path setting: relative values in a config file are resolved against that file's folder
    (``--set`` values against the working directory); ``~`` is expanded; with ``weights``, the
    value ``shipped`` names :data:`SHIPPED_WEIGHTS`."""
    return field(default="", metadata={"path": "weights" if weights else True})


@dataclass
class DataConfig:
    kind: str = _choice("kitti_odometry", ("kitti_odometry", "kitti_raw", "folder", "video", "7scenes"))
    root: str = _path()
    sequence: str = "09"
    camera: int = _choice(2, (0, 1, 2, 3))
    width: int = 0
    height: int = 128
    intrinsics: str = _path()
    pattern: str = ""
    mixed_images: bool = False
    timestamps: str = _path()
    ground_truth: str = _path()
    depth: str = _path()
    start: int = 0
    stride: int = 1
    max_frames: int = 0
    on_bad_frame: str = _choice("stop", ("stop", "skip"))


@dataclass
class EvalConfig:
    align: str = _choice("7dof", ("none", "scale", "6dof", "7dof"))
    segment_lengths: list[float] = field(
        default_factory=lambda: [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0]
    )
    segment_step: int = 10
    rpe_delta: int = 1
    depth_preset: str = _choice("kitti", ("kitti", "7scenes"))
    depth_scale: float = 0.0
    min_depth: float = 0.0
    max_depth: float = 0.0
    garg_crop: bool = True
    median_scaling: bool = True
    mesh_threshold: float = 0.5
    mesh_samples: int = 100000
    loop_truth_translation: float = 1.0
    loop_truth_rotation_deg: float = 5.0
    revisit_distance: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.revisit_distance) and self.revisit_distance >= 0):
            raise ConfigError(f"EvalConfig.revisit_distance: expected metres >= 0 (0 = from the data: 10 m driving, "
                              f"0.3 m on 7-Scenes, else a 40th of the ground truth's extent), got {self.revisit_distance}")
        if not (math.isfinite(self.mesh_threshold) and self.mesh_threshold > 0):
            raise ConfigError(f"EvalConfig.mesh_threshold: expected a positive distance in metres, got {self.mesh_threshold}")
        if self.mesh_samples < 1:
            raise ConfigError(f"EvalConfig.mesh_samples: expected an integer >= 1, got {self.mesh_samples}")
        for key in ("depth_scale", "min_depth", "max_depth"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"EvalConfig.{key}: expected a number >= 0 (0 = the depth preset's), got {value}")


@dataclass
class SynthConfig:
    trajectory: str = "loop"
    frames: int = 0
    width: int = 416
    height: int = 128
    moving_objects: int = 2
    seed: int = 0
    aliasing: float = 0.0


@dataclass
class OutputConfig:
    dir: str = "runs"
    overwrite: bool = False


@dataclass
class RuntimeConfig:
    device: str = "auto"
    threads: int = 0
    seed: int = 0
    prefetch: int = 16
    trim_memory: bool = True
    engine: str = _choice("auto", ("auto", "torch", "openvino", "ncnn"))
    precision: str = _choice("auto", ("auto", "fp32", "bf16", "int8"))
    cache_dir: str = _path()

    def __post_init__(self) -> None:
        if self.prefetch < 0:
            raise ConfigError(f"RuntimeConfig.prefetch: expected 0 (off) or a positive number of frames, got {self.prefetch}")


@dataclass
class TrainSection(TrainOptions):
    """``train``: :class:`frontend.config.TrainOptions` (optimiser, schedule, validation, losses in
    ``train.loss``) and what the application builds around it: the data, augmentation and networks."""

    dataset: str = _choice(
        "synth", ("synth", "prepared", "kitti_odometry", "kitti_raw", "folder", "video", "7scenes")
    )
    root: str = _path()
    train_sequences: list[str] = field(default_factory=list)
    val_sequences: list[str] = field(default_factory=list)
    synth_poses: str = _path()
    max_frames: int = 0
    name: str = ""
    width: int = 416
    height: int = 128
    sequence_length: int = 3
    skip: int = 1
    scale_crop: bool = True
    max_scale: float = 1.15
    flip: bool = True
    depth_arch: str = _choice("dispresnet", ("dispresnet", "dispnet", "dispresnet_cc"))
    pose_arch: str = _choice("poseresnet", ("poseresnet", "posenet"))
    num_layers: int = _choice(18, (18, 50))
    decoder: str = _choice("sc_v1", ("sc_v1", "sc_depth_pl"))
    encoder_weights: str = _path()
    init_weights: str = _path(weights=True)
    rotation_prior_min_parallax: float = 1.0
    val_odometry: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.rotation_prior_min_parallax >= 0:
            raise ConfigError(f"TrainSection.rotation_prior_min_parallax: expected pixels >= 0, "
                              f"got {self.rotation_prior_min_parallax}")


@dataclass
class TrackerSection(TrackerConfig):
    """``tracker``: :class:`frontend.config.TrackerConfig` and the pose refinement it may use."""

    refine: str = _choice("hybrid", ("none", "direct", "epipolar", "hybrid"))
    direct: AlignConfig = field(default_factory=AlignConfig)
    epipolar: EpipolarConfig = field(default_factory=EpipolarConfig)


@dataclass
class PoseGraphSection(PoseGraphConfig):
    """``pose_graph``: :class:`backend.config.PoseGraphConfig` and when the application solves it."""

    online: bool = True


@dataclass
class LoopsSection(LoopClosureConfig):
    """``loops``: :class:`backend.config.LoopClosureConfig` and how the application runs it."""

    enabled: bool = True
    descriptor: str = _choice("encoder", ("encoder", "thumbnail", "orb"))
    background: bool = True


@dataclass
class TSDFSection(TSDFConfig):
    """``tsdf``: :class:`backend.config.TSDFConfig` and how the application fuses keyframes into it."""

    enabled: bool = True
    every: int = 1
    max_blocks: int = 8000

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.every < 1:
            raise ConfigError(f"TSDFSection.every: expected an integer >= 1, got {self.every}")
        if self.max_blocks < 0:
            raise ConfigError(
                f"TSDFSection.max_blocks: expected 0 (one volume) or a positive number of blocks, got {self.max_blocks}"
            )


@dataclass
class RunSection:
    weights: str = _path(weights=True)
    pose_weights: str = _path()
    front_end: str = _choice("network", ("network", "ground_truth"))
    gt_rotation_noise_deg: float = 0.08
    gt_translation_noise: float = 0.01
    gt_scale_drift: float = 2e-4
    keep_keyframes: bool = False
    network_size: list[int] = field(default_factory=list)
    partial_every: int = 100

    def __post_init__(self) -> None:
        if self.partial_every < 0:
            raise ConfigError(f"RunSection.partial_every: expected 0 (off) or a positive number of frames, "
                              f"got {self.partial_every}")


@dataclass
class AdaptSection:
    """``adapt``: self-supervised adaptation to the input (``scslam adapt``, ``scslam run --adapt``;
    :mod:`scslam.training.adapt`); the recipe (loss weights, augmentation) is ``train``'s, the
    optimiser block (``adapt.optim``) is ``train.optim``'s class with adaptation's defaults."""

    steps: int = 150
    minutes: float = 0.0
    teacher: str = _choice("direct", ("none", "direct", "epipolar", "hybrid"))
    teacher_weight: float = 0.0
    teacher_from: float = 0.5
    skip: int = 0
    pose_fit_epochs: int = 30
    teacher_smoothing: float = 4.0
    second_teacher: str = _choice("epipolar", ("none", "direct", "epipolar", "hybrid"))
    depth_steps: int = 100
    freeze_pose_encoder: bool = True
    holdout: float = 0.2
    #: the optimiser block of ``train.optim``, with adaptation's defaults (fewer validation
    #: snippets: the loss before and after each phase; a warm-up: the networks are fine-tuned)
    optim: OptimOptions = field(default_factory=lambda: OptimOptions(val_samples=64, warmup_steps=20))

    def __post_init__(self) -> None:
        if not 0.0 <= self.holdout <= 0.5:
            raise ConfigError(f"AdaptSection.holdout: expected a fraction of the frames in [0, 0.5] (0 = none), "
                              f"got {self.holdout}")
        if self.steps < 0 or not self.minutes >= 0:
            raise ConfigError(f"AdaptSection.steps / minutes: expected >= 0 (0 = no limit of that kind), "
                              f"got {self.steps} / {self.minutes}")
        if not 0.0 < self.teacher_from <= 1.0:
            raise ConfigError(f"AdaptSection.teacher_from: expected a fraction in (0, 1], got {self.teacher_from}")
        if not self.teacher_weight >= 0:
            raise ConfigError(f"AdaptSection.teacher_weight: expected >= 0 (0 = no teacher-term phase), "
                              f"got {self.teacher_weight}")
        if not self.teacher_smoothing >= 0:
            raise ConfigError(f"AdaptSection.teacher_smoothing: expected frames >= 0 (0 = none), got {self.teacher_smoothing}")
        if self.skip < 0:
            raise ConfigError(f"AdaptSection.skip: expected an integer >= 0 (0 = chosen from the motion), got {self.skip}")
        for name in ("pose_fit_epochs", "depth_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"AdaptSection.{name}: expected an integer >= 0, got {getattr(self, name)}")


@dataclass
class VizConfig:
    """``viz``: what ``--viz``, ``--record`` and ``scslam view`` log to Rerun (:mod:`scslam.viz`)."""

    image_every: int = 2
    jpeg_quality: int = 0
    trajectory_every: int = 1
    map: str = _choice("mesh", ("mesh", "cloud", "none"))
    max_map_points: int = 200000
    memory_limit: str = "25%"
    train_samples: int = 3

    def __post_init__(self) -> None:
        for key in ("image_every", "trajectory_every", "max_map_points", "train_samples"):
            if getattr(self, key) < 0:
                raise ConfigError(f"VizConfig.{key}: expected an integer >= 0, got {getattr(self, key)}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"VizConfig.jpeg_quality: expected 0 (raw pixels) to 100, got {self.jpeg_quality}")


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    train: TrainSection = field(default_factory=TrainSection)
    tracker: TrackerSection = field(default_factory=TrackerSection)
    pose_graph: PoseGraphSection = field(default_factory=PoseGraphSection)
    loops: LoopsSection = field(default_factory=LoopsSection)
    tsdf: TSDFSection = field(default_factory=TSDFSection)
    run: RunSection = field(default_factory=RunSection)
    adapt: AdaptSection = field(default_factory=AdaptSection)
    viz: VizConfig = field(default_factory=VizConfig)

