"""The settings in two tiers: the few a user sets (:data:`USER_KEYS`) and the expert rest.

Every key stays available to files and ``--set``; the tiers only decide what is shown first
(``scslam config show --user``, the first table of ``docs/configuration.md``).
"""

from __future__ import annotations

from typing import Any

from scslam.config.loading import config_to_dict
from scslam.config.sections import Config

#: The user tier: what to read, with which camera and weights at what size, whether to adapt for how
#: long, which refinement, loops and map, where to write, and on what hardware. Adaptation itself is
#: switched on by ``scslam run --adapt`` (a flag, not a key); ``adapt.steps`` and ``adapt.minutes``
#: are its budget; ``scslam run --size WxH`` sets the frames' (``data.width``, ``data.height``) and
#: the networks' size (``run.network_size``) in one. Every other key is an expert setting.
USER_KEYS: tuple[str, ...] = (
    "data.kind",
    "data.root",
    "data.intrinsics",
    "data.height",
    "data.max_frames",
    "run.weights",
    "adapt.steps",
    "adapt.minutes",
    "tracker.refine",
    "loops.enabled",
    "tsdf.enabled",
    "output.dir",
    "runtime.device",
    "runtime.threads",
    "runtime.engine",
)

#: Said above the user tier's keys by ``scslam config show --user``: what the tier leaves to flags.
USER_TIER_NOTE = ("adaptation is switched on by `scslam run --adapt` (no key); adapt.steps and adapt.minutes are its "
                  "budget; `scslam run --size WxH` sets the frames' and the networks' size in one")


def setting_keys(cfg: Config | None = None) -> list[str]:
    """Every setting's dotted key (``tracker.direct.points``), in the order of ``config show``."""
    keys: list[str] = []

    def walk(mapping: dict[str, Any], prefix: str) -> None:
        for key, value in mapping.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            else:
                keys.append(prefix + key)

    walk(config_to_dict(cfg if cfg is not None else Config()), "")
    return keys


def select_keys(mapping: dict[str, Any], keys: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """The nested ``mapping`` (:func:`config_to_dict`) cut down to the dotted ``keys``, keeping the
    mapping's own order of sections and keys."""
    wanted = {tuple(key.split(".")) for key in keys}

    def cut(sub: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
        kept: dict[str, Any] = {}
        for key, value in sub.items():
            where = path + (key,)
            if isinstance(value, dict):
                inner = cut(value, where)
                if inner:
                    kept[key] = inner
            elif where in wanted:
                kept[key] = value
        return kept

    return cut(mapping, ())
