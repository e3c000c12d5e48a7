"""The logs of a training run: ``log.csv`` (a row per step), ``val.csv`` and ``val_average.csv``
(a row per validation) and TensorBoard events in ``tb/``; truncated to the resumed step on resume."""

from __future__ import annotations

import contextlib
import csv
from pathlib import Path

from frontend.errors import FrontendError
from scslam_common.io import atomic_path


class TrainLogs:
    """CSV logs and TensorBoard of rank 0 (a no-op object on other ranks)."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool, resume_step: int | None):
        self.enabled = enabled
        self.tb = None
        if not enabled:
            return
        self.train_csv = out_dir / "log.csv"
        self.val_csv = out_dir / "val.csv"
        self.avg_csv = out_dir / "val_average.csv"
        if resume_step is not None:  # drop rows of steps after the checkpoint
            for p in (self.train_csv, self.val_csv, self.avg_csv):
                self._truncate(p, resume_step)
        else:
            for p in (self.train_csv, self.val_csv, self.avg_csv):
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise FrontendError(
                    "TensorBoard logging needs the 'tensorboard' package (pip install tensorboard), "
                    "or turn it off (train.tensorboard: false)"
                ) from None
            self.tb = SummaryWriter(str(out_dir / "tb"), purge_step=resume_step)

    @staticmethod
    def _truncate(path: Path, step: int) -> None:
        if not path.is_file():
            return
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            rows, fields = list(reader), reader.fieldnames
        if not fields or "step" not in fields:  # not even a whole header: start the log afresh
            path.unlink()
            return
        # A killed process may have left a last row cut short: keep only whole rows up to the step.
        kept = [r for r in rows if None not in r and None not in r.values() and r["step"].isdigit()
                and int(r["step"]) <= step]
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(fields))
            w.writeheader()
            w.writerows(kept)

    @staticmethod
    def _append(path: Path, row: dict) -> None:
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)

    def step(self, row: dict, log_tb: bool) -> None:
        if not self.enabled:
            return
        self._append(self.train_csv, row)
        if self.tb is not None and log_tb:
            for k in ("total", "photo", "smooth", "geometry", "rotation", "teacher"):
                if k in row:
                    self.tb.add_scalar(f"train/{k}", row[k], row["step"])
            self.tb.add_scalar("train/lr", row["lr"], row["step"])
            self.tb.add_scalar("train/sec_per_step", row["sec_per_step"], row["step"])

    def val(self, epoch: int, step: int, metrics: dict, average: bool = False) -> None:
        if not self.enabled:
            return
        values = {k: v for k, v in metrics.items() if isinstance(v, float)}
        self._append(self.avg_csv if average else self.val_csv, {"epoch": epoch, "step": step, **values})
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{'val_average' if average else 'val'}/{k}", v, step)
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
