"""Depth metrics of Eigen et al.: abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3.

Per image, on the pixels whose ground truth lies inside ``(min_depth, max_depth)`` (and, with
``garg_crop``, inside the crop of Garg et al. used on KITTI): the prediction is optionally scaled by
``median(gt) / median(pred)`` over those pixels (monocular predictions have no metric scale), clamped
to ``[min_depth, max_depth]``, and compared. Figures are means over images; with median scaling the
median of the per-image ratios is reported too. This follows the Eigen-split evaluation of
SC-SfMLearner (``eval_depth.py``): a prediction of another size is resized to the ground truth
bilinearly in inverse depth first.

Ground-truth PNGs are read with a data-set preset (:data:`DEPTH_PRESETS`): KITTI stores metres x 256
(cap 80 m, Garg crop), 7-Scenes millimetres (cap 10 m, 65535 = no measurement, no crop). The 7-Scenes
preset pairs 7-Scenes names (``frame-NNNNNN.color.npy``, what ``scslam infer`` writes for a 7-Scenes
folder, with ``frame-NNNNNN.depth.png``). When the PNG scale is the preset's, ground truth that
plainly follows the other convention is refused (:func:`convention_problem`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scslam.errors import EvaluationError
from scslam.io import write_json

DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
#: Depth caps in metres: KITTI (Eigen split) and indoor scenes (NYU, 7-Scenes).
KITTI_DEPTH_RANGE = (1e-3, 80.0)
INDOOR_DEPTH_RANGE = (0.1, 10.0)


@dataclass(frozen=True)
class DepthPreset:
    """How a data set stores ground-truth depth PNGs and how it is usually scored.

    Attributes:
        scale: PNG value per metre (depth in metres = value / scale).
        min_depth, max_depth: the depth caps in metres.
        invalid: PNG values that mean "no measurement" besides 0.
        garg_crop: whether Garg et al.'s crop applies (KITTI's image layout only).
        gt_suffix: inner suffix of the data set's ground-truth names (7-Scenes:
            ``frame-NNNNNN.depth.png``): when a folder holds such files only they are ground truth,
            and the suffix is dropped to pair them.
        pred_suffix: inner suffix dropped from prediction names to pair them (``scslam infer``
            of a 7-Scenes folder writes ``frame-NNNNNN.color.npy``).
    """

    name: str
    scale: float
    min_depth: float
    max_depth: float
    invalid: tuple[int, ...] = ()
    garg_crop: bool = False
    gt_suffix: str = ""
    pred_suffix: str = ""


#: Ground-truth depth PNG conventions, by ``eval.depth_preset``.
DEPTH_PRESETS = {
    "kitti": DepthPreset("kitti", 256.0, *KITTI_DEPTH_RANGE, garg_crop=True),
    "7scenes": DepthPreset("7scenes", 1000.0, *INDOOR_DEPTH_RANGE, invalid=(65535,), gt_suffix=".depth",
                           pred_suffix=".color"),
}

#: Share of pixels with a measurement above which a ground-truth map is a depth camera's (7-Scenes'
#: Kinect: 80-90 %; HoloLens: 55-80 %) and below which it is LiDAR's (KITTI: 5-30 %).
DENSE_FRACTION = 0.5
#: 7-Scenes' names of ground-truth depth files.
_SEVENSCENES_DEPTH = re.compile(r"^frame-\d+\.depth\.png$")


def depth_preset(name: str) -> DepthPreset:
    """The preset called ``name`` (``kitti`` or ``7scenes``)."""
    try:
        return DEPTH_PRESETS[name]
    except KeyError:
        raise EvaluationError(f"depth preset {name!r}: expected one of {', '.join(DEPTH_PRESETS)}") from None


#: Garg et al.'s crop as fractions of height (top, bottom) and width (left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)


@dataclass(frozen=True)
class DepthErrors:
    """Eigen metrics; errors in metres where they have units, a1..a3 as fractions."""

    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    a1: float
    a2: float
    a3: float

    def to_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in DEPTH_METRICS}


@dataclass(frozen=True)
class ImageDepthErrors:
    """Errors of one image, the median-scaling ratio used (1 without) and the pixels scored."""

    errors: DepthErrors
    ratio: float
    num_pixels: int
    name: str = ""


@dataclass(frozen=True)
class DepthReport:
    """Depth errors averaged over images, with the settings that produced them."""

    metrics: DepthErrors
    num_images: int
    median_scaling: bool
    ratio_median: float  #: median of per-image ratios (1 without median scaling)
    ratio_std: float  #: std of ratios / their median, a measure of scale consistency
    min_depth: float
    max_depth: float
    garg_crop: bool
    per_image: tuple[ImageDepthErrors, ...] = field(default=(), repr=False)
    preset: str | None = None  #: the data-set preset of the ground-truth PNGs (None: arrays in metres)
    png_scale: float | None = None  #: ground-truth PNG value per metre used (None: no PNG read)

    def to_dict(self) -> dict:
        return {
            "metrics": self.metrics.to_dict(),
            "num_images": self.num_images,
            "median_scaling": self.median_scaling,
            "ratio_median": self.ratio_median,
            "ratio_std": self.ratio_std,
            "min_depth_m": self.min_depth,
            "max_depth_m": self.max_depth,
            "garg_crop": self.garg_crop,
            "depth_preset": self.preset,
            "gt_png_value_per_m": self.png_scale,
            "per_image": [
                {"name": p.name, "ratio": p.ratio, "num_pixels": p.num_pixels, **p.errors.to_dict()}
                for p in self.per_image
            ],
        }


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Garg et al.'s KITTI evaluation crop: ``(H, W)`` bool, True inside."""
    top, bottom, left, right = (
        int(GARG_CROP[0] * height),
        int(GARG_CROP[1] * height),
        int(GARG_CROP[2] * width),
        int(GARG_CROP[3] * width),
    )
    mask = np.zeros((height, width), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def depth_errors_from_pixels(gt: np.ndarray, pred: np.ndarray) -> DepthErrors:
    """Eigen metrics of matching positive depths ``gt (M,)`` and ``pred (M,)``, no masking."""
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return DepthErrors(
        abs_rel=float(np.mean(np.abs(diff) / gt)),
        sq_rel=float(np.mean(diff**2 / gt)),
        rmse=float(np.sqrt(np.mean(diff**2))),
        rmse_log=float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        a1=float(np.mean(thresh < 1.25)),
        a2=float(np.mean(thresh < 1.25**2)),
        a3=float(np.mean(thresh < 1.25**3)),
    )


def _resize_inverse_depth(pred: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    inv = 1.0 / (pred.astype(np.float32) + 1e-6)
    inv = cv2.resize(inv, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return 1.0 / (inv.astype(np.float64) + 1e-6)


def compute_depth_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    *,
    min_depth: float = KITTI_DEPTH_RANGE[0],
    max_depth: float = KITTI_DEPTH_RANGE[1],
    garg_crop: bool = False,
    median_scaling: bool = True,
    name: str = "",
) -> ImageDepthErrors:
    """Errors of one predicted depth map against its ground truth.

    Args:
        gt: ``(H, W)`` ground-truth depth in metres; values outside ``(min_depth, max_depth)``
            (0 for no measurement) are ignored.
        pred: ``(h, w)`` predicted depth (any unit with median scaling); resized in inverse depth
            to ``(H, W)`` when its size differs.
        garg_crop: score only Garg et al.'s crop (KITTI).
        median_scaling: scale ``pred`` by ``median(gt) / median(pred)`` over the scored pixels.
        name: label used in error messages and in the per-image results.
    """
    label = f"{name}: " if name else ""
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.ndim != 2 or pred.ndim != 2:
        raise EvaluationError(f"{label}depth maps must be 2-D, got gt {gt.shape} and prediction {pred.shape}")
    if not 0 <= min_depth < max_depth:
        raise EvaluationError(f"depth range ({min_depth}, {max_depth}): expected 0 <= min < max")
    if not np.all(np.isfinite(pred)):
        raise EvaluationError(f"{label}predicted depth holds NaN or Inf")
    if pred.shape != gt.shape:
        pred = _resize_inverse_depth(pred, gt.shape)
    mask = np.isfinite(gt) & (gt > min_depth) & (gt < max_depth)
    if garg_crop:
        mask &= garg_crop_mask(*gt.shape)
    num = int(mask.sum())
    if num == 0:
        raise EvaluationError(f"{label}no ground-truth pixel inside ({min_depth}, {max_depth}) m")
    g, p = gt[mask], pred[mask]
    ratio = 1.0
    if median_scaling:
        med = float(np.median(p))
        if not med > 0:
            raise EvaluationError(f"{label}median predicted depth is {med}, expected a positive value")
        ratio = float(np.median(g)) / med
        p = p * ratio
    p = np.clip(p, min_depth, max_depth)
    return ImageDepthErrors(depth_errors_from_pixels(g, p), ratio, num, name)


def evaluate_depth(
    gts: Sequence[np.ndarray],
    preds: Sequence[np.ndarray],
    *,
    names: Sequence[str] | None = None,
    min_depth: float = KITTI_DEPTH_RANGE[0],
    max_depth: float = KITTI_DEPTH_RANGE[1],
    garg_crop: bool = False,
    median_scaling: bool = True,
) -> DepthReport:
    """Mean Eigen metrics over images (see :func:`compute_depth_errors` for the arguments).

    Args:
        gts: ``(H, W)`` ground-truth depth maps in metres.
        preds: predicted depth maps, one per ground truth.
    """
    if len(gts) != len(preds):
        raise EvaluationError(f"{len(gts)} ground-truth depth maps but {len(preds)} predictions")
    if len(gts) == 0:
        raise EvaluationError("no depth maps to evaluate")
    names = list(names) if names is not None else [str(i) for i in range(len(gts))]
    per_image = tuple(
        compute_depth_errors(
            g, p, min_depth=min_depth, max_depth=max_depth, garg_crop=garg_crop,
            median_scaling=median_scaling, name=n,
        )
        for g, p, n in zip(gts, preds, names)
    )
    table = np.array([[getattr(r.errors, k) for k in DEPTH_METRICS] for r in per_image])
    ratios = np.array([r.ratio for r in per_image])
    med = float(np.median(ratios))
    return DepthReport(
        metrics=DepthErrors(*(float(v) for v in table.mean(axis=0))),
        num_images=len(per_image),
        median_scaling=median_scaling,
        ratio_median=med,
        ratio_std=float(np.std(ratios / med)),
        min_depth=float(min_depth),
        max_depth=float(max_depth),
        garg_crop=garg_crop,
        per_image=per_image,
    )


def _load_npy(path: Path, what: str) -> np.ndarray:
    """The squeezed array of a ``.npy`` depth file (``what`` names it in the error)."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise EvaluationError(f"{path}: cannot read {what} ({exc})") from None
    return np.squeeze(np.asarray(arr))


def _load_pred(path: Path) -> np.ndarray:
    arr = _load_npy(path, "predicted depth")
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.floating):
        raise EvaluationError(f"{path}: expected a float (H, W) depth array, got {arr.dtype} {arr.shape}")
    return arr


def _load_gt_npy(path: Path) -> np.ndarray:
    arr = _load_npy(path, "ground-truth depth")
    if arr.ndim != 2 or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise EvaluationError(f"{path}: expected an (H, W) depth array in metres, got {arr.dtype} {arr.shape}")
    return arr.astype(np.float64)


def _read_gt_png(path: Path) -> np.ndarray:
    """A ground-truth depth PNG as stored: ``(H, W)`` uint16."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise EvaluationError(f"{path}: cannot read ground-truth depth PNG")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise EvaluationError(f"{path}: expected a 16-bit single-channel depth PNG, got {img.dtype} {img.shape}")
    return img


def _png_depth(img: np.ndarray, png_scale: float, invalid: Sequence[int] = ()) -> np.ndarray:
    depth = img.astype(np.float64) / png_scale
    if invalid:
        depth[np.isin(img, np.asarray(invalid, dtype=img.dtype))] = 0.0
    return depth


def convention_problem(preset: DepthPreset, pngs: dict[Path, np.ndarray]) -> str | None:
    """Why the ground-truth PNGs ``pngs`` (path -> the stored ``(H, W)`` uint16) plainly follow
    another convention than ``preset``'s, as a message naming a file; None when nothing says so.

    The KITTI preset (sparse LiDAR at metres x 256 in a wide frame) refuses 7-Scenes names, the
    value 65535 (a depth camera's "no measurement"; 256 m at metres x 256), and maps denser than
    :data:`DENSE_FRACTION` in a frame narrower than 2:1 (a depth camera's millimetres); the
    7-Scenes preset refuses maps sparser than 30 % in a frame wider than 5:2 (KITTI's LiDAR).
    """
    if not pngs:
        return None
    fix = {"kitti": "the 7scenes preset (--preset 7scenes, preset='7scenes')",
           "7scenes": "the kitti preset (--preset kitti, preset='kitti')"}.get(preset.name, "another preset")
    fix += " or an explicit PNG value per metre (--depth-scale, gt_png_scale)"
    first = next(iter(pngs))
    h, w = pngs[first].shape
    dense = float(np.median([np.mean((img > 0) & (img < 65535)) for img in pngs.values()]))
    if preset.name == "kitti":
        named = [p for p in pngs if _SEVENSCENES_DEPTH.match(p.name)]
        if named:
            return f"{named[0]}: a 7-Scenes depth map (millimetres), not KITTI's metres x 256; use {fix}"
        marked = [p for p, img in pngs.items() if np.any(img == 65535)]
        if marked:
            return (f"{marked[0]}: holds 65535, a depth camera's 'no measurement' (256 m at KITTI's metres x 256); "
                    f"use {fix}")
        if dense >= DENSE_FRACTION and w < 2 * h:
            return (f"{first}: {w}x{h} depth measured at {dense:.0%} of the pixels, as a depth camera writes "
                    f"millimetres (KITTI's PNGs are sparse LiDAR in a wide frame, metres x 256); use {fix}")
    elif preset.name == "7scenes" and dense < 0.3 and 2 * w > 5 * h:
        return (f"{first}: {w}x{h} depth measured at {dense:.0%} of the pixels, as KITTI's LiDAR PNGs "
                f"(metres x 256), not a depth camera's millimetres; use {fix}")
    return None


def _pair_key(stem: str, suffix: str) -> str:
    return stem[: -len(suffix)] if suffix and stem.endswith(suffix) and len(stem) > len(suffix) else stem


def evaluate_depth_folders(
    pred_dir: str | os.PathLike,
    gt_dir: str | os.PathLike,
    *,
    preset: str = "kitti",
    min_depth: float | None = None,
    max_depth: float | None = None,
    garg_crop: bool | None = None,
    median_scaling: bool = True,
    gt_png_scale: float | None = None,
) -> DepthReport:
    """Evaluate every predicted ``<stem>.npy`` in ``pred_dir`` against ``<stem>.npy`` or
    ``<stem>.png`` in ``gt_dir``.

    Predictions are float depth arrays (``(H, W)``, singleton axes allowed); ground truth is
    metres in ``.npy`` or a 16-bit PNG holding metres * ``gt_png_scale`` (0 = no measurement, as
    are the preset's invalid values). ``preset`` (:data:`DEPTH_PRESETS`: ``kitti`` or ``7scenes``)
    gives every setting left at None (or a scale of 0): the PNG scale, the caps and the Garg crop,
    which only the KITTI preset applies, and how names pair: the 7-Scenes preset pairs
    ``frame-NNNNNN.color.npy`` (or ``frame-NNNNNN.npy``) with ``frame-NNNNNN.depth.png``, and in
    a folder holding ``*.depth.*`` files reads only those as ground truth. Every stem must be on
    both sides: a file without its partner raises an :class:`EvaluationError` naming it. With
    the preset's PNG scale, PNGs that plainly follow another convention are refused
    (:func:`convention_problem`); an explicit ``gt_png_scale`` is taken as given.
    """
    pre = depth_preset(preset)
    explicit_scale = not (gt_png_scale is None or gt_png_scale == 0)
    gt_png_scale = gt_png_scale if explicit_scale else pre.scale
    min_depth = pre.min_depth if min_depth is None else min_depth
    max_depth = pre.max_depth if max_depth is None else max_depth
    garg_crop = pre.garg_crop if garg_crop is None else garg_crop
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    for what, d in (("prediction", pred_dir), ("ground-truth", gt_dir)):
        if not d.is_dir():
            raise EvaluationError(f"{d}: {what} folder not found")
    if not gt_png_scale > 0:
        raise EvaluationError(f"ground-truth PNG scale {gt_png_scale}: expected a positive number")
    preds, gts = _depth_files(pred_dir, gt_dir, pre)
    pngs = {p: _read_gt_png(p) for p in gts.values() if p.suffix == ".png"}
    problem = None if explicit_scale else convention_problem(pre, pngs)
    if problem:
        raise EvaluationError(problem)
    for key, p in preds.items():
        if key not in gts:
            g = f"{key}{pre.gt_suffix}"
            raise EvaluationError(f"{p}: no ground truth {g}.npy or {g}.png in {gt_dir}")
    for key, p in gts.items():
        if key not in preds:
            also = f" or {key}{pre.pred_suffix}.npy" if pre.pred_suffix else ""
            raise EvaluationError(f"{p}: no prediction {key}.npy{also} in {pred_dir}")
    stems = sorted(preds)

    def gt_depth(path: Path) -> np.ndarray:
        return _png_depth(pngs[path], gt_png_scale, pre.invalid) if path in pngs else _load_gt_npy(path)

    report = evaluate_depth(
        [gt_depth(gts[s]) for s in stems],
        [_load_pred(preds[s]) for s in stems],
        names=stems,
        min_depth=min_depth,
        max_depth=max_depth,
        garg_crop=garg_crop,
        median_scaling=median_scaling,
    )
    any_png = any(gts[s].suffix == ".png" for s in stems)
    return replace(report, preset=pre.name, png_scale=float(gt_png_scale) if any_png else None)


def _depth_files(pred_dir: Path, gt_dir: Path, pre: DepthPreset) -> tuple[dict[str, Path], dict[str, Path]]:
    """``(predictions, ground truths)`` by pairing key (the preset's suffixes dropped; only the
    ``*<gt_suffix>.*`` files where a folder has them); EvaluationError for two files of one key on
    either side, or no prediction at all."""
    preds: dict[str, Path] = {}
    for p in sorted(pred_dir.glob("*.npy")):
        key = _pair_key(p.stem, pre.pred_suffix)
        if key in preds:
            raise EvaluationError(f"{p}: a second prediction for {key!r} (beside {preds[key].name})")
        preds[key] = p
    candidates = [p for p in sorted(gt_dir.iterdir()) if p.suffix in (".npy", ".png") and p.is_file()]
    if pre.gt_suffix and any(p.stem.endswith(pre.gt_suffix) for p in candidates):
        candidates = [p for p in candidates if p.stem.endswith(pre.gt_suffix)]  # beside colour frames
    gts: dict[str, Path] = {}
    for p in candidates:
        key = _pair_key(p.stem, pre.gt_suffix)
        if key in gts:
            raise EvaluationError(f"{p}: ground truth for {key!r} exists both as .npy and .png")
        gts[key] = p
    if not preds:
        raise EvaluationError(f"{pred_dir}: no predicted depth (.npy) files")
    return preds, gts


def format_depth_table(report: DepthReport) -> str:
    """The mean metrics as a two-line table, with the settings and the scaling ratio."""
    head = " | ".join(f"{k:>8}" for k in DEPTH_METRICS)
    row = " | ".join(f"{getattr(report.metrics, k):8.4f}" for k in DEPTH_METRICS)
    scaling = (
        f"median scaling, ratio median {report.ratio_median:.4f} (std of ratio/median {report.ratio_std:.4f})"
        if report.median_scaling
        else "no scaling"
    )
    crop = ", Garg crop" if report.garg_crop else ""
    units = ""
    if report.preset is not None:
        units = f", preset {report.preset}"
        if report.png_scale is not None:
            units += f", ground-truth PNG = metres x {report.png_scale:g}"
    return (
        f"{head}\n{row}\n"
        f"{report.num_images} images, depth {report.min_depth:g}..{report.max_depth:g} m{crop}, {scaling}{units}"
    )


def write_depth_report(out_dir: str | os.PathLike, report: DepthReport, name: str = "depth_metrics.json") -> Path:
    """Atomically write ``report`` as JSON to ``out_dir / name`` (the folder must exist)."""
    return write_json(Path(out_dir) / name, report.to_dict())


__all__ = [
    "DEPTH_METRICS",
    "DEPTH_PRESETS",
    "GARG_CROP",
    "INDOOR_DEPTH_RANGE",
    "KITTI_DEPTH_RANGE",
    "DepthErrors",
    "DepthPreset",
    "DepthReport",
    "ImageDepthErrors",
    "compute_depth_errors",
    "convention_problem",
    "depth_preset",
    "depth_errors_from_pixels",
    "evaluate_depth",
    "evaluate_depth_folders",
    "format_depth_table",
    "garg_crop_mask",
    "write_depth_report",
]
