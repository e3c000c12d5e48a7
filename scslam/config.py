"""Layered configuration: dataclass defaults < YAML files (in order) < ``--set section.key=value``.

Every key has a default in the dataclasses below and a one-line comment in ``configs/default.yaml``
(a test keeps the two in step). Unknown keys, wrong types and values outside a key's choices are
:class:`~scslam.errors.ConfigError` naming the key and where it came from.

>>> cfg = load_config(["configs/train_synth.yaml"], ["data.width=832"])  # doctest: +SKIP
>>> cfg.data.width
832
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Union

import yaml

from scslam.errors import ConfigError
from scslam.io import write_text


def _choice(default: Any, choices: Iterable[Any]) -> Any:
    return field(default=default, metadata={"choices": tuple(choices)})


@dataclass
class DataConfig:
    kind: str = _choice("kitti_odometry", ("kitti_odometry", "kitti_raw", "folder", "video", "7scenes"))
    root: str = ""
    sequence: str = "09"
    camera: int = _choice(2, (0, 1, 2, 3))
    width: int = 416
    height: int = 128
    intrinsics: str = ""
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
    depth_min: float = 1e-3
    depth_max: float = 80.0
    garg_crop: bool = True
    median_scaling: bool = True
    mesh_threshold: float = 0.5
    mesh_samples: int = 100000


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


@dataclass
class TrainConfig:
    dataset: str = _choice(
        "synth", ("synth", "prepared", "kitti_odometry", "kitti_raw", "folder", "video", "7scenes")
    )
    root: str = ""
    train_sequences: list[str] = field(default_factory=list)
    val_sequences: list[str] = field(default_factory=list)
    synth_poses: str = ""
    max_frames: int = 0
    name: str = "train"
    width: int = 416
    height: int = 128
    sequence_length: int = 3
    skip: int = 1
    extra_skips: list[int] = field(default_factory=list)
    scale_crop: bool = True
    max_scale: float = 1.15
    flip: bool = True
    depth_arch: str = _choice("dispresnet", ("dispresnet", "dispnet", "dispresnet_cc"))
    pose_arch: str = _choice("poseresnet", ("poseresnet", "posenet"))
    num_layers: int = _choice(18, (18, 50))
    decoder: str = _choice("sc_v1", ("sc_v1", "sc_depth_pl"))
    encoder_weights: str = ""
    init_weights: str = ""
    epochs: int = 200
    epoch_size: int = 1000
    batch_size: int = 4
    lr: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    weight_decay: float = 0.0
    lr_milestones: list[int] = field(default_factory=list)
    lr_gamma: float = 0.1
    photo_weight: float = 1.0
    smooth_weight: float = 0.1
    geometry_weight: float = 0.5
    rotation_prior_weight: float = 0.0
    rotation_prior_min_parallax: float = 1.0
    rotation_prior_warp: bool = False
    with_ssim: bool = True
    with_mask: bool = True
    with_auto_mask: bool = True
    with_gc: bool = True
    num_scales: int = _choice(1, (1, 2, 3, 4))
    padding_mode: str = _choice("zeros", ("zeros", "border"))
    grid_convention: str = _choice("release", ("release", "exact"))
    min_valid: int = 10000
    workers: int = 0
    bf16: bool = False
    channels_last: bool = False
    val_samples: int = 200
    checkpoint_every: int = 0
    log_every: int = 10
    validate_first: bool = False
    keep_epochs: bool = False
    val_odometry: list[str] = field(default_factory=list)
    select_by: str = _choice("score", ("score", "odometry"))
    ema_decay: float = 0.0
    average_from: int = 0
    tensorboard: bool = True


@dataclass
class TrackerSection:
    keyframe_mode: str = _choice("motion", ("motion", "every"))
    keyframe_every: int = 5
    keyframe_translation: float = 0.2
    keyframe_rotation_deg: float = 5.0
    keyframe_max_gap: int = 10
    fb_average: bool = False
    window: int = 8
    refine: str = _choice("none", ("none", "direct", "epipolar"))
    refine_points: int = 3000
    refine_levels: int = 3
    refine_iterations: list[int] = field(default_factory=lambda: [6, 4, 3])
    epipolar_scale: str = _choice("depth", ("depth", "posenet"))
    epipolar_features: int = 1000
    epipolar_lk_window: int = 9
    epipolar_ransac_threshold: float = 0.25
    epipolar_min_parallax: float = 1.0


@dataclass
class PoseGraphSection:
    online: bool = True
    odometry_sigmas: list[float] = field(default_factory=lambda: [0.01, 0.01, 0.01, 0.05, 0.05, 0.05])
    loop_sigmas: list[float] = field(default_factory=lambda: [0.02, 0.02, 0.02, 0.1, 0.1, 0.1])
    prior_sigmas: list[float] = field(default_factory=lambda: [1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    optimizer: str = _choice("gnc", ("gnc", "lm"))
    robust_loss: str = _choice("huber", ("none", "huber", "cauchy"))
    robust_threshold: float = 3.0
    gnc_loss: str = _choice("gm", ("gm", "tls"))
    gnc_inlier_probability: float = 0.99
    similarity: bool = False
    odometry_scale_sigma: float = 0.01
    loop_scale_sigma: float = 0.05
    max_iterations: int = 100


@dataclass
class LoopsSection:
    enabled: bool = True
    descriptor: str = _choice("thumbnail", ("thumbnail", "encoder"))
    exclude_recent: int = 20
    num_candidates: int = 5
    min_score: float = 0.0
    orb_features: int = 1000
    ratio: float = 0.8
    reprojection_error: float = 3.0
    ransac_iterations: int = 200
    min_inliers: int = 30
    min_inlier_ratio: float = 0.3
    min_depth_consistency: float = 0.7
    depth_tolerance: float = 0.1
    max_position_sigma: float = 0.02
    max_depth_step: float = 0.05
    max_drift: float = 0.5
    background: bool = True


@dataclass
class TSDFSection:
    enabled: bool = True
    every: int = 1
    voxel_size: float = 0.0
    voxels_per_depth: float = 64.0
    truncation_voxels: float = 4.0
    max_depth: float = 0.0
    max_depth_factor: float = 3.0
    min_observations: int = 1
    max_blocks: int = 8000


@dataclass
class RunSection:
    weights: str = ""
    pose_weights: str = ""
    front_end: str = _choice("network", ("network", "ground_truth"))
    pose_precision: str = _choice("auto", ("auto", "fp32", "bf16"))
    depth_precision: str = _choice("auto", ("auto", "fp32", "bf16"))
    gt_rotation_noise_deg: float = 0.08
    gt_translation_noise: float = 0.01
    gt_scale_drift: float = 2e-4
    keep_keyframes: bool = False
    loop_truth_translation: float = 1.0
    loop_truth_rotation_deg: float = 5.0
    revisit_distance: float = 10.0


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    tracker: TrackerSection = field(default_factory=TrackerSection)
    pose_graph: PoseGraphSection = field(default_factory=PoseGraphSection)
    loops: LoopsSection = field(default_factory=LoopsSection)
    tsdf: TSDFSection = field(default_factory=TSDFSection)
    run: RunSection = field(default_factory=RunSection)


# --------------------------------------------------------------------------------------------
# Type checking and coercion


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        (arg, *_) = typing.get_args(tp) or (Any,)
        return f"list of {_type_name(arg)}"
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Return ``value`` checked against the annotation ``tp``; raise ConfigError naming ``where``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(value, arg, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin is list:
        (arg,) = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        return [_coerce(v, arg, f"{where}[{i}]") for i, v in enumerate(value)]
    if tp is type(None):
        if value is None:
            return None
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            # YAML reads `sequence: 09` as a string but `sequence: 9` as an int; accept the number.
            return str(value)
    else:  # pragma: no cover - only the types above are used in the dataclasses
        raise TypeError(f"unsupported config type {tp!r}")
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")


def _section_fields(section: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(section)}


def _set_value(section: Any, key: str, value: Any, where: str) -> None:
    fields = _section_fields(section)
    if key not in fields:
        raise ConfigError(f"{where}: unknown key (valid keys: {', '.join(fields)})")
    hints = typing.get_type_hints(type(section))
    value = _coerce(value, hints[key], where)
    choices = fields[key].metadata.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    setattr(section, key, value)


def apply_mapping(cfg: Config, mapping: Any, source: str) -> Config:
    """Apply a nested ``{section: {key: value}}`` mapping from ``source`` onto ``cfg`` in place."""
    if mapping is None:
        return cfg
    if not isinstance(mapping, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    sections = _section_fields(cfg)
    for name, values in mapping.items():
        if name not in sections:
            raise ConfigError(f"{source}: unknown section '{name}' (valid: {', '.join(sections)})")
        if values is None:
            continue
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: section '{name}' must be a mapping of keys")
        section = getattr(cfg, name)
        for key, value in values.items():
            _set_value(section, str(key), value, f"{source}: {name}.{key}")
    return cfg


class _Loader(yaml.SafeLoader):
    """YAML's safe loader with two YAML 1.1 surprises removed.

    Numbers with a leading zero (``sequence: 06``) stay strings (YAML 1.1 reads ``06`` as the
    octal number 6), and exponents without a dot (``lr: 1e-4``) are floats (YAML 1.1 reads them
    as strings).
    """


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:int"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?(?:0|[1-9][0-9_]*)|0x[0-9a-fA-F_]+)$"),
    list("-+0123456789"),
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)


def load_yaml_file(path: str | os.PathLike) -> Any:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        with open(path) as fh:
            return yaml.load(fh, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f":{mark.line + 1}" if mark is not None else ""
        detail = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(f"{path}{at}: not valid YAML ({detail})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse ``section.key=value`` (value in YAML syntax) into ``(section, key, value)``."""
    shown = text if text.isprintable() else repr(text)  # messages stay on one line
    if "=" not in text:
        raise ConfigError(f"--set {shown}: expected section.key=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) != 2 or not all(p.isprintable() and p.strip() == p and p for p in parts):
        raise ConfigError(f"--set {shown}: expected section.key=value")
    try:
        value = yaml.load(raw, Loader=_Loader) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"--set {shown}: value is not valid YAML") from None
    return parts[0], parts[1], value


def load_config(files: Iterable[str | os.PathLike] = (), overrides: Iterable[str] = ()) -> Config:
    """Build a :class:`Config`: defaults, then each YAML file in order, then ``--set`` overrides."""
    cfg = Config()
    for path in files:
        apply_mapping(cfg, load_yaml_file(path), str(path))
    sections = _section_fields(cfg)
    for text in overrides:
        name, key, value = parse_override(text)
        if name not in sections:
            raise ConfigError(f"--set {name}.{key}: unknown section '{name}' (valid: {', '.join(sections)})")
        _set_value(getattr(cfg, name), key, value, f"--set {name}.{key}")
    return cfg


def config_to_dict(cfg: Config) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def write_resolved_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Atomically write the resolved config as YAML (loadable again by :func:`load_config`)."""
    text = "# resolved scslam configuration of this run\n" + yaml.safe_dump(
        config_to_dict(cfg), sort_keys=False, default_flow_style=None
    )
    return write_text(path, text)
