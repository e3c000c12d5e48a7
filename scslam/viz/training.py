"""``scslam train --viz`` / ``--record``: the loss curves and sample depth predictions in Rerun.

Logged on the timelines ``step`` and ``epoch``::

    train/loss, train/lr, train/it_per_s      every step (the progress callback)
    train/photo, train/smooth, train/geometry, train/rotation
                                              the loss terms of every step, read from log.csv at
                                              every validation
    val/<metric>, average/<metric>            every validation (of the networks, of average.pth)
    samples/<k>/image, samples/<k>/depth      after every epoch: viz.train_samples frames of the
                                              validation sequences (else the training ones) and
                                              the depth last.pth predicts for them (turbo colours)
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from scslam.viz.stream import VizStream, import_rerun

#: Columns of log.csv logged as loss curves.
LOSS_TERMS = ("photo", "smooth", "geometry", "rotation")


def _image_of(item: Any) -> np.ndarray | None:
    """The ``(H, W, 3)`` uint8 image of a frame source's item (a Frame, or a tuple led by it)."""
    image = getattr(item, "image", None)
    if image is None and isinstance(item, (tuple, list)) and item:
        image = getattr(item[0], "image", item[0])
    image = np.asarray(image) if image is not None else None
    return image if image is not None and image.ndim == 3 and image.dtype == np.uint8 else None


class TrainingViz:
    """Logs a training run (see the module); :meth:`wrap` the progress callback with it.

    Args:
        stream: where to log (:func:`scslam.viz.stream.open_stream`); closed by :meth:`close`.
        cfg: the run's :class:`scslam.config.Config` (``train`` for the folder and size, ``viz``).
    """

    def __init__(self, stream: VizStream, cfg: Any):
        from scslam.training import run_dir

        self.rr = import_rerun()
        self.stream, self.rec, self.cfg = stream, stream.rec, cfg
        self.out = Path(run_dir(cfg))
        self.samples: list[np.ndarray] | None = None
        self._csv_rows = 0
        self.depth_logged = 0

    def wrap(self, progress: Callable[[Any], None] | None) -> Callable[[Any], None]:
        """``progress`` that also logs what it is told."""
        def both(p: Any) -> None:
            if progress is not None:
                progress(p)
            self.on_progress(p)

        return both

    def on_progress(self, p: Any) -> None:
        """A :class:`frontend.train.TrainProgress`: the step's loss, or a validation's metrics
        (then the loss terms since the last one and, after an epoch, the sample depth)."""
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=int(p.step))
        rec.set_time("epoch", sequence=int(p.epoch))
        if p.phase == "train":
            if math.isfinite(p.loss):
                rec.log("train/loss", rr.Scalars(float(p.loss)))
            rec.log("train/lr", rr.Scalars(float(p.lr)))
            if p.it_per_s > 0:
                rec.log("train/it_per_s", rr.Scalars(float(p.it_per_s)))
            return
        for key, value in (p.metrics or {}).items():
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                rec.log(f"{p.phase}/{key}", rr.Scalars(float(value)))
        if p.phase == "val":
            self.log_loss_terms()
            if p.epoch >= 1:
                self.log_depth()

    def log_loss_terms(self) -> None:
        """The rows of ``log.csv`` written since the last call, each at its step."""
        path = self.out / "log.csv"
        if not path.is_file():
            return
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for row in rows[self._csv_rows:]:
            try:
                step = int(row["step"])
            except (KeyError, TypeError, ValueError):
                continue
            self.rec.set_time("step", sequence=step)
            for key in LOSS_TERMS:
                try:
                    value = float(row.get(key) or "nan")
                except ValueError:
                    continue
                if math.isfinite(value):
                    self.rec.log(f"train/{key}", self.rr.Scalars(value))
        self._csv_rows = len(rows)

    def _pick_samples(self) -> list[np.ndarray]:
        from scslam.training.sources import frame_sources

        n = int(self.cfg.viz.train_samples)
        if n <= 0:
            return []
        for split in ("val", "train"):
            sources = [s for s in frame_sources(self.cfg, split) if len(s)]
            if sources:
                src = sources[0]
                picks = [_image_of(src[int(i)]) for i in np.linspace(0, len(src) - 1, n).round().astype(int)]
                return [p for p in picks if p is not None]
        return []

    def log_depth(self) -> None:
        """The depth ``last.pth`` predicts for the sample frames."""
        from frontend.inference import DepthPredictor
        from frontend.networks.checkpoints import load_depth_net

        weights = self.out / "last.pth"
        if not weights.is_file():
            return
        if self.samples is None:
            self.samples = self._pick_samples()
        if not self.samples:
            return
        t = self.cfg.train
        net, _ = load_depth_net(weights)
        depth = DepthPredictor(net.eval(), size=(t.width, t.height), bf16=False).predict(self.samples)
        for k, (image, d) in enumerate(zip(self.samples, depth, strict=True)):
            self.rec.log(f"samples/{k}/image", self.rr.Image(image, color_model="RGB"))
            self.rec.log(f"samples/{k}/depth", self.rr.DepthImage(np.asarray(d, np.float32), meter=1.0, colormap="turbo"))
        self.depth_logged += 1

    def close(self) -> None:
        self.stream.close()
