"""Depth and pose networks of SC-Depth, their checkpoints, and a small factory.

Layout: the architectures (``resnet``, ``disp_resnet``, ``disp_net``, ``pose_resnet``,
``pose_exp_net``) import no loader; ``weights_file`` reads files and diffs keys (the leaf);
``factory`` builds networks and loads pretrained encoders; ``checkpoints`` loads, saves, exports
and averages weights files; ``fuse`` makes inference copies.

Depth networks (``(B, 3, H, W)`` normalised images in): :class:`DispResNet` (ResNet-18/50 encoder,
decoder ``"sc_v1"`` or ``"sc_depth_pl"``), :class:`DispNet` (SfMLearner's DispNetS) and
:class:`DispResNetCC` (the residual DispResNet of SC-Depth's NeurIPS release). Each has
``disparities(x)`` (finest first), ``depth(x) -> (B, 1, H, W)`` and ``arch_config()``; ``forward``
returns what the original class returns.

Pose networks: :class:`PoseResNet` and :class:`PoseExpNet`; ``pose_net(img_tgt, img_ref)`` returns
``(B, 6)`` vectors ``[tx, ty, tz, rx, ry, rz]`` of ``T_ref_tgt``.
"""

from __future__ import annotations

from frontend.networks.disp_net import DispNet, DispResNetCC
from frontend.networks.disp_resnet import DispResNet
from frontend.networks.factory import (
    DEPTH_ARCHS,
    POSE_ARCHS,
    build_depth_net,
    build_net,
    build_pose_net,
    load_pretrained_encoder,
)
from frontend.networks.pose_exp_net import PoseExpNet
from frontend.networks.pose_resnet import PoseResNet
from frontend.networks.resnet import ResnetEncoder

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
