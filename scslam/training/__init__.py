"""Application side of training: config -> frame sources, snippet datasets, networks, options,
and the two library entry points the CLI wires:

- :func:`run_training` (``scslam train --config FILE [--resume]``): SC-Depth's self-supervised
  training on any reader scslam has (``train.dataset``), with checkpoints and logs in
  ``output.dir/train.name``;
- :func:`prepare_dataset` (``scslam prepare``): write SC-Depth's prepared format (scene folders
  of jpg + ``cam.txt``, ``train.txt`` / ``val.txt``) from KITTI raw or odometry at a chosen size,
  dropping static frames.

Frame sources per ``train.dataset`` (each entry of ``train.train_sequences`` /
``train.val_sequences`` is one sequence, optionally with a frame range ``NAME[start:stop]``,
Python-style, e.g. ``7scenes_redkitchen[0:400]`` for training and ``[400:500]`` for validation):

==============  ===========================================================================
synth           synthetic streets rendered by :mod:`scslam.synth` into ``train.root`` (made
                when missing) along ``train.synth_poses/NAME.txt`` or ``synth.trajectory``;
                ground-truth depth (``depth_2``) gives depth metrics in validation
prepared        SC-Depth's prepared format at ``train.root`` (its own train.txt / val.txt)
kitti_odometry  KITTI odometry ids under ``train.root``, camera ``data.camera``
kitti_raw       DATE/DRIVE under ``train.root``; validation drives with LiDAR give depth metrics
folder / video  folders / video files (relative to ``train.root``), intrinsics ``data.intrinsics``
7scenes         7-Scenes sequence folders (relative to ``train.root``), colour images only
==============  ===========================================================================
"""

from scslam.training.prepare import (
    PreparedSceneInfo,
    PrepareSummary,
    frame_motion,
    prepare_dataset,
)
from scslam.training.run import (
    bf16_warning,
    build_networks,
    chain_relative,
    odometry_validator,
    run_dir,
    run_name,
    run_name_warning,
    run_training,
    train_options,
)
from scslam.training.sources import (
    SYNTH_DEPTH_SCALE,
    DepthPngSource,
    InMemory,
    build_datasets,
    colour_only,
    frame_sources,
    render_synthetic,
    split_frame_range,
    synth_trajectory,
)

__all__ = [
    "SYNTH_DEPTH_SCALE", "DepthPngSource", "InMemory", "PrepareSummary", "PreparedSceneInfo", "bf16_warning",
    "build_datasets", "build_networks", "chain_relative", "colour_only", "frame_motion", "frame_sources",
    "odometry_validator", "prepare_dataset", "render_synthetic", "run_dir", "run_name", "run_name_warning",
    "run_training", "split_frame_range", "synth_trajectory", "train_options",
]
