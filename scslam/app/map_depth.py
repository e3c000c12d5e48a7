"""The map's depth after a refused adaptation (``scslam run --adapt``).

The adaptation's judge refuses networks whose trajectory does not agree better with the held-back
frames' epipolar geometry; the run then tracks with the source weights. What it cannot see is the
depth (``docs/adaptation.md``): on the kitchen the refused networks' depth, fused with the source
run's own poses, nearly doubles the map's F-score. So the refused depth network is written beside
the adapted file (:func:`scslam.training.adapt_record.map_depth_path`), and this module decides,
without labels, whether the map uses it:

1. On the keyframes of the adaptation's held-back blocks (frames it did not train on), corners of
   each keyframe are tracked into the two keyframes before and after it (Lucas-Kanade,
   forward-backward checked) and triangulated with the run's own optimised poses (at least
   :data:`MIN_PARALLAX_DEG` of parallax, at most :data:`MAX_REPROJECTION_PX` of reprojection error).
2. Each depth's shape error on those points is the median relative error after one ratio (the
   depth's scale is not asked for); the candidate must be at least :data:`MARGIN` better than the
   run's own depth (median over at least :data:`MIN_PAIRS` keyframe pairs) to be used.
3. Then every keyframe's map depth is the candidate's, scaled to the keyframe's own points
   triangulated with the run's poses and its neighbouring keyframes (so that the map is in the
   trajectory's units; :class:`KeyframeScaledDepth`), or, where too few points are triangulated,
   by the median of the other keyframes' scales. The trajectory itself is the run without
   adaptation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from scslam.training.adapt_judge import JUDGE_MARGIN

#: Fewest held-back keyframe pairs with triangulated points for a verdict (else the run's depth).
MIN_PAIRS = 5
#: Fewest triangulated points in a pair for it to count.
MIN_POINTS = 20
#: The candidate's shape error must be this fraction below the run's depth's (the judge's margin).
MARGIN = JUDGE_MARGIN
#: Corners per keyframe, and the tracks' settings (pixels of the keyframe images as stored).
CORNERS = 400
LK_WINDOW = 11
LK_LEVELS = 3
FB_THRESHOLD_PX = 0.25
MIN_PARALLAX_DEG = 2.0
MAX_REPROJECTION_PX = 0.5
#: Keyframes before and after that each scored keyframe is paired with.
PAIR_STEPS = (1, 2)


@dataclass(frozen=True)
class MapDepthChoice:
    """What the map's depth is and why: ``source`` ``"run"`` or ``"adaptation"``, the held-back
    keyframe ``pairs`` scored, each depth's median shape error on them, the share of pairs where
    the candidate was better, and the scale the candidate's depth is multiplied by."""

    source: str
    pairs: int
    run_error: float
    candidate_error: float
    candidate_better: float
    scale: float
    why: str
    #: Where the candidate is used: how many keyframes were scaled to their own triangulated
    #: points and how many took the others' median (:class:`KeyframeScaledDepth`).
    keyframe_scales: dict | None = None

    def to_dict(self) -> dict:
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(float(x), 5)

        out = {"source": self.source, "pairs": self.pairs, "run_error": num(self.run_error),
               "candidate_error": num(self.candidate_error), "candidate_better": num(self.candidate_better),
               "scale": num(self.scale), "why": self.why}
        if self.keyframe_scales is not None:
            out["keyframe_scales"] = dict(self.keyframe_scales)
        return out


