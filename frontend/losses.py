"""SC-Depth's self-supervised losses (section 3 of the paper).

For a target view ``a`` and a reference view ``b``, with predicted depths ``D_a``, ``D_b`` and the
relative pose ``T_b_a``:

- the reference image is warped into the target view (:func:`frontend.geometry.inverse_warp`),
  giving ``I'_a``, the target depth seen from ``b`` (``D_b^a``, "computed depth") and the
  reference depth sampled at the projections (``D'_b``, "projected depth");
- photometric loss per pixel: ``0.15 * clamp(|I_a - I'_a|, 0, 1) + 0.85 * (1 - SSIM) / 2``
  (SSIM over 3x3 average pools with reflection padding, clamped to ``[0, 1]``), averaged over
  the channels and the valid pixels;
- depth inconsistency ``D_diff = |D_b^a - D'_b| / (D_b^a + D'_b)`` (clamped to ``[0, 1]``); the
  geometry-consistency loss ``L_GC`` is its mean over the valid pixels;
- the self-discovered mask ``M = 1 - D_diff`` weights the photometric loss;
- the auto-mask (Monodepth2) keeps only pixels whose warped error is below the error of the
  unwarped reference, which discards pixels that move with the camera and static frames;
- edge-aware smoothness of the mean-normalised depth, ``mean(|dD| * exp(-|dI|))`` along x and y.

The total is ``L = alpha * L_p^M + beta * L_s + gamma * L_GC``, summed over both reference frames
of a 3-frame snippet and both directions (target to reference and back), and over the scales
used (low-resolution depths are upsampled to the image size, nearest neighbour).

The defaults reproduce SC-SfMLearner's published training recipe: its averaging (a mean over
mask elements that returns zero when fewer than ``min_valid`` elements are valid), its clamps,
and the warp's sampling convention. Images are whatever the caller feeds the networks
(normalised ``(x / 255 - 0.45) / 0.225`` in training), as in the release.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F

from frontend.config import LossConfig
from frontend.errors import FrontendError
from frontend.geometry import inverse_warp

#: SSIM stabilising constants (for images of dynamic range about 1).
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2

DepthScales = torch.Tensor | Sequence[torch.Tensor]



class PairwiseLoss(NamedTuple):
    """Losses and maps of one direction (target ``a`` warped from reference ``b``).

    Attributes:
        photo: scalar masked photometric loss.
        geometry: scalar geometry-consistency loss.
        photo_map: ``(B, C, H, W)`` per-pixel photometric error (after weighting by ``M``).
        depth_diff: ``(B, 1, H, W)`` inconsistency ``D_diff`` in ``[0, 1]``.
        weight_mask: ``(B, 1, H, W)`` self-discovered mask ``M = 1 - D_diff``.
        valid_mask: ``(B, 1, H, W)`` float mask the means were taken over (in-image pixels,
            times the auto-mask when on).
    """

    photo: torch.Tensor
    geometry: torch.Tensor
    photo_map: torch.Tensor
    depth_diff: torch.Tensor
    weight_mask: torch.Tensor
    valid_mask: torch.Tensor


class LossTerms(NamedTuple):
    """The weighted total and its terms (scalars); ``rotation`` is :func:`rotation_prior_loss`
    (0 unless the batch carries rotation priors), ``teacher`` :func:`teacher_pose_loss` (0
    unless the batch carries teacher poses)."""

    total: torch.Tensor
    photo: torch.Tensor
    smooth: torch.Tensor
    geometry: torch.Tensor
    rotation: torch.Tensor | float = 0.0
    teacher: torch.Tensor | float = 0.0


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel ``clamp((1 - SSIM(x, y)) / 2, 0, 1)`` over 3x3 windows.

    Local means, variances and covariance are 3x3 average pools of the reflection-padded images
    (so the output keeps the input size), with ``C1 = 0.01^2`` and ``C2 = 0.03^2``.

    Args:
        x, y: ``(B, C, H, W)`` images (H, W >= 2).

    Returns:
        ``(B, C, H, W)`` dissimilarity in ``[0, 1]`` (0 = identical).
    """
    if x.shape != y.shape or x.dim() != 4:
        raise FrontendError(
            f"ssim_dissimilarity: x and y must both be (B, C, H, W), got {tuple(x.shape)} and {tuple(y.shape)}"
        )
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    cov_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2.0 * mu_x * mu_y + SSIM_C1) * (2.0 * cov_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return ((1.0 - num / den) * 0.5).clamp(0.0, 1.0)


def mean_on_mask(values: torch.Tensor, mask: torch.Tensor, min_valid: int = 10000) -> torch.Tensor:
    """Mean of ``values`` where ``mask`` is 1; 0 when fewer than ``min_valid`` elements are valid.

    The mask is broadcast to ``values`` first, so for a 3-channel image every valid pixel
    counts three times (as in the release). The zero keeps the graph (it is ``0 * values``), so
    ``backward`` still runs and gives zero gradients.

    Args:
        values: ``(B, C, H, W)``.
        mask: ``(B, 1, H, W)`` float in ``{0, 1}``.
        min_valid: smallest number of valid (expanded) elements for a non-zero mean.

    Returns:
        Scalar tensor.
    """
    mask = mask.expand_as(values)
    count = mask.sum()
    if count > min_valid and count > 0:
        return (values * mask).sum() / count
    return (values * 0.0).sum()


def _as_scales(depth: DepthScales, name: str) -> list[torch.Tensor]:
    if isinstance(depth, torch.Tensor):
        return [depth]
    scales = list(depth)
    if not scales or not all(isinstance(d, torch.Tensor) for d in scales):
        raise FrontendError(f"{name}: expected a (B, 1, H, W) tensor or a list of them, one per scale")
    return scales


def pairwise_loss(
    tgt_img: torch.Tensor,
    ref_img: torch.Tensor,
    tgt_depth: torch.Tensor,
    ref_depth: torch.Tensor,
    T_ref_tgt: torch.Tensor,
    K: torch.Tensor,
    cfg: LossConfig | None = None,
) -> PairwiseLoss:
    """Photometric and geometry-consistency losses of the target view reconstructed from one
    reference view.

    Args:
        tgt_img: ``(B, 3, H, W)`` target image ``I_a``.
        ref_img: ``(B, 3, H, W)`` reference image ``I_b``.
        tgt_depth: ``(B, 1, H, W)`` target depth ``D_a``.
        ref_depth: ``(B, 1, H, W)`` reference depth ``D_b``.
        T_ref_tgt: ``(B, 4, 4)`` or ``(B, 3, 4)`` pose mapping target-frame points into the
            reference frame (``pose_vec2mat(pose_net(I_a, I_b))``).
        K: ``(B, 3, 3)`` intrinsics at this resolution.
        cfg: switches (defaults: :class:`LossConfig`).

    Returns:
        :class:`PairwiseLoss`.
    """
    cfg = cfg or LossConfig()
    warp = inverse_warp(
        ref_img, tgt_depth, ref_depth, T_ref_tgt, K,
        padding_mode=cfg.padding_mode, grid_convention=cfg.grid_convention,
    )
    diff_img = (tgt_img - warp.image).abs().clamp(0.0, 1.0)
    computed, projected = warp.computed_depth, warp.projected_depth
    depth_diff = ((computed - projected).abs() / (computed + projected)).clamp(0.0, 1.0)

    valid = warp.valid_mask
    if cfg.with_auto_mask:
        identity_err = (tgt_img - ref_img).abs().mean(dim=1, keepdim=True)
        better = (diff_img.mean(dim=1, keepdim=True) < identity_err).to(valid.dtype)
        valid = better * valid

    if cfg.with_ssim:
        diff_img = (1.0 - cfg.ssim_weight) * diff_img + cfg.ssim_weight * ssim_dissimilarity(
            tgt_img, warp.image
        )

    weight_mask = 1.0 - depth_diff
    if cfg.with_mask:
        diff_img = diff_img * weight_mask

    return PairwiseLoss(
        photo=mean_on_mask(diff_img, valid, cfg.min_valid),
        geometry=mean_on_mask(depth_diff, valid, cfg.min_valid),
        photo_map=diff_img,
        depth_diff=depth_diff,
        weight_mask=weight_mask,
        valid_mask=valid,
    )


def photo_and_geometry_loss(
    tgt_img: torch.Tensor,
    ref_imgs: Sequence[torch.Tensor],
    K: torch.Tensor,
    tgt_depth: DepthScales,
    ref_depths: Sequence[DepthScales],
    poses: Sequence[torch.Tensor],
    poses_inv: Sequence[torch.Tensor],
    cfg: LossConfig | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Photometric and geometry losses summed over references, both directions and scales.

    For each reference ``r`` and scale ``s`` (at most ``cfg.num_scales`` of those given), the
    target is reconstructed from ``r`` with ``poses[r]`` and ``r`` from the target with
    ``poses_inv[r]``; scales after the first are upsampled to the image size (nearest).

    Args:
        tgt_img: ``(B, 3, H, W)``.
        ref_imgs: R tensors ``(B, 3, H, W)``.
        K: ``(B, 3, 3)`` intrinsics at the image size.
        tgt_depth: ``(B, 1, H, W)`` or a list of depths per scale, finest first.
        ref_depths: R entries, each like ``tgt_depth``.
        poses: R transforms ``T_ref_tgt``, ``(B, 4, 4)``.
        poses_inv: R transforms ``T_tgt_ref``, ``(B, 4, 4)`` (the release predicts them with a
            second PoseNet pass, ``pose_net(I_ref, I_tgt)``, rather than inverting).
        cfg: switches.

    Returns:
        ``(photo, geometry)`` scalar sums.
    """
    cfg = cfg or LossConfig()
    if not (len(ref_imgs) == len(ref_depths) == len(poses) == len(poses_inv)) or not ref_imgs:
        raise FrontendError(
            "photo_and_geometry_loss: ref_imgs, ref_depths, poses and poses_inv need one entry per "
            f"reference, got {len(ref_imgs)}, {len(ref_depths)}, {len(poses)}, {len(poses_inv)}"
        )
    tgt_scales = _as_scales(tgt_depth, "photo_and_geometry_loss: tgt_depth")
    num_scales = min(len(tgt_scales), cfg.num_scales)
    H, W = tgt_img.shape[-2:]
    photo = tgt_img.new_zeros(())
    geometry = tgt_img.new_zeros(())
    for ref_img, ref_depth, pose, pose_inv in zip(ref_imgs, ref_depths, poses, poses_inv):
        ref_scales = _as_scales(ref_depth, "photo_and_geometry_loss: ref_depths")
        if len(ref_scales) < num_scales:
            raise FrontendError(
                f"photo_and_geometry_loss: a reference depth has {len(ref_scales)} scales, need {num_scales}"
            )
        for s in range(num_scales):
            d_t, d_r = tgt_scales[s], ref_scales[s]
            if s > 0:
                d_t = F.interpolate(d_t, (H, W), mode="nearest")
                d_r = F.interpolate(d_r, (H, W), mode="nearest")
            fwd = pairwise_loss(tgt_img, ref_img, d_t, d_r, pose, K, cfg)
            bwd = pairwise_loss(ref_img, tgt_img, d_r, d_t, pose_inv, K, cfg)
            photo = photo + fwd.photo + bwd.photo
            geometry = geometry + fwd.geometry + bwd.geometry
    return photo, geometry


def edge_aware_smoothness(depth: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of one mean-normalised depth map.

    ``d = D / (mean(D) + 1e-7)`` per image; the loss is
    ``mean(|d_x| * exp(-mean_c |I_x|)) + mean(|d_y| * exp(-mean_c |I_y|))`` with forward
    differences along x and y.

    Args:
        depth: ``(B, 1, H, W)`` depth (or disparity) map.
        img: ``(B, C, H, W)`` image at the same size.

    Returns:
        Scalar tensor.
    """
    if depth.dim() != 4 or img.dim() != 4 or depth.shape[-2:] != img.shape[-2:]:
        raise FrontendError(
            f"edge_aware_smoothness: depth (B, 1, H, W) and img (B, C, H, W) must share H, W, got "
            f"{tuple(depth.shape)} and {tuple(img.shape)}"
        )
    d = depth / (depth.mean(dim=(2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, :-1] - d[..., :, 1:]).abs()
    dy = (d[..., :-1, :] - d[..., 1:, :]).abs()
    ix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    iy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def smooth_loss(
    tgt_depth: DepthScales,
    tgt_img: torch.Tensor,
    ref_depths: Sequence[DepthScales],
    ref_imgs: Sequence[torch.Tensor],
) -> torch.Tensor:
    """Smoothness of the finest depth of the target and of every reference, summed.

    Args:
        tgt_depth: ``(B, 1, H, W)`` or a list per scale (only the first is used).
        tgt_img: ``(B, 3, H, W)``.
        ref_depths: R entries like ``tgt_depth``.
        ref_imgs: R tensors ``(B, 3, H, W)``.

    Returns:
        Scalar tensor.
    """
    loss = edge_aware_smoothness(_as_scales(tgt_depth, "smooth_loss: tgt_depth")[0], tgt_img)
    for ref_depth, ref_img in zip(ref_depths, ref_imgs):
        loss = loss + edge_aware_smoothness(_as_scales(ref_depth, "smooth_loss: ref_depths")[0], ref_img)
    return loss


def sc_depth_loss(
    tgt_img: torch.Tensor,
    ref_imgs: Sequence[torch.Tensor],
    K: torch.Tensor,
    tgt_depth: DepthScales,
    ref_depths: Sequence[DepthScales],
    poses: Sequence[torch.Tensor],
    poses_inv: Sequence[torch.Tensor],
    cfg: LossConfig | None = None,
) -> LossTerms:
    """The full objective ``alpha L_p^M + beta L_s + gamma L_GC`` of one batch of snippets.

    Arguments as in :func:`photo_and_geometry_loss`. ``L_GC`` is left out of the total when
    ``cfg.with_gc`` is False (still reported).

    Returns:
        :class:`LossTerms` ``(total, photo, smooth, geometry)``.
    """
    cfg = cfg or LossConfig()
    photo, geometry = photo_and_geometry_loss(
        tgt_img, ref_imgs, K, tgt_depth, ref_depths, poses, poses_inv, cfg
    )
    smooth = smooth_loss(tgt_depth, tgt_img, ref_depths, ref_imgs)
    total = cfg.photo_weight * photo + cfg.smooth_weight * smooth
    if cfg.with_gc:
        total = total + cfg.geometry_weight * geometry
    return LossTerms(total=total, photo=photo, smooth=smooth, geometry=geometry)


def small_rotation_l1(M: torch.Tensor) -> torch.Tensor:
    """``(B,)`` L1 norm of the small-angle rotation vector of ``(B, 3, 3)`` rotations ``M``
    (``vee(M - M^T) / 2``, i.e. ``sin(angle)`` times the axis): the rotation error of ``M =
    P^T R`` between two rotations."""
    A = 0.5 * (M - M.transpose(-1, -2))
    return A[:, 2, 1].abs() + A[:, 0, 2].abs() + A[:, 1, 0].abs()


def pose_errors_l1(T: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pair, the L1 norms ``(B,)`` of the translation error ``t - t_P`` and of the
    small-angle rotation error of ``R_P^T R`` (:func:`small_rotation_l1`) of ``(B, 4, 4)``
    transforms ``T`` against ``P``."""
    rot = small_rotation_l1(P[:, :3, :3].transpose(-1, -2) @ T[:, :3, :3])
    return (T[:, :3, 3] - P[:, :3, 3]).abs().sum(-1), rot


def rotation_prior_loss(
    poses: Sequence[torch.Tensor],
    poses_inv: Sequence[torch.Tensor],
    prior: torch.Tensor,
    valid: torch.Tensor,
) -> torch.Tensor:
    """Mean L1 distance (radians) between PoseNet's rotations and prior rotations.

    For reference ``j`` the prior ``P = prior[:, j]`` is the rotation of ``T_ref_tgt``; the error
    of ``poses[j]``'s rotation ``R`` is the small-angle rotation vector of ``P^T R``
    (``vee(M - M^T) / 2``, i.e. ``sin(angle)`` times the axis), and that of ``poses_inv[j]``
    (``T_tgt_ref``) is the same of ``P R_inv``. The mean runs over both directions of every pair
    with ``valid`` set; with none, the loss is 0 (and still part of the graph).

    Args:
        poses, poses_inv: per reference, ``(B, 4, 4)`` transforms as in :func:`sc_depth_loss`.
        prior: ``(B, R, 3, 3)`` prior rotations of ``T_ref_tgt``.
        valid: ``(B, R)`` 1 where the prior exists, 0 where it does not.

    Returns:
        Scalar loss.
    """
    if len(poses) != len(poses_inv):
        raise FrontendError(f"rotation_prior_loss: {len(poses)} poses but {len(poses_inv)} inverse poses")
    B = poses[0].shape[0] if poses else 0
    if tuple(prior.shape) != (B, len(poses), 3, 3) or tuple(valid.shape) != (B, len(poses)):
        raise FrontendError(f"rotation_prior_loss: expected prior ({B}, {len(poses)}, 3, 3) and valid "
                            f"({B}, {len(poses)}), got {tuple(prior.shape)} and {tuple(valid.shape)}")

    total = poses[0].sum() * 0.0
    count = valid.float().sum() * 2.0
    for j, (T, T_inv) in enumerate(zip(poses, poses_inv)):
        P = prior[:, j].to(T.dtype)
        w = valid[:, j].to(T.dtype)
        total = total + (w * small_rotation_l1(P.transpose(-1, -2) @ T[:, :3, :3])).sum()
        total = total + (w * small_rotation_l1(P @ T_inv[:, :3, :3])).sum()
    return total / count.clamp(min=1.0)


def teacher_pose_loss(
    poses: Sequence[torch.Tensor],
    poses_inv: Sequence[torch.Tensor],
    teacher: torch.Tensor,
    valid: torch.Tensor,
    scales: torch.Tensor,
) -> torch.Tensor:
    """Mean relative L1 distance between PoseNet's relative poses and a teacher's.

    For reference ``j`` the teacher ``P = teacher[:, j]`` is ``T_ref_tgt``. The rotation error
    of ``poses[j]`` is the small-angle rotation vector of ``P_R^T R`` (as in
    :func:`rotation_prior_loss`), its translation error ``t - P_t``; ``poses_inv[j]`` is compared
    with ``P^-1`` the same way. Each error's L1 norm is divided by its scale (``scales[:, 0]``
    translation, ``scales[:, 1]`` rotation in radians: typical teacher motions, so that both
    parts count alike whatever the units of the depth), and the mean runs over both directions
    of every pair with ``valid`` set (0 without any).

    Args:
        poses, poses_inv: per reference, ``(B, 4, 4)`` ``T_ref_tgt`` / ``T_tgt_ref``.
        teacher: ``(B, R, 4, 4)`` teacher ``T_ref_tgt``.
        valid: ``(B, R)`` 1 where the teacher has a pose.
        scales: ``(B, 2)`` positive translation and rotation scales.

    Returns:
        Scalar loss.
    """
    B = poses[0].shape[0] if poses else 0
    if (len(poses) != len(poses_inv) or tuple(teacher.shape) != (B, len(poses), 4, 4)
            or tuple(valid.shape) != (B, len(poses)) or tuple(scales.shape) != (B, 2)):
        raise FrontendError(f"teacher_pose_loss: expected {len(poses)} poses and inverse poses, teacher "
                            f"({B}, {len(poses)}, 4, 4), valid ({B}, {len(poses)}), scales ({B}, 2); got "
                            f"{len(poses_inv)} inverse poses, {tuple(teacher.shape)}, {tuple(valid.shape)}, "
                            f"{tuple(scales.shape)}")

    def error(T: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
        trans, rot = pose_errors_l1(T, P)
        return trans / scales[:, 0].to(T.dtype) + rot / scales[:, 1].to(T.dtype)

    total = poses[0].sum() * 0.0
    count = valid.float().sum() * 2.0
    for j, (T, T_inv) in enumerate(zip(poses, poses_inv)):
        P = teacher[:, j].to(T.dtype)
        w = valid[:, j].to(T.dtype)
        total = total + (w * error(T, P)).sum() + (w * error(T_inv, torch.linalg.inv(P))).sum()
    return total / count.clamp(min=1.0)


def with_prior_rotations(
    poses: Sequence[torch.Tensor], poses_inv: Sequence[torch.Tensor], prior: torch.Tensor, valid: torch.Tensor
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``poses`` / ``poses_inv`` (per reference ``(B, 4, 4)``) with their rotations replaced by
    the prior's (``prior[:, j]`` for ``T_ref_tgt``, its transpose for ``T_tgt_ref``) wherever
    ``valid[:, j]`` is set; translations, and pairs without a prior, are left as they are."""
    out, out_inv = [], []
    for j, (T, T_inv) in enumerate(zip(poses, poses_inv)):
        P = prior[:, j].to(T.dtype)
        m = (valid[:, j] > 0).view(-1, 1, 1)
        for src, R, dst in ((T, P, out), (T_inv, P.transpose(-1, -2), out_inv)):
            Tn = src.clone()
            Tn[:, :3, :3] = torch.where(m, R, src[:, :3, :3])
            dst.append(Tn)
    return out, out_inv
