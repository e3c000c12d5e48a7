"""Depth maps for a folder of images or a video, written next to each other as files.

For every input image ``<stem>`` the output folder receives:

- ``<stem>.npy``: float32 ``(H, W)`` depth in network units (scale-consistent across frames, with
  an unknown global scale), at the network size (or the image's size with ``full_size``);
- ``<stem>.png``: the same depth as a 16-bit PNG using the whole 16-bit range: each image's
  largest depth maps to 65535, ``png = round(depth * scale)`` with ``scale = 65535 / max(depth)``
  (0 = no depth), so ``depth = png / scale`` with steps of ``max / 65535`` (network depths of
  about 0.5-1.5 got only ~230 levels at KITTI's fixed ``* 256``); the scale of every image is in
  ``depth_png_scales.json`` (:data:`PNG_SCALES_FILE`, ``{"scales": {stem: scale}}``);
- ``<stem>_color.png``: inverse depth colourised with the magma colour map, per image from its
  minimum to its 95th percentile (near is bright);

and ``inference.json`` the run's summary (the dict :func:`run_inference` returns). Every file is
written atomically.

The summary's ``warnings`` (one-line strings) say when the network input's aspect ratio differs
from an image's by more than 10 % (the images are stretched; once per run).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from frontend.inference import DepthPredictor, aspect_warning
from scslam.datasets.base import IMAGE_EXTENSIONS, read_rgb
from scslam.datasets.folder import select_images
from scslam.datasets.sevenscenes import color_files as sevenscenes_color_files
from scslam.datasets.sevenscenes import is_sevenscenes_folder
from scslam.errors import ConfigError, DatasetError
from scslam.io import prepare_run_dir, write_json, write_with

#: Largest value of a 16-bit depth PNG: each image's maximum depth is written as this value.
PNG_MAX = 65535
#: File of the output folder holding every image's PNG scale (``depth = png / scale``).
PNG_SCALES_FILE = "depth_png_scales.json"
#: The PNG encoding in words (``inference.json``, ``depth_png_scales.json``).
PNG_ENCODING = "depth = png / scale, scale = 65535 / the image's largest depth (0 = no depth)"
#: Percentile of inverse depth mapped to the top of the colour map.
COLOR_PERCENTILE = 95.0

Progress = Callable[[int, int | None], Any] | None


def depth_to_png16(depth: np.ndarray) -> tuple[np.ndarray, float]:
    """``(H, W)`` depth -> ``(png, scale)``: uint16 ``round(depth * scale)`` with ``scale =
    65535 / max(depth)`` over the finite positive depths, so the largest maps to 65535 and
    ``depth = png / scale`` (NaN, Inf and depths <= 0 -> 0; scale 1 when no depth is positive)."""
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    top = float(d[valid].max()) if valid.any() else 0.0
    scale = PNG_MAX / top if top > 0 else 1.0
    png = np.zeros(d.shape, dtype=np.uint16)
    png[valid] = np.clip(np.round(d[valid] * scale), 0, PNG_MAX).astype(np.uint16)
    return png, scale


def colorize_inverse_depth(depth: np.ndarray) -> np.ndarray:
    """``(H, W)`` depth -> ``(H, W, 3)`` uint8 **BGR** (for ``cv2.imwrite``) magma image of
    ``1 / depth`` scaled from its minimum to its :data:`COLOR_PERCENTILE` percentile."""
    disp = 1.0 / np.maximum(np.asarray(depth, dtype=np.float64), 1e-6)
    lo, hi = float(disp.min()), float(np.percentile(disp, COLOR_PERCENTILE))
    scaled = np.zeros_like(disp) if hi <= lo else np.clip((disp - lo) / (hi - lo), 0.0, 1.0)
    return cv2.applyColorMap(np.round(scaled * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)


def _open_video(path: Path) -> tuple[Iterator[tuple[str, np.ndarray]], int | None]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DatasetError(f"{path}: cannot open as a video (corrupt or unsupported format)")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise DatasetError(f"{path}: cannot decode the first video frame")

    def frames() -> Iterator[tuple[str, np.ndarray]]:
        try:
            bgr, i = first, 0
            while bgr is not None:
                yield f"{i:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                ok, bgr = cap.read()
                bgr = bgr if ok else None
                i += 1
        finally:
            cap.release()

    return frames(), (count if count > 0 else None)


def open_images(
    path: str | os.PathLike, pattern: str = "", mixed_images: bool = False,
) -> tuple[Iterator[tuple[str, np.ndarray]], int | None, str]:
    """The frames of an input: ``(iterator of (stem, (H, W, 3) uint8 RGB), count, kind)``.

    ``path`` is a folder of images, one image file, or a video file (frames decoded lazily, stems
    ``000000``, ``000001``, ...; ``count`` from the container, None when it does not say). A
    folder is read as ``scslam run`` reads it: a 7-Scenes folder's colour frames
    (``frame-NNNNNN.color.*``, not its depth maps) unless ``pattern`` is given, otherwise the
    images ``pattern`` picks (natural name order), refused when they differ in kind or size
    unless ``mixed_images`` (:func:`scslam.datasets.folder.select_images`). ``kind`` is
    ``"folder"``, ``"7scenes"``, ``"image"`` or ``"video"``.

    Raises:
        DatasetError: missing path, no images, images of mixed kinds, two images with the same
            stem, undecodable file; ConfigError: ``pattern`` for an input that is not a folder.
    """
    path = Path(path)
    if path.is_dir():
        kind = "folder"
        if not pattern and is_sevenscenes_folder(path):
            files, kind = sevenscenes_color_files(path), "7scenes"
        else:
            files = select_images(path, pattern, mixed_images)
        seen: dict[str, Path] = {}
        for f in files:
            if f.stem in seen:
                raise DatasetError(
                    f"{path}: {seen[f.stem].name} and {f.name} would write the same outputs"
                )
            seen[f.stem] = f
        return ((f.stem, read_rgb(f)) for f in files), len(files), kind
    if not path.is_file():
        raise DatasetError(
            f"{path}: input not found (expected an image folder, an image or a video file)"
        )
    if pattern:
        raise ConfigError(f"data.pattern {pattern!r}: picks the images of a folder, but {path} is a file")
    if path.suffix.lower() in IMAGE_EXTENSIONS:
        return iter([(path.stem, read_rgb(path))]), 1, "image"
    frames, count = _open_video(path)
    return frames, count, "video"


def _write_outputs(out_dir: Path, stem: str, depth: np.ndarray) -> float:
    """The three files of one image; returns its PNG scale."""
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    png, scale = depth_to_png16(depth)
    write_with(out_dir / f"{stem}.npy", lambda p: np.save(p, depth))
    write_with(out_dir / f"{stem}.png", lambda p: cv2.imwrite(str(p), png))
    write_with(
        out_dir / f"{stem}_color.png", lambda p: cv2.imwrite(str(p), colorize_inverse_depth(depth))
    )
    return scale


def run_inference(
    input_path: str | os.PathLike,
    weights: str | os.PathLike,
    out_dir: str | os.PathLike,
    size: tuple[int, int] | None = None,
    batch_size: int = 8,
    bf16: bool | None = None,
    progress: Progress = None,
    overwrite: bool = False,
    device: Any = None,
    full_size: bool = False,
    engine: str = "torch",
    precision: str = "auto",
    cache_dir: str | None = None,
    pattern: str = "",
    mixed_images: bool = False,
) -> dict:
    """Predict and write depth for every image of a folder, an image file or a video.

    Args:
        input_path: image folder (a 7-Scenes folder: its colour frames), image file or video
            file (see :func:`open_images`).
        weights: any weights file :func:`frontend.networks.checkpoints.load_depth_net` reads.
        out_dir: output folder, prepared with :func:`scslam.io.prepare_run_dir`.
        size: network input ``(W, H)``; None -> the training resolution the file records, else
            ``frontend.inference.DEFAULT_SIZE`` (832x256).
        batch_size: images per forward pass.
        bf16: bf16 inference copy of the network; None -> the measured default for depth on this device
            (``frontend.inference.DEPTH_BF16_DEFAULT`` where bf16 is fast).
        progress: called as ``progress(0, total)`` before the first image is predicted (so that
            a progress bar's rate counts from there), then ``progress(done, total)`` after each
            batch (``total`` is None for a video whose container does not give its frame count).
        overwrite: allow a non-empty ``out_dir``.
        device: torch device for the network (None: CPU); ``auto`` is resolved by the caller.
        full_size: write depth at each image's own size (bilinear) instead of the network size.
        engine, precision, cache_dir: the inference engine (:mod:`frontend.engines`;
            ``runtime.engine``, ``runtime.precision``, ``runtime.cache_dir``).
        pattern, mixed_images: which images of a folder (``data.pattern``, ``data.mixed_images``,
            as ``scslam run`` reads them; see :func:`open_images`).

    Returns:
        Summary: ``input``, ``input_kind``, ``weights``, ``out_dir``, ``frames``, ``stems`` (first
        and last), ``network_size`` ``[W, H]``, ``output_size`` (``"network"``/``"input"``),
        ``bf16``, ``device``, ``depth_png`` (the PNG encoding, in words), ``depth_png_scales`` (the
        file of the per-image scales), ``model`` (arch, num_layers, decoder, format),
        ``seconds``, ``frames_per_second`` (from the first prediction to the last file written),
        ``warnings`` (one-line strings: an aspect-ratio change over 10 %, said once).

    Raises:
        DatasetError: bad input (see :func:`open_images`); ConfigError: bad ``size``,
        ``batch_size`` or ``pattern``; OutputError: ``out_dir`` not usable; CheckpointError: bad weights.
    """
    size = _checked_sizes(size, batch_size)
    frames, total, kind = open_images(input_path, pattern, mixed_images)
    predictor = _load_predictor(
        weights, device=device, size=size, batch_size=batch_size, bf16=bf16, engine=engine,
        precision=precision, cache_dir=cache_dir,
    )
    out = prepare_run_dir(out_dir, overwrite)
    start = time.perf_counter()
    done, stems, scales, warnings = _predict_all(
        frames, predictor, out, batch_size, full_size, total, progress
    )
    seconds = time.perf_counter() - start
    write_json(out / PNG_SCALES_FILE, {"encoding": PNG_ENCODING, "scales": scales})
    summary = _summary(
        input_path, weights, out, kind, predictor, full_size, done, stems, seconds, warnings
    )
    write_json(out / "inference.json", summary)
    return summary


def _checked_sizes(size: Any, batch_size: Any) -> tuple[int, int] | None:
    """``size`` as a ``(W, H)`` tuple of ints (None stays None) once it and ``batch_size`` are
    checked, ``size`` first.

    Raises:
        ConfigError: ``size`` is not two positive integers, or ``batch_size`` not a positive int.
    """
    if size is not None:
        try:
            size = tuple(int(v) for v in size)
            if len(size) != 2 or min(size) <= 0:
                raise ValueError
        except (TypeError, ValueError):
            raise ConfigError(
                f"size: expected (width, height) positive integers, got {size!r}"
            ) from None
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError(f"batch_size: expected a positive integer, got {batch_size!r}")
    return size


def _load_predictor(weights: str | os.PathLike, **options: Any) -> DepthPredictor:
    """The prepared :class:`DepthPredictor` of ``weights`` (``options``: its ``from_weights``
    keywords; an empty ``cache_dir`` means none).

    Raises:
        ConfigError: a size the network cannot take (a plain FrontendError); CheckpointError
            and the other FrontendError kinds pass through.
    """
    from frontend.errors import FrontendError

    options["cache_dir"] = options["cache_dir"] or None
    try:
        predictor = DepthPredictor.from_weights(weights, **options)
        predictor.prepare()
    except FrontendError as exc:
        if type(exc) is FrontendError:  # size problems; CheckpointError passes through
            raise ConfigError(str(exc)) from None
        raise
    return predictor


def _predict_all(
    frames: Iterator[tuple[str, np.ndarray]], predictor: DepthPredictor, out: Path,
    batch_size: int, full_size: bool, total: int | None, progress: Progress,
) -> tuple[int, list[str], dict[str, float], list[str]]:
    """Predict ``frames`` ``batch_size`` at a time and write each image's files into ``out``.

    Calls ``progress(0, total)`` first, then ``progress(done, total)`` after each batch.
    Returns ``(done, stems, scales, warnings)``: the images written, their stems in order, their
    PNG scales by stem, and the aspect-ratio warning (at most one) of :func:`run_inference`.
    """
    done, stems, batch = 0, [], []
    scales: dict[str, float] = {}
    warnings: list[str] = []
    if progress is not None:
        progress(0, total)
    for stem, img in frames:
        batch.append((stem, img))
        if len(batch) == batch_size:
            done += _write_batch(predictor, out, batch, full_size, stems, scales, warnings)
            if progress is not None:
                progress(done, total)
    if batch:
        done += _write_batch(predictor, out, batch, full_size, stems, scales, warnings)
        if progress is not None:
            progress(done, total)
    return done, stems, scales, warnings


def _write_batch(
    predictor: DepthPredictor, out: Path, batch: list[tuple[str, np.ndarray]], full_size: bool,
    stems: list[str], scales: dict[str, float], warnings: list[str],
) -> int:
    """Predict one batch, write its files, record its stems and scales, and empty it; returns
    the number of images it held.

    Until a warning is recorded, the batch's first image whose aspect ratio differs from the
    network input's by over 10 % appends one to ``warnings``.
    """
    if not warnings:
        for _, img in batch:
            warning = aspect_warning(img.shape[1::-1], predictor.size, "--size")
            if warning:
                warnings.append(warning)
                break
    depths = predictor.predict([img for _, img in batch], at_input_size=full_size)
    for (stem, _), depth in zip(batch, depths):
        scales[stem] = _write_outputs(out, stem, depth)
        stems.append(stem)
    count = len(batch)
    batch.clear()
    return count


def _summary(
    input_path: str | os.PathLike, weights: str | os.PathLike, out: Path, kind: str,
    predictor: DepthPredictor, full_size: bool, done: int, stems: list[str], seconds: float,
    warnings: list[str],
) -> dict:
    """The dict :func:`run_inference` returns and writes as ``inference.json``."""
    meta = predictor.meta
    return {
        "input": str(input_path),
        "input_kind": kind,
        "weights": str(weights),
        "out_dir": str(out),
        "frames": done,
        "stems": [stems[0], stems[-1]] if stems else [],
        "network_size": list(predictor.size),
        "output_size": "input" if full_size else "network",
        "bf16": predictor.bf16,
        "engine": predictor.engine,
        "precision": predictor.precision,
        "device": str(predictor.device),
        "depth_png": PNG_ENCODING,
        "depth_png_scales": str(out / PNG_SCALES_FILE),
        "model": {k: meta.get(k) for k in ("arch", "num_layers", "decoder", "format")},
        "seconds": round(seconds, 3),
        "frames_per_second": round(done / seconds, 3) if seconds > 0 else None,
        "warnings": warnings,
    }
