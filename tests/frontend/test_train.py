"""Tests of frontend.train: a short run lowers the loss, exact resume, non-finite losses, the
checkpoint format, bf16 + channels_last, and DDP with two gloo processes on the CPU.

Most tests use two tiny stand-in networks with the depth/pose network interface (fast on a
shared CPU); one test trains the real ResNet-18 networks for a step and reloads the weights.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
import torch.nn.functional as F
from torch import nn

from frontend.augment import AugmentConfig
from frontend.data import CallableSource, SnippetDataset
from frontend.errors import CheckpointError, FrontendError
from frontend.losses import LossConfig
from frontend.train import OptimOptions, TrainOptions, depth_errors, load_resume_state
from frontend.train import train as frontend_train

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

W, H = 64, 32
K = np.array([[0.9 * W, 0.0, W / 2 - 0.5], [0.0, 0.9 * W, H / 2 - 0.5], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------------------
# A corridor scene (floor, ceiling, two textured walls) seen by a camera moving forward.
# ------------------------------------------------------------------------------------------


def render_corridor(z_cam: float, yaw: float = 0.0):
    """(image uint8 (H, W, 3), depth (H, W)) of a 2 m wide, 1.6 m high corridor closed by a
    wall at z = 8 m."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dz = c * x + s, -s * x + c  # ray direction in the world (camera looks along +z)
    best = np.full(x.shape, np.inf)
    tex = np.zeros(x.shape + (3,))
    for axis, offset in ((0, 1.0), (0, -1.0), (1, 0.8), (1, -0.8), (2, 8.0)):
        d = (dx, y, dz)[axis]
        start = z_cam if axis == 2 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d * (offset - start) > 0, (offset - start) / d, np.inf)
        hit = t < best
        best = np.where(hit, t, best)
        tf = np.where(np.isfinite(t), t, 0.0)
        zw = z_cam + tf * dz if axis < 2 else dx * tf
        other = y * tf if axis != 1 else dx * tf
        pattern = np.stack([0.5 + 0.35 * np.sin(3.0 * zw + 2 * other + k + offset) for k in range(3)], -1)
        tex = np.where(hit[..., None], pattern, tex)
    depth = best  # rays have unit z in the camera, so t is the depth
    return (np.clip(tex, 0, 1) * 255).round().astype(np.uint8), depth.astype(np.float32)


def corridor_source(n: int = 10, step: float = 0.15) -> CallableSource:
    def frame(i: int):
        img, depth = render_corridor(i * step, 0.01 * math.sin(i))
        return img, K, depth

    return CallableSource(frame, n, "corridor")


# ------------------------------------------------------------------------------------------
# Tiny networks with the interface of frontend.networks (disparities / depth / arch_config).
# ------------------------------------------------------------------------------------------


