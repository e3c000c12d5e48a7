"""What an adaptation was adapted on (the record beside the adapted weights) and whether an
earlier adaptation can be reused: the input's identity, the source weights' SHA-256 and the
settings (:func:`find_reusable`), the size the networks adapt at (:func:`adapt_size`), and what an
adaptation did (:class:`AdaptResult`)."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scslam.errors import ConfigError

#: Key of the adaptation record in the adapted weights file's meta.
ADAPT_META_KEY = "adapted"
#: Suffix of the record beside the adapted weights (``adapted.pth`` -> ``adapted.json``).
ADAPT_RECORD_SUFFIX = ".json"
#: Beside a refused adaptation's file (the source weights): its depth network, for the map alone.
MAP_DEPTH_SUFFIX = ".map_depth.pth"


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def adapt_size(cfg: Any, weights: str | os.PathLike) -> tuple[int, int]:
    """``(W, H)`` the networks adapt (and then run) at: ``run.network_size`` when set, else the
    size the frames are read at (``data.width`` x ``data.height``, a side given as 0 chosen from
    the input's aspect: :func:`scslam.datasets.size_for_aspect`); multiples of 32. So a 4:3
    camera adapts near 4:3 (640x480 -> 160x128) whatever size ``weights`` were trained at.

    Raises:
        ConfigError: a size that is not a multiple of 32; CheckpointError: ``weights`` do not load.
    """
    from frontend.networks.checkpoints import load_depth_net
    from scslam.datasets import open_from_config
    from scslam.slam.frontends import network_size_setting

    load_depth_net(weights)  # weights that do not load fail here, before anything is trained
    size = network_size_setting(cfg.run.network_size)
    setting = "run.network_size"
    if size is None:
        size, setting = tuple(open_from_config(cfg.data).image_size), "data.width/data.height"
    if size[0] % 32 or size[1] % 32 or min(size) < 64:
        raise ConfigError(f"{setting}: adaptation trains the networks at {size[0]}x{size[1]}, which must be "
                          "multiples of 32 and at least 64 (e.g. data.width 0, data.height 128: the width from the "
                          "input's aspect)")
    return int(size[0]), int(size[1])


def input_identity(cfg: Any) -> dict:
    """What names the adapted-on input: the ``data`` settings that pick the frames (None for
    those its kind does not read: no ``sequence`` for a 7-Scenes folder, no ``camera`` for a video)."""
    from scslam.datasets import reads_key

    d = cfg.data

    def used(key: str, value: Any) -> Any:
        return value if reads_key(d.kind, key) else None

    return {"kind": d.kind, "root": str(Path(d.root).resolve()) if d.root else "",
            "sequence": used("sequence", str(d.sequence)), "camera": used("camera", d.camera),
            "pattern": used("pattern", d.pattern), "start": d.start, "stride": d.stride,
            "max_frames": d.max_frames}


def adapt_settings(cfg: Any, size: tuple[int, int]) -> dict:
    """The settings an adaptation depends on (a rerun with others adapts again), as JSON has them
    (lists for tuples such as ``adapt.optim.betas``), so that a record read back compares equal."""
    settings = {"size": list(size), **dataclasses.asdict(cfg.adapt), "loss": dataclasses.asdict(cfg.train.loss),
                "seed": cfg.runtime.seed}
    return json.loads(json.dumps(settings))


def find_reusable(path: str | os.PathLike, cfg: Any, weights: str | os.PathLike) -> dict | None:
    """The record of the adapted weights at ``path`` when they were adapted from ``weights`` on
    the same input with the same settings as ``cfg`` says, else None."""
    path = Path(path)
    record_file = path.with_suffix(ADAPT_RECORD_SUFFIX)
    if not path.is_file() or not record_file.is_file():
        return None
    try:
        record = json.loads(record_file.read_text())
    except (OSError, ValueError):
        return None
    want = {"input": input_identity(cfg), "source_sha256": file_sha256(weights),
            "settings": adapt_settings(cfg, adapt_size(cfg, weights))}
    if any(record.get(k) != v for k, v in want.items()):
        return None
    if record.get("weights_sha256") != file_sha256(path):  # the weights file was replaced since
        return None
    return record


def adaptation_record(job: Any, cfg: Any, weights: Path, seq: Any, seconds: float) -> dict:
    """What ``adapted.json`` keeps of the adaptation ``job`` (:mod:`scslam.training.adapt`) of
    ``seq`` from ``weights``, which took ``seconds``: all but the adapted file's own SHA-256."""
    refused = not job.phases or not any(p["kept"] for p in job.phases)
    return {
        "input": input_identity(cfg), "sequence": seq.name, "frames": len(job.source),
        "source_weights": str(weights.resolve()), "source_sha256": file_sha256(weights),
        "settings": adapt_settings(cfg, job.size), "skip": job.skip, "photo_measured_on": "consecutive frames",
        "parallax": None if math.isnan(job.parallax) else round(job.parallax, 6),
        "steps": sum(p["steps"] for p in job.phases),
        "seconds": round(seconds, 2), "phases": job.phases,
        "photo_before": job.phases[0]["photo_before"] if job.phases else None,
        "photo_after": job.photo_now() if job.phases else None,
        "judge": job.judge_record, "source_kept": refused, "notes": job.notes,
    }


def write_adapted_weights(job: Any, record: dict, weights: Path, out: Path) -> None:
    """Write the adapted networks to ``out`` with the record's summary in their meta, or, where
    no phase was kept, the source file itself (the run is then the run without adaptation, at
    the same size) and the refused depth network beside it (:func:`map_depth_path`); the
    record's ``map_depth`` names that file (None where none was written)."""
    from frontend.networks.checkpoints import save_checkpoint
    from scslam.training.adapt_judge import copy_file

    size = job.size
    meta = {"width": size[0], "height": size[1], "mean": job.depth_meta.get("mean"),
            "std": job.depth_meta.get("std"),
            ADAPT_META_KEY: {k: record[k] for k in ("sequence", "frames", "source_sha256", "steps",
                                                    "photo_before", "photo_after")}}
    meta = {k: v for k, v in meta.items() if v is not None}
    candidate = map_depth_path(out)
    candidate.unlink(missing_ok=True)  # an earlier adaptation's, of other weights
    record["map_depth"] = None
    if not record["source_kept"]:
        save_checkpoint(out, {"depth": job.depth_net, "pose": job.pose_net}, meta)
        return
    copy_file(weights, out)
    state = getattr(job, "depth_candidate", None)
    if state is not None:  # the refused depth network, for the map alone (a copy: the job's stays the source)
        refused = copy.deepcopy(job.depth_net)
        refused.load_state_dict(state)
        save_checkpoint(candidate, {"depth": refused}, meta)
        record["map_depth"] = candidate.name


def map_depth_path(out: str | os.PathLike) -> Path:
    """Where a refused adaptation's depth network goes beside the adapted weights ``out``
    (``adapted.pth`` -> ``adapted.map_depth.pth``): the run's map may use it
    (:mod:`scslam.app.map_depth`); its trajectory never does."""
    out = Path(out)
    return out.with_name(out.stem + MAP_DEPTH_SUFFIX)


@dataclass
class AdaptResult:
    """What :func:`adapt_weights` did.

    Attributes:
        weights: the adapted weights file.
        record: the adaptation record (what ``adapted.json`` holds).
        reused: True when an earlier adaptation of the same input, weights and settings was
            found and nothing was trained.
        photo_before / photo_after: photometric loss on snippets of consecutive frames (no
            augmentation; what the tracker asks of the networks) before the first step and
            after the last.
        steps: optimisation steps taken; seconds: wall-clock seconds of the whole adaptation.
    """

    weights: Path
    record: dict
    reused: bool = False
    photo_before: float = math.nan
    photo_after: float = math.nan
    steps: int = 0
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def map_depth(self) -> Path | None:
        """A refused adaptation's depth network (:func:`map_depth_path`), which the run's map
        may use; None where the adaptation was kept or none was written."""
        name = self.record.get("map_depth")
        path = None if not name else Path(self.weights).with_name(str(name))
        return path if path is not None and path.is_file() else None

    def summary(self) -> dict:
        """What a run reports of it (``metrics.json`` ``run.adaptation``)."""
        rec = self.record
        return {"weights": str(self.weights), "reused": self.reused, "source_weights": rec.get("source_weights"),
                "frames": rec.get("frames"), "steps": rec.get("steps"), "seconds": rec.get("seconds"),
                "photo_before": self.photo_before, "photo_after": self.photo_after,
                "teacher": rec.get("settings", {}).get("teacher"), "phases": rec.get("phases"),
                "judge": rec.get("judge"), "source_kept": bool(rec.get("source_kept", False)),
                "map_depth": None if self.map_depth is None else str(self.map_depth)}
