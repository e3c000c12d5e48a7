"""Layered configuration: dataclass defaults < YAML files (in order) < ``--set section.key=value``.

Every key has a default in the dataclasses below and a one-line comment in ``configs/default.yaml``
(a test keeps the two in step). :data:`USER_KEYS` is the user tier, the few keys most runs set
(``scslam config show --user``); the rest are expert settings. Unknown keys, wrong types and values outside a key's choices are
:class:`~scslam.errors.ConfigError` naming the key and where it came from.

>>> cfg = load_config(["configs/train_synth.yaml"], ["data.width=832"])  # doctest: +SKIP
>>> cfg.data.width
832
"""

from scslam.config.dumping import (
    DEFAULT_YAML,
    dump_config,
    key_comments,
    write_resolved_config,
)
from scslam.config.loading import (
    absolute_paths,
    apply_mapping,
    check_config,
    checked_section,
    config_to_dict,
    is_setting,
    load_config,
    load_yaml_file,
    parse_override,
)
from scslam.config.sections import (
    SHIPPED_WEIGHTS,
    Config,
    DataConfig,
    EvalConfig,
    LoopsSection,
    OutputConfig,
    PoseGraphSection,
    RunSection,
    RuntimeConfig,
    SynthConfig,
    TrackerSection,
    TrainSection,
    TSDFSection,
    VizConfig,
)
from scslam.config.tiers import USER_KEYS, USER_TIER_NOTE, select_keys, setting_keys

__all__ = [
    "DEFAULT_YAML", "SHIPPED_WEIGHTS", "USER_KEYS", "USER_TIER_NOTE", "Config", "DataConfig", "EvalConfig", "LoopsSection", "OutputConfig",
    "PoseGraphSection", "RunSection", "RuntimeConfig", "SynthConfig", "TSDFSection", "TrackerSection",
    "TrainSection", "VizConfig", "absolute_paths", "apply_mapping", "check_config", "checked_section", "config_to_dict",
    "dump_config",
    "is_setting", "key_comments", "load_config", "load_yaml_file", "parse_override", "select_keys",
    "setting_keys", "write_resolved_config",
]
