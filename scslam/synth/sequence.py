"""Synthetic KITTI-like sequences with exact ground truth, in memory or written to disk.

On disk the layout is KITTI odometry's, so the KITTI reader loads it unchanged::

    OUT/sequences/NAME/image_2/000000.png   colour frames (uint8 RGB PNG)
    OUT/sequences/NAME/depth_2/000000.png   z-depth, uint16 PNG, metres * 256, 0 = no surface
    OUT/sequences/NAME/moving_2/000000.png  uint8 PNG, 255 where a moving car is seen
    OUT/sequences/NAME/calib.txt            P0..P3: the same K | 0 (no stereo baseline)
    OUT/sequences/NAME/times.txt            10 Hz timestamps
    OUT/sequences/NAME/scene.ply            static scene mesh (world = first camera)
    OUT/sequences/NAME/synth.json           the parameters and what the town holds
    OUT/poses/NAME.txt                      T_world_cam of camera 2, world = first frame
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from frontend.geometry import scale_intrinsics
from scslam.errors import ConfigError, OutputError
from scslam.io import prepare_run_dir, write_json, write_text, write_with
from scslam.synth.render import RenderedFrame, Renderer
from scslam.synth.textures import MATERIALS, build_atlas
from scslam.synth.town import Town, build_town
from scslam.synth.trajectories import CAMERA_HEIGHT, FPS, CameraPath, camera_path
from scslam.trajectory import write_kitti_poses

#: KITTI odometry's left colour camera (sequences 04-12) and its native image size.
KITTI_K = np.array([[707.0912, 0.0, 601.8873], [0.0, 707.0912, 183.1104], [0.0, 0.0, 1.0]])
KITTI_SIZE = (1241, 376)
DEPTH_SCALE = 256.0
MAX_DEPTH = 65535 / DEPTH_SCALE
FORMAT_VERSION = 1
#: Gaussian point spread of the simulated lens, in pixels (softens one-ray-per-pixel aliasing).
PSF_SIGMA = 0.6
FRAME_FOLDERS = ("image_2", "depth_2", "moving_2")


def kitti_intrinsics(size: tuple[int, int]) -> np.ndarray:
    """KITTI's colour-camera ``K`` (3x3) scaled from 1241x376 to ``size = (W, H)``."""
    return scale_intrinsics(KITTI_K, size[0] / KITTI_SIZE[0], size[1] / KITTI_SIZE[1])


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
        ok = w == size[0] and h == size[1] and w >= 8 and h >= 8
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ConfigError(f"size: expected (width, height) of at least 8x8 pixels, got {size!r}")
    return w, h


#: Shortest block of an aliased town: room for a building and a gap.
MIN_BLOCK_M = 20.0


def _check_aliasing(aliasing) -> float:
    try:
        value = float(aliasing)
    except (TypeError, ValueError):
        value = math.nan
    if not (value == 0.0 or MIN_BLOCK_M <= value < math.inf):
        raise ConfigError(
            f"aliasing: expected 0 (off) or a block length of at least {MIN_BLOCK_M:g} m, got {aliasing!r}"
        )
    return value


