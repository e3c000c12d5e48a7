"""What :func:`frontend.train.train` reports: progress after every step and validation, and the
result of a run."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple


class TrainProgress(NamedTuple):
    """What the progress callback receives after every step (``phase="train"``), every
    validation (``phase="val"``, ``metrics`` set) and every validation of ``average.pth``
    (``phase="average"``)."""

    phase: str
    epoch: int
    epochs: int
    step: int
    total_steps: int
    loss: float
    it_per_s: float
    lr: float
    metrics: dict | None = None


@dataclass
class TrainResult:
    """What :func:`frontend.train.train` returns.

    Attributes:
        out_dir: the run folder.
        epochs_done: epochs completed (including those of earlier runs when resumed).
        steps: optimisation steps done in total.
        last: path of ``last.pth`` (None when no epoch finished).
        best: path of ``best.pth`` (None when no epoch finished).
        best_metric: name and value of the best validation metric.
        average: path of ``average.pth`` (None without ``average_from`` or before that epoch).
        average_epochs: the epochs averaged into it.
        losses: total loss of every step run by this call, in order.
        val_history: validation metrics of every epoch run by this call (preceded by the initial
            networks' with ``validate_first``).
        average_history: validation metrics of ``average.pth`` after every epoch of this call
            that changed it.
        data: what the data sets held: ``train_snippets``, ``val_snippets`` (0 without a
            validation set) and ``train_frames``, ``val_frames`` (the frames of their sources;
            None for a data set without ``sources``).
    """

    out_dir: Path
    epochs_done: int
    steps: int
    last: Path | None
    best: Path | None
    best_metric: tuple[str, float]
    average: Path | None = None
    average_epochs: list = field(default_factory=list)
    losses: list = field(default_factory=list)
    val_history: list = field(default_factory=list)
    average_history: list = field(default_factory=list)
    data: dict = field(default_factory=dict)


def data_counts(train_set, val_set) -> dict:
    """:attr:`TrainResult.data` of a training and a validation set (or None)."""

    def frames(ds) -> int | None:
        sources = getattr(ds, "sources", None)
        return None if sources is None else sum(len(s) for s in sources)

    return {"train_frames": frames(train_set), "train_snippets": len(train_set),
            "val_frames": frames(val_set) if val_set is not None else 0,
            "val_snippets": len(val_set) if val_set is not None else 0}
