"""The contract of ``scslam.Slam`` around the frames (issue 36): one argument order and one
spill keyword for its three constructors, ``SlamStateError`` for misuse and ``SlamInputError``
(a ``ValueError``) for values it cannot take, and the observer's lifecycle: started once before
the first frame, closed exactly once, told the tracked pose the graph is built on."""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import numpy as np
import pytest
from helpers.motion import H, K, W, WallFrontEnd, path, random_images

import scslam
from scslam.config import Config
from scslam.errors import DatasetError, ScslamError, SlamInputError, SlamStateError
from scslam.slam.observer import BorrowedObserver, SlamObserver

N = 10



def images(n: int = N, seed: int = 0) -> list[np.ndarray]:
    return random_images(n, (W, H), seed)


def config() -> Config:
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", 3, 4
    cfg.tracker.refine, cfg.loops.enabled, cfg.tsdf.enabled = "none", False, False
    return cfg


def front_end() -> WallFrontEnd:
    return WallFrontEnd(path(N), (W, H), seed=1, rotation_noise_deg=0.0, translation_noise=0.0, scale_drift=0.0)


class Recording(SlamObserver):
    """Records every call of the hook, with the poses it is given."""

    def __init__(self):
        self.calls: list[str] = []
        self.started: tuple | None = None
        self.frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.keyframes: dict[int, np.ndarray] = {}

    def start(self, K, size, timestamps, gt):
        self.calls.append("start")
        self.started = (np.array(K), size, timestamps, gt)

    def frame(self, index, t, image, T_world_tracked, *, T_world_posenet, keyframe, residual):
        self.calls.append("frame")
        self.frames[index] = (T_world_tracked.copy(), T_world_posenet.copy())

    def keyframe(self, kf_id, index, image, depth, T_world_tracked):
        self.calls.append("keyframe")
        self.keyframes[kf_id] = T_world_tracked.copy()

    def solved(self, result):
        self.calls.append("solved")

    def close(self):
        self.calls.append("close")


# ---------------------------------------------------------------------------------- constructors


def test_the_three_constructors_take_the_source_then_K_then_keywords():
    """Issue 36: one order (what the networks come from, then K, the rest keyword-only) and one
    keyword for spilling, ``spill_dir``."""
    for fn, source in ((scslam.Slam.__init__, "front_end"), (scslam.Slam.from_config, "config"),
                       (scslam.Slam.from_weights, "weights")):
        params = [p for p in inspect.signature(fn).parameters.values() if p.name not in ("self", "cls")]
        positional = [p.name for p in params if p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD]
        assert positional == [source, "K"], fn.__qualname__
        rest = {p.name for p in params[2:]}
        assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params[2:]), fn.__qualname__
        assert {"size", "spill_dir", "timer", "observer"} <= rest and "store" not in rest, fn.__qualname__
    with pytest.raises(TypeError):
        scslam.Slam(front_end(), K, config())  # the config is a keyword now


def test_spill_dir_spills_the_keyframes_from_every_constructor(tmp_path, monkeypatch):
    for name, make in (("init", lambda d: scslam.Slam(front_end(), K, config=config(), spill_dir=d)),
                       ("config", lambda d: scslam.Slam.from_config(config(), K, front_end=front_end(), spill_dir=d))):
        folder = tmp_path / name
        folder.mkdir()
        slam = make(folder)
        for image in images():
            slam.track(image)
        result = slam.finish()
        assert sorted(p.name for p in folder.glob("kf_*.npz")) == [f"kf_{i:06d}.npz" for i in range(4)], name
        assert all(k.path is not None and k.path.parent == folder for k in result.keyframes)
    # from_weights hands its keywords on to from_config (a weights file is needed to go further)
    seen = {}
    monkeypatch.setattr(scslam.Slam, "from_config", classmethod(lambda cls, cfg, K, **kw: seen.update(kw)))
    scslam.Slam.from_weights("w.pth", K, size=(W, H), spill_dir=tmp_path, observer=None)
    assert seen["spill_dir"] == tmp_path and seen["size"] == (W, H)


# --------------------------------------------------------------------------- misuse and bad input


def test_misuse_is_a_slam_state_error_and_never_a_dataset_error():
    def misuse(call, match):
        with pytest.raises(SlamStateError, match=match) as err:
            call()
        assert not isinstance(err.value, (DatasetError, ValueError))

    slam = scslam.Slam(front_end(), K, config=config())
    misuse(lambda: slam.keyframe_depth(0), "no keyframe 0 .0 keyframes so far")
    for image in images(4):
        slam.track(image)
    misuse(lambda: slam.keyframe_depth(7), "no keyframe 7")
    slam.finish()
    misuse(lambda: slam.track(images(1)[0]), r"Slam.track: this Slam is finished; start a new one")
    misuse(slam.flush, "Slam.flush: this Slam is finished")
    misuse(slam.finish, "called twice")
    assert slam.keyframe_depth(1)[0].shape == (H, W, 3)  # what it holds stays readable
    slam.close()  # after finish: nothing left to close, no error

    closed = scslam.Slam(front_end(), K, config=config())
    closed.close()
    misuse(lambda: closed.track(images(1)[0]), r"Slam.track: this Slam is closed \(Slam.close")
    misuse(closed.flush, "Slam.flush: this Slam is closed")
    misuse(closed.finish, "Slam.finish: this Slam is closed")
    with scslam.Slam(front_end(), K, config=config()) as inside:
        inside.track(images(1)[0])
    misuse(lambda: inside.track(images(1)[0]), "closed")


