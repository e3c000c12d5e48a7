"""The config's sections as the front end's and back end's settings: each section is a subclass of
the library's dataclass, so it is handed over as it is, after its range checks (the dataclasses'
own, see :func:`scslam.config.checked_section`). ``scslam run``'s options onto the config are
the application's (:mod:`scslam.app.settings`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from backend.loop_closure import LoopClosureConfig
from backend.mapping import TSDFConfig
from backend.pose_graph import PoseGraphConfig
from frontend.align import AlignConfig, DirectAligner
from frontend.epipolar import EpipolarConfig, EpipolarRefiner, HybridRefiner
from frontend.tracker import TrackerConfig
from scslam.config import Config, checked_section


def tracker_config(cfg: Config) -> TrackerConfig:
    """``cfg.tracker`` (a :class:`TrackerConfig`), range-checked."""
    return checked_section(cfg, "tracker")


def refine_config(cfg: Config) -> AlignConfig | EpipolarConfig | tuple[AlignConfig, EpipolarConfig] | None:
    """The tracker's pose refinement settings (``tracker.refine``): ``tracker.direct`` (an
    :class:`AlignConfig`) for "direct", ``tracker.epipolar`` (an :class:`EpipolarConfig`) for
    "epipolar", both for "hybrid", None for "none"."""
    t = checked_section(cfg, "tracker")
    return {"none": None, "direct": t.direct, "epipolar": t.epipolar, "hybrid": (t.direct, t.epipolar)}[t.refine]


def make_refiner(K: np.ndarray, refine: AlignConfig | EpipolarConfig | tuple[AlignConfig, EpipolarConfig] | None,
                 ) -> DirectAligner | EpipolarRefiner | HybridRefiner | None:
    """The refiner that ``refine_config`` describes, for images with intrinsics ``K``."""
    if refine is None:
        return None
    if isinstance(refine, tuple):
        return HybridRefiner(K, *refine)
    if isinstance(refine, EpipolarConfig):
        return EpipolarRefiner(K, refine)
    return DirectAligner(K, refine)


def uses_full_size(refine: AlignConfig | EpipolarConfig | tuple[AlignConfig, EpipolarConfig] | None) -> bool:
    """Whether the refinement ``refine_config`` describes works on the input's own frames."""
    epipolar = refine[1] if isinstance(refine, tuple) else refine
    return isinstance(epipolar, EpipolarConfig) and epipolar.full_size


def pose_graph_config(cfg: Config) -> PoseGraphConfig:
    """``cfg.pose_graph`` (a :class:`PoseGraphConfig`), range-checked."""
    return checked_section(cfg, "pose_graph")


def loop_closure_config(cfg: Config) -> LoopClosureConfig:
    """``cfg.loops`` (a :class:`LoopClosureConfig`), range-checked, with RANSAC seeded by ``runtime.seed``."""
    return dataclasses.replace(checked_section(cfg, "loops"), seed=cfg.runtime.seed)


def tsdf_config(cfg: Config) -> TSDFConfig:
    """``cfg.tsdf`` (a :class:`TSDFConfig`), range-checked."""
    return checked_section(cfg, "tsdf")


def network_precision(cfg: Config) -> tuple[bool | None, bool | None]:
    """``(pose_bf16, depth_bf16)`` of ``runtime.precision``, the one precision setting: None for
    ``auto`` (:mod:`frontend.inference`'s per-network defaults: fp32 PoseNet, bf16 DispResNet
    where the CPU runs bf16 natively), True for ``bf16``, False for ``fp32`` and ``int8`` (which
    the predictors take from ``runtime.precision`` itself)."""
    bf16 = {"auto": None, "fp32": False, "bf16": True, "int8": False}[cfg.runtime.precision]
    return bf16, bf16