class SyntheticSequence:
    """A synthetic sequence rendered on demand.

    Args:
        trajectory: ``"loop"``, ``"straight"`` or the path of a KITTI pose file.
        frames: number of frames (None: one lap and a tenth for ``loop``, 200 for
            ``straight``, the whole file for a KITTI path).
        size: ``(W, H)`` of the images.
        moving_objects: number of moving cars.
        seed: town seed; the same seed gives the same sequence, bit for bit.
        aliasing: 0, or the length in metres of identical blocks that the roadside repeats
            (perceptual aliasing: far-apart places look alike; see :mod:`scslam.synth.town`).

    Attributes:
        K: ``(3, 3)`` intrinsics at ``size``.
        poses: ``(N, 4, 4)`` ``T_world_cam`` (world = first camera).
        timestamps: ``(N,)`` seconds (10 Hz).
        town: the :class:`~scslam.synth.town.Town`.
        path: the :class:`~scslam.synth.trajectories.CameraPath`.
    """

    def __init__(self, trajectory: str | os.PathLike = "loop", frames: int | None = None,
                 size: tuple[int, int] = (416, 128), moving_objects: int = 0, seed: int = 0,
                 aliasing: float = 0.0):
        self.size = _check_size(size)
        self.aliasing = _check_aliasing(aliasing)
        if int(moving_objects) != moving_objects or moving_objects < 0:
            raise ConfigError(f"moving_objects: expected an integer >= 0, got {moving_objects!r}")
        if int(seed) != seed:
            raise ConfigError(f"seed: expected an integer, got {seed!r}")
        self.trajectory = str(trajectory)
        self.seed = int(seed)
        self.moving_objects = int(moving_objects)
        self.path: CameraPath = camera_path(trajectory, frames, self.seed)
        self.town: Town = build_town(self.path, self.seed, self.moving_objects, self.aliasing)
        self.atlas = build_atlas(self.seed)
        self.K = kitti_intrinsics(self.size)
        boxes = np.stack([self.town.car_centres, self.town.car_half_extents], axis=1) if self.town.car_models \
            else np.zeros((0, 2, 3))
        self.renderer = Renderer(self.town.static, self.town.car_models, boxes, self.atlas, self.K, self.size,
                                 self.town.sun, blur_sigma=PSF_SIGMA)

    def __len__(self) -> int:
        return len(self.path.poses)

    @property
    def poses(self) -> np.ndarray:
        return self.path.poses.copy()

    @property
    def timestamps(self) -> np.ndarray:
        return np.arange(len(self)) / FPS

    def car_poses(self, i: int) -> list[tuple[int, np.ndarray]]:
        """``(model index, T_world_car)`` of the moving cars on the road at frame ``i``."""
        return self.town.car_poses(i / FPS, float(self.path.s[i]))

    def render(self, i: int) -> RenderedFrame:
        """Render frame ``i``: ``image (H, W, 3)`` uint8, ``depth (H, W)`` float32 metres
        (0 = sky), ``moving (H, W)`` bool."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range 0..{len(self) - 1}")
        return self.renderer.render(self.path.poses[i], self.car_poses(i))

    def scene_mesh(self):
        """The static scene as an ``open3d.geometry.TriangleMesh`` with vertex colours."""
        m = self.town.static
        mesh = o3d.geometry.TriangleMesh()
        mesh.vertices = o3d.utility.Vector3dVector(m.vertices)
        mesh.triangles = o3d.utility.Vector3iVector(m.triangles.astype(np.int32))
        colour = np.clip(self.atlas.mean_colour[m.material] * m.tint, 0, 1).astype(np.float64)
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.repeat(colour, 3, axis=0))
        return mesh

    def describe(self) -> dict:
        """Parameters and contents, as written to ``synth.json`` (deterministic)."""
        W, H = self.size
        return {
            "format": "scslam-synth",
            "version": FORMAT_VERSION,
            "trajectory": self.trajectory,
            "trajectory_kind": self.path.kind,
            "frames": len(self),
            "size": [W, H],
            "moving_objects": self.moving_objects,
            "seed": self.seed,
            "aliasing_block_m": self.aliasing,
            "fps": FPS,
            "K": self.K.round(9).tolist(),
            "camera_height_m": CAMERA_HEIGHT,
            "path_length_m": round(float(np.linalg.norm(np.diff(self.path.poses[:, :3, 3], axis=0), axis=1).sum()), 3),
            "route_length_m": round(float(self.path.route.length), 3),
            "route_closed": bool(self.path.route.closed),
            "height_correction_m": round(float(self.path.height_correction_m), 3),
            "town": self.town.counts,
            "moving_cars": [t.describe() for t in self.town.tracks],
            "sun_direction": np.round(self.town.sun, 6).tolist(),
            "materials": list(MATERIALS),
            "depth_png": {"scale": DEPTH_SCALE, "invalid": 0, "max_m": MAX_DEPTH, "type": "z-depth"},
            "moving_png": {"moving": 255, "static": 0},
        }


@dataclass
class SynthSummary:
    """What :func:`synthesize_sequence` wrote and how fast.

    ``render_s`` is the time spent rendering, ``write_s`` the time spent encoding and writing
    PNGs (on a background thread, overlapping the rendering), ``wall_s`` the time for the
    frames in all; ``setup_s`` covers building the town and textures.
    """

    sequence_dir: Path
    poses_path: Path
    frames: int
    size: tuple[int, int]
    K: np.ndarray
    path_length_m: float
    setup_s: float
    render_s: float
    write_s: float
    wall_s: float
    info: dict = field(default_factory=dict)

    @property
    def fps(self) -> float:
        """Frames per second, rendering and writing included (setup excluded)."""
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")

    def to_dict(self) -> dict:
        return {
            "sequence_dir": str(self.sequence_dir), "poses_path": str(self.poses_path), "frames": self.frames,
            "size": list(self.size), "path_length_m": self.path_length_m, "setup_s": round(self.setup_s, 3),
            "render_s": round(self.render_s, 3), "write_s": round(self.write_s, 3),
            "wall_s": round(self.wall_s, 3), "fps": round(self.fps, 2),
        }


def _png_writer(array: np.ndarray) -> Callable[[Path], bool]:
    return lambda p: cv2.imwrite(str(p), array)


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """``(H, W)`` metres -> uint16 ``metres * 256``; 0 where there is no surface or beyond
    ``MAX_DEPTH`` (255.996 m), as KITTI's depth maps."""
    d = np.round(depth.astype(np.float64) * DEPTH_SCALE)
    d[(depth <= 0) | (d > 65535) | ~np.isfinite(depth)] = 0
    return d.astype(np.uint16)


