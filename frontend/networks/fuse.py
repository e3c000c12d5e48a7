"""Inference copies of the networks: batch norm folded into the convolutions, weights pre-cast.

bf16 autocast re-casts every weight on every forward pass and rounds between each convolution,
batch norm and activation; on a 2-core CPU the casts alone cost about a quarter of DispResNet-18's
time. :func:`inference_copy` instead builds, once, a copy of a network in evaluation mode whose
batch norms are folded into the preceding convolutions (``torch.nn.utils.fusion``) and whose
weights are stored in the low-precision dtype, so a forward pass runs the convolutions directly in
bf16. Submodules a network lists in its ``precise_modules`` attribute stay in float32 (the pose
decoder, which works on a 1/32-resolution feature map and costs almost nothing, but whose output
is the small pose vector). The original network is left untouched.

Which convolution a batch norm belongs to is read from the module structure this package uses
(the torchvision naming of :mod:`frontend.networks.resnet`): ``convN`` followed by ``bnN`` in the
same module, or a ``Conv2d`` directly followed by a ``BatchNorm2d`` in an ``nn.Sequential`` (the
shortcut projections). A batch norm that follows anything else is kept as it is.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """Fold every ``Conv2d -> BatchNorm2d`` pair of ``module`` (in evaluation mode) in place.

    The convolution is replaced by one with the batch norm's scale and shift folded into its
    weight and bias, the batch norm by ``nn.Identity``. Returns ``module``.

    Raises:
        ValueError: ``module`` is in training mode (running statistics would be frozen).
    """
    if any(m.training for m in module.modules()):
        raise ValueError("fold_batchnorm: the module must be in evaluation mode (call .eval())")
    _fold(module)
    return module


def _fold(module: nn.Module) -> None:
    for child in module.children():
        _fold(child)
    children = dict(module.named_children())
    for name, conv in children.items():
        if not (name.startswith("conv") and isinstance(conv, nn.Conv2d)):
            continue
        bn_name = "bn" + name[len("conv"):]
        bn = children.get(bn_name)
        if isinstance(bn, nn.BatchNorm2d) and bn.track_running_stats:
            setattr(module, name, fuse_conv_bn_eval(conv, bn))
            setattr(module, bn_name, nn.Identity().eval())
    if isinstance(module, nn.Sequential):
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d) and bn.track_running_stats:
                module[i] = fuse_conv_bn_eval(conv, bn)
                module[i + 1] = nn.Identity().eval()


def inference_copy(model: nn.Module, dtype: torch.dtype = torch.bfloat16) -> nn.Module:
    """An evaluation-mode copy of ``model`` with batch norm folded and weights in ``dtype``.

    Submodules named in ``model.precise_modules`` (dotted paths) stay float32; the network's
    forward casts its input to them. Parameters of the copy do not require gradients.
    """
    fast = copy.deepcopy(model).eval()
    for p in fast.parameters():
        p.requires_grad_(False)
    fold_batchnorm(fast)
    fast.to(dtype)
    for name in getattr(model, "precise_modules", ()):
        fast.get_submodule(name).float()
    return fast


def weights_version(model: nn.Module) -> tuple:
    """A cheap fingerprint that changes whenever a parameter or buffer of ``model`` is modified
    in place (optimizer steps, ``load_state_dict``) or replaced."""
    return tuple((id(t), t._version) for t in (*model.parameters(), *model.buffers()))
