"""Building networks: the ``build_*`` factory and the loading of pretrained ResNet encoders.

The architecture modules (:mod:`~frontend.networks.resnet`, :mod:`~frontend.networks.disp_resnet`,
...) define networks only; what builds them from names and fills them from files lives here, on
top of the leaf reader :mod:`frontend.networks.weights_file`.
"""

from __future__ import annotations

import os

import torch
from torch import nn

from frontend.errors import CheckpointError, FrontendError
from frontend.networks.disp_net import DispNet, DispResNetCC
from frontend.networks.disp_resnet import DECODER_VARIANTS, DispResNet
from frontend.networks.pose_exp_net import PoseExpNet
from frontend.networks.pose_resnet import PoseResNet
from frontend.networks.resnet import RESNET_SPECS, ResNet, ResnetEncoder
from frontend.networks.weights_file import key_problems, read_weights_file

DEPTH_ARCHS = ("dispresnet", "dispnet", "dispresnet_cc")
POSE_ARCHS = ("poseresnet", "posenet")


def load_pretrained_encoder(encoder: ResnetEncoder | ResNet, path: str | os.PathLike) -> list[str]:
    """Load torchvision ImageNet weights from a local file into an encoder, in place.

    The file holds a torchvision ``ResNet`` state dict (as ``torch.save(resnet.state_dict())``
    writes, e.g. ``resnet18-f37072fd.pth``). Its ``fc`` classifier is dropped. For an encoder of
    ``N`` stacked images the first convolution's weights are repeated ``N`` times along the input
    channels and divided by ``N``, so the response to ``N`` identical images is unchanged.

    Args:
        encoder: a :class:`ResnetEncoder` or a bare :class:`ResNet`.
        path: the local weights file; nothing is downloaded.

    Returns:
        The keys of the file that were not used (the ``fc`` ones).

    Raises:
        CheckpointError: the file is missing, unreadable, or does not match the encoder.
    """
    resnet = encoder.encoder if isinstance(encoder, ResnetEncoder) else encoder
    obj = read_weights_file(path)
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path}: expected a torchvision ResNet state dict of tensors")
    state = {k.removeprefix("module."): v for k, v in obj.items()}
    unused = sorted(k for k in state if k.startswith("fc."))
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    n_images = resnet.in_channels // 3
    w = state.get("conv1.weight")
    if w is not None and w.ndim == 4 and w.shape[1] == 3 and n_images > 1:
        state["conv1.weight"] = torch.cat([w] * n_images, dim=1) / n_images
    problems = key_problems(resnet.state_dict(), state)
    if problems:
        raise CheckpointError(f"{path}: not a ResNet-{resnet.num_layers} state dict: {problems}")
    resnet.load_state_dict(state, strict=False)
    return unused


def _resnet_net(cls: type[nn.Module], kind: str, num_layers: int, decoder: str,
                encoder_weights: str | os.PathLike | None) -> nn.Module:
    """A ResNet-based network ``cls(num_layers, decoder=decoder)``, its encoder optionally loaded."""
    if num_layers not in RESNET_SPECS:
        raise FrontendError(
            f"{kind}.num_layers: expected one of {sorted(RESNET_SPECS)}, got {num_layers!r}"
        )
    if decoder not in DECODER_VARIANTS:
        raise FrontendError(f"{kind}.decoder: expected one of {DECODER_VARIANTS}, got {decoder!r}")
    net = cls(num_layers, decoder=decoder)
    if encoder_weights is not None:
        load_pretrained_encoder(net.encoder, encoder_weights)
    return net


def _refuse_encoder_weights(kind: str, resnet_arch: str, arch: str, encoder_weights) -> None:
    if encoder_weights is not None:
        raise FrontendError(f"{kind}.encoder_weights: only a {resnet_arch} has a ResNet encoder, not {arch!r}")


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
        return _resnet_net(DispResNet, "depth", num_layers, decoder, encoder_weights)
    _refuse_encoder_weights("depth", "dispresnet", arch, encoder_weights)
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
        return _resnet_net(PoseResNet, "pose", num_layers, decoder, encoder_weights)
    _refuse_encoder_weights("pose", "poseresnet", arch, encoder_weights)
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
