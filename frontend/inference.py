"""Fast inference: depth and pose predictors taking uint8 RGB numpy images.

A predictor resizes images to the network size (bilinear with antialiasing, in torch),
normalises them ``(x / 255 - mean) / std``, runs the network in batches under
``torch.inference_mode`` with channels-last tensors (or through an engine of
:mod:`frontend.engines`) and returns numpy arrays. In bf16 it runs an inference copy of the network
(``frontend.networks.fuse.inference_copy``: batch norm folded into the convolutions, weights cast
to bf16 once, the pose decoder kept in float32), faster than bf16 autocast; the copy is rebuilt
when the model's weights change. It runs on the device of the model's parameters (moving the
model is the caller's business; ``device="auto"`` is resolved by the caller).

bf16 defaults (``bf16=None``): bf16 for depth wherever the device computes bf16 fast (it changes
the depth maps by well under 1 %), fp32 for pose (it changes the poses by more than 1 %); see
:data:`DEPTH_BF16_DEFAULT`, :data:`POSE_BF16_DEFAULT`, and ``docs/performance.md`` ("bf16
defaults") for the measurements behind both and for the speeds.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from frontend.engine_threads import torch_work_on_caller
from frontend.engines import build_engine, cpu_bf16_flags, resolve_engine, resolve_precision
from frontend.errors import FrontendError
from frontend.geometry import pose_vec2mat
from frontend.networks.checkpoints import DEFAULT_MEAN, DEFAULT_STD, load_depth_net, load_pose_net
from frontend.networks.fuse import inference_copy, weights_version

#: Network input size ``(width, height)`` when neither the caller nor the weights file gives one
#: (the KITTI resolution of the released SC-Depth models).
DEFAULT_SIZE = (832, 256)
#: bf16 changes depth by < 1 % (docs/performance.md, "bf16 defaults"): on by default.
DEPTH_BF16_DEFAULT = True
#: bf16 changes poses by more than 1 % (docs/performance.md, "bf16 defaults"): off by default.
POSE_BF16_DEFAULT = False


#: Relative change of the aspect ratio (width / height) between the images and the network input
#: above which :func:`aspect_warning` warns: the images are visibly stretched.
ASPECT_TOLERANCE = 0.10


def aspect_change(image_size: Sequence[int], network_size: Sequence[int]) -> float:
    """How much resizing ``image_size = (W, H)`` to ``network_size = (w, h)`` stretches the image:
    ``max(r, 1 / r) - 1`` with ``r`` the ratio of the two aspect ratios (0 = no change)."""
    (W, H), (w, h) = (float(v) for v in image_size), (float(v) for v in network_size)
    r = (w / h) / (W / H)
    return max(r, 1.0 / r) - 1.0


def aspect_warning(image_size: Sequence[int], network_size: Sequence[int], setting: str) -> str | None:
    """A one-line warning when :func:`aspect_change` exceeds :data:`ASPECT_TOLERANCE`, else None;
    ``setting`` names what sets the network size (e.g. ``run.network_size``)."""
    change = aspect_change(image_size, network_size)
    if change <= ASPECT_TOLERANCE:
        return None
    (W, H), (w, h) = image_size, network_size
    return (f"the networks run at {w}x{h} (aspect {w / h:.2f}) but the images are {W}x{H} "
            f"(aspect {W / H:.2f}): they are stretched by {100 * change:.0f} %; set {setting} to a size "
            "of the images' aspect (networks trained at one aspect may do poorly at another)")


def fast_bf16_available(device: torch.device) -> bool:
    """Whether ``device`` runs bf16 convolutions natively (AVX512-BF16/AMX CPU, bf16 CUDA GPU)."""
    device = torch.device(device)
    if device.type == "cpu":
        with contextlib.suppress(Exception):
            if torch.ops.mkldnn._is_mkldnn_bf16_supported():
                return True
        return cpu_bf16_flags()  # avx512_bf16 / amx_bf16 in /proc/cpuinfo
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return False


def resolve_bf16(bf16: bool | None, kind: str, device: torch.device) -> bool:
    """``bf16`` if given, else the default of ``kind`` (``"depth"``/``"pose"``) on ``device``."""
    if bf16 is not None:
        return bool(bf16) and torch.device(device).type in ("cpu", "cuda")
    default = DEPTH_BF16_DEFAULT if kind == "depth" else POSE_BF16_DEFAULT
    return default and fast_bf16_available(device)


def _check_size(size: Any, what: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise FrontendError(f"{what}: expected (width, height), got {size!r}") from None
    if w <= 0 or h <= 0:
        raise FrontendError(f"{what}: expected positive (width, height), got {size!r}")
    return w, h


def _as_image_list(images: Any) -> list[np.ndarray]:
    if isinstance(images, np.ndarray):
        if images.ndim != 4:
            raise FrontendError(
                f"images: expected a (B, H, W, 3) array or a list of (H, W, 3) images, got shape {images.shape}"
            )
        images = list(images)
    elif not isinstance(images, (list, tuple)):
        raise FrontendError(
            f"images: expected a (B, H, W, 3) array or a list of images, got {type(images).__name__}"
        )
    out = []
    for i, img in enumerate(images):
        img = np.asarray(img)
        if img.dtype != np.uint8:
            raise FrontendError(f"images[{i}]: expected uint8 RGB, got {img.dtype}")
        if img.ndim == 2:
            img = img[:, :, None]
        if img.ndim != 3 or img.shape[2] not in (1, 3):
            raise FrontendError(
                f"images[{i}]: expected (H, W, 3) RGB or (H, W) grey, got shape {img.shape}"
            )
        out.append(img)
    if not out:
        raise FrontendError("images: empty")
    return out


def normalisation(
    mean: Sequence[float], std: Sequence[float], device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(scale, offset)``, ``(1, 3, 1, 1)`` float32 on ``device``, such that
    ``x * scale - offset = (x / 255 - mean) / std`` (computed in float64, rounded once)."""
    std_t = torch.tensor(list(std), dtype=torch.float64).view(1, 3, 1, 1)
    scale = (1.0 / (255.0 * std_t)).to(device, torch.float32)
    offset = (torch.tensor(list(mean), dtype=torch.float64).view(1, 3, 1, 1) / std_t).to(device, torch.float32)
    return scale, offset