def triangulated_points(image_a: np.ndarray, image_b: np.ndarray, K: np.ndarray,
                        T_b_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners of ``image_a`` tracked into ``image_b`` (both ``(H, W, 3)`` uint8 RGB, intrinsics
    ``K``) and triangulated with ``T_b_a`` (``a``'s points into ``b``'s camera): ``(uv (N, 2)``
    pixels of ``a``, ``z (N,)`` their depth in ``a``, in ``T_b_a``'s units)."""
    a = cv2.cvtColor(image_a, cv2.COLOR_RGB2GRAY)
    b = cv2.cvtColor(image_b, cv2.COLOR_RGB2GRAY)
    none = (np.zeros((0, 2)), np.zeros(0))
    p0 = cv2.goodFeaturesToTrack(a, CORNERS, 0.001, 3, blockSize=3)
    if p0 is None:
        return none
    p0 = p0.astype(np.float32)
    lk = dict(winSize=(LK_WINDOW, LK_WINDOW), maxLevel=LK_LEVELS)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    ok = (st.ravel() == 1) & (st2.ravel() == 1)
    ok &= np.linalg.norm((back - p0).reshape(-1, 2), axis=1) < FB_THRESHOLD_PX
    if ok.sum() < MIN_POINTS:
        return none
    u0 = p0.reshape(-1, 2)[ok].astype(np.float64)
    u1 = p1.reshape(-1, 2)[ok].astype(np.float64)
    T = np.asarray(T_b_a, np.float64)
    K = np.asarray(K, np.float64)
    X = cv2.triangulatePoints(K @ np.c_[np.eye(3), np.zeros(3)], K @ T[:3], u0.T, u1.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (X[:3] / X[3]).T
        Y = X @ T[:3, :3].T + T[:3, 3]
        centre_b = -T[:3, :3].T @ T[:3, 3]  # b's centre in a's camera
        ray_a = X / np.linalg.norm(X, axis=1, keepdims=True)
        ray_b = (X - centre_b) / np.linalg.norm(X - centre_b, axis=1, keepdims=True)
        parallax = np.degrees(np.arccos(np.clip(np.sum(ray_a * ray_b, axis=1), -1.0, 1.0)))
        proj = Y @ K.T
        err = np.linalg.norm(proj[:, :2] / proj[:, 2:3] - u1, axis=1)
    keep = (X[:, 2] > 0) & (Y[:, 2] > 0) & (parallax > MIN_PARALLAX_DEG) & (err < MAX_REPROJECTION_PX)
    keep &= np.all(np.isfinite(X), axis=1)
    return u0[keep], X[keep, 2]


def _at_size(depth: np.ndarray, H: int, W: int) -> np.ndarray:
    """``depth`` as float32 at ``H x W`` (bilinear where it is another size)."""
    d = np.asarray(depth, np.float32)
    return d if d.shape == (H, W) else cv2.resize(d, (W, H), interpolation=cv2.INTER_LINEAR)


def _depth_at(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``depth (H, W)`` at the nearest pixels of ``uv (N, 2)`` (clipped into the image), float64."""
    H, W = depth.shape
    u = np.clip(np.round(uv[:, 0]).astype(np.int64), 0, W - 1)
    v = np.clip(np.round(uv[:, 1]).astype(np.int64), 0, H - 1)
    return depth[v, u].astype(np.float64)


def shape_error(depth: np.ndarray, uv: np.ndarray, z: np.ndarray) -> float:
    """Median relative error of ``depth (H, W)`` at the pixels ``uv (N, 2)`` against the depths
    ``z (N,)``, after the one ratio that matches their medians (the scale is not scored); NaN
    where nothing valid is left."""
    d = _depth_at(depth, uv)
    ok = np.isfinite(d) & (d > 0) & np.isfinite(z) & (z > 0)
    if not ok.any():
        return math.nan
    d, z = d[ok], z[ok]
    s = float(np.median(z / d))
    return float(np.median(np.abs(d * s - z) / z))


def _held_back(frame: int, blocks: Sequence[Sequence[int]]) -> bool:
    """Whether ``frame`` lies in one of the held-back ``blocks`` (``[start, end)`` frame ranges)."""
    return any(int(lo) <= frame < int(hi) for lo, hi in blocks)


def pair_errors(frames: Sequence[int], images: Sequence[np.ndarray], run_depths: Sequence[np.ndarray | None],
                candidate_depths: Sequence[np.ndarray | None], poses: Sequence[np.ndarray], K: np.ndarray,
                blocks: Sequence[Sequence[int]]) -> tuple[list[tuple[float, float]], list[float]]:
    """On consecutive keyframes given in order (their frame positions, images ``(H, W, 3)`` uint8
    with intrinsics ``K``, the run's and the candidate's depths at any resolution, None where not
    scored, and the run's ``T_world_cam`` poses): each keyframe of a held-back block against its
    points triangulated with the keyframes :data:`PAIR_STEPS` before and after it (the candidate
    never trained on the scored frame; the other one only gives the tracks). Returns the
    ``(run's, candidate's)`` shape error of every pair, and each scored keyframe's ratio of the
    run's depth median over the candidate's."""
    H, W = images[0].shape[:2] if len(images) else (0, 0)
    errors, ratios = [], []
    n = len(frames)
    for i in range(n):
        if not _held_back(int(frames[i]), blocks) or run_depths[i] is None or candidate_depths[i] is None:
            continue
        own, cand = _at_size(run_depths[i], H, W), _at_size(candidate_depths[i], H, W)
        if np.any(own > 0) and np.any(cand > 0):
            ratios.append(float(np.median(own[own > 0]) / np.median(cand[cand > 0])))
        for j in sorted({i + s for step in PAIR_STEPS for s in (-step, step)}):
            if not 0 <= j < n:
                continue
            uv, z = triangulated_points(images[i], images[j], K, np.linalg.inv(poses[j]) @ poses[i])
            if len(z) < MIN_POINTS:
                continue
            e_run, e_cand = shape_error(own, uv, z), shape_error(cand, uv, z)
            if math.isfinite(e_run) and math.isfinite(e_cand):
                errors.append((e_run, e_cand))
    return errors, ratios


def verdict(errors: Sequence[tuple[float, float]], ratios: Sequence[float]) -> MapDepthChoice:
    """The choice from :func:`pair_errors`' figures (the module docstring's rule)."""
    scale = float(np.median(ratios)) if len(ratios) else math.nan
    if len(errors) < MIN_PAIRS:
        return MapDepthChoice("run", len(errors), math.nan, math.nan, math.nan, scale,
                              f"the run's own ({len(errors)} held-back keyframe pairs with triangulated points; "
                              f"{MIN_PAIRS} needed to judge the refused adaptation's depth)")
    e = np.asarray(errors, np.float64)
    run_error, cand_error = float(np.median(e[:, 0])), float(np.median(e[:, 1]))
    better = float(np.mean(e[:, 1] < e[:, 0]))
    used = cand_error < run_error * (1.0 - MARGIN) and math.isfinite(scale) and scale > 0
    figures = (f"shape error against points triangulated with the run's poses on {len(errors)} held-back keyframe "
               f"pairs: {run_error:.3f} with the run's depth, {cand_error:.3f} with the refused adaptation's")
    if used:
        return MapDepthChoice("adaptation", len(errors), run_error, cand_error, better, scale,
                              "the refused adaptation's depth network (each keyframe scaled to its points "
                              f"triangulated with the run's poses); {figures}")
    return MapDepthChoice("run", len(errors), run_error, cand_error, better, scale, f"the run's own; {figures}")


def choose(frames: Sequence[int], images: Sequence[np.ndarray], run_depths: Sequence[np.ndarray | None],
           candidate_depths: Sequence[np.ndarray | None], poses: Sequence[np.ndarray], K: np.ndarray,
           blocks: Sequence[Sequence[int]]) -> MapDepthChoice:
    """:func:`verdict` of :func:`pair_errors` on consecutive keyframes (the same arguments)."""
    return verdict(*pair_errors(frames, images, run_depths, candidate_depths, poses, K, blocks))


def map_depth(frames: Sequence[int], load: Callable[[int], tuple[np.ndarray, np.ndarray]], ids: Sequence[int],
              poses: Sequence[np.ndarray], K: np.ndarray, candidate: Path, blocks: Sequence[Sequence[int]],
              ) -> tuple[MapDepthChoice, Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None]:
    """Judge the depth network in ``candidate`` (a weights file) against the run's keyframes
    (``ids``, their ``frames`` and optimised ``poses``; ``load(id) -> (image, depth)``) and return
    the choice with, where the candidate is used, ``depth_for(id, image, depth) -> map depth``.
    Only the held-back keyframes are read and predicted for the verdict (their median ratio is the
    scale); the map's keyframes are predicted one at a time as they are fused."""
    from frontend.inference import DepthPredictor

    predictor = DepthPredictor.from_weights(candidate)

    def predict(image: np.ndarray) -> np.ndarray:
        return np.asarray(predictor.predict(image[None]), np.float32)[0]

    held = {k for k, f in enumerate(frames) if _held_back(int(f), blocks)}
    reach = max(PAIR_STEPS)
    wanted = sorted({j for k in held for j in range(k - reach, k + reach + 1) if 0 <= j < len(frames)})
    if not held:
        return choose([], [], [], [], [], K, blocks), None
    images, run_depths, cand = [], [], []
    for k in wanted:  # runs of consecutive keyframes around each held-back one
        image, depth = load(ids[k])
        images.append(image)
        run_depths.append(np.asarray(depth, np.float32) if k in held else None)
        cand.append(predict(image) if k in held else None)
    choice = _choose_in_runs(wanted, [frames[k] for k in wanted], images, run_depths, cand,
                             [poses[k] for k in wanted], K, blocks)
    if choice.source != "adaptation":
        return choice, None
    depth_for = KeyframeScaledDepth(predict, load, ids, poses, K, choice.scale)
    return dataclasses.replace(choice, keyframe_scales=dict(depth_for.counts)), depth_for


def for_run(adaptation: dict | None, result: Any) -> Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None:
    """A run's ``depth_for`` of the map (:meth:`scslam.slam.api.SlamResult.write_map`) after a
    refused adaptation that left its depth network (``adaptation``: ``run.adaptation`` of
    ``metrics.json``), with the choice recorded in it as ``map_depth_choice``; None, and nothing
    recorded, where there is no such network."""
    adaptation = adaptation if adaptation is not None else {}
    candidate = adaptation.get("map_depth")
    if not candidate or not adaptation.get("source_kept"):
        return None
    blocks = (adaptation.get("judge") or {}).get("blocks") or []
    kfs = result.keyframes
    K, _ = result.map_intrinsics
    choice, depth_for = map_depth([kf.frame for kf in kfs], result.keyframe_data, [kf.id for kf in kfs],
                                  [result.keyframe_poses[kf.id] for kf in kfs], K, Path(candidate), blocks)
    adaptation["map_depth_choice"] = choice.to_dict()
    return depth_for


class KeyframeScaledDepth:
    """``depth_for(id, image, depth)`` of the map: the candidate's depth of the keyframe, scaled to
    its points triangulated with the run's poses and the keyframes before and after it (the
    median ratio: the trajectory's own units). Keyframes with fewer than :data:`MIN_POINTS` such
    points take the median of the others' scales (``fallback`` where none has enough). The scales
    are measured in one pass over the keyframes when built (only the scales are kept);
    :attr:`counts` says how many keyframes took which."""

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray], load: Callable[[int], tuple[np.ndarray, np.ndarray]],
                 ids: Sequence[int], poses: Sequence[np.ndarray], K: np.ndarray, fallback: float) -> None:
        self.predict = predict
        ids, poses = list(ids), list(poses)
        images: dict[int, np.ndarray] = {}  # the keyframe and its two neighbours, each read once
        measured = {}
        for k, kf_id in enumerate(ids):
            for j in range(k - 1, k + 2):
                if 0 <= j < len(ids) and j not in images:
                    images[j] = load(ids[j])[0]
            images.pop(k - 2, None)
            measured[kf_id] = self._measure(k, images, poses, K)
        known = [v for v in measured.values() if v is not None]
        self.fallback = float(np.median(known)) if known else float(fallback)
        self.scales = {kf_id: self.fallback if v is None else v for kf_id, v in measured.items()}
        self.counts = {"triangulated": len(known), "fallback": len(measured) - len(known)}

    def _measure(self, k: int, images: dict[int, np.ndarray], poses: list[np.ndarray], K: np.ndarray) -> float | None:
        """Keyframe ``k``'s scale from its points triangulated with ``images[k - 1]`` and
        ``images[k + 1]``, or None where fewer than :data:`MIN_POINTS` are."""
        image = images[k]
        H, W = image.shape[:2]
        d = _at_size(self.predict(image), H, W)
        ratios = []
        for j in (k - 1, k + 1):
            if j in images:
                uv, z = triangulated_points(image, images[j], K, np.linalg.inv(poses[j]) @ poses[k])
                ratios.append(z / _depth_at(d, uv))
        r = np.concatenate(ratios) if ratios else np.zeros(0)
        r = r[np.isfinite(r) & (r > 0)]
        return float(np.median(r)) if len(r) >= MIN_POINTS else None

    def __call__(self, kf_id: int, image: np.ndarray, depth: np.ndarray) -> np.ndarray:
        return self.predict(image) * np.float32(self.scales[kf_id])


def _choose_in_runs(positions: Sequence[int], frames: Sequence[int], images: Sequence[np.ndarray],
                    run_depths: Sequence[np.ndarray | None], cand: Sequence[np.ndarray | None],
                    poses: Sequence[np.ndarray], K: np.ndarray, blocks: Sequence[Sequence[int]]) -> MapDepthChoice:
    """:func:`choose` over keyframes that are runs of consecutive ones of the whole list (at
    ``positions`` in it): a keyframe is paired only inside its run, never across a gap."""
    errors: list[tuple[float, float]] = []
    ratios: list[float] = []
    start = 0
    for k in range(1, len(positions) + 1):
        if k == len(positions) or positions[k] != positions[k - 1] + 1:
            r = range(start, k)
            e, q = pair_errors([frames[i] for i in r], [images[i] for i in r], [run_depths[i] for i in r],
                               [cand[i] for i in r], [poses[i] for i in r], K, blocks)
            errors += e
            ratios += q
            start = k
    return verdict(errors, ratios)
