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
import math
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Union

import yaml

from backend.config import LoopClosureConfig, PoseGraphConfig, TSDFConfig
from frontend.config import AlignConfig, EpipolarConfig, TrackerConfig, TrainOptions
from scslam.errors import ConfigError, ScslamError
from scslam.io import write_text


def _choice(default: Any, choices: Iterable[Any]) -> Any:
    return field(default=default, metadata={"choices": tuple(choices)})


#: The weights scslam ships, found by the package's location; the value ``shipped`` of a weights
#: key (``run.weights``, ``train.init_weights``) names this file.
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
    width: int = 416
    height: int = 128
    intrinsics: str = _path()
    pattern: str = ""
    mixed_images: bool = False
    timestamps: str = _path()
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
    depth_min: float = 0.0
    depth_max: float = 0.0
    garg_crop: bool = True
    median_scaling: bool = True
    mesh_threshold: float = 0.5
    mesh_samples: int = 100000
    loop_truth_translation: float = 1.0
    loop_truth_rotation_deg: float = 5.0
    revisit_distance: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mesh_threshold) and self.mesh_threshold > 0):
            raise ConfigError(f"EvalConfig.mesh_threshold: expected a positive distance in metres, got {self.mesh_threshold}")
        if self.mesh_samples < 1:
            raise ConfigError(f"EvalConfig.mesh_samples: expected an integer >= 1, got {self.mesh_samples}")
        for key in ("depth_scale", "depth_min", "depth_max"):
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

    refine: str = _choice("none", ("none", "direct", "epipolar"))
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
    descriptor: str = _choice("thumbnail", ("thumbnail", "encoder"))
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
    pose_precision: str = _choice("auto", ("auto", "fp32", "bf16"))
    depth_precision: str = _choice("auto", ("auto", "fp32", "bf16"))
    gt_rotation_noise_deg: float = 0.08
    gt_translation_noise: float = 0.01
    gt_scale_drift: float = 2e-4
    keep_keyframes: bool = False
    network_size: list[int] = field(default_factory=list)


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


# --------------------------------------------------------------------------------------------
# Type checking and coercion


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis] or [Any]
        if origin is tuple and Ellipsis not in typing.get_args(tp) and len(args) > 1:
            return f"list of {len(args)} {_type_name(args[0])}"
        return f"list of {_type_name(args[0])}"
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
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        if origin is tuple and Ellipsis not in args and len(args) != len(value):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        items = [_coerce(v, args[0] if Ellipsis in args or origin is list else args[i], f"{where}[{i}]")
                 for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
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


def is_setting(f: dataclasses.Field) -> bool:
    """Whether a dataclass field is a user setting (fields marked ``metadata={"setting": False}``
    are set by the code that uses the dataclass, e.g. the loop detector's RANSAC seed)."""
    return f.metadata.get("setting", True)


def _settings(section: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(section) if is_setting(f)}


def _check(section: Any, where: str) -> None:
    """Run ``section``'s own range checks (``__post_init__``, the library's for library classes),
    nested sections first; a failure is a ConfigError naming ``where`` and the key."""
    for name, f in _settings(section).items():
        value = getattr(section, name)
        if dataclasses.is_dataclass(value):
            _check(value, f"{where}.{name}")
    post_init = getattr(section, "__post_init__", None)
    if post_init is None:
        return
    try:
        post_init()
    except ScslamError as exc:
        # the classes name the field as "Class.field: ..."; say it as the config key
        message = re.sub(r"^\w+\.(\w+):", lambda m: f"{where}.{m.group(1)}:", str(exc), count=1)
        raise ConfigError(message) from None


def checked_section(cfg: Config, name: str) -> Any:
    """``cfg.<name>`` after its range checks (as a config file's values get them), for settings
    that code set directly; ConfigError naming the key otherwise."""
    section = getattr(cfg, name)
    _check(section, name)
    return section


def check_config(cfg: Config) -> Config:
    """Run the range checks of every section of ``cfg``; ConfigError naming the key otherwise."""
    for name in _settings(cfg):
        checked_section(cfg, name)
    return cfg


def _resolve_path(value: str, kind: Any, base: Path | None) -> str:
    """A path setting's value: ``shipped`` for weights keys, ``~`` expanded, relative paths joined
    to ``base`` (the folder of the config file the value came from; None: left as given)."""
    if not value:
        return value
    if kind == "weights" and value == "shipped":
        return str(SHIPPED_WEIGHTS)
    expanded = os.path.expanduser(value)
    if base is None or os.path.isabs(expanded):
        return expanded
    return os.path.normpath(os.path.join(base, expanded))


def _set_value(section: Any, key: str, value: Any, where: str, base: Path | None = None) -> None:
    fields = _settings(section)
    if key not in fields:
        raise ConfigError(f"{where}: unknown key (valid keys: {', '.join(fields)})")
    current = getattr(section, key)
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping of keys ({', '.join(_settings(current))})")
        for sub, v in value.items():
            _set_value(current, str(sub), v, f"{where}.{_shown(str(sub))}", base)
        return
    hints = typing.get_type_hints(type(section))
    value = _coerce(value, hints[key], where)
    choices = fields[key].metadata.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    kind = fields[key].metadata.get("path")
    if kind:
        value = _resolve_path(value, kind, base)
    setattr(section, key, value)


def _shown(text: str) -> str:
    """``text`` as messages show it: on one line (``repr`` when it holds other characters)."""
    return text if text.isprintable() else repr(text)


def _apply(cfg: Config, name: str, values: Any, source: str, sep: str = ": ", base: Path | None = None) -> None:
    """Set ``values`` (a mapping) in section ``name``; messages start ``source + sep + key``;
    relative path settings are joined to ``base``."""
    sections = _settings(cfg)
    if name not in sections:
        raise ConfigError(f"{source}: unknown section '{_shown(name)}' (valid: {', '.join(sections)})")
    if values is None:
        return
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: section '{_shown(name)}' must be a mapping of keys")
    section = getattr(cfg, name)
    for key, value in values.items():
        _set_value(section, str(key), value, f"{source}{sep}{name}.{_shown(str(key))}", base)
    _check(section, f"{source}{sep}{name}")


def apply_mapping(cfg: Config, mapping: Any, source: str, base: str | os.PathLike | None = None) -> Config:
    """Apply a nested ``{section: {key: value}}`` mapping from ``source`` onto ``cfg`` in place
    (sub-sections nest: ``{"tracker": {"direct": {"points": 2000}}}``), then run the range checks
    of every section it touched. Relative path settings are joined to ``base`` when given (a
    config file's folder)."""
    if mapping is None:
        return cfg
    if not isinstance(mapping, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    for name, values in mapping.items():
        _apply(cfg, str(name), values, source, base=None if base is None else Path(base))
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


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (or ``section.sub.key=value``; value in YAML syntax) into
    ``(path, value)``."""
    shown = text if text.isprintable() else repr(text)  # messages stay on one line
    if "=" not in text:
        raise ConfigError(f"--set {shown}: expected section.key=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) < 2 or not all(p.isprintable() and p.strip() == p and p for p in parts):
        raise ConfigError(f"--set {shown}: expected section.key=value")
    try:
        value = yaml.load(raw, Loader=_Loader) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw.strip()  # not YAML (e.g. a glob such as *.color.*): the text itself, checked as any value
    return parts, value


def load_config(files: Iterable[str | os.PathLike] = (), overrides: Iterable[str] = ()) -> Config:
    """Build a :class:`Config`: defaults, then each YAML file in order, then ``--set`` overrides.

    Relative paths in a file (``data.root``, ``train.init_weights``, ...: the keys marked as paths)
    are relative to that file's folder; those of ``--set`` to the working directory. ``output.dir``
    is not a path key: runs go under the working directory unless it is absolute.
    """
    cfg = Config()
    for path in files:
        apply_mapping(cfg, load_yaml_file(path), str(path), base=os.path.abspath(os.path.dirname(os.fspath(path))))
    for text in overrides:
        parts, value = parse_override(text)
        nested: Any = value
        for key in reversed(parts[2:]):
            nested = {key: nested}
        if parts[0] not in _settings(cfg):
            raise ConfigError(f"--set {_shown('.'.join(parts))}: unknown section '{_shown(parts[0])}' "
                              f"(valid: {', '.join(_settings(cfg))})")
        _apply(cfg, parts[0], {parts[1]: nested}, "--set", sep=" ")
    return cfg


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value) if is_setting(f)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The settings of ``cfg`` as nested plain dicts and lists (what :func:`load_config` reads)."""
    return _plain(cfg)


class _Dumper(yaml.SafeDumper):
    """Sections and sub-sections as blocks, lists of values on one line."""


_Dumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)
)


