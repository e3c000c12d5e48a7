"""Networks: official parameter layouts, outputs against a functional reference, return types.

The layouts below are written from the public module structure of torchvision's ResNet,
SC-SfMLearner-Release (DispResNet, PoseResNet, DispNet, PoseNet), sc_depth_pl (DepthNet,
PoseNet) and SfMLearner (PoseExpNet), independently of ``frontend.networks``. The reference
forward passes use ``torch.nn.functional`` on a state dict. ``test_checkpoints.py`` imports these
helpers.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from frontend.errors import CheckpointError, FrontendError
from frontend.networks import (
    DispNet,
    DispResNet,
    DispResNetCC,
    PoseExpNet,
    PoseResNet,
    ResnetEncoder,
    build_depth_net,
    build_pose_net,
    load_pretrained_encoder,
)

# --------------------------------------------------------------------------------------------
# Official layouts: lists of (key, shape)
# --------------------------------------------------------------------------------------------

TV_BLOCKS = {18: ("basic", [2, 2, 2, 2]), 50: ("bottleneck", [3, 4, 6, 3])}


def _bn(prefix: str, c: int) -> list:
    return [
        (prefix + "weight", (c,)),
        (prefix + "bias", (c,)),
        (prefix + "running_mean", (c,)),
        (prefix + "running_var", (c,)),
        (prefix + "num_batches_tracked", ()),
    ]


def torchvision_resnet_layout(layers: int, in_ch: int = 3, fc: bool = True) -> list:
    """Keys and shapes of ``torchvision.models.resnet{layers}().state_dict()`` (conv1 widened)."""
    kind, blocks = TV_BLOCKS[layers]
    out = [("conv1.weight", (64, in_ch, 7, 7))] + _bn("bn1.", 64)
    inplanes = 64
    for stage, (planes, n) in enumerate(zip([64, 128, 256, 512], blocks), start=1):
        for b in range(n):
            q = f"layer{stage}.{b}."
            stride = 2 if stage > 1 and b == 0 else 1
            if kind == "basic":
                outp = planes
                out += [(q + "conv1.weight", (planes, inplanes, 3, 3))] + _bn(q + "bn1.", planes)
                out += [(q + "conv2.weight", (planes, planes, 3, 3))] + _bn(q + "bn2.", planes)
            else:
                outp = planes * 4
                out += [(q + "conv1.weight", (planes, inplanes, 1, 1))] + _bn(q + "bn1.", planes)
                out += [(q + "conv2.weight", (planes, planes, 3, 3))] + _bn(q + "bn2.", planes)
                out += [(q + "conv3.weight", (outp, planes, 1, 1))] + _bn(q + "bn3.", outp)
            if b == 0 and (stride != 1 or inplanes != outp):
                out += [(q + "downsample.0.weight", (outp, inplanes, 1, 1))] + _bn(
                    q + "downsample.1.", outp
                )
            inplanes = outp
    if fc:
        out += [("fc.weight", (1000, inplanes)), ("fc.bias", (1000,))]
    return out


def enc_channels(layers: int) -> list:
    return [64, 64, 128, 256, 512] if layers == 18 else [64, 256, 512, 1024, 2048]


DEC_CH = [16, 32, 64, 128, 256]


def depth_decoder_names(variant: str) -> tuple:
    """Prefixes of (upconv i 0), (upconv i 1) and dispconv s in each code base."""
    if variant == "sc_v1":  # ModuleList built from an OrderedDict: (4,0),(4,1),...,(0,1), disp 0..3
        return (
            lambda i: f"decoder.decoder.{2 * (4 - i)}.conv.conv.",
            lambda i: f"decoder.decoder.{2 * (4 - i) + 1}.conv.conv.",
            lambda s: f"decoder.decoder.{10 + s}.conv.",
        )
    return (
        lambda i: f"decoder.upconvs0.{4 - i}.conv.conv.",
        lambda i: f"decoder.upconvs1.{4 - i}.conv.conv.",
        lambda s: f"decoder.dispconvs.{s}.conv.",
    )


def dispresnet_layout(layers: int, variant: str = "sc_v1", fc: bool = True) -> list:
    enc = [("encoder.encoder." + k, s) for k, s in torchvision_resnet_layout(layers, 3, fc)]
    up0, up1, disp = depth_decoder_names(variant)
    ch_enc = enc_channels(layers)
    dec = []
    for i in range(4, -1, -1):
        cin0 = ch_enc[4] if i == 4 else DEC_CH[i + 1]
        cin1 = DEC_CH[i] + (ch_enc[i - 1] if i > 0 else 0)
        dec += [(up0(i) + "weight", (DEC_CH[i], cin0, 3, 3)), (up0(i) + "bias", (DEC_CH[i],))]
        dec += [(up1(i) + "weight", (DEC_CH[i], cin1, 3, 3)), (up1(i) + "bias", (DEC_CH[i],))]
    for s in range(4):
        dec += [(disp(s) + "weight", (1, DEC_CH[s], 3, 3)), (disp(s) + "bias", (1,))]
    return enc + dec


def pose_decoder_names(variant: str) -> list:
    if variant == "sc_v1":
        return ["decoder.net.0.", "decoder.net.1.", "decoder.net.2.", "decoder.net.3."]
    return [
        "decoder.conv_squeeze.",
        "decoder.convs_pose.0.",
        "decoder.convs_pose.1.",
        "decoder.convs_pose.2.",
    ]


def poseresnet_layout(layers: int = 18, variant: str = "sc_v1", fc: bool = True) -> list:
    enc = [("encoder.encoder." + k, s) for k, s in torchvision_resnet_layout(layers, 6, fc)]
    sq, p0, p1, p2 = pose_decoder_names(variant)
    c = enc_channels(layers)[-1]
    dec = [
        (sq + "weight", (256, c, 1, 1)),
        (sq + "bias", (256,)),
        (p0 + "weight", (256, 256, 3, 3)),
        (p0 + "bias", (256,)),
        (p1 + "weight", (256, 256, 3, 3)),
        (p1 + "bias", (256,)),
        (p2 + "weight", (6, 256, 1, 1)),
        (p2 + "bias", (6,)),
    ]
    return enc + dec


SFM_ENC = [32, 64, 128, 256, 512, 512, 512]
SFM_DEC = [512, 512, 256, 128, 64, 32, 16]  # upconv7 .. upconv1


def dispnet_layout() -> list:
    """SC-SfMLearner-Release DispNet (SfMLearner's DispNetS)."""
    out = []
    ks = [7, 5, 3, 3, 3, 3, 3]
    cin = 3
    for n in range(1, 8):
        c, k = SFM_ENC[n - 1], ks[n - 1]
        out += [(f"conv{n}.0.weight", (c, cin, k, k)), (f"conv{n}.0.bias", (c,))]
        out += [(f"conv{n}.2.weight", (c, c, k, k)), (f"conv{n}.2.bias", (c,))]
        cin = c
    out += _sfm_decoder(plain=True)
    return out


def _sfm_decoder(plain: bool) -> list:
    out = []
    prev = SFM_ENC[-1]
    for k, n in enumerate(range(7, 0, -1)):  # ConvTranspose2d weight: (in, out, kh, kw)
        out += [
            (f"upconv{n}.0.weight", (prev, SFM_DEC[k], 3, 3)),
            (f"upconv{n}.0.bias", (SFM_DEC[k],)),
        ]
        prev = SFM_DEC[k]
    blocks = [2, 2, 2, 2, 1, 1, 1]
    for k, n in enumerate(range(7, 0, -1)):
        cin = SFM_DEC[k] + (SFM_ENC[n - 2] if n > 1 else 0) + (1 if n <= 3 else 0)
        c = SFM_DEC[k]
        if plain:
            out += [(f"iconv{n}.0.weight", (c, cin, 3, 3)), (f"iconv{n}.0.bias", (c,))]
        else:
            out += _cc_stage(f"iconv{n}.", cin, c, blocks[k], stride=1)
    for k, n in enumerate(range(6, 0, -1)):
        c = SFM_DEC[k + 1]
        out += [(f"predict_disp{n}.0.weight", (1, c, 3, 3)), (f"predict_disp{n}.0.bias", (1,))]
    return out


def _cc_stage(prefix: str, cin: int, c: int, blocks: int, stride: int) -> list:
    """make_layer of the NeurIPS release: BasicBlocks without BN, downsample conv + BN."""
    out = []
    for b in range(blocks):
        q = f"{prefix}{b}."
        inp = cin if b == 0 else c
        out += [(q + "conv1.weight", (c, inp, 3, 3)), (q + "conv2.weight", (c, c, 3, 3))]
        if b == 0 and (stride != 1 or cin != c):
            out += [(q + "downsample.0.weight", (c, cin, 1, 1))] + _bn(q + "downsample.1.", c)
    return out


def dispresnet_cc_layout() -> list:
    out = [
        ("conv1.0.weight", (32, 3, 7, 7)),
        ("conv1.0.bias", (32,)),
        ("conv1.2.weight", (32, 32, 7, 7)),
        ("conv1.2.bias", (32,)),
    ]
    for n, blocks in zip(range(2, 8), [2, 2, 3, 3, 3, 3]):
        out += _cc_stage(f"conv{n}.", SFM_ENC[n - 2], SFM_ENC[n - 1], blocks, stride=2)
    return out + _sfm_decoder(plain=False)


def posenet_layout(nb_ref: int = 1, mask: bool = False) -> list:
    """SfMLearner PoseExpNet (mask branch optional) / SC-Depth NeurIPS PoseNet (nb_ref=1)."""
    planes = [16, 32, 64, 128, 256, 256, 256]
    ks = [7, 5, 3, 3, 3, 3, 3]
    out, cin = [], 3 * (1 + nb_ref)
    for n in range(1, 8):
        out += [
            (f"conv{n}.0.weight", (planes[n - 1], cin, ks[n - 1], ks[n - 1])),
            (f"conv{n}.0.bias", (planes[n - 1],)),
        ]
        cin = planes[n - 1]
    out += [("pose_pred.weight", (6 * nb_ref, 256, 1, 1)), ("pose_pred.bias", (6 * nb_ref,))]
    if mask:
        up = [256, 128, 64, 32, 16]
        prev = 256
        for k, n in enumerate(range(5, 0, -1)):
            out += [(f"upconv{n}.0.weight", (prev, up[k], 4, 4)), (f"upconv{n}.0.bias", (up[k],))]
            prev = up[k]
        for n, c in zip(range(4, 0, -1), up[1:]):
            out += [
                (f"predict_mask{n}.weight", (nb_ref, c, 3, 3)),
                (f"predict_mask{n}.bias", (nb_ref,)),
            ]
    return out


def random_state(layout: list, seed: int = 0) -> dict:
    """Tensors for a layout, scaled so that activations stay in a sane range."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for key, shape in layout:
        if key.endswith("num_batches_tracked"):
            sd[key] = torch.tensor(1000)
        elif key.endswith("running_var"):
            sd[key] = 0.5 + torch.rand(shape, generator=g)
        elif key.endswith("running_mean"):
            sd[key] = 0.1 * torch.randn(shape, generator=g)
        elif len(shape) == 1:  # biases and BN weights
            base = (
                1.0
                if (
                    ".bn" in key
                    or "downsample.1" in key
                    or key.startswith(("bn1", "encoder.encoder.bn1"))
                )
                and key.endswith("weight")
                else 0.0
            )
            sd[key] = base + 0.1 * torch.randn(shape, generator=g)
        else:
            fan_in = (
                math.prod(shape[1:]) if "upconv" not in key else shape[0] * shape[2] * shape[3] / 4
            )
            sd[key] = torch.randn(shape, generator=g) * math.sqrt(1.5 / fan_in)
    return sd


def layout_of(model: torch.nn.Module) -> list:
    return [(k, tuple(v.shape)) for k, v in model.state_dict().items()]


# --------------------------------------------------------------------------------------------
# Functional reference forward passes on a state dict
# --------------------------------------------------------------------------------------------


def ref_bn(x, sd, p):
    return F.batch_norm(
        x,
        sd[p + "running_mean"],
        sd[p + "running_var"],
        sd[p + "weight"],
        sd[p + "bias"],
        False,
        0.0,
        1e-5,
    )


def ref_resnet(x, sd, layers, p="encoder.encoder."):
    kind, blocks = TV_BLOCKS[layers]
    x = F.relu(ref_bn(F.conv2d(x, sd[p + "conv1.weight"], stride=2, padding=3), sd, p + "bn1."))
    feats = [x]
    x = F.max_pool2d(x, 3, 2, 1)
    for stage, n in enumerate(blocks, start=1):
        for b in range(n):
            q = f"{p}layer{stage}.{b}."
            stride = 2 if stage > 1 and b == 0 else 1
            if kind == "basic":
                y = F.relu(
                    ref_bn(
                        F.conv2d(x, sd[q + "conv1.weight"], stride=stride, padding=1),
                        sd,
                        q + "bn1.",
                    )
                )
                y = ref_bn(F.conv2d(y, sd[q + "conv2.weight"], padding=1), sd, q + "bn2.")
            else:
                y = F.relu(ref_bn(F.conv2d(x, sd[q + "conv1.weight"]), sd, q + "bn1."))
                y = F.relu(
                    ref_bn(
                        F.conv2d(y, sd[q + "conv2.weight"], stride=stride, padding=1),
                        sd,
                        q + "bn2.",
                    )
                )
                y = ref_bn(F.conv2d(y, sd[q + "conv3.weight"]), sd, q + "bn3.")
            if q + "downsample.0.weight" in sd:
                x = ref_bn(
                    F.conv2d(x, sd[q + "downsample.0.weight"], stride=stride),
                    sd,
                    q + "downsample.1.",
                )
            x = F.relu(y + x)
        feats.append(x)
    return feats


def ref_depth_decoder(feats, sd, variant):
    up0, up1, disp = depth_decoder_names(variant)

    def conv(x, p):
        return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), sd[p + "weight"], sd[p + "bias"])

    x, outs = feats[4], {}
    for i in range(4, -1, -1):
        x = F.elu(conv(x, up0(i)))
        if variant == "sc_v1":
            x = F.interpolate(x, scale_factor=2, mode="nearest")
        else:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        if i > 0:
            x = torch.cat([x, feats[i - 1]], 1)
        x = F.elu(conv(x, up1(i)))
        if i < 4:
            outs[i] = 10 * torch.sigmoid(conv(x, disp(i))) + 0.01
    return [outs[s] for s in range(4)]


def ref_pose_head(feat, sd, variant):
    sq, p0, p1, p2 = pose_decoder_names(variant)
    y = F.relu(F.conv2d(feat, sd[sq + "weight"], sd[sq + "bias"]))
    y = F.relu(F.conv2d(y, sd[p0 + "weight"], sd[p0 + "bias"], padding=1))
    y = F.relu(F.conv2d(y, sd[p1 + "weight"], sd[p1 + "bias"], padding=1))
    y = F.conv2d(y, sd[p2 + "weight"], sd[p2 + "bias"])
    return 0.01 * y.mean(3).mean(2).view(-1, 6)


def ref_posenet(imgs, sd):
    y = torch.cat(imgs, 1)
    ks = [7, 5, 3, 3, 3, 3, 3]
    for n in range(1, 8):
        y = F.relu(
            F.conv2d(
                y,
                sd[f"conv{n}.0.weight"],
                sd[f"conv{n}.0.bias"],
                stride=2,
                padding=(ks[n - 1] - 1) // 2,
            )
        )
    y = F.conv2d(y, sd["pose_pred.weight"], sd["pose_pred.bias"])
    return 0.01 * y.mean(3).mean(2)


def ref_dispnet(x, sd, residual=False):
    """SfMLearner DispNetS / CC DispResNet forward (finest first, six disparities)."""

    def block_stack(y, prefix, stride):
        b = 0
        while f"{prefix}{b}.conv1.weight" in sd:
            q = f"{prefix}{b}."
            s = stride if b == 0 else 1
            z = F.conv2d(
                F.relu(F.conv2d(y, sd[q + "conv1.weight"], stride=s, padding=1)),
                sd[q + "conv2.weight"],
                padding=1,
            )
            if q + "downsample.0.weight" in sd:
                y = ref_bn(
                    F.conv2d(y, sd[q + "downsample.0.weight"], stride=s), sd, q + "downsample.1."
                )
            y = F.relu(z + y)
            b += 1
        return y

    ks = [7, 5, 3, 3, 3, 3, 3]
    skips = [x]
    for n in range(1, 8):
        y = skips[-1]
        if residual and n > 1:
            y = block_stack(y, f"conv{n}.", 2)
        else:
            k = ks[n - 1]
            y = F.relu(
                F.conv2d(
                    y,
                    sd[f"conv{n}.0.weight"],
                    sd[f"conv{n}.0.bias"],
                    stride=2,
                    padding=(k - 1) // 2,
                )
            )
            y = F.relu(
                F.conv2d(y, sd[f"conv{n}.2.weight"], sd[f"conv{n}.2.bias"], padding=(k - 1) // 2)
            )
        skips.append(y)
    y, disps = skips[7], {}
    for n in range(7, 0, -1):
        ref = skips[n - 1]
        up = F.relu(
            F.conv_transpose2d(
                y,
                sd[f"upconv{n}.0.weight"],
                sd[f"upconv{n}.0.bias"],
                stride=2,
                padding=1,
                output_padding=1,
            )
        )
        parts = [up[:, :, : ref.shape[2], : ref.shape[3]]]
        if n > 1:
            parts.append(ref)
        if n <= 3:
            d = F.interpolate(disps[n + 1], scale_factor=2, mode="bilinear", align_corners=False)
            parts.append(d[:, :, : ref.shape[2], : ref.shape[3]])
        y = torch.cat(parts, 1)
        if residual:
            y = block_stack(y, f"iconv{n}.", 1)
        else:
            y = F.relu(F.conv2d(y, sd[f"iconv{n}.0.weight"], sd[f"iconv{n}.0.bias"], padding=1))
        if n <= 6:
            disps[n] = (
                10
                * torch.sigmoid(
                    F.conv2d(
                        y, sd[f"predict_disp{n}.0.weight"], sd[f"predict_disp{n}.0.bias"], padding=1
                    )
                )
                + 0.01
            )
    return [disps[n] for n in range(1, 7)]


def double_state(sd: dict) -> dict:
    return {k: (v.double() if v.is_floating_point() else v) for k, v in sd.items()}


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------


def test_torchvision_layout_counts():
    # torchvision's resnet18 / resnet50 state dicts have 122 / 320 entries (with fc and
    # num_batches_tracked): a check of the layout writer above.
    assert len(torchvision_resnet_layout(18)) == 122
    assert len(torchvision_resnet_layout(50)) == 320


@pytest.mark.parametrize(
    "model, layout",
    [
        (lambda: DispResNet(18, "sc_v1"), lambda: dispresnet_layout(18, "sc_v1", fc=False)),
        (lambda: DispResNet(50, "sc_v1"), lambda: dispresnet_layout(50, "sc_v1", fc=False)),
        (
            lambda: DispResNet(18, "sc_depth_pl"),
            lambda: dispresnet_layout(18, "sc_depth_pl", fc=False),
        ),
        (lambda: PoseResNet(18, "sc_v1"), lambda: poseresnet_layout(18, "sc_v1", fc=False)),
        (
            lambda: PoseResNet(18, "sc_depth_pl"),
            lambda: poseresnet_layout(18, "sc_depth_pl", fc=False),
        ),
        (DispNet, dispnet_layout),
        (DispResNetCC, dispresnet_cc_layout),
        (lambda: PoseExpNet(1), lambda: posenet_layout(1)),
        (lambda: PoseExpNet(2), lambda: posenet_layout(2)),
    ],
    ids=[
        "dispresnet18",
        "dispresnet50",
        "dispresnet18_pl",
        "poseresnet",
        "poseresnet_pl",
        "dispnet",
        "dispresnet_cc",
        "posenet",
        "posexpnet2",
    ],
)
def test_parameter_layout_matches_official(model, layout):
    with torch.device("meta"):
        net = model()
    expected = layout()
    assert len(expected) == len({k for k, _ in expected})
    assert dict(layout_of(net)) == {k: tuple(s) for k, s in expected}


def test_dispresnet18_parameter_count():
    # SC-Depth's ResNet-18 DispResNet: 14.84 M parameters with torchvision's unused fc (513,000).
    n = sum(p.numel() for p in DispResNet(18).parameters())
    assert n + 512 * 1000 + 1000 == 14_842_236


@pytest.mark.parametrize("layers, variant", [(18, "sc_v1"), (50, "sc_v1"), (18, "sc_depth_pl")])
def test_dispresnet_matches_functional_reference(layers, variant):
    sd = random_state(dispresnet_layout(layers, variant, fc=False), seed=layers)
    net = DispResNet(layers, variant)
    net.load_state_dict(sd)
    net.double().eval()
    x = torch.randn(1, 3, 64, 96, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    sd64 = double_state(sd)
    ref = ref_depth_decoder(ref_resnet(x, sd64, layers), sd64, variant)
    disps = net.disparities(x)
    assert [d.shape for d in disps] == [(1, 1, 64 // 2**s, 96 // 2**s) for s in range(4)]
    for d, r in zip(disps, ref):
        torch.testing.assert_close(d, r, rtol=1e-10, atol=1e-10)
    assert float(ref[0].std()) > 1e-3  # the comparison is not between constants
    torch.testing.assert_close(net.depth(x), 1.0 / ref[0], rtol=1e-10, atol=1e-10)


def test_dispresnet_return_types_per_mode():
    x = torch.randn(1, 3, 64, 64)
    v1 = DispResNet(18, "sc_v1")
    out = v1.train()(x)
    assert isinstance(out, list) and [o.shape[-1] for o in out] == [64, 32, 16, 8]
    ev = v1.eval()(x)
    assert isinstance(ev, torch.Tensor) and ev.shape == (1, 1, 64, 64)
    assert float(ev.detach().min()) >= 0.01 and float(ev.detach().max()) <= 10.01
    pl = DispResNet(18, "sc_depth_pl").eval()
    depth = pl(x)
    torch.testing.assert_close(depth, 1.0 / pl.disparities(x)[0])
    assert pl.train()(x).shape == (
        1,
        1,
        64,
        64,
    )  # sc_depth_pl returns the finest depth in training too


def test_dispresnet_rejects_sizes_not_multiple_of_32():
    with pytest.raises(FrontendError, match="multiples of 32"):
        DispResNet(18).eval()(torch.randn(1, 3, 100, 64))
    with pytest.raises(FrontendError, match=">= 64"):
        DispResNet(18).eval()(torch.randn(1, 3, 32, 64))


@pytest.mark.parametrize("layers, variant", [(18, "sc_v1"), (18, "sc_depth_pl")])
def test_poseresnet_matches_functional_reference(layers, variant):
    sd = random_state(poseresnet_layout(layers, variant, fc=False), seed=3)
    net = PoseResNet(layers, variant)
    net.load_state_dict(sd)
    net.double().eval()
    g = torch.Generator().manual_seed(2)
    a = torch.randn(3, 3, 64, 96, generator=g, dtype=torch.float64)
    b = torch.randn(3, 3, 64, 96, generator=g, dtype=torch.float64)
    sd64 = double_state(sd)
    ref = ref_pose_head(ref_resnet(torch.cat([a, b], 1), sd64, layers)[-1], sd64, variant)
    out = net(a, b)
    assert out.shape == (3, 6)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)
    assert not torch.allclose(net(b, a), out)  # order of the pair matters


@pytest.mark.slow
@pytest.mark.parametrize("residual", [False, True], ids=["dispnet", "dispresnet_cc"])
def test_sfmlearner_dispnets_match_functional_reference(residual):
    layout = dispresnet_cc_layout() if residual else dispnet_layout()
    sd = random_state(layout, seed=4)
    net = DispResNetCC() if residual else DispNet()
    net.load_state_dict(sd)
    net.double()
    x = torch.randn(
        1, 3, 40, 56, generator=torch.Generator().manual_seed(5), dtype=torch.float64
    )  # not powers of 2
    ref = ref_dispnet(x, double_state(sd), residual)
    net.eval()
    for d, r in zip(net.disparities(x), ref):
        torch.testing.assert_close(d, r, rtol=1e-10, atol=1e-10)
    assert net(x).shape == (1, 1, 40, 56)
    outs = net.train()(torch.cat([x, x]))
    assert isinstance(outs, (list, tuple)) and [o.shape[-1] for o in outs] == [56, 28, 14, 7, 4, 2]


def test_posexpnet_matches_functional_reference():
    sd = random_state(posenet_layout(2), seed=6)
    net = PoseExpNet(2)
    net.load_state_dict(sd)
    net.double().eval()
    g = torch.Generator().manual_seed(7)
    imgs = [torch.randn(2, 3, 64, 96, generator=g, dtype=torch.float64) for _ in range(3)]
    out = net(imgs[0], imgs[1], imgs[2])
    assert out.shape == (2, 2, 6)
    ref = ref_posenet(imgs, double_state(sd)).view(2, 2, 6)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(net(imgs[0], [imgs[1], imgs[2]]), out)


def test_bf16_autocast_keeps_float32_heads():
    x = torch.randn(1, 3, 64, 64)
    net = DispResNet(18).eval()
    pose = PoseResNet(18).eval()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert net.depth(x).dtype == torch.float32
        assert pose(x, x).dtype == torch.float32


def test_factory_builds_and_validates():
    assert isinstance(build_depth_net("dispresnet", 50, "sc_depth_pl"), DispResNet)
    assert build_depth_net("dispresnet", 50).encoder.num_ch_enc == (64, 256, 512, 1024, 2048)
    assert isinstance(build_depth_net("dispnet"), DispNet)
    assert isinstance(build_pose_net("posenet"), PoseExpNet)
    assert build_pose_net("poseresnet", 18, "sc_depth_pl").arch_config() == {
        "arch": "poseresnet",
        "num_layers": 18,
        "decoder": "sc_depth_pl",
    }
    with pytest.raises(FrontendError, match="depth.arch"):
        build_depth_net("unet")
    with pytest.raises(FrontendError, match="num_layers"):
        build_depth_net("dispresnet", 19)
    with pytest.raises(FrontendError, match="decoder"):
        build_pose_net("poseresnet", 18, "monodepth")


def test_networks_follow_input_device_and_dtype():
    net = DispResNet(18).double().eval()
    x = torch.randn(1, 3, 64, 64, dtype=torch.float64)
    assert net.depth(x).dtype == torch.float64


def _save_torchvision_file(path, layers, seed=0):
    sd = random_state(torchvision_resnet_layout(layers), seed=seed)
    torch.save(sd, path)
    return sd


def test_load_pretrained_encoder_single_and_pair(tmp_path):
    path = tmp_path / "resnet18.pth"
    sd = _save_torchvision_file(path, 18)
    single = ResnetEncoder(18, 1)
    assert load_pretrained_encoder(single, path) == ["fc.bias", "fc.weight"]
    torch.testing.assert_close(
        single.encoder.layer3[1].conv2.weight, sd["layer3.1.conv2.weight"], rtol=0, atol=0
    )
    pair = ResnetEncoder(18, 2)
    load_pretrained_encoder(pair, path)
    w = pair.encoder.conv1.weight
    assert w.shape == (64, 6, 7, 7)
    torch.testing.assert_close(w, torch.cat([sd["conv1.weight"]] * 2, 1) / 2, rtol=0, atol=0)
    # Identical images through the pair encoder give the single-image features.
    single.double().eval(), pair.double().eval()
    x = torch.randn(1, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        for a, b in zip(single(x), pair(torch.cat([x, x], 1))):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_load_pretrained_encoder_rejects_wrong_depth(tmp_path):
    path = tmp_path / "resnet50.pth"
    _save_torchvision_file(path, 50)
    with pytest.raises(
        CheckpointError,
        match=r"resnet50.pth.*ResNet-18.*missing \d+ key\(s\)|resnet50.pth.*ResNet-18.*unexpected",
    ):
        load_pretrained_encoder(ResnetEncoder(18, 1), path)


def test_factory_loads_encoder_weights(tmp_path):
    path = tmp_path / "resnet18.pth"
    sd = _save_torchvision_file(path, 18, seed=9)
    net = build_pose_net("poseresnet", 18, encoder_weights=path)
    torch.testing.assert_close(
        net.encoder.encoder.bn1.running_var, sd["bn1.running_var"], rtol=0, atol=0
    )
    with pytest.raises(FrontendError, match="encoder_weights"):
        build_depth_net("dispnet", encoder_weights=path)