def preprocess(
    images: Any,
    size: tuple[int, int],
    mean: Sequence[float] = DEFAULT_MEAN,
    std: Sequence[float] = DEFAULT_STD,
    device: torch.device | str = "cpu",
    memory_format: torch.memory_format = torch.channels_last,
    norm: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """uint8 RGB images -> normalised network input.

    Grey images are replicated to three channels. Resizing is bilinear with antialiasing
    (``F.interpolate(..., antialias=True)``), skipped for images already at ``size``. The values
    are the same whatever ``memory_format``: each pixel is ``float(u8) * scale - offset``.

    Args:
        images: a list of ``(H_i, W_i, 3)`` (or ``(H_i, W_i)`` grey) uint8 arrays, or a
            ``(B, H, W, 3)`` uint8 array (at the network size: read in place, not stacked again).
        size: network ``(W, H)``.
        mean, std: per-channel normalisation of ``x / 255``.
        device: where the tensor is built.
        memory_format: the output's layout: ``torch.channels_last`` (what torch's networks prefer)
            or ``torch.contiguous_format`` (plain ``(B, 3, H, W)``, what the engines read: then
            ``x[a:b]`` is contiguous too, and no copy is made before an engine call).
        norm: ``normalisation(mean, std, device)`` when the caller keeps it (mean, std unused).

    Returns:
        ``(B, 3, H, W)`` float32 tensor on ``device`` in ``memory_format``.
    """
    w, h = _check_size(size, "size")
    device = torch.device(device)
    scale, offset = norm if norm is not None else normalisation(mean, std, device)
    if isinstance(images, np.ndarray) and images.dtype == np.uint8 and len(images) and images.shape[1:] == (h, w, 3):
        # a batch at the network size (the tracker's window): one conversion pass, no stacking
        src = torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2)
        x = torch.empty(src.shape, dtype=torch.float32, device=device, memory_format=memory_format)
        return x.copy_(src).mul_(scale).sub_(offset)
    imgs = _as_image_list(images)
    if all(img.shape == (h, w, 3) for img in imgs):  # at the network size: stacked, then one pass
        return preprocess(np.stack(imgs), size, device=device, memory_format=memory_format, norm=(scale, offset))
    x = torch.empty((len(imgs), 3, h, w), dtype=torch.float32, device=device, memory_format=memory_format)
    for i, img in enumerate(imgs):
        t = torch.from_numpy(np.ascontiguousarray(img)).to(device).permute(2, 0, 1)[None]
        if t.shape[-2:] != (h, w):
            t = t.float()
            if t.shape[1] == 1:
                t = t.expand(-1, 3, -1, -1)
            t = F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        x[i : i + 1].copy_(t)  # a (1, 1, h, w) grey image broadcasts to the three channels
    return x.mul_(scale).sub_(offset)