class TinyDepth(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1 = nn.Conv2d(3, 8, 3, 2, 1)
        self.c2 = nn.Conv2d(8, 16, 3, 2, 1)
        self.bn = nn.BatchNorm2d(16)
        self.heads = nn.ModuleList([nn.Conv2d(16 + 8 + 3, 1, 3, 1, 1)] + [nn.Conv2d(16, 1, 3, 1, 1) for _ in range(3)])

    def arch_config(self):
        return {"arch": "tiny"}

    def disparities(self, x):
        f1 = F.relu(self.c1(x))
        f2 = F.relu(self.bn(self.c2(f1)))
        up = lambda t: F.interpolate(t, x.shape[-2:], mode="bilinear", align_corners=False)
        out = [10 * torch.sigmoid(self.heads[0](torch.cat([x, up(f1), up(f2)], 1)).float()) + 0.01]
        for s in range(1, 4):
            g = F.interpolate(f2, (x.shape[-2] >> s, x.shape[-1] >> s), mode="bilinear", align_corners=False)
            out.append(10 * torch.sigmoid(self.heads[s](g).float()) + 0.01)
        return out

    def depth(self, x):
        return 1.0 / self.disparities(x)[0]


class TinyPose(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1 = nn.Conv2d(6, 16, 3, 2, 1)
        self.c2 = nn.Conv2d(16, 16, 3, 2, 1)
        self.out = nn.Conv2d(16, 6, 1)

    def arch_config(self):
        return {"arch": "tinypose"}

    def forward(self, tgt, ref):
        f = F.relu(self.c2(F.relu(self.c1(torch.cat([tgt, ref], 1)))))
        return 0.01 * self.out(f).float().mean(dim=(2, 3))


def tiny_nets(seed: int = 0):
    torch.manual_seed(seed)
    return TinyDepth(), TinyPose()


def datasets(n: int = 10):
    src = corridor_source(n)
    return SnippetDataset([src], augment=AugmentConfig(), seed=0), SnippetDataset([src], with_depth=True)


def options(**kw) -> TrainOptions:
    """The tests' :class:`TrainOptions`; the keys of :class:`OptimOptions` (``lr``, ``batch_size``,
    ...) go into ``optim``."""
    optim_keys = {f.name for f in dataclasses.fields(OptimOptions)}
    base = dict(epochs=1, epoch_size=3, tensorboard=False, loss=LossConfig(min_valid=0))
    optim = dict(batch_size=2, lr=1e-3)
    for key, value in kw.items():
        (optim if key in optim_keys else base)[key] = value
    return TrainOptions(**base, optim=OptimOptions(**optim))


def train(*args, seed: int = 5, **kwargs):
    """:func:`frontend.train.train` with the tests' seed."""
    return frontend_train(*args, seed=seed, **kwargs)


# ------------------------------------------------------------------------------------------


def test_corridor_renderer_is_consistent_with_its_depth():
    """Sanity of the test scene: the losses' warp with the true pose reproduces the target."""
    from frontend.losses import LossConfig as LC
    from frontend.losses import pairwise_loss

    (i0, d0), (i1, d1) = render_corridor(0.0), render_corridor(0.3)
    to_t = lambda im: ((torch.from_numpy(im).permute(2, 0, 1)[None].double() / 255 - 0.45) / 0.225)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 2, 3] = -0.3  # points move towards the camera that advanced by 0.3 m
    Kt = torch.from_numpy(K)[None]
    dd = lambda d: torch.from_numpy(d).double()[None, None]
    cfg = LC(min_valid=0, with_auto_mask=False, grid_convention="exact")
    good = pairwise_loss(to_t(i0), to_t(i1), dd(d0), dd(d1), T, Kt, cfg)
    T_bad = T.clone()
    T_bad[0, 2, 3] = 0.3
    bad = pairwise_loss(to_t(i0), to_t(i1), dd(d0), dd(d1), T_bad, Kt, cfg)
    assert float(good.geometry) < 0.002
    assert float(good.photo) < 0.25 * float(bad.photo)


def test_short_run_lowers_the_loss(tmp_path):
    tr, va = datasets()
    d, p = tiny_nets()
    res = train(d, p, tr, va, tmp_path, options(epochs=2, epoch_size=12, lr=3e-3))
    first, last = np.mean(res.losses[:4]), np.mean(res.losses[-4:])
    assert all(math.isfinite(x) for x in res.losses) and len(res.losses) == 24
    assert last < 0.9 * first, (first, last)
    assert res.epochs_done == 2 and res.steps == 24
    assert (tmp_path / "last.pth").is_file() and (tmp_path / "best.pth").is_file()
    assert res.best_metric[0] == "abs_rel" and res.val_history[-1]["abs_rel"] > 0
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,step,total,photo,smooth,geometry") and len(rows) == 25
    assert len((tmp_path / "val.csv").read_text().splitlines()) == 3


def test_resume_at_epoch_end_reproduces_the_next_losses(tmp_path):
    tr, va = datasets()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    full = train(*tiny_nets(), tr, va, tmp_path / "a", options(epochs=2, epoch_size=3))
    part = train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=1, epoch_size=3))
    assert part.losses == full.losses[:3]
    # Different starting weights: resuming must overwrite them from the checkpoint.
    rest = train(*tiny_nets(seed=9), tr, va, tmp_path / "b", options(epochs=2, epoch_size=3), resume=True)
    assert rest.losses == full.losses[3:]
    assert rest.steps == 6 and rest.epochs_done == 2
    assert len((tmp_path / "b" / "log.csv").read_text().splitlines()) == 7


class Interrupt(Exception):
    pass


def test_resume_mid_epoch_after_an_interruption(tmp_path):
    tr, va = datasets()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    full = train(*tiny_nets(), tr, va, tmp_path / "a", options(epoch_size=5))

    def stop_after_three(pr):
        if pr.phase == "train" and pr.step == 3:
            raise Interrupt()

    with pytest.raises(Interrupt):
        train(*tiny_nets(), tr, va, tmp_path / "b", options(epoch_size=5, checkpoint_every=2),
              progress=stop_after_three)
    state = load_resume_state(tmp_path / "b" / "resume.pt")
    assert (state["epoch"], state["batch"], state["step"]) == (0, 2, 2)
    rest = train(*tiny_nets(seed=3), tr, va, tmp_path / "b", options(epoch_size=5, checkpoint_every=2), resume=True)
    assert rest.losses == full.losses[2:]
    # The CSV keeps rows up to the checkpoint and then the resumed ones, each step once.
    steps = [int(r.split(",")[1]) for r in (tmp_path / "b" / "log.csv").read_text().splitlines()[1:]]
    assert steps == [1, 2, 3, 4, 5]