def write_frame(seq_dir: Path, index: int, frame: RenderedFrame) -> None:
    """Atomically write one frame's colour, depth and moving-mask PNGs."""
    name = f"{index:06d}.png"
    write_with(seq_dir / "image_2" / name, _png_writer(np.ascontiguousarray(frame.image[:, :, ::-1])))
    write_with(seq_dir / "depth_2" / name, _png_writer(depth_to_png(frame.depth)))
    write_with(seq_dir / "moving_2" / name, _png_writer(frame.moving.astype(np.uint8) * 255))


def calib_text(K: np.ndarray) -> str:
    """``calib.txt`` with P0..P3 all ``K | 0``."""
    P = np.hstack([K, np.zeros((3, 1))])
    row = " ".join(f"{v:.12e}" for v in P.ravel())
    return "".join(f"P{k}: {row}\n" for k in range(4))


def synthesize_sequence(
    out_dir: str | os.PathLike,
    name: str,
    trajectory: str | os.PathLike = "loop",
    frames: int | None = None,
    size: tuple[int, int] = (416, 128),
    moving_objects: int = 0,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
    aliasing: float = 0.0,
) -> SynthSummary:
    """Render a synthetic KITTI-like sequence with exact ground truth into ``out_dir``.

    Args:
        out_dir: dataset root; ``sequences/NAME/`` and ``poses/NAME.txt`` are written there.
        name: sequence name (a folder name, e.g. ``"synth00"``).
        trajectory: ``"loop"``, ``"straight"`` or a KITTI pose file (e.g. ``poses/09.txt``).
        frames: number of frames, or None for the default of the trajectory.
        size: ``(W, H)`` of the images.
        moving_objects: number of moving cars.
        seed: town seed; identical arguments give byte-identical files.
        progress: called as ``progress(done, total)`` after every frame.
        overwrite: replace an existing, non-empty ``sequences/NAME``.
        aliasing: 0, or the length in metres of the identical blocks the roadside repeats.

    Returns:
        A :class:`SynthSummary`.

    Raises:
        ConfigError: bad trajectory, frames, size, moving_objects, seed or aliasing.
        OutputError: the sequence folder exists and is not empty (without ``overwrite``), or
            cannot be written.
    """
    _check_outputs(Path(out_dir), name, overwrite)  # refuse before spending time on the town
    t0 = time.perf_counter()
    seq = SyntheticSequence(trajectory, frames, size, moving_objects, seed, aliasing)
    setup_s = time.perf_counter() - t0
    summary = write_sequence(seq, out_dir, name, progress=progress, overwrite=overwrite)
    summary.setup_s = setup_s
    return summary


