"""Camera paths for synthetic sequences: a closed loop, a straight road, or a real KITTI path.

All poses are ``T_world_cam`` (4x4 float64) in KITTI axes: x right, y down, z forward; world
"up" is ``-y``. A :class:`Route` is the arc-length parametrised curve the camera drives along;
the town is laid out around it and moving cars drive on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scslam.errors import ConfigError
from scslam.trajectory import read_kitti_poses

FPS = 10.0
CAMERA_HEIGHT = 1.65  # metres above the road, as KITTI's colour cameras


@dataclass
class Route:
    """A polyline the camera drives along, sampled densely by horizontal arc length.

    Attributes:
        s: ``(N,)`` arc length in metres, increasing, starting at 0.
        points: ``(N, 3)`` camera positions (world) at those arc lengths.
        closed: True when the route is a circuit (``points[-1]`` joins ``points[0]``; ``s[-1]``
            is then the circuit length minus one step).
        length: total length in metres (the circuit length when closed).
    """

    s: np.ndarray
    points: np.ndarray
    closed: bool
    length: float

    def wrap(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        return np.mod(s, self.length) if self.closed else s

    def position(self, s: np.ndarray) -> np.ndarray:
        """``(K,)`` arc lengths -> ``(K, 3)`` positions (linear interpolation)."""
        s = self.wrap(s)
        ss, pts = self._samples()
        return np.stack([np.interp(s, ss, pts[:, k]) for k in range(3)], axis=-1)

    def tangent(self, s: np.ndarray, window: float = 2.0) -> np.ndarray:
        """``(K,)`` -> ``(K, 3)`` unit 3-D tangents, by central differences over ``window`` m."""
        s = np.asarray(s, dtype=np.float64)
        a, b = s - window / 2, s + window / 2
        if not self.closed:
            a = np.clip(a, 0, self.length - window)
            b = a + window
        d = self.position(b) - self.position(a)
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)

    def right(self, s: np.ndarray) -> np.ndarray:
        """``(K,)`` -> ``(K, 3)`` horizontal unit vectors pointing to the driver's right."""
        t = self.tangent(s)
        r = np.stack([t[:, 2], np.zeros(len(t)), -t[:, 0]], axis=-1)
        return r / np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-9)

    def _samples(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.closed:
            return self.s, self.points
        return np.append(self.s, self.length), np.vstack([self.points, self.points[:1]])


def resample_polyline(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample an open polyline ``(N, 3)`` every ``step`` metres of horizontal arc length.

    Repeated points (a stopped car) are dropped first. Returns ``(s (K,), points (K, 3))``.
    """
    seg = np.linalg.norm(np.diff(points[:, [0, 2]], axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-4])
    pts = points[keep]
    seg = np.linalg.norm(np.diff(pts[:, [0, 2]], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if len(pts) < 2 or s[-1] < step:
        raise ConfigError("trajectory: the path is shorter than one step; it must move")
    out_s = np.arange(0.0, s[-1] + 1e-9, step)
    out = np.stack([np.interp(out_s, s, pts[:, k]) for k in range(3)], axis=-1)
    return out_s, out


def pose_from_forward(position: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Camera poses looking along ``forward`` with the image x axis horizontal.

    Args:
        position: ``(N, 3)``; forward: ``(N, 3)`` (need not be unit).

    Returns:
        ``(N, 4, 4)`` ``T_world_cam`` with columns right, down, forward.
    """
    f = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    r = np.stack([f[:, 2], np.zeros(len(f)), -f[:, 0]], axis=-1)
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    d = np.cross(f, r)
    T = np.tile(np.eye(4), (len(f), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = r, d, f, position
    return T


def _small_rotations(rng: np.random.Generator, t: np.ndarray, amp_deg: float) -> np.ndarray:
    """Smooth pitch and roll wobble (``(N, 3, 3)``), zero at ``t = 0``."""
    angles = []
    for _ in range(2):
        w = rng.uniform(0.3, 1.5, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        a = np.sin(w[0] * 2 * np.pi * t + ph[0]) + 0.5 * np.sin(w[1] * 2 * np.pi * t + ph[1])
        a0 = np.sin(ph[0]) + 0.5 * np.sin(ph[1])
        angles.append(np.deg2rad(amp_deg) * (a - a0) / 1.5)
    pitch, roll = angles
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rx = np.zeros((len(t), 3, 3))
    Rx[:, 0, 0] = 1
    Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = cp, -sp, sp, cp
    Rz = np.zeros((len(t), 3, 3))
    Rz[:, 2, 2] = 1
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = cr, -sr, sr, cr
    return Rx @ Rz


def _drive(route: Route, rng: np.random.Generator, frames: int, vmin: float, vmax: float,
           lateral_accel: float = 3.5) -> np.ndarray:
    """Arc length of the camera at each frame: a smoothly varying speed in [vmin, vmax],
    slowed in turns so that the lateral acceleration stays below ``lateral_accel`` (m/s^2)."""
    t = np.arange(frames) / FPS
    w = rng.uniform(0.02, 0.06)
    ph = rng.uniform(0, 2 * np.pi)
    mid, half = (vmin + vmax) / 2, (vmax - vmin) / 2
    v = mid + half * np.sin(2 * np.pi * w * t + ph)
    # curvature along the route, from tangents 10 m apart
    ss = route.s
    heading = np.unwrap(np.arctan2(route.tangent(ss)[:, 0], route.tangent(ss)[:, 2]))
    kappa = np.abs(np.gradient(heading, ss))
    kappa = np.convolve(kappa, np.ones(21) / 21, mode="same")
    v_turn = np.clip(np.sqrt(lateral_accel / np.maximum(kappa, 1e-6)), vmin, vmax)
    out = np.zeros(frames)
    for i in range(1, frames):
        limit = np.interp(route.wrap(out[i - 1]), ss, v_turn)
        out[i] = out[i - 1] + min(v[i - 1], limit) / FPS
    return out


@dataclass
class CameraPath:
    """Poses of every frame and the route the town is built around.

    Attributes:
        poses: ``(F, 4, 4)`` ``T_world_cam`` (world = first camera).
        s: ``(F,)`` arc length of the camera on ``route`` at every frame.
        route: the route (in the same world frame).
        kind: ``"loop"``, ``"straight"`` or ``"kitti"``.
        height_correction_m: largest height change applied to a KITTI path so that its
            revisits meet the earlier pass (see :func:`revisit_height_correction`); 0 otherwise.
    """

    poses: np.ndarray
    s: np.ndarray
    route: Route
    kind: str
    height_correction_m: float = 0.0


def loop_path(rng: np.random.Generator, frames: int | None) -> CameraPath:
    """A closed, star-shaped circuit of about 400-600 m with gentle turns and a low hill.

    The radius is a low-order Fourier series in the polar angle, drawn until the tightest turn
    is wider than 25 m. The camera drives at 8-12 m/s; by default it does 1.1 laps so that the
    last frames revisit the first ones.
    """
    theta = np.linspace(0, 2 * np.pi, 4001)[:-1]
    for _ in range(100):
        R0 = rng.uniform(60, 85)
        a = rng.uniform(0, [0.0, 0.0, 0.22, 0.1, 0.05])
        ph = rng.uniform(0, 2 * np.pi, 5)
        r = R0 * (1 + sum(a[k] * np.cos(k * theta + ph[k]) for k in range(2, 5)))
        x, z = r * np.cos(theta), r * np.sin(theta)
        dx, dz = np.gradient(x, theta), np.gradient(z, theta)
        ddx, ddz = np.gradient(dx, theta), np.gradient(dz, theta)
        curv = np.abs(dx * ddz - dz * ddx) / np.maximum((dx**2 + dz**2) ** 1.5, 1e-9)
        if 1 / curv.max() > 25:
            break
    hill = rng.uniform(0.5, 2.0) * np.sin(theta + rng.uniform(0, 2 * np.pi))
    pts = np.stack([x, -hill, z], axis=-1)  # y points down: a hill goes to -y
    if rng.random() < 0.5:  # drive anticlockwise or clockwise
        pts = pts[::-1]
    seg = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]])[:, [0, 2]], axis=0), axis=1)
    s_pts = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    length = float(seg.sum())
    s = np.arange(0, length - 1e-6, 0.5)
    closed_pts = np.vstack([pts, pts[:1]])
    closed_s = np.append(s_pts, length)
    dense = np.stack([np.interp(s, closed_s, closed_pts[:, k]) for k in range(3)], axis=-1)
    route = Route(s=s, points=dense, closed=True, length=length)
    n = frames if frames is not None else int(np.ceil(1.1 * length / 8.0 * FPS))
    cam_s = _drive(route, rng, n, 8.0, 12.0)
    if frames is None:  # 1.1 laps
        cam_s = cam_s[: int(np.argmax(cam_s >= 1.1 * length)) + 1]
    return _finish(route, cam_s, rng, "loop")