def test_resume_refuses_other_fixed_options(tmp_path):
    tr, va = datasets()
    train(*tiny_nets(), tr, va, tmp_path, options())
    from frontend.errors import CheckpointError

    with pytest.raises(CheckpointError, match=r"changes batch_size: 2 -> 1; resume with the same batch size"):
        train(*tiny_nets(), tr, va, tmp_path, options(epochs=2, batch_size=1), resume=True)
    with pytest.raises(CheckpointError, match="not found"):
        train(*tiny_nets(), tr, va, tmp_path, options(), resume=tmp_path / "nope.pt")


class NaNAfter(TinyDepth):
    """Produces NaN depth once ``armed`` is set."""

    armed = False

    def disparities(self, x):
        out = super().disparities(x)
        return [o * float("nan") for o in out] if self.armed else out


def test_non_finite_loss_stops_and_keeps_the_last_checkpoint(tmp_path):
    tr, va = datasets()
    torch.manual_seed(0)
    d, p = NaNAfter(), TinyPose()

    def arm(pr):
        if pr.phase == "val":
            d.armed = True  # the second epoch's first step will be NaN

    with pytest.raises(FrontendError, match=r"epoch 2, step 4: the loss is not finite.*resume\.pt"):
        train(d, p, tr, va, tmp_path, options(epochs=2), progress=arm)
    state = load_resume_state(tmp_path / "resume.pt")
    assert (state["epoch"], state["step"]) == (1, 3)
    assert all(torch.isfinite(v).all() for v in state["depth"].values() if v.is_floating_point())
    weights = torch.load(tmp_path / "last.pth", weights_only=True)
    assert weights["meta"]["step"] == 3


def test_bf16_channels_last_run_and_photometric_validation(tmp_path):
    src = corridor_source(8)
    tr = SnippetDataset([src], augment=AugmentConfig())
    va = SnippetDataset([src])  # no depth: photometric validation
    res = train(*tiny_nets(), tr, va, tmp_path, options(epoch_size=2, bf16=True, channels_last=True))
    assert all(math.isfinite(x) for x in res.losses)
    assert res.best_metric[0] == "photo" and res.val_history[0]["photo"] > 0


def test_depth_errors_median_scaling():
    gt = torch.rand(20, 30) * 10 + 1
    gt[0, :5] = 0  # invalid pixels are ignored
    perfect = depth_errors(gt, 3.0 * gt)
    assert perfect["abs_rel"] < 1e-6 and perfect["a1"] == 1.0
    noisy = depth_errors(gt, gt * torch.exp(0.2 * torch.randn_like(gt)))
    assert 0.05 < noisy["abs_rel"] < 0.4 and noisy["a1"] < 1.0
    assert depth_errors(torch.zeros(4, 4), torch.ones(4, 4)) == {}


