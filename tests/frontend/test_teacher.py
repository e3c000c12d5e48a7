"""The teacher's pose term (not in the paper; ``scslam adapt`` uses it to carry the tracker's
geometric refinement into PoseNet), the snippets that carry teacher poses, and the training time
budget ``TrainOptions.max_minutes``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_train import corridor_source, options, tiny_nets, train

from frontend.augment import AugmentConfig
from frontend.data import SnippetDataset
from frontend.errors import FrontendError
from frontend.geometry import pose_vec2mat
from frontend.losses import LossConfig, teacher_pose_loss

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def forward_path(n: int, step: float = 0.15) -> np.ndarray:
    """``T_world_cam`` of a camera moving forward by ``step`` along z, yawing slowly."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 0.01 * i
        poses[i, :3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        poses[i, 2, 3] = step * i
    return poses


def test_the_teacher_term_is_zero_at_the_teacher_and_grows_with_the_error():
    vec = torch.tensor([[0.01, 0.0, 0.3, 0.0, 0.02, 0.0]], dtype=torch.float64)
    T = pose_vec2mat(vec)
    teacher, valid = T[:, None], torch.ones(1, 1, dtype=torch.float64)
    scales = torch.tensor([[0.3, 0.02]], dtype=torch.float64)
    assert float(teacher_pose_loss([T], [torch.linalg.inv(T)], teacher, valid, scales)) < 1e-9
    errs = []
    for d in (0.01, 0.03, 0.09):
        v = vec.clone().requires_grad_(True)
        off = v + torch.tensor([[0.0, 0.0, d, 0.0, d / 10, 0.0]], dtype=torch.float64)
        Tp = pose_vec2mat(off)
        loss = teacher_pose_loss([Tp], [torch.linalg.inv(Tp)], teacher, valid, scales)
        loss.backward()
        assert v.grad is not None and float(v.grad.abs().sum()) > 0
        errs.append(float(loss.detach()))
    assert errs[0] < errs[1] < errs[2]
    # a pair without a teacher pose does not count
    none = teacher_pose_loss([Tp.detach()], [torch.linalg.inv(Tp.detach())], teacher, valid * 0, scales)
    assert float(none) == 0.0
    with pytest.raises(FrontendError, match="teacher_pose_loss"):
        teacher_pose_loss([T], [T], teacher[:, :, :3], valid, scales)


def test_snippets_carry_the_teacher_relative_poses():
    src = corridor_source(9)
    poses = forward_path(9)
    poses[6] = np.nan  # a frame the teacher has no pose for
    ds = SnippetDataset([src], skip=2, teacher=[poses], augment=AugmentConfig(flip=False))
    item = ds[(2, 0, 0)]  # target frame 4, references 2 and 6
    s, i, k = ds.samples[2]
    assert (i, k) == (4, 2)
    expected = np.linalg.inv(poses[2]) @ poses[4]  # T_ref_tgt
    np.testing.assert_allclose(item["teacher"][0].numpy(), expected, atol=1e-6)
    assert item["teacher_valid"].tolist() == [1.0, 0.0]
    t_scale, r_scale = item["teacher_scales"].tolist()
    assert t_scale == pytest.approx(0.30, rel=1e-3) and r_scale == pytest.approx(0.02, rel=1e-3)
    with pytest.raises(FrontendError, match="must not flip"):
        SnippetDataset([src], teacher=[poses], augment=AugmentConfig(flip=True))
    with pytest.raises(FrontendError, match=r"expected \(9, 4, 4\)"):
        SnippetDataset([src], teacher=[poses[:5]])


def test_training_with_a_teacher_pulls_posenet_towards_it(tmp_path):
    src = corridor_source(10)
    teacher = forward_path(10, step=0.15)
    ds = SnippetDataset([src], teacher=[teacher], augment=AugmentConfig(flip=False), seed=0)
    d, p = tiny_nets()
    opts = options(epochs=1, epoch_size=40, lr=1e-2, loss=LossConfig(min_valid=0, teacher_weight=1.0))
    res = train(d, p, ds, None, tmp_path, opts)
    rows = (tmp_path / "log.csv").read_text().splitlines()
    header = rows[0].split(",")
    col = header.index("teacher")
    teach = [float(r.split(",")[col]) for r in rows[1:]]
    assert all(math.isfinite(x) for x in res.losses)
    assert np.mean(teach[-5:]) < 0.7 * np.mean(teach[:5]), (teach[:5], teach[-5:])
    (tmp_path / "plain").mkdir()
    with pytest.raises(FrontendError, match="teacher poses"):  # the term needs snippets that carry them
        train(*tiny_nets(), SnippetDataset([src]), None, tmp_path / "plain", opts)


def test_max_minutes_closes_the_epoch_early(tmp_path):
    src = corridor_source(10)
    d, p = tiny_nets()
    res = train(d, p, SnippetDataset([src]), SnippetDataset([src], with_depth=True), tmp_path,
                options(epochs=3, epoch_size=50, max_minutes=1e-6))
    assert res.steps == 1 and res.epochs_done == 1  # one step, then the epoch is validated and written
    assert (tmp_path / "last.pth").is_file() and len(res.val_history) == 1
    with pytest.raises(FrontendError, match="max_minutes"):
        options(max_minutes=-1.0)
