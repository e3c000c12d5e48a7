"""Keys that were settings once and are no longer: renamed ones and the code's own flags.

A config file or ``--set`` that still gives one gets a one-line :class:`~scslam.errors.ConfigError`
naming the old key and what replaced it, instead of the plain "unknown key" (issue 36: one key
per concept, internal flags are not settings).
"""

from __future__ import annotations

import copy
from typing import Any

#: Renamed keys: old dotted key -> (the key that replaced it, what else a user should know or "").
MOVED_KEYS: dict[str, tuple[str, str]] = {
    "run.pose_precision": ("runtime.precision", "one precision for both networks; auto keeps fp32 PoseNet"),
    "run.depth_precision": ("runtime.precision", "one precision for both networks; auto keeps bf16 depth "
                                                 "where the CPU runs bf16 natively"),
    "eval.depth_min": ("eval.min_depth", "the name train uses too"),
    "eval.depth_max": ("eval.max_depth", "the name train uses too"),
    **{f"{section}.{key}": (f"{section}.optim.{key}", "the optimiser block train and adapt share")
       for section in ("train", "adapt")
       for key in ("lr", "betas", "weight_decay", "batch_size", "warmup_steps", "freeze_bn", "val_samples")
       if not (section == "adapt" and key in ("betas", "weight_decay"))},  # adapt took train's before
}

#: Keys that are no longer settings at all (the code sets them): old dotted key -> why.
REMOVED_KEYS: dict[str, str] = {
    "train.loss.teacher_weight": "only scslam adapt has teacher poses and sets it (its weight is adapt.teacher_weight)",
    "train.loss.teacher_in_warp": "only scslam adapt's depth phase sets it (scslam train has no teacher)",
}


def moved_key_note(dotted: str) -> str | None:
    """What to say of the old key ``dotted`` (``run.pose_precision``): ``"moved to KEY (...)"``,
    ``"no longer a setting: ..."``, or None for a key that never was a setting."""
    if dotted in MOVED_KEYS:
        new, why = MOVED_KEYS[dotted]
        return f"moved to {new}" + (f" ({why})" if why else "")
    if dotted in REMOVED_KEYS:
        return f"no longer a setting: {REMOVED_KEYS[dotted]}"
    return None


#: The first line of a run's resolved ``config.yaml`` (:func:`scslam.config.write_resolved_config`).
RESOLVED_HEADER = "# resolved scslam configuration of this run"


def _pop(mapping: dict, dotted: str) -> tuple[bool, Any]:
    """Remove the dotted key from the nested ``mapping``: ``(found, value)``."""
    *sections, leaf = dotted.split(".")
    node: Any = mapping
    for name in sections:
        node = node.get(name) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            return False, None
    if leaf not in node:
        return False, None
    return True, node.pop(leaf)


def _put(mapping: dict, dotted: str, value: Any) -> None:
    *sections, leaf = dotted.split(".")
    for name in sections:
        mapping = mapping.setdefault(name, {})
    mapping[leaf] = value


def upgrade_resolved(mapping: Any, source: str) -> Any:
    """A run's resolved ``config.yaml`` (:data:`RESOLVED_HEADER`) written before keys moved, with
    its old keys as their replacements, so ``scslam compare``, ``scslam view`` and ``--config
    RUN/config.yaml`` read older runs: renamed keys move to their new place, the code's flags
    (:data:`REMOVED_KEYS`) go where they hold their defaults, and the two precisions of ``run``
    become ``runtime.precision`` where one value says both. A copy; other files are not touched.

    Raises:
        ConfigError: old keys that cannot be said with the new ones (PoseNet and DispResNet at
            different precisions; a teacher flag that is not its default), naming ``source``.
    """
    from scslam.errors import ConfigError

    if not isinstance(mapping, dict):
        return mapping
    out = copy.deepcopy(mapping)
    precisions = [value for key in ("run.pose_precision", "run.depth_precision")
                  for found, value in [_pop(out, key)] if found]
    if precisions and set(precisions) != {"auto"}:
        runtime: dict = out["runtime"] if isinstance(out.get("runtime"), dict) else {}
        if runtime.get("precision", "auto") == "auto":  # a runtime.precision other than auto overrode them
            if len(set(precisions)) != 1:
                raise ConfigError(f"{source}: run.pose_precision / run.depth_precision {' / '.join(precisions)}: "
                                  "one precision for both networks now; set runtime.precision in this file")
            _put(out, "runtime.precision", precisions[0])
    for old, (new, _why) in MOVED_KEYS.items():
        found, value = _pop(out, old)
        if found and new != "runtime.precision":
            _put(out, new, value)
    for old, default in (("train.loss.teacher_weight", 0.0), ("train.loss.teacher_in_warp", False)):
        found, value = _pop(out, old)
        if found and value != default:
            raise ConfigError(f"{source}: {old}: {moved_key_note(old)}")
    return out