@pytest.mark.slow
def test_real_networks_train_and_weights_reload(tmp_path):
    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import load_depth_net, load_pose_net

    w, h = 64, 64
    Kr = np.array([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = [(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), Kr) for _ in range(3)]
    ds = SnippetDataset([frames])
    torch.manual_seed(0)
    d, p = build_depth_net(), build_pose_net()
    opts = options(epoch_size=1, batch_size=1)
    train(d, p, ds, None, tmp_path, opts, meta={"width": w, "height": h})
    depth, meta = load_depth_net(tmp_path / "last.pth")
    pose, _ = load_pose_net(tmp_path / "best.pth")
    assert (meta["width"], meta["height"], meta["step"]) == (64, 64, 1)
    d.eval()
    p.eval()
    item = ds[0]
    x, r = item["tgt"][None], item["refs"][:1]
    torch.testing.assert_close(depth.depth(x), d.depth(x))
    torch.testing.assert_close(pose(x, r), p(x, r))


# ------------------------------------------------------------------------------------------
# DDP: two processes, gloo, CPU
# ------------------------------------------------------------------------------------------


def _ddp_worker(rank: int, world: int, port: int, out_dir: str) -> None:
    """One process as torchrun starts it: the environment describes the group."""
    import torch.distributed as dist

    from frontend.train import init_distributed

    torch.set_num_threads(1)
    os.environ.update({"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    assert init_distributed("cpu") == (rank, world)
    try:
        tr, va = datasets(8)
        d, p = tiny_nets(seed=rank)  # different initial weights: DDP must broadcast rank 0's
        res = train(d, p, tr, va, out_dir, options(epoch_size=2, batch_size=1))
        flat = torch.cat([t.detach().flatten() for t in list(d.parameters()) + list(p.parameters())])
        torch.save({"params": flat, "losses": res.losses}, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_processes_gloo(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    mp.start_processes(_ddp_worker, args=(2, _free_port(), str(out)), nprocs=2, join=True,
                       start_method="fork")
    r0, r1 = (torch.load(out / f"rank{r}.pt") for r in (0, 1))
    torch.testing.assert_close(r0["params"], r1["params"], rtol=0, atol=0)  # synchronised updates
    assert len(r0["losses"]) == len(r1["losses"]) == 2
    assert r0["losses"] != r1["losses"]  # each rank trained on its own share of the draws
    assert (out / "last.pth").is_file() and (out / "resume.pt").is_file()
    assert not list(out.glob("*.tmp"))


def test_tensorboard_events_written(tmp_path):
    pytest.importorskip("tensorboard")
    tr, va = datasets(6)
    train(*tiny_nets(), tr, va, tmp_path, options(epoch_size=2, tensorboard=True, log_every=1))
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


def test_validate_first_logs_the_initial_networks_as_epoch_0(tmp_path):
    tr, va = datasets()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain = train(*tiny_nets(), tr, va, tmp_path / "a", options(epochs=1, epoch_size=3))
    res = train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=1, epoch_size=3, validate_first=True))
    assert res.losses == plain.losses  # validating first changes nothing of the training
    assert len(res.val_history) == 2 and res.val_history[1] == plain.val_history[0]
    rows = (tmp_path / "b" / "val.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith("0,0,") and rows[2].startswith("1,3,")
    before, after = res.val_history[0]["abs_rel"], res.val_history[1]["abs_rel"]
    assert math.isfinite(before) and before != after
    # not repeated when resuming
    more = train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=2, epoch_size=3, validate_first=True),
                 resume=True)
    assert len(more.val_history) == 1
    assert len((tmp_path / "b" / "val.csv").read_text().splitlines()) == 4


def test_keep_epochs_writes_one_file_per_epoch(tmp_path):
    tr, va = datasets()
    res = train(*tiny_nets(), tr, va, tmp_path, options(epochs=2, epoch_size=2, keep_epochs=True))
    files = sorted(p.name for p in tmp_path.glob("epoch_*.pth"))
    assert files == ["epoch_001.pth", "epoch_002.pth"]

    def load(path):
        payload = torch.load(path, map_location="cpu", weights_only=True)
        return payload["meta"], payload["nets"]["pose"]["state_dict"]

    (meta1, first), (meta2, final), (_, last) = load(tmp_path / "epoch_001.pth"), load(tmp_path / "epoch_002.pth"), load(res.last)
    assert (meta1["epoch"], meta1["step"], meta2["epoch"], meta2["step"]) == (1, 2, 2, 4)
    assert all(torch.equal(final[k], last[k]) for k in last)
    assert any(not torch.equal(final[k], first[k]) for k in first)
    plain = tmp_path / "plain"
    plain.mkdir()
    train(*tiny_nets(), tr, va, plain, options(epochs=1, epoch_size=2))
    assert not list(plain.glob("epoch_*.pth"))


def test_best_follows_the_odometry_callable_when_selected_by_it(tmp_path):
    tr, va = datasets()
    errors = iter([7.0, 3.0, 5.0])  # epochs 1-3: the second is best
    calls = []

    def odometry(pose_net):
        calls.append(pose_net.training)
        return {"odometry_t_err": next(errors), "odometry_t_err_x": 1.0}

    res = train(*tiny_nets(), tr, va, tmp_path, options(epochs=3, epoch_size=2, select_by="odometry"),
                odometry=odometry)
    assert len(calls) == 3
    meta = torch.load(tmp_path / "best.pth", map_location="cpu", weights_only=True)["meta"]
    assert meta["epoch"] == 2 and meta["val"]["score_name"] == "odometry_t_err" and meta["val"]["score"] == 3.0
    assert math.isfinite(meta["val"]["abs_rel"])  # the depth metrics are still there
    assert res.best_metric == ("odometry_t_err", 3.0)
    header = (tmp_path / "val.csv").read_text().splitlines()[0].split(",")
    assert "odometry_t_err" in header and "odometry_t_err_x" in header and "abs_rel" in header
    # by default best.pth follows abs_rel, and the odometry is only logged
    other = tmp_path / "other"
    other.mkdir()
    errors = iter([1.0, 9.0])
    res = train(*tiny_nets(), tr, va, other, options(epochs=2, epoch_size=2), odometry=odometry)
    assert res.best_metric[0] == "abs_rel" and "odometry_t_err" in res.val_history[-1]
    from frontend.errors import CheckpointError

    with pytest.raises(CheckpointError, match="follows 'score', not 'odometry'"):
        train(*tiny_nets(), tr, va, other, options(epochs=3, epoch_size=2, select_by="odometry"),
              odometry=odometry, resume=True)


def test_select_by_odometry_needs_the_callable(tmp_path):
    tr, va = datasets()
    with pytest.raises(FrontendError, match="'odometry' needs an odometry callable"):
        train(*tiny_nets(), tr, va, tmp_path, options(select_by="odometry"))
    with pytest.raises(FrontendError, match="select_by"):
        options(select_by="t_err")


def _state(path, net):
    return torch.load(path, map_location="cpu", weights_only=True)["nets"][net]["state_dict"]


def test_last_pth_holds_the_trained_weights(tmp_path):
    tr, va = datasets()
    d_net, p_net = tiny_nets()
    res = train(d_net, p_net, tr, va, tmp_path, options(epochs=1, epoch_size=2))
    saved = _state(res.last, "pose")
    assert all(torch.equal(saved[k], v) for k, v in p_net.state_dict().items())


def test_seed_and_meta_are_arguments_of_train_not_options():

    names = {f.name for f in dataclasses.fields(TrainOptions)}
    assert not names & {"seed", "meta", "ema_decay"}
    assert TrainOptions().optim.val_samples == 200 and TrainOptions().lr_milestones == ()


def _mean_state(paths, net):
    states = [_state(p, net) for p in paths]
    return {k: sum(s[k].double() for s in states) / len(states) for k, v in states[0].items() if v.is_floating_point()}


def test_average_from_saves_and_validates_the_mean_of_the_epoch_ends(tmp_path):
    """average.pth after epoch e >= average_from holds the mean of the networks at the ends of
    epochs average_from..e (weights and batch-norm statistics), validated and logged each time;
    training, last.pth and best.pth are unaffected."""
    tr, va = datasets()
    seen, phases = [], []

    def odometry(pose_net):
        seen.append({k: v.clone() for k, v in pose_net.state_dict().items()})
        return {"odometry_t_err": float(len(seen))}

    res = train(*tiny_nets(), tr, va, tmp_path, options(epochs=3, epoch_size=2, keep_epochs=True, average_from=2),
                odometry=odometry, progress=lambda p: phases.append((p.phase, p.epoch)))
    assert res.average == tmp_path / "average.pth" and res.average_epochs == [2, 3]
    epochs = [tmp_path / f"epoch_00{i}.pth" for i in (2, 3)]
    for net in ("depth", "pose"):
        expect, saved = _mean_state(epochs, net), _state(res.average, net)
        for k, v in expect.items():
            assert torch.allclose(saved[k].double(), v, rtol=1e-6, atol=1e-7), (net, k)
        assert any(not torch.equal(saved[k], _state(epochs[1], net)[k]) for k in expect), net
    assert all(torch.equal(seen[-1][k], _state(res.average, "pose")[k]) for k in seen[-1])  # validated
    # 3 epochs + the average of epochs 2-3; the average of epoch 2 alone is epoch 2's networks
    # and takes their metrics instead of validating them again
    assert len(seen) == 4
    assert res.average_history[0]["odometry_t_err"] == res.val_history[1]["odometry_t_err"] == 2.0
    meta = torch.load(res.average, map_location="cpu", weights_only=True)["meta"]
    assert meta["averaged_epochs"] == [2, 3] and meta["epoch"] == 3 and meta["val"]["odometry_t_err"] == 4.0
    assert [e for ph, e in phases if ph == "average"] == [2, 3]
    val_phases = [(ph, e) for ph, e in phases if ph != "train"]  # each epoch's own first, then the average
    assert val_phases == [("val", 1), ("val", 2), ("average", 2), ("val", 3), ("average", 3)]
    rows = (tmp_path / "val_average.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,step,") and [r.split(",")[:2] for r in rows[1:]] == [["2", "4"], ["3", "6"]]
    assert len(res.average_history) == 2 and math.isfinite(res.average_history[0]["abs_rel"])
    assert len((tmp_path / "val.csv").read_text().splitlines()) == 4  # the epochs' own rows only
    # off by default: no file, no log
    plain = tmp_path / "plain"
    plain.mkdir()
    res = train(*tiny_nets(), tr, va, plain, options(epochs=2, epoch_size=2))
    assert res.average is None and not (plain / "average.pth").exists() and not (plain / "val_average.csv").exists()


def test_average_resume_continues_exactly_and_refuses_a_changed_start(tmp_path):
    tr, va = datasets()
    for sub in ("a", "b", "c"):
        (tmp_path / sub).mkdir()
    full = train(*tiny_nets(), tr, va, tmp_path / "a", options(epochs=3, epoch_size=2, average_from=1))
    train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=2, epoch_size=2, average_from=1))
    assert load_resume_state(tmp_path / "b" / "resume.pt")["average_epochs"] == [1, 2]
    rest = train(*tiny_nets(seed=4), tr, va, tmp_path / "b", options(epochs=3, epoch_size=2, average_from=1),
                 resume=True)
    assert rest.average_epochs == [1, 2, 3]
    for net in ("depth", "pose"):
        a, b = _state(full.average, net), _state(rest.average, net)
        assert all(torch.equal(a[k], b[k]) for k in a), net
    assert (tmp_path / "a" / "val_average.csv").read_text() == (tmp_path / "b" / "val_average.csv").read_text()
    from frontend.errors import CheckpointError

    with pytest.raises(CheckpointError, match=r"averages epochs from 1, not from 2 \(train.average_from\)"):
        train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=3, epoch_size=2, average_from=2), resume=True)
    # a run that kept no average cannot start one at an epoch it has passed; later it can
    train(*tiny_nets(), tr, va, tmp_path / "c", options(epochs=1, epoch_size=2))
    with pytest.raises(CheckpointError, match="kept no average of its epochs.*scslam weights average"):
        train(*tiny_nets(), tr, va, tmp_path / "c", options(epochs=2, epoch_size=2, average_from=1), resume=True)
    later = train(*tiny_nets(), tr, va, tmp_path / "c", options(epochs=3, epoch_size=2, average_from=2), resume=True)
    assert later.average_epochs == [2, 3]