#: The commented reference of every key (in a source checkout or an editable install).
DEFAULT_YAML = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"


def key_comments(path: str | os.PathLike = DEFAULT_YAML) -> dict[tuple[str, ...], str]:
    """The one-line comment of each key of a commented config file such as ``configs/default.yaml``
    (continuation comment lines joined), by key path; empty when the file is absent."""
    path = Path(path)
    if not path.is_file():
        return {}
    comments: dict[tuple[str, ...], str] = {}
    keys: list[str] = []
    last: tuple[str, ...] | None = None
    for line in path.read_text().splitlines():
        m = re.match(r"^( *)(\w+):[^#]*(?:#\s?(.*))?$", line)
        if m:
            depth = len(m.group(1)) // 2
            keys = keys[:depth] + [m.group(2)]
            last = tuple(keys)
            if m.group(3):
                comments[last] = m.group(3).strip()
            continue
        m = re.match(r"^ +#\s?(.*)$", line)
        if m and last in comments:
            comments[last] += " " + m.group(1).strip()
        elif not line.strip() or line.startswith("#"):
            last = None
    return comments


def _dump_value(value: Any) -> str:
    text = yaml.dump(value, Dumper=_Dumper, default_flow_style=True, width=1000).strip()
    return text[:-4].rstrip() if text.endswith("\n...") else text.removesuffix("...").rstrip()


def dump_config(cfg: Config, comments: dict[tuple[str, ...], str] | None = None) -> str:
    """``cfg`` as YAML text, loadable again by :func:`load_config` (what ``scslam config show``
    prints), with ``comments`` (:func:`key_comments`) after the keys they describe."""
    comments = comments or {}
    lines: list[str] = []

    def emit(mapping: dict, path: tuple[str, ...]) -> None:
        for key, value in mapping.items():
            where = path + (key,)
            note = f"  # {comments[where]}" if where in comments else ""
            indent = "  " * len(path)
            if isinstance(value, dict):
                lines.append(f"{indent}{key}:{note}")
                emit(value, where)
            else:
                lines.append(f"{indent}{key}: {_dump_value(value)}{note}")

    emit(config_to_dict(cfg), ())
    return "\n".join(lines) + "\n"


def write_resolved_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Atomically write the resolved config as YAML (loadable again by :func:`load_config`)."""
    return write_text(path, "# resolved scslam configuration of this run\n" + dump_config(cfg))
