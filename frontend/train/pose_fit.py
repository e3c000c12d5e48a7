"""Fit PoseNet's decoder to a teacher's frame-to-frame motion of one sequence (encoder frozen).

The tracker asks PoseNet for ``pose_net(I_t, I_t+1)`` of consecutive frames. Given a teacher
trajectory of those very frames (in scslam: the tracker's own geometric refinement, run with the
adapted depth, which needs no labels), :func:`fit_pose_decoder` runs the encoder once over every
consecutive pair (inference mode: the batch-norm running statistics are the ones the tracker
uses), keeps the last feature map, and trains only the decoder (a 1x1 squeeze, two 3x3 convs and
a 1x1 conv at 1/32 resolution: about 1.3 M parameters, no batch norm) to give the teacher's
``T_t+1_t``. That costs seconds where training the whole network costs minutes, and the
per-pair error it leaves is far below the motion of a 30 Hz hand-held camera, which the
photometric loss alone teaches PoseNet poorly.

The loss per pair is the L1 norm of the translation error over the teacher's median translation
plus the L1 norm of the small-angle rotation error over the teacher's median rotation angle, so
that both count alike whatever the depth units.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import nn

from frontend.errors import FrontendError
from frontend.geometry import pose_vec2mat
from frontend.losses import pose_errors_l1

#: Smallest rotation scale of the loss (radians): a teacher standing still must not divide by 0.
MIN_ROTATION_SCALE = math.radians(0.01)


@dataclass
class PoseFitResult:
    """What :func:`fit_pose_decoder` did: the loss over all pairs before the first update and
    after the last, the mean training loss of each epoch, the pairs and the seconds."""

    loss_before: float = math.nan
    loss_after: float = math.nan
    losses: list[float] = field(default_factory=list)
    pairs: int = 0
    seconds: float = 0.0


def pair_features(pose_net: nn.Module, frames: torch.Tensor, reverse: bool = False,
                  batch_size: int = 16) -> torch.Tensor:
    """Last encoder feature map of every consecutive pair ``(frames[t], frames[t + 1])``
    (``reverse``: of ``(frames[t + 1], frames[t])``).

    Args:
        frames: ``(N, 3, H, W)`` normalised images in time order.

    Returns:
        ``(N - 1, C, H / 32, W / 32)`` features, computed in inference mode.
    """
    was = pose_net.training
    pose_net.eval()
    out = []
    try:
        with torch.inference_mode():
            for s in range(0, frames.shape[0] - 1, batch_size):
                b = frames[s + 1:s + 1 + batch_size]
                a = frames[s:s + b.shape[0]]
                out.append(pose_net.encoder(torch.cat([b, a] if reverse else [a, b], 1))[-1])
    finally:
        pose_net.train(was)
    return torch.cat(out).clone()  # inference tensors cannot be saved for backward


def encode_pairs(pose_net: nn.Module, frames: torch.Tensor, both_directions: bool = True) -> torch.Tensor:
    """Encoder features of every consecutive pair of ``frames`` (:func:`pair_features`), then,
    with ``both_directions``, of every reversed pair: what :func:`fit_pose_decoder` trains on,
    ``(P, C, H / 32, W / 32)`` with ``P = N - 1`` or ``2 (N - 1)``. A fit of the same frames
    with the same encoder (e.g. to a second teacher) can take them instead of the frames."""
    feats = pair_features(pose_net, frames)
    if both_directions:
        feats = torch.cat([feats, pair_features(pose_net, frames, reverse=True)])
    return feats


def motion_scales(targets: torch.Tensor) -> tuple[float, float]:
    """Median translation norm and median rotation angle (radians) of ``(P, 4, 4)`` motions."""
    t = targets[:, :3, 3].norm(dim=1)
    cos = ((targets[:, 0, 0] + targets[:, 1, 1] + targets[:, 2, 2] - 1.0) / 2.0).clamp(-1.0, 1.0)
    t_scale = float(t.median())
    r_scale = max(float(torch.acos(cos).median()), MIN_ROTATION_SCALE)
    return max(t_scale, 1e-12), r_scale


def pose_fit_loss(T: torch.Tensor, P: torch.Tensor, t_scale: float, r_scale: float) -> torch.Tensor:
    """Mean over pairs of ``|t - t_P|_1 / t_scale + |vee(skew(R_P^T R))|_1 / r_scale``
    (:func:`frontend.losses.pose_errors_l1`).

    Args:
        T: ``(B, 4, 4)`` predicted motions; P: ``(B, 4, 4)`` the teacher's.
    """
    trans, rot = pose_errors_l1(T, P)
    return (trans / t_scale + rot / r_scale).mean()


def fit_pose_decoder(
    pose_net: nn.Module,
    frames: torch.Tensor | None,
    targets: torch.Tensor,
    *,
    features: torch.Tensor | None = None,
    epochs: int = 30,
    lr: float = 3e-4,
    batch_size: int = 64,
    seed: int = 0,
    both_directions: bool = True,
    progress: Callable[[int, float], None] | None = None,
) -> PoseFitResult:
    """Train ``pose_net.decoder`` so that ``pose_net(frames[t], frames[t + 1])`` gives
    ``targets[t]`` (and, with ``both_directions``, ``pose_net(frames[t + 1], frames[t])`` its
    inverse, as the photometric loss asks of PoseNet both ways); the encoder is not changed.

    Args:
        pose_net: a PoseNet with ``encoder`` (returning a list of feature maps) and ``decoder``
            (last feature map -> ``(B, 6)`` pose vector), as :class:`PoseResNet`.
        frames: ``(N, 3, H, W)`` normalised images in time order, ``N >= 2``; None with
            ``features``.
        targets: ``(N - 1, 4, 4)`` teacher motions ``T_t+1_t`` (float).
        features: the pairs' encoder features from :func:`encode_pairs` (same frames, same
            encoder, same ``both_directions``) instead of ``frames``: the encoder does not run.
        epochs: passes over the pairs; lr: Adam learning rate; batch_size: pairs per step (64 is faster an
            epoch than 32 on 2 CPU cores and fits as well; experiments/README.md).
        progress: called with ``(epoch, mean loss)`` after every epoch.

    Returns:
        :class:`PoseFitResult`; the network is left in the mode it came in.

    Raises:
        FrontendError: shapes that do not match, or a network without encoder and decoder.
    """
    _check_fit_inputs(pose_net, frames, targets, features, both_directions)
    t0 = time.perf_counter()
    feats = encode_pairs(pose_net, frames, both_directions) if features is None else features
    targets = targets.to(feats.device, torch.float32)
    if both_directions:
        targets = torch.cat([targets, torch.linalg.inv(targets)])
    pairs = feats.shape[0]
    fit = _DecoderFit(pose_net.decoder, feats, targets, *motion_scales(targets))
    decoder = pose_net.decoder
    was = decoder.training
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(decoder.parameters(), lr=lr)
    result = PoseFitResult(pairs=pairs)
    decoder.train()
    try:
        result.loss_before = fit.loss_of_all()
        for epoch in range(epochs):
            result.losses.append(fit.epoch(opt, torch.randperm(pairs, generator=gen).split(batch_size)))
            if progress is not None:
                progress(epoch + 1, result.losses[-1])
        result.loss_after = fit.loss_of_all()
    finally:
        decoder.train(was)
    result.seconds = time.perf_counter() - t0
    return result


def _check_fit_inputs(pose_net: nn.Module, frames: torch.Tensor | None, targets: torch.Tensor,
                      features: torch.Tensor | None, both_directions: bool) -> None:
    """Refuse (FrontendError) a network without encoder and decoder, or frames / features whose
    shapes do not belong to ``targets``, as :func:`fit_pose_decoder` says."""
    if not (hasattr(pose_net, "encoder") and hasattr(pose_net, "decoder")):
        raise FrontendError(f"fit_pose_decoder: {type(pose_net).__name__} has no encoder and decoder "
                            "(PoseResNet has; PoseExpNet has not)")
    if features is None:
        if frames is None or frames.ndim != 4 or frames.shape[0] < 2 or tuple(targets.shape) != (frames.shape[0] - 1, 4, 4):
            raise FrontendError("fit_pose_decoder: expected frames (N >= 2, 3, H, W) and targets (N - 1, 4, 4), got "
                                f"{None if frames is None else tuple(frames.shape)} and {tuple(targets.shape)}")
    elif features.ndim != 4 or features.shape[0] != targets.shape[0] * (2 if both_directions else 1) \
            or tuple(targets.shape[1:]) != (4, 4):
        raise FrontendError(f"fit_pose_decoder: features {tuple(features.shape)} do not belong to targets "
                            f"{tuple(targets.shape)} ({'both directions' if both_directions else 'one direction'})")


class _DecoderFit:
    """The loss of PoseNet's decoder on the pairs' features against the teacher's motions, and
    one epoch of Adam on it (:func:`fit_pose_decoder`)."""

    def __init__(self, decoder: nn.Module, feats: torch.Tensor, targets: torch.Tensor, t_scale: float,
                 r_scale: float) -> None:
        self.decoder, self.feats, self.targets = decoder, feats, targets
        self.t_scale, self.r_scale = t_scale, r_scale

    def loss_of(self, idx: torch.Tensor) -> torch.Tensor:
        """The mean loss of the pairs ``idx``."""
        pred = pose_vec2mat(self.decoder(self.feats[idx]).float())
        return pose_fit_loss(pred, self.targets[idx], self.t_scale, self.r_scale)

    def loss_of_all(self) -> float:
        """The mean loss over every pair, without gradients, 256 pairs at a time."""
        pairs = self.feats.shape[0]
        with torch.no_grad():
            return float(sum(self.loss_of(idx) * len(idx) for idx in torch.arange(pairs).split(256)) / pairs)

    def epoch(self, opt: torch.optim.Optimizer, batches) -> float:
        """One step of ``opt`` per batch of pair indices; returns the epoch's mean training loss."""
        total = 0.0
        for idx in batches:
            loss = self.loss_of(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        return total / self.feats.shape[0]