def test_average_from_out_of_range_is_refused():
    for bad in (-1, 4):
        with pytest.raises(FrontendError, match=r"TrainOptions.average_from: expected 0 \(off\) or an epoch in 1..3"):
            options(epochs=3, average_from=bad)


# ------------------------------------------------------------------------------------------
# The epipolar rotation prior (LossConfig.rotation_weight)
# ------------------------------------------------------------------------------------------


def _batch_with_priors(seed: int = 0):
    from torch.utils.data import default_collate

    tr, _ = datasets()
    batch = default_collate([tr[(i, seed, i)] for i in range(2)])
    yaw = torch.tensor(0.01)
    R = torch.tensor([[torch.cos(yaw), 0.0, torch.sin(yaw)], [0.0, 1.0, 0.0], [-torch.sin(yaw), 0.0, torch.cos(yaw)]])
    batch["rot_prior"] = R.expand(2, 2, 3, 3).clone()
    batch["rot_valid"] = torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    return batch


def test_rotation_prior_is_added_to_the_total_with_its_weight():
    from frontend.losses import rotation_prior_loss
    from frontend.train import SCDepthModel, compute_loss

    batch = _batch_with_priors()
    model = SCDepthModel(*tiny_nets())
    base = compute_loss(model, batch, LossConfig(min_valid=0))
    assert float(base.rotation) == 0.0  # off: the paper's objective
    terms = compute_loss(model, batch, LossConfig(min_valid=0, rotation_weight=2.0))
    with torch.no_grad():
        _, _, poses, poses_inv = model(batch["tgt"], batch["refs"])
    want = rotation_prior_loss(poses, poses_inv, batch["rot_prior"], batch["rot_valid"])
    torch.testing.assert_close(terms.rotation, want)
    assert float(want) > 0.004  # the tiny PoseNet turns by far less than the prior's 0.01 rad
    torch.testing.assert_close(terms.total, base.total + 2.0 * want)
    # warping with the priors' rotations: the paper's terms are those of the swapped poses, and
    # the prior term still compares PoseNet's own rotations
    from frontend.losses import sc_depth_loss, with_prior_rotations

    warped = compute_loss(model, batch, LossConfig(min_valid=0, rotation_weight=2.0, rotation_in_warp=True))
    with torch.no_grad():
        tgt_depths, ref_depths, _, _ = model(batch["tgt"], batch["refs"])
    wp, wpi = with_prior_rotations(poses, poses_inv, batch["rot_prior"], batch["rot_valid"])
    ref = sc_depth_loss(batch["tgt"], list(batch["refs"].unbind(1)), batch["K"], tgt_depths, ref_depths, wp, wpi,
                        LossConfig(min_valid=0))
    torch.testing.assert_close(warped.photo, ref.photo)
    assert not torch.isclose(warped.photo, terms.photo)
    torch.testing.assert_close(warped.rotation, want)
    del batch["rot_prior"]
    with pytest.raises(FrontendError, match="rotation_weight > 0 needs batches with rotation priors"):
        compute_loss(model, batch, LossConfig(min_valid=0, rotation_weight=1.0))