def test_bad_input_is_a_value_error_and_the_slam_goes_on():
    assert issubclass(SlamInputError, ValueError) and issubclass(SlamInputError, ScslamError)
    assert not issubclass(SlamInputError, DatasetError)
    slam = scslam.Slam(front_end(), K, config=config(), size=(W, H))
    good = images(2)
    for bad, t in ((good[0].astype(np.float32), 0.0), (good[0][:, : W // 2].copy(), 0.0), (good[0], float("inf"))):
        with pytest.raises(ValueError, match="frame 0: "):
            slam.track(bad, t)
    assert slam.num_frames == 0
    slam.track(good[0], 0.0)
    with pytest.raises(SlamInputError, match="frame 1: time"):
        slam.track(good[1], 0.0)
    slam.track(good[1], 0.1)
    assert len(slam.finish().opt) == 2
    with pytest.raises(ValueError, match="K: expected a 3x3"):
        scslam.Slam(front_end(), np.eye(2))


def test_frames_may_follow_a_flush():
    """flush() tracks what waits in the window; frames after it are tracked and flushed too."""
    slam = scslam.Slam(front_end(), K, config=config())
    got = []
    for image in images(5):
        got += slam.track(image)
    got += slam.flush()
    assert [f.index for f in got] == list(range(5)) and slam.flush() == []
    for image in images(5, seed=1):
        got += slam.track(image)
    result = slam.finish()
    assert len(result.opt) == N
    np.testing.assert_allclose(result.opt[:, :3, 3], path(N)[:, :3, 3], atol=1e-6)


# ----------------------------------------------------------------------------- observer lifecycle


def test_the_observer_is_started_once_and_closed_once_by_finish():
    seen = Recording()
    slam = scslam.Slam(front_end(), K, config=config(), observer=seen)
    assert seen.calls == []  # nothing before the first frame
    for t, image in enumerate(images()):
        slam.track(image, 0.1 * t)
    assert seen.calls.count("start") == 1 and seen.calls[0] == "start"
    started_K, size, stamps, gt = seen.started
    np.testing.assert_array_equal(started_K, K)
    assert size == (W, H) and stamps is None and gt is None
    slam.finish()
    slam.close()
    slam.__exit__(None, None, None)
    assert seen.calls[-2:] == ["solved", "close"] and seen.calls.count("close") == 1
    assert seen.calls.count("frame") == N


def test_the_observer_is_closed_once_after_an_error_or_close():
    seen = Recording()
    with pytest.raises(RuntimeError, match="the caller's bug"):
        with scslam.Slam(front_end(), K, config=config(), observer=seen) as slam:
            for image in images(3):
                slam.track(image)
            raise RuntimeError("the caller's bug")
    assert seen.calls.count("start") == 1 and seen.calls[-1] == "close" and seen.calls.count("close") == 1

    idle = Recording()
    slam = scslam.Slam(front_end(), K, config=config(), observer=idle)
    slam.close()
    slam.close()
    assert idle.calls == ["close"]  # never started: no frame came

    failing = Recording()
    slam = scslam.Slam(front_end(), K, config=config(), observer=failing)
    for image in images(4):
        slam.track(image)
    slam.system.solve = lambda: (_ for _ in ()).throw(RuntimeError("solver broke"))
    with pytest.raises(RuntimeError, match="solver broke"):
        slam.finish()
    slam.close()
    assert failing.calls.count("close") == 1 and "solved" not in failing.calls
    with pytest.raises(SlamStateError):
        slam.finish()


def test_the_observer_hears_the_tracked_pose_and_posenet_s_beside_it():
    """observer.frame gets the pose the graph is built on (FramePose.T_world_cam), refined where
    the refinement was taken, and PoseNet's chain (FramePose.T_world_posenet) as a keyword."""
    seen = Recording()
    slam = scslam.Slam(front_end(), K, config=config(), observer=seen)
    nudge = np.eye(4)
    nudge[0, 3] = 0.05

    def refine(key, kf_image, kf_depth, cur_image, T_cur_kf):  # frames 4 and 5 refined: nudged
        n = refine.calls = refine.calls + 1
        ok = n in (4, 5)
        return SimpleNamespace(T_cur_kf=nudge @ T_cur_kf if ok else T_cur_kf, accepted=ok, reason="",
                               cost_before=0.1, cost_after=0.05)

    refine.calls = 0
    slam.system.tracker.refine_fn = refine
    placed = []
    for image in images():
        placed += slam.track(image)
    placed += slam.flush()
    result = slam.finish()
    assert sorted(seen.frames) == [f.index for f in placed] == list(range(N))
    for f in placed:
        tracked, posenet = seen.frames[f.index]
        np.testing.assert_array_equal(tracked, f.T_world_cam)
        np.testing.assert_array_equal(posenet, f.T_world_posenet)
        np.testing.assert_allclose(posenet, result.f2f[f.index], atol=1e-12)
    moved = [f.index for f in placed if np.abs(f.T_world_cam - f.T_world_posenet).max() > 0.01]
    assert moved == list(range(4, N))  # the refined frames, and the chain on from them
    assert [f.index for f in placed if f.refined] == [4, 5]
    for k in result.keyframes:
        np.testing.assert_array_equal(seen.keyframes[k.id], k.T_world_tracked)


def test_a_borrowed_observer_hears_the_run_but_its_owner_starts_and_closes_it():
    """run_slam lends its caller's observer: it starts it with the sequence's times and truth and
    tells it of the map after the solve, so the Slam passes on every event but those two."""
    owned = Recording()
    slam = scslam.Slam(front_end(), K, config=config(), observer=BorrowedObserver(owned))
    for image in images(4):
        slam.track(image)
    slam.finish()
    slam.close()
    assert "start" not in owned.calls and "close" not in owned.calls
    assert owned.calls.count("frame") == 4 and owned.calls[-1] == "solved" and "keyframe" in owned.calls