class _Predictor:
    kind = ""
    _load: Any = None  # load_depth_net / load_pose_net

    @classmethod
    def from_weights(
        cls,
        path: str | os.PathLike,
        device: Any = None,
        size: tuple[int, int] | None = None,
        **kwargs: Any,
    ) -> _Predictor:
        """Load this predictor's network from a weights file; size, mean and std default to its meta."""
        model, meta = cls._load(path, device=device)
        if size is None and meta.get("width") and meta.get("height"):
            size = (int(meta["width"]), int(meta["height"]))
        pred = cls(model, size=size, mean=meta["mean"], std=meta["std"], **kwargs)
        pred.meta = meta
        return pred

    def __init__(
        self,
        model: nn.Module,
        size: tuple[int, int] | None = None,
        mean: Sequence[float] = DEFAULT_MEAN,
        std: Sequence[float] = DEFAULT_STD,
        batch_size: int = 8,
        bf16: bool | None = None,
        channels_last: bool = True,
        engine: str = "torch",
        precision: str = "auto",
        cache_dir: str | os.PathLike | None = None,
        engine_torch_threads: int = 0,
    ):
        self.model = model
        #: What the weights file said (set by ``from_weights``; empty otherwise).
        self.meta: dict = {}
        self.size = _check_size(size if size is not None else DEFAULT_SIZE, "size")
        w, h = self.size
        if getattr(model, "arch", "") == "dispresnet" and (w % 32 or h % 32 or min(w, h) < 64):
            raise FrontendError(
                f"size: a DispResNet needs width and height that are multiples of 32 and >= 64, got {w}x{h}"
            )
        if len(list(mean)) != 3 or len(list(std)) != 3 or min(std) <= 0:
            raise FrontendError(
                f"normalisation: expected 3 means and 3 positive stds, got {mean!r}, {std!r}"
            )
        self.mean, self.std = tuple(float(m) for m in mean), tuple(float(s) for s in std)
        if not isinstance(batch_size, int) or batch_size < 1:
            raise FrontendError(f"batch_size: expected a positive integer, got {batch_size!r}")
        self.batch_size = batch_size
        self.device = next(model.parameters()).device
        bf16_choice = resolve_bf16(bf16, self.kind, self.device)
        #: ``"torch"``, ``"openvino"`` or ``"ncnn"`` (:func:`frontend.engines.resolve_engine`: ``auto``
        #: picks per CPU, network and precision).
        self.engine = resolve_engine(engine, self.device, kind=self.kind, precision=precision, bf16=bf16_choice)
        #: ``"fp32"``, ``"bf16"`` or ``"int8"``: ``precision`` ``auto`` follows ``bf16`` (fp32 on ncnn).
        self.precision = resolve_precision(precision, bf16_choice, self.engine)
        self.bf16 = self.precision == "bf16"
        self.cache_dir = None if cache_dir is None else str(cache_dir)
        if not isinstance(engine_torch_threads, int) or engine_torch_threads < 0:
            raise FrontendError(f"engine_torch_threads: expected 0 or a positive integer, got {engine_torch_threads!r}")
        self.engine_torch_threads = engine_torch_threads
        self._engine: Any = None
        self._engine_version: tuple | None = None
        self.channels_last = bool(channels_last)
        if self.channels_last:
            model.to(memory_format=torch.channels_last)
        self._fast: nn.Module | None = None
        self._fast_version: tuple | None = None
        #: The layout :meth:`preprocess` builds: channels-last for torch's networks, plain
        #: ``(B, 3, H, W)`` for an engine (which reads that; a batch's slices then need no copy).
        self.input_format = (torch.channels_last if self.engine == "torch" and self.channels_last
                             else torch.contiguous_format)
        self._norm = normalisation(self.mean, self.std, self.device)

    def runner(self) -> nn.Module:
        """The module that runs: ``model`` itself in float32, else its bf16 inference copy
        (batch norm folded, weights cast once; rebuilt when ``model``'s weights change)."""
        if not self.bf16:
            return self.model
        version = weights_version(self.model)
        if self._fast is None or version != self._fast_version:
            self._fast = inference_copy(self.model, torch.bfloat16)  # an eval-mode copy
            if self.channels_last:
                self._fast.to(memory_format=torch.channels_last)
            self._fast_version = version
        return self._fast

    def engine_runner(self) -> Any:
        """The optimised engine (``engine != "torch"``), built for the model's current weights
        (rebuilt when they change; converted once, then read from the cache)."""
        version = weights_version(self.model)
        if self._engine is None or version != self._engine_version:
            self._engine = build_engine(self.model, self.kind, self.size, self.precision, self.cache_dir,
                                        threads=torch.get_num_threads(), engine=self.engine)
            self._engine_version = version
        return self._engine

    def prepare(self) -> None:
        """Convert (or read from the cache) and compile the engine now rather than on the first
        batch; int8 waits for its calibration frames (the first batch)."""
        if self.engine != "torch" and self.precision != "int8":
            engine = self.engine_runner()
            if not engine.loaded:
                engine.load()

    def release(self) -> None:
        """Free what running the network holds beside ``model``: the compiled engine's network
        and buffers and the bf16 inference copy. Both are built again on the next prediction."""
        if self._engine is not None and hasattr(self._engine, "release"):
            self._engine.release()
        self._fast = self._fast_version = None

    def _run_engine(self, *xs: torch.Tensor) -> list[torch.Tensor]:
        arrays = [x.detach().to("cpu", torch.float32).contiguous().numpy() for x in xs]
        return [torch.from_numpy(a) for a in self.engine_runner()(*arrays)]

    @contextlib.contextmanager
    def _running(self) -> Iterator[nn.Module]:
        if self.bf16:
            net = self.runner()  # built outside inference mode: its tensors stay ordinary
            with torch.inference_mode():
                yield net
            return
        was_training = self.model.training
        self.model.eval()
        try:
            with torch.inference_mode():
                yield self.model
        finally:
            self.model.train(was_training)

    def _prepare(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(self.device, torch.bfloat16 if self.bf16 else torch.float32)
        return x.contiguous(memory_format=torch.channels_last if self.channels_last else torch.contiguous_format)

    def preprocess(self, images: Any) -> torch.Tensor:
        """:func:`preprocess` with this predictor's size, normalisation, device and
        :attr:`input_format`."""
        return preprocess(images, self.size, device=self.device, memory_format=self.input_format, norm=self._norm)


class DepthPredictor(_Predictor):
    """Depth maps from images with a depth network of :mod:`frontend.networks`.

    Args:
        model: a depth network (``model.depth(x)`` gives ``(B, 1, H, W)`` depth); its device
            is the predictor's. Switched to channels-last memory if ``channels_last``.
        size: network input ``(W, H)`` (default :data:`DEFAULT_SIZE`); multiples of 32 (and
            >= 64) for DispResNet.
        mean, std: input normalisation (the weights file's meta; default SC-Depth's).
        batch_size: images per forward pass.
        bf16: run a bf16 inference copy of the model (:meth:`runner`); None ->
            :data:`DEPTH_BF16_DEFAULT` where the device has fast bf16.
        channels_last: run in channels-last memory format (faster on CPU).
        engine, precision, cache_dir: :mod:`frontend.engines` (``torch``, ``openvino``, ``ncnn``, ``auto``).
        engine_torch_threads: with an engine other than torch, torch's intra-op threads for the
            tensor work around it (resize, normalise, copies); 0 keeps the caller's count. 1 keeps
            torch's OpenMP threads from waking and then spinning against the engine's own threads,
            which they do unless ``OMP_WAIT_POLICY=PASSIVE`` was set before torch loaded: 200
            frames' networks took 8.1 s with spinning threads, 2.3 s with torch on one thread.
    """

    kind = "depth"
    _load = staticmethod(load_depth_net)

    def predict_tensor(self, x: torch.Tensor) -> torch.Tensor:
        """Depth of normalised images: ``(B, 3, H, W)`` -> ``(B, 1, H, W)`` float32 (one pass)."""
        if self.engine != "torch":
            return self._run_engine(x)[0]
        with self._running() as net:
            return net.depth(self._prepare(x)).float()

    @torch_work_on_caller
    def predict(self, images: Any, at_input_size: bool = False) -> np.ndarray | list[np.ndarray]:
        """Depth maps (network units) of uint8 RGB images.

        Args:
            images: a list of ``(H_i, W_i, 3)`` uint8 arrays (or ``(H_i, W_i)`` grey), or a
                ``(B, H, W, 3)`` uint8 array.
            at_input_size: resize each depth map back to its image's size (bilinear).

        Returns:
            ``(B, H, W)`` float32 at the network size; with ``at_input_size``, ``(B, H_i, W_i)``
            when all images share a size, else a list of ``(H_i, W_i)`` float32 arrays.
        """
        imgs = _as_image_list(images)
        chunks = []
        for start in range(0, len(imgs), self.batch_size):
            part = imgs[start : start + self.batch_size]
            depth = self.predict_tensor(self.preprocess(part))
            if at_input_size:
                for img, d in zip(part, depth):
                    if d.shape[-2:] != img.shape[:2]:
                        d = F.interpolate(
                            d[None], size=img.shape[:2], mode="bilinear", align_corners=False
                        )[0]
                    chunks.append(d[0].cpu().numpy())
            else:
                chunks.extend(depth[:, 0].cpu().numpy())
        if len({c.shape for c in chunks}) == 1:
            return np.stack(chunks).astype(np.float32, copy=False)
        return [c.astype(np.float32, copy=False) for c in chunks]

    @torch_work_on_caller
    def predict_with_descriptors(self, images: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """Depth maps at the network size and, for a DispResNet, each image's retrieval
        descriptor: the encoder's deepest feature map averaged over the image.

        Returns:
            ``(depth (B, h, w) float32, descriptors (B, C) float32)``, descriptors None for a
            network without a ResNet encoder (C = 512 for ResNet-18).
        """
        imgs = _as_image_list(images)
        if getattr(self.model, "arch", "") != "dispresnet" or getattr(self.model, "encoder", None) is None:
            return np.asarray(self.predict(imgs), dtype=np.float32), None
        depths, descs = [], []
        for start in range(0, len(imgs), self.batch_size):
            x = self.preprocess(imgs[start : start + self.batch_size])
            if self.engine != "torch":
                depth, desc = self._run_engine(x)
            else:
                kept: list[torch.Tensor] = []
                # the module that runs may be a bf16 copy of the model (runner())
                hook = self.runner().encoder.register_forward_hook(
                    lambda module, inputs, outputs, kept=kept: kept.append(outputs[-1].float().mean(dim=(2, 3))))
                try:
                    depth = self.predict_tensor(x)
                finally:
                    hook.remove()
                desc = kept[-1]
            depths.append(depth[:, 0].cpu().numpy().astype(np.float32, copy=False))
            descs.append(desc.cpu().numpy().astype(np.float32, copy=False))
        return np.concatenate(depths), np.concatenate(descs)


class PosePredictor(_Predictor):
    """Relative poses from image pairs with a pose network of :mod:`frontend.networks`.

    Arguments as :class:`DepthPredictor`; ``bf16=None`` -> :data:`POSE_BF16_DEFAULT`.
    """

    kind = "pose"
    _load = staticmethod(load_pose_net)

    def predict_tensor(self, x_tgt: torch.Tensor, x_ref: torch.Tensor) -> torch.Tensor:
        """Pose vectors of ``T_ref_tgt`` for normalised ``(B, 3, H, W)`` pairs -> ``(B, 6)`` float32."""
        if self.engine != "torch":
            return self._run_engine(x_tgt, x_ref)[0]
        with self._running() as net:
            return net(self._prepare(x_tgt), self._prepare(x_ref)).float()

    def _vectors(self, x_tgt: torch.Tensor, x_ref: torch.Tensor) -> np.ndarray:
        out = [
            self.predict_tensor(x_tgt[s : s + self.batch_size], x_ref[s : s + self.batch_size])
            .double()
            .cpu()
            for s in range(0, x_tgt.shape[0], self.batch_size)
        ]
        return torch.cat(out).numpy()

    @torch_work_on_caller
    def predict(self, images_tgt: Any, images_ref: Any) -> np.ndarray:
        """``[tx, ty, tz, rx, ry, rz]`` of ``T_ref_tgt`` for each (target, reference) pair.

        Args:
            images_tgt, images_ref: equally many uint8 RGB images (list or ``(B, H, W, 3)``).

        Returns:
            ``(B, 6)`` float64.
        """
        tgt, ref = _as_image_list(images_tgt), _as_image_list(images_ref)
        if len(tgt) != len(ref):
            raise FrontendError(
                f"pose pairs: {len(tgt)} target images but {len(ref)} reference images"
            )
        return self._vectors(self.preprocess(tgt), self.preprocess(ref))

    def predict_matrix(self, images_tgt: Any, images_ref: Any) -> np.ndarray:
        """``T_ref_tgt`` as ``(B, 4, 4)`` float64 for each (target, reference) pair."""
        return vectors_to_matrices(self.predict(images_tgt, images_ref))

    @torch_work_on_caller
    def predict_sequence(self, images: Any) -> np.ndarray:
        """Frame-to-frame motion of a sequence, each image preprocessed once.

        Args:
            images: ``N >= 2`` uint8 RGB images in time order.

        Returns:
            ``(N - 1, 4, 4)`` float64 ``T_{t+1}_t`` (the network's ``pose_net(I_t, I_{t+1})``),
            so that ``T_world_{t+1} = T_world_t @ inv(T_{t+1}_t)``.
        """
        if not (isinstance(images, np.ndarray) and images.ndim == 4):
            images = _as_image_list(images)  # (a (B, H, W, 3) array is read in place by preprocess)
        if len(images) < 2:
            raise FrontendError(f"predict_sequence: expected at least 2 images, got {len(images)}")
        x = self.preprocess(images)  # each image once; for an engine x[:-1] and x[1:] are contiguous views
        return vectors_to_matrices(self._vectors(x[:-1], x[1:]))


def vectors_to_matrices(vectors: np.ndarray) -> np.ndarray:
    """SC-Depth pose vectors ``(B, 6)`` -> ``(B, 4, 4)`` float64 transforms (``pose_vec2mat``)."""
    return pose_vec2mat(torch.as_tensor(np.asarray(vectors, dtype=np.float64))).numpy()
