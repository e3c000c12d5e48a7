"""The networks run as one module and the loss of one batch: what a training step computes."""

from __future__ import annotations

import torch
from torch import nn

from frontend.config import LossConfig
from frontend.errors import FrontendError
from frontend.geometry import pose_vec2mat
from frontend.losses import (
    LossTerms,
    rotation_prior_loss,
    sc_depth_loss,
    teacher_pose_loss,
    with_prior_rotations,
)


class SCDepthModel(nn.Module):
    """Depth and pose networks run as one module (so DDP sees a single forward).

    ``forward(tgt, refs)`` returns, for ``tgt: (B, 3, H, W)`` and ``refs: (B, R, 3, H, W)``:
    ``(tgt_depths, ref_depths, poses, poses_inv)`` with ``tgt_depths`` a list of ``(B, 1, h, w)``
    depths per scale (finest first), ``ref_depths`` one such list per reference, and ``poses`` /
    ``poses_inv`` lists of ``(B, 4, 4)`` ``T_ref_tgt`` / ``T_tgt_ref`` from PoseNet run both ways.
    Depths and poses are float32 even under autocast.
    """

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, num_scales: int = 1,
                 channels_last: bool = False, freeze_bn: bool = False):
        super().__init__()
        self.depth_net, self.pose_net, self.num_scales = depth_net, pose_net, num_scales
        self.channels_last = channels_last
        self.freeze_bn = freeze_bn

    def train(self, mode: bool = True) -> SCDepthModel:
        """As :meth:`torch.nn.Module.train`; with ``freeze_bn`` the batch-norm layers stay in
        eval mode (their running statistics are kept; their scales and shifts still learn)."""
        super().train(mode)
        if self.freeze_bn and mode:
            for m in self.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self

    def depths(self, x: torch.Tensor) -> list[torch.Tensor]:
        disps = self.depth_net.disparities(x)[: self.num_scales]
        return [1.0 / d.float() for d in disps]

    def forward(self, tgt: torch.Tensor, refs: torch.Tensor, with_poses: bool = True):
        """The depths and poses above; with ``with_poses`` False, PoseNet is not run and the
        poses are None."""
        ref_list = list(refs.unbind(1))
        if self.channels_last:
            tgt = tgt.contiguous(memory_format=torch.channels_last)
            ref_list = [r.contiguous(memory_format=torch.channels_last) for r in ref_list]
        tgt_depths = self.depths(tgt)
        ref_depths = [self.depths(r) for r in ref_list]
        if not with_poses:
            return tgt_depths, ref_depths, None, None
        poses = [pose_vec2mat(self.pose_net(tgt, r).float()) for r in ref_list]
        poses_inv = [pose_vec2mat(self.pose_net(r, tgt).float()) for r in ref_list]
        return tgt_depths, ref_depths, poses, poses_inv


def autocast_bf16(device: torch.device, enabled: bool):
    """bfloat16 autocast on ``device`` when ``enabled`` (a no-op context otherwise)."""
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


def to_device(batch: dict, device: torch.device) -> dict:
    """Every tensor of a batch on ``device``."""
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def compute_loss(model: nn.Module, batch: dict, cfg: LossConfig, bf16: bool = False) -> LossTerms:
    """Forward ``model`` (an :class:`SCDepthModel`, maybe DDP-wrapped) on a batch and return the
    loss terms. The batch (``tgt (B, 3, H, W)``, ``refs (B, R, 3, H, W)``, ``K (B, 3, 3)``) must
    already be on the model's device."""
    tgt, refs = batch["tgt"], batch["refs"]
    if cfg.teacher_in_warp:
        return _teacher_warp(model, batch, cfg, bf16)
    with autocast_bf16(tgt.device, bf16):
        tgt_depths, ref_depths, poses, poses_inv = model(tgt, refs)
    tgt32, refs32 = tgt.float(), [r.float() for r in refs.unbind(1)]
    with autocast_bf16(tgt.device, False):
        terms = _paper_and_rotation(batch, cfg, tgt32, refs32, tgt_depths, ref_depths, poses, poses_inv)
        if cfg.teacher_weight <= 0:
            return terms
        if "teacher" not in batch:
            raise FrontendError("loss.teacher_weight > 0 needs batches with teacher poses "
                                "(SnippetDataset(teacher=...))")
        teach = teacher_pose_loss(poses, poses_inv, batch["teacher"], batch["teacher_valid"], batch["teacher_scales"])
        return terms._replace(total=terms.total + cfg.teacher_weight * teach, teacher=teach)


def _teacher_warp(model: nn.Module, batch: dict, cfg: LossConfig, bf16: bool) -> LossTerms:
    """The paper's loss with the batch's teacher poses in the warp (``cfg.teacher_in_warp``):
    PoseNet is not run."""
    if "teacher" not in batch or not bool(batch["teacher_valid"].all()):
        raise FrontendError("loss.teacher_in_warp needs a teacher pose for every pair of every snippet "
                            "(SnippetDataset(teacher=...) without missing poses)")
    tgt, refs = batch["tgt"], batch["refs"]
    with autocast_bf16(tgt.device, bf16):
        tgt_depths, ref_depths, _, _ = model(tgt, refs, with_poses=False)
    teacher = batch["teacher"].float()
    poses = list(teacher.unbind(1))
    poses_inv = [torch.linalg.inv(P) for P in poses]
    with autocast_bf16(tgt.device, False):
        return sc_depth_loss(tgt.float(), [r.float() for r in refs.unbind(1)], batch["K"].float(), tgt_depths,
                             ref_depths, poses, poses_inv, cfg)


def _paper_and_rotation(batch: dict, cfg: LossConfig, tgt32, refs32, tgt_depths, ref_depths, poses,
                        poses_inv) -> LossTerms:
    """The paper's loss, with the rotation prior's term where ``cfg.rotation_weight`` asks for it."""
    K = batch["K"]
    if cfg.rotation_weight <= 0:
        return sc_depth_loss(tgt32, refs32, K.float(), tgt_depths, ref_depths, poses, poses_inv, cfg)
    if "rot_prior" not in batch:
        raise FrontendError("loss.rotation_weight > 0 needs batches with rotation priors "
                            "(SnippetDataset(rotation_prior=...))")
    prior = (batch["rot_prior"], batch["rot_valid"])
    warp_poses, warp_poses_inv = with_prior_rotations(poses, poses_inv, *prior) if cfg.rotation_in_warp \
        else (poses, poses_inv)
    terms = sc_depth_loss(tgt32, refs32, K.float(), tgt_depths, ref_depths, warp_poses, warp_poses_inv, cfg)
    rot = rotation_prior_loss(poses, poses_inv, *prior)
    return terms._replace(total=terms.total + cfg.rotation_weight * rot, rotation=rot)
