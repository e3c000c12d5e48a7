"""Depth and pose networks of SC-Depth, their checkpoints, and a small factory.

Depth networks (``(B, 3, H, W)`` normalised images in): :class:`DispResNet` (ResNet-18/50 encoder,
decoder ``"sc_v1"`` or ``"sc_depth_pl"``), :class:`DispNet` (SfMLearner's DispNetS) and
:class:`DispResNetCC` (the residual DispResNet of SC-Depth's NeurIPS release). Each has
``disparities(x)`` (finest first), ``depth(x) -> (B, 1, H, W)`` and ``arch_config()``; ``forward``
returns what the original class returns.

Pose networks: :class:`PoseResNet` and :class:`PoseExpNet`; ``pose_net(img_tgt, img_ref)`` returns
``(B, 6)`` vectors ``[tx, ty, tz, rx, ry, rz]`` of ``T_ref_tgt``.
"""

from __future__ import annotations

import os

from torch import nn

from frontend.errors import FrontendError
from frontend.networks.disp_net import DispNet, DispResNetCC
from frontend.networks.disp_resnet import DECODER_VARIANTS, DispResNet
from frontend.networks.pose_exp_net import PoseExpNet
from frontend.networks.pose_resnet import PoseResNet
from frontend.networks.resnet import RESNET_SPECS, ResnetEncoder, load_pretrained_encoder

DEPTH_ARCHS = ("dispresnet", "dispnet", "dispresnet_cc")
POSE_ARCHS = ("poseresnet", "posenet")

__all__ = [
    "DEPTH_ARCHS",
    "POSE_ARCHS",
    "DispNet",
    "DispResNet",
    "DispResNetCC",
    "PoseExpNet",
    "PoseResNet",
    "ResnetEncoder",
    "build_depth_net",
    "build_net",
    "build_pose_net",
    "load_pretrained_encoder",
]


def _check_layers(num_layers: int, what: str) -> None:
    if num_layers not in RESNET_SPECS:
        raise FrontendError(
            f"{what}.num_layers: expected one of {sorted(RESNET_SPECS)}, got {num_layers!r}"
        )


def build_depth_net(
    arch: str = "dispresnet",
    num_layers: int = 18,
    decoder: str = "sc_v1",
    encoder_weights: str | os.PathLike | None = None,
) -> nn.Module:
    """Build a depth network (randomly initialised, training mode).

    Args:
        arch: ``"dispresnet"``, ``"dispnet"`` or ``"dispresnet_cc"``.
        num_layers: ResNet depth for ``dispresnet`` (18 or 50); ignored otherwise.
        decoder: ``"sc_v1"`` or ``"sc_depth_pl"`` for ``dispresnet``; ignored otherwise.
        encoder_weights: optional local torchvision ResNet state-dict file (ImageNet weights)
            for the ``dispresnet`` encoder.

    Raises:
        FrontendError: unknown architecture, depth or decoder.
        CheckpointError: ``encoder_weights`` cannot be loaded.
    """
    if arch == "dispresnet":
        _check_layers(num_layers, "depth")
        if decoder not in DECODER_VARIANTS:
            raise FrontendError(
                f"depth.decoder: expected one of {DECODER_VARIANTS}, got {decoder!r}"
            )
        net = DispResNet(num_layers, decoder=decoder)
        if encoder_weights is not None:
            load_pretrained_encoder(net.encoder, encoder_weights)
        return net
    if encoder_weights is not None:
        raise FrontendError(
            f"depth.encoder_weights: only a dispresnet has a ResNet encoder, not {arch!r}"
        )
    if arch == "dispnet":
        return DispNet()
    if arch == "dispresnet_cc":
        return DispResNetCC()
    raise FrontendError(f"depth.arch: expected one of {DEPTH_ARCHS}, got {arch!r}")


def build_pose_net(
    arch: str = "poseresnet",
    num_layers: int = 18,
    decoder: str = "sc_v1",
    encoder_weights: str | os.PathLike | None = None,
    nb_ref_imgs: int = 1,
) -> nn.Module:
    """Build a pose network (randomly initialised, training mode).

    Args:
        arch: ``"poseresnet"`` or ``"posenet"`` (SfMLearner's PoseExpNet without mask branch).
        num_layers: ResNet depth for ``poseresnet`` (18; 50 also builds).
        decoder: parameter names of the ``poseresnet`` decoder, ``"sc_v1"`` or ``"sc_depth_pl"``.
        encoder_weights: optional local torchvision ResNet state-dict file for the
            ``poseresnet`` encoder (first conv repeated for the two images, halved).
        nb_ref_imgs: reference images of a ``posenet`` (1 for SC-Depth).

    Raises:
        FrontendError: unknown architecture, depth or decoder.
        CheckpointError: ``encoder_weights`` cannot be loaded.
    """
    if arch == "poseresnet":
        _check_layers(num_layers, "pose")
        if decoder not in DECODER_VARIANTS:
            raise FrontendError(
                f"pose.decoder: expected one of {DECODER_VARIANTS}, got {decoder!r}"
            )
        net = PoseResNet(num_layers, decoder=decoder)
        if encoder_weights is not None:
            load_pretrained_encoder(net.encoder, encoder_weights)
        return net
    if encoder_weights is not None:
        raise FrontendError(
            f"pose.encoder_weights: only a poseresnet has a ResNet encoder, not {arch!r}"
        )
    if arch == "posenet":
        if not isinstance(nb_ref_imgs, int) or nb_ref_imgs < 1:
            raise FrontendError(
                f"pose.nb_ref_imgs: expected a positive integer, got {nb_ref_imgs!r}"
            )
        return PoseExpNet(nb_ref_imgs)
    raise FrontendError(f"pose.arch: expected one of {POSE_ARCHS}, got {arch!r}")


def build_net(kind: str, config: dict) -> nn.Module:
    """Rebuild a network from ``kind`` (``"depth"`` or ``"pose"``) and its ``arch_config()``."""
    cfg = {k: v for k, v in config.items() if v is not None}
    if kind == "depth":
        return build_depth_net(
            cfg.get("arch", "dispresnet"), cfg.get("num_layers", 18), cfg.get("decoder", "sc_v1")
        )
    if kind == "pose":
        return build_pose_net(
            cfg.get("arch", "poseresnet"),
            cfg.get("num_layers", 18),
            cfg.get("decoder", "sc_v1"),
            nb_ref_imgs=cfg.get("nb_ref_imgs", 1),
        )
    raise FrontendError(f"network kind: expected 'depth' or 'pose', got {kind!r}")
