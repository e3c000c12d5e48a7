"""``scslam run``'s options onto the config (``--input``, ``--sequence``, ``--kitti-root``, the
``KITTI_ODOMETRY_ROOT`` variable), and the settings of a run's map scoring: the application's
side of the config. The library's side (the config's sections as the front end's and back end's
dataclasses) is :mod:`scslam.slam.settings`."""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from pathlib import Path

from scslam.config import Config, checked_section
from scslam.datasets.sevenscenes import is_sevenscenes_folder
from scslam.errors import ConfigError

#: Environment variable naming the KITTI odometry root when neither ``--kitti-root`` nor
#: ``data.root`` gives one.
KITTI_ROOT_ENV = "KITTI_ODOMETRY_ROOT"


def resolve_run_config(
    cfg: Config,
    *,
    sequence: str | None = None,
    kitti_root: str | os.PathLike | None = None,
    input_path: str | os.PathLike | None = None,
    intrinsics: str | os.PathLike | None = None,
    weights: str | os.PathLike | None = None,
    size: str | None = None,
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Apply the options of ``scslam run`` to a copy of ``cfg``.

    ``--input VIDEO|DIR --intrinsics FILE`` selects ``data.kind`` ``video`` or ``folder``;
    otherwise ``--sequence`` selects a KITTI odometry sequence whose root comes from
    ``kitti_root``, else ``data.root``, else the ``KITTI_ODOMETRY_ROOT`` variable.

    Args:
        cfg: the loaded config (not modified).
        sequence: KITTI odometry sequence id (``"09"``).
        kitti_root: folder holding ``sequences/`` (and ``poses/``).
        input_path: a video file or a folder of images (the user's own footage).
        intrinsics: intrinsics YAML for ``input_path`` (else ``data.intrinsics``).
        weights: weights file (else ``run.weights``).
        size: ``"WxH"`` (``--size``), the one size of a run: the frames are read at it
            (``data.width``, ``data.height``) and the networks run at it (``run.network_size``).
        environ: environment to read ``KITTI_ODOMETRY_ROOT`` from (default ``os.environ``).

    Returns:
        The resolved copy.

    Raises:
        ConfigError: both ``input_path`` and ``sequence``/``kitti_root``, ``input_path``
            without intrinsics, a KITTI sequence without any root, or a bad ``size``.
    """
    cfg = copy.deepcopy(cfg)
    env = os.environ if environ is None else environ
    if weights is not None and str(weights):
        cfg.run.weights = str(weights)
    if size is not None:
        w, h = parse_run_size(size, networks=cfg.run.front_end == "network")
        cfg.data.width, cfg.data.height, cfg.run.network_size = w, h, [w, h]
    if input_path is not None and str(input_path):
        if sequence or kitti_root:
            raise ConfigError("--input: give either --input (own footage) or --sequence/--kitti-root, not both")
        path = Path(input_path)
        if not path.exists():
            raise ConfigError(f"--input {path}: no such video file or image folder")
        cfg.data.kind = "folder" if path.is_dir() else "video"
        cfg.data.root = str(path)
        if intrinsics is not None and str(intrinsics):
            cfg.data.intrinsics = str(intrinsics)
        elif not cfg.data.intrinsics and is_sevenscenes_folder(path):
            cfg.data.kind = "7scenes"  # its own reader: camera-intrinsics.txt, Kinect depth and poses
            return cfg
        if not cfg.data.intrinsics:
            raise ConfigError(f"--input {path}: needs the camera intrinsics (--intrinsics FILE or data.intrinsics)")
        return cfg
    if intrinsics is not None and str(intrinsics):
        raise ConfigError("--intrinsics: only used with --input VIDEO|DIR")
    if sequence is not None and str(sequence):
        cfg.data.kind = "kitti_odometry"
        cfg.data.sequence = str(sequence)
    if kitti_root is not None and str(kitti_root):
        cfg.data.kind = "kitti_odometry"
        cfg.data.root = str(kitti_root)
    if cfg.data.kind == "kitti_odometry" and not cfg.data.root:
        root = env.get(KITTI_ROOT_ENV, "")
        if not root:
            raise ConfigError(
                "KITTI odometry root unknown: give --kitti-root DIR, set data.root in a config file, "
                f"or set {KITTI_ROOT_ENV} (your own footage: --input VIDEO|DIR --intrinsics FILE; "
                "a synthetic loop: scslam demo)"
            )
        cfg.data.root = root
    return cfg


def parse_run_size(text: str, networks: bool = True) -> tuple[int, int]:
    """``--size WxH`` (``416x128``) as ``(W, H)``; with ``networks`` (a network front end) both
    multiples of 32 and at least 64, as DispResNet needs.

    Raises:
        ConfigError: anything else, in one line naming ``--size``.
    """
    shown = text if str(text).isprintable() else repr(text)
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {shown}: expected WIDTHxHEIGHT such as 416x128") from None
    if w <= 0 or h <= 0:
        raise ConfigError(f"--size {shown}: expected a positive width and height")
    if networks and (w % 32 or h % 32 or min(w, h) < 64):
        raise ConfigError(f"--size {shown}: the networks run at this size too, so width and height must be "
                          "multiples of 32 and at least 64 (e.g. 416x128, 832x256, 160x128)")
    return w, h


def mesh_eval_settings(cfg: Config) -> tuple[float, int]:
    """``(eval.mesh_threshold, eval.mesh_samples)``, range-checked (ConfigError otherwise)."""
    e = checked_section(cfg, "eval")
    return float(e.mesh_threshold), int(e.mesh_samples)