def test_run_with_the_rotation_prior_logs_it_and_resumes_states_from_before_it(tmp_path):
    from frontend.epipolar import EpipolarConfig

    src = corridor_source(10)
    tr = SnippetDataset([src], augment=AugmentConfig(), seed=0,
                        rotation_prior=EpipolarConfig(chain=False, min_parallax=0.0, min_inliers=8))
    va = SnippetDataset([src], with_depth=True)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    res = train(*tiny_nets(), tr, va, tmp_path / "a", options(loss=LossConfig(min_valid=0, rotation_weight=1.0)))
    assert all(math.isfinite(x) for x in res.losses)
    rows = (tmp_path / "a" / "log.csv").read_text().splitlines()
    assert rows[0].split(",")[-1] == "rotation" and len(rows) == 4
    assert all(math.isfinite(float(r.split(",")[-1])) for r in rows[1:])
    assert any(float(r.split(",")[-1]) > 0 for r in rows[1:])  # the corridor pairs have priors
    # photometric validation (no ground-truth depth) scores the paper's objective, without priors
    (tmp_path / "c").mkdir()
    res = train(*tiny_nets(), tr, SnippetDataset([src]), tmp_path / "c",
                options(loss=LossConfig(min_valid=0, rotation_weight=1.0, rotation_in_warp=True)))
    assert res.best_metric[0] == "photo" and res.val_history[0]["photo"] > 0
    # a resume.pt written before the option existed has no rotation_weight: it resumes as 0
    tr0, va0 = datasets()
    train(*tiny_nets(), tr0, va0, tmp_path / "b", options())
    state_path = tmp_path / "b" / "resume.pt"
    state = torch.load(state_path, weights_only=False)
    del state["options"]["loss"]["rotation_weight"]
    torch.save(state, state_path)
    more = train(*tiny_nets(), tr0, va0, tmp_path / "b", options(epochs=2), resume=True)
    assert more.epochs_done == 2
    assert "rotation" not in (tmp_path / "b" / "log.csv").read_text().splitlines()[0]


