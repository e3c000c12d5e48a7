"""Keys that were settings once and are no longer: renamed ones and the code's own flags.

A config file or ``--set`` that still gives one gets a one-line :class:`~scslam.errors.ConfigError`
naming the old key and what replaced it, instead of the plain "unknown key" (issue 36: one key
per concept, internal flags are not settings).
"""

from __future__ import annotations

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
