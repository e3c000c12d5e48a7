"""Weights files: the official SC-Depth checkpoints and scslam's own format.

Readable formats (told apart by their content, not their names):

``sc_sfmlearner``
    SC-SfMLearner-Release (SC-Depth V1) and SfMLearner files such as
    ``dispnet_model_best.pth.tar`` / ``exp_pose_model_best.pth.tar``: a dict with ``state_dict``
    (and ``epoch``) holding one network. Depth: DispResNet-18/50 (``encoder.encoder.*``,
    ``decoder.decoder.<i>.*``), DispNet or the NeurIPS release's residual DispResNet
    (``conv1.0.*`` .. ``predict_disp1.0.*``). Pose: PoseResNet (``decoder.net.<i>.*``) or
    PoseNet/PoseExpNet (``conv1.0.*`` .. ``pose_pred.*``).
``sc_depth_pl``
    sc_depth_pl Lightning ``.ckpt`` files: ``state_dict`` with ``depth_net.`` and ``pose_net.``
    prefixes (a V2 ``rectify_net.`` is reported and not loaded) and ``hyper_parameters`` giving the
    ResNet depth and the dataset, hence the training resolution.
``state_dict``
    A bare state dict of one of the networks above (or with those prefixes).
``scslam``
    :func:`save_checkpoint`'s files: one or both networks, each with its ``arch_config()``, plus a
    ``meta`` dict (normalisation, training resolution, anything else), so the file alone rebuilds
    the networks.

``module.`` prefixes (DataParallel) are removed. The architecture is read from the key names and
shapes; loading is then strict: every parameter and buffer of the network must be in the file
with its shape, and every key of the file must be used, except three kinds of keys known to be
unused: a torchvision ``fc`` classifier left in a ResNet encoder (``encoder.encoder.fc.*``),
the explainability-mask branch of a PoseExpNet, and the ``num_batches_tracked`` counters of
batch norm (absent from files of old PyTorch; they do not affect the outputs).

Files are read without running arbitrary pickled code: with ``torch.load(weights_only=True)``
and, for Lightning files that pickle classes of packages that are not needed here, an unpickler
that admits only torch's weights-only allowlist and stands in an inert placeholder for any other
class.
"""

from frontend.networks.checkpoints.averaging import average_weights
from frontend.networks.checkpoints.loading import (
    DEFAULT_MEAN,
    DEFAULT_STD,
    FORMAT_NAME,
    FORMAT_VERSION,
    KINDS,
    SC_DEPTH_PL_TRAINING_SIZE,
    inspect_weights,
    load_depth_net,
    load_net,
    load_pose_net,
)
from frontend.networks.checkpoints.saving import export_weights, save_checkpoint
from frontend.networks.weights_file import detect_net, read_weights_file

__all__ = [
    "DEFAULT_MEAN",
    "DEFAULT_STD",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "KINDS",
    "SC_DEPTH_PL_TRAINING_SIZE",
    "average_weights",
    "detect_net",
    "export_weights",
    "inspect_weights",
    "load_depth_net",
    "load_net",
    "load_pose_net",
    "read_weights_file",
    "save_checkpoint",
]