# ------------------------------------------------------------------------------------------
# Disk use: one copy of equal weights files, no copy of the networks in an epoch-end resume.pt
# ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_best_and_epoch_files_of_the_last_epoch_are_one_file_with_last(tmp_path):
    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import load_depth_net

    w, h = 64, 64
    Kr = np.array([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    ds = SnippetDataset([[(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), Kr) for _ in range(3)]])
    torch.manual_seed(0)
    d = build_depth_net()
    res = train(d, build_pose_net(), ds, None, tmp_path, options(epochs=2, epoch_size=1, batch_size=1,
                                                                 keep_epochs=True), meta={"width": w, "height": h})
    last, best = tmp_path / "last.pth", tmp_path / "best.pth"
    assert res.best == best and os.path.samefile(best, last) and os.path.samefile(tmp_path / "epoch_002.pth", last)
    # epoch 1's file is its own: last.pth was replaced by a new file, not rewritten in place
    assert not os.path.samefile(tmp_path / "epoch_001.pth", last)
    assert load_depth_net(tmp_path / "epoch_001.pth")[1]["step"] == 1
    assert len({p.stat().st_ino for p in tmp_path.glob("*.pth")}) == 2  # four names, two files on disk
    net, meta = load_depth_net(best)
    assert meta["step"] == 2
    x = ds[0]["tgt"][None]
    d.eval()
    torch.testing.assert_close(net.depth(x), d.depth(x))
    assert not (tmp_path / "resume_nets.pth").exists()


def test_epoch_end_resume_state_holds_no_copy_of_the_networks(tmp_path):
    import io

    tr, va = datasets()
    train(*tiny_nets(), tr, va, tmp_path, options(epoch_size=3))
    state = load_resume_state(tmp_path / "resume.pt")
    assert state["nets_from"] == str(tmp_path / "last.pth") and state["nets_step"] == 3
    raw = torch.load(tmp_path / "resume.pt", weights_only=False)
    assert "depth" not in raw and "pose" not in raw and "optimizer" in raw
    # what the same state took with the networks in it (the format before)
    before = io.BytesIO()
    torch.save({**raw, "depth": state["depth"], "pose": state["pose"]}, before)
    nets_bytes = sum(v.numel() * v.element_size() for k in ("depth", "pose") for v in state[k].values())
    after = (tmp_path / "resume.pt").stat().st_size
    assert before.getbuffer().nbytes - after >= nets_bytes, (before.getbuffer().nbytes, after, nets_bytes)
    # the resume.pt alone, away from its last.pth: refused, naming the file it needs
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "resume.pt").write_bytes((tmp_path / "resume.pt").read_bytes())
    with pytest.raises(CheckpointError, match=r"resume\.pt: takes the networks of step 3 from last\.pth"):
        load_resume_state(alone / "resume.pt")


