"""The ``train`` recipe as adaptation uses it (:mod:`scslam.training.adapt`): the trainer's options
with the adaptation's budget, and the snippet datasets of the stretches it trains on."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from scslam.training.sources import FrameRange


def train_options(cfg: Any, steps: int, minutes: float, teacher_weight: float, teacher_in_warp: bool = False,
                  validate_first: bool = True):
    """The ``train`` recipe (loss weights, schedule) with the adaptation's budget, data and
    optimiser block (``adapt.optim``); ``teacher_weight`` and ``teacher_in_warp`` are the loss's
    teacher terms, which only adaptation sets."""
    from scslam.training.run import train_options as recipe

    base = recipe(cfg)
    loss = dataclasses.replace(base.loss, teacher_weight=teacher_weight, rotation_weight=0.0,
                               teacher_in_warp=teacher_in_warp)
    return dataclasses.replace(
        base, epochs=1, epoch_size=max(1, steps), lr_milestones=(), optim=cfg.adapt.optim,
        validate_first=validate_first, tensorboard=False, keep_epochs=False, average_from=0,
        select_by="score", max_minutes=minutes, checkpoint_every=0, loss=loss, workers=0,
    )


def snippets(cfg: Any, sources: list[Any], skip: int, teachers: list[np.ndarray] | None = None,
             augment: bool = True):
    """Snippets of ``sources`` at the frame step ``skip`` with the ``train`` recipe's zoom (no
    flips: teacher poses would be mirrored), or none with ``augment`` false; ``teachers``: each
    source's teacher poses, for the teacher term and the depth phase's warp."""
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset

    t = cfg.train
    aug = AugmentConfig(scale_crop=t.scale_crop, max_scale=t.max_scale, flip=False) if augment else None
    return SnippetDataset(list(sources), t.sequence_length, skip, aug, cfg.runtime.seed, teacher=teachers)


def teacher_slices(parts: list[Any], poses: np.ndarray) -> list[np.ndarray]:
    """The teacher trajectory ``poses`` of the whole input cut into the poses of each of
    ``parts`` (:class:`~scslam.training.sources.FrameRange`, or the whole source)."""
    return [poses[p.frames.start:p.frames.stop] if isinstance(p, FrameRange) else poses for p in parts]