def straight_path(rng: np.random.Generator, frames: int | None) -> CameraPath:
    """A straight, level road along +z; 200 frames by default at 8-12 m/s."""
    n = frames if frames is not None else 200
    length = n * 1.25 + 200.0
    s = np.arange(-60.0, length, 0.5)
    pts = np.stack([np.zeros_like(s), np.zeros_like(s), s], axis=-1)
    route = Route(s=s - s[0], points=pts, closed=False, length=float(s[-1] - s[0]))
    cam_s = _drive(route, rng, n, 8.0, 12.0) + 60.0
    return _finish(route, cam_s, rng, "straight")


def _finish(route: Route, cam_s: np.ndarray, rng: np.random.Generator, kind: str) -> CameraPath:
    """Poses from the route (forward = tangent, small wobble), re-expressed with world = frame 0."""
    pos = route.position(cam_s)
    poses = pose_from_forward(pos, route.tangent(cam_s))
    wobble = _small_rotations(rng, np.arange(len(cam_s)) / FPS, 0.4)
    poses[:, :3, :3] = poses[:, :3, :3] @ wobble
    T0_inv = np.linalg.inv(poses[0])
    return rebase(CameraPath(poses, cam_s, route, kind), T0_inv)


def circle_poses(radius: float = 20.0, step: float = 2.5, frames: int = 60) -> np.ndarray:
    """``(frames, 4, 4)`` ``T_world_cam`` round a circle of ``radius`` metres in the x-z plane
    (KITTI axes, y down), ``step`` metres apart, the camera looking along the tangent; the first
    pose is the identity. The small loop the tests and benchmarks render a town around."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i, a in enumerate(np.arange(frames) * step / radius):
        fwd = np.array([-np.sin(a), 0.0, np.cos(a)])
        poses[i, :3, 0] = [fwd[2], 0.0, -fwd[0]]
        poses[i, :3, 1] = [0.0, 1.0, 0.0]
        poses[i, :3, 2] = fwd
        poses[i, :3, 3] = [radius * np.cos(a) - radius, 0.0, radius * np.sin(a)]
    return poses


def rebase(path: CameraPath, T: np.ndarray) -> CameraPath:
    """Apply the rigid transform ``T`` (4x4) to the poses and the route."""
    R, t = T[:3, :3], T[:3, 3]
    poses = T[None] @ path.poses
    route = Route(path.route.s, path.route.points @ R.T + t, path.route.closed, path.route.length)
    return CameraPath(poses, path.s, route, path.kind, path.height_correction_m)


def kitti_path(path: str | Path, frames: int | None) -> CameraPath:
    """The camera path of a KITTI ground-truth pose file (world = its first kept pose).

    The route follows the camera positions, extended 30 m backwards and 120 m forwards along
    the end tangents so that the town does not end in front of the camera. Heights are
    corrected where the path revisits a place at another height (:func:`revisit_height_correction`),
    so the written poses may differ from the file in ``y`` there.
    """
    poses = read_kitti_poses(path)
    if frames is not None:
        if frames > len(poses):
            raise ConfigError(f"frames: {path} holds {len(poses)} poses, cannot take {frames}")
        poses = poses[:frames]
    poses = np.linalg.inv(poses[0])[None] @ poses
    pos = poses[:, :3, 3]
    step = 0.5
    _, dense = resample_polyline(pos, step)
    head = dense[min(len(dense) - 1, 8)] - dense[0]
    tail = dense[-1] - dense[max(0, len(dense) - 9)]
    head /= max(np.linalg.norm(head), 1e-9)
    tail /= max(np.linalg.norm(tail), 1e-9)
    before = dense[0] - np.arange(60, 0, -1)[:, None] * step * head
    after = dense[-1] + np.arange(1, 241)[:, None] * step * tail
    full = np.vstack([before, dense, after])
    full_s = np.arange(len(full)) * step
    seg = np.linalg.norm(np.diff(pos[:, [0, 2]], axis=0), axis=1)
    cam_s = np.concatenate([[0.0], np.cumsum(seg)]) + 60 * step
    delta = revisit_height_correction(full, full_s, fixed_s=[0.0, cam_s[0]])
    full[:, 1] += delta
    poses[:, 1, 3] += np.interp(cam_s, full_s, delta)
    route = Route(full_s, full, closed=False, length=float(full_s[-1]))
    return CameraPath(poses, cam_s, route, "kitti", float(np.abs(delta).max()))


def revisit_height_correction(points: np.ndarray, s: np.ndarray, fixed_s=(0.0,), radius: float = 6.0,
                              min_gap: float = 30.0, ramp: float = 150.0, iterations: int = 4) -> np.ndarray:
    """Height offsets that make revisits of a route meet the earlier pass at its height.

    Ground-truth paths from GPS/INS often come back to a place a few metres higher or lower
    than they left it; a town built on such a path would need two roads on top of each other.
    Where the route passes within ``radius`` m of a part driven at least ``min_gap`` m
    earlier, its height is set to the earlier pass's; the offset ramps linearly back to zero
    over ``ramp`` m of arc length on either side. Horizontal motion is untouched.

    Args:
        points: ``(N, 3)`` route samples (y down); s: ``(N,)`` their arc lengths.
        fixed_s: arc lengths where the offset is pinned to zero (e.g. the first frame).

    Returns:
        ``(N,)`` offsets to add to ``points[:, 1]``.
    """
    from scipy.spatial import cKDTree

    xz = points[:, [0, 2]]
    tree = cKDTree(xz)
    ref = np.full(len(points), -1)
    for j, near in enumerate(tree.query_ball_point(xz, r=radius)):
        near = np.asarray(near, int)
        near = near[s[near] < s[j] - min_gap]
        if len(near):
            ref[j] = near[np.argmin(np.linalg.norm(xz[near] - xz[j], axis=1))]
    covered = ref >= 0
    delta = np.zeros(len(points))
    if not covered.any():
        return delta
    cov_s = s[covered]
    # distance in arc length to the nearest covered sample
    pos = np.searchsorted(cov_s, s)
    d_prev = np.abs(s - cov_s[np.clip(pos - 1, 0, len(cov_s) - 1)])
    d_next = np.abs(cov_s[np.clip(pos, 0, len(cov_s) - 1)] - s)
    zero = ~covered & (np.minimum(d_prev, d_next) >= ramp)
    fixed = np.zeros(len(points), bool)
    for f in fixed_s:
        fixed[np.argmin(np.abs(s - f))] = True
    zero |= fixed
    for _ in range(iterations):
        y = points[:, 1] + delta
        target = np.where(covered, y[np.maximum(ref, 0)] - points[:, 1], 0.0)
        anchor = covered & ~fixed | zero
        delta = np.interp(s, s[anchor], np.where(zero[anchor], 0.0, target[anchor]))
    return delta


def camera_path(trajectory: str | Path, frames: int | None, seed: int) -> CameraPath:
    """Resolve ``trajectory`` (``"loop"``, ``"straight"`` or a KITTI pose file) to a path."""
    if frames is not None and (int(frames) != frames or frames < 1):
        raise ConfigError(f"frames: expected a positive integer or None, got {frames!r}")
    rng = np.random.default_rng([seed, 3001])
    if str(trajectory) == "loop":
        return loop_path(rng, frames)
    if str(trajectory) == "straight":
        return straight_path(rng, frames)
    p = Path(trajectory)
    if not p.exists():
        raise ConfigError(
            f"trajectory: expected 'loop', 'straight' or a KITTI pose file, got {str(trajectory)!r} (no such file)"
        )
    return kitti_path(p, frames)