def test_resume_after_a_stop_between_last_pth_and_resume_pt(tmp_path, monkeypatch):
    """last.pth of epoch 2 written, its resume.pt not (disk full): the state of epoch 1 still
    resumes exactly, from the networks kept for it."""
    import frontend.train as ft

    tr, va = datasets()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    full = train(*tiny_nets(), tr, va, tmp_path / "a", options(epochs=3, epoch_size=3))
    train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=1, epoch_size=3))
    real_save = ft.save_training_state

    def full_disk(obj, path):
        raise CheckpointError(f"{path}: cannot write the training state (No space left on device)")

    monkeypatch.setattr(ft, "save_training_state", full_disk)
    with pytest.raises(CheckpointError, match="No space left"):
        train(*tiny_nets(), tr, va, tmp_path / "b", options(epochs=2, epoch_size=3), resume=True)
    monkeypatch.setattr(ft, "save_training_state", real_save)
    b = tmp_path / "b"
    assert torch.load(b / "last.pth", weights_only=True)["meta"]["step"] == 6
    assert load_resume_state(b / "resume.pt")["nets_from"] == str(b / "resume_nets.pth")
    rest = train(*tiny_nets(seed=9), tr, va, b, options(epochs=3, epoch_size=3), resume=True)
    assert rest.losses == full.losses[3:]
    assert not (b / "resume_nets.pth").exists()


# ------------------------------------------------------------------------------------------
# The teacher's poses in the warp (LossConfig.teacher_in_warp): the depth learns alone
# ------------------------------------------------------------------------------------------


def test_teacher_in_warp_takes_the_batchs_poses_and_leaves_posenet_out():
    from frontend.geometry import pose_vec2mat
    from frontend.losses import sc_depth_loss
    from frontend.train import SCDepthModel, compute_loss

    batch = _batch_with_priors()
    del batch["rot_prior"], batch["rot_valid"]
    P = pose_vec2mat(torch.tensor([[0.0, 0.0, -0.3, 0.0, 0.01, 0.0], [0.0, 0.0, 0.3, 0.0, -0.01, 0.0]]))
    batch["teacher"] = P.expand(2, 2, 4, 4).clone()  # per snippet: T_ref_tgt of both references
    batch["teacher_valid"] = torch.ones(2, 2)
    depth, pose = tiny_nets()
    calls = []
    pose.register_forward_hook(lambda *args: calls.append(1))
    model = SCDepthModel(depth, pose)
    terms = compute_loss(model, batch, LossConfig(min_valid=0, teacher_in_warp=True))
    assert not calls  # PoseNet is not run
    with torch.no_grad():
        tgt_depths, ref_depths, _, _ = model(batch["tgt"], batch["refs"], with_poses=False)
    poses = list(batch["teacher"].unbind(1))
    want = sc_depth_loss(batch["tgt"], list(batch["refs"].unbind(1)), batch["K"], tgt_depths, ref_depths, poses,
                         [torch.linalg.inv(p) for p in poses], LossConfig(min_valid=0))
    torch.testing.assert_close(terms.total, want.total)
    terms.total.backward()
    assert all(p.grad is None for p in pose.parameters())  # only the depth learns
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in depth.parameters())
    batch["teacher_valid"][1, 0] = 0.0
    with pytest.raises(FrontendError, match="teacher_in_warp needs a teacher pose for every pair"):
        compute_loss(model, batch, LossConfig(min_valid=0, teacher_in_warp=True))
    with pytest.raises(FrontendError, match="teacher_in_warp: PoseNet is not run"):
        LossConfig(teacher_in_warp=True, teacher_weight=0.1)