def _check_outputs(root: Path, name: str, overwrite: bool) -> tuple[Path, Path]:
    name = str(name)
    if not name or name in (".", "..") or "/" in name or "\\" in name:
        raise ConfigError(f"name: expected a plain folder name for the sequence, got {name!r}")
    seq_dir = root / "sequences" / name
    poses_path = root / "poses" / f"{name}.txt"
    if not overwrite:
        if seq_dir.is_dir() and any(seq_dir.iterdir()):
            raise OutputError(f"{seq_dir}: sequence folder exists and is not empty (use --overwrite)")
        if poses_path.exists():
            raise OutputError(f"{poses_path}: pose file exists (use --overwrite)")
    return seq_dir, poses_path


def write_sequence(
    seq: SyntheticSequence,
    out_dir: str | os.PathLike,
    name: str,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> SynthSummary:
    """Write an already built :class:`SyntheticSequence` in the KITTI layout (see the module
    docstring); arguments and errors as :func:`synthesize_sequence`."""
    seq_dir, poses_path = _check_outputs(Path(out_dir), name, overwrite)
    seq_dir = prepare_run_dir(seq_dir, overwrite=overwrite)
    try:
        poses_path.parent.mkdir(parents=True, exist_ok=True)
        for sub in FRAME_FOLDERS:
            (seq_dir / sub).mkdir(exist_ok=True)
            for old in (seq_dir / sub).glob("[0-9][0-9][0-9][0-9][0-9][0-9].png"):
                if int(old.stem) >= len(seq):  # left over from a longer sequence
                    old.unlink()
    except OSError as exc:
        raise OutputError(f"{seq_dir}: cannot prepare the sequence folders ({exc.strerror})") from None

    write_text(seq_dir / "calib.txt", calib_text(seq.K))
    write_text(seq_dir / "times.txt", "".join(f"{t:.6e}\n" for t in seq.timestamps))
    write_kitti_poses(poses_path, seq.poses)
    info = seq.describe()
    write_json(seq_dir / "synth.json", info)
    mesh = seq.scene_mesh()
    write_with(seq_dir / "scene.ply", lambda p: o3d.io.write_triangle_mesh(str(p), mesh, write_ascii=False))

    total = len(seq)
    render_s = 0.0
    write_s = [0.0]

    def job(i: int, frame: RenderedFrame) -> None:
        tw = time.perf_counter()
        write_frame(seq_dir, i, frame)
        write_s[0] += time.perf_counter() - tw

    t_frames = time.perf_counter()
    pending: Future | None = None
    with ThreadPoolExecutor(max_workers=1) as pool:
        for i in range(total):
            tr = time.perf_counter()
            frame = seq.render(i)
            render_s += time.perf_counter() - tr
            if pending is not None:
                pending.result()  # at most one frame waiting: bounded memory, errors surface
                if progress is not None:
                    progress(i, total)
            pending = pool.submit(job, i, frame)
        if pending is not None:
            pending.result()
            if progress is not None:
                progress(total, total)
    wall_s = time.perf_counter() - t_frames
    return SynthSummary(seq_dir, poses_path, total, seq.size, seq.K, info["path_length_m"], 0.0, render_s,
                        write_s[0], wall_s, info)
