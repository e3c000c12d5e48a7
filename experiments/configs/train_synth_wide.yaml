# NOTE: train.extra_skips was removed from scslam in commit f75a4c5 (no shipped recipe used it), so
# this file no longer loads at the current commit; it stays as the record of the run. It ran as
# written at commit 5933ea2 (git checkout 5933ea2, then the command below).
#
# Wider baselines mixed in (an experiment, not shipped): the stage-4 weights (shipped until the rotation-prior stage) trained on with
# stage 4's settings, on snippets one frame apart and, pooled with them, snippets two frames apart
# (train.extra_skips: [2]). The idea: at 224x64 a point 60 m away moves under a pixel between
# neighbouring frames and the depth network underestimates such depths (median 0.74 of the truth
# beyond 40 m); two frames apart the far points move twice as far. best.pth follows validation
# sequence 10's odometry; 09 stays out of the choice.
#
# Measured (fp32, 2-core AVX2 CPU, 2.5 s a step; validation abs_rel / PoseNet f2f t_err on 10):
# before 0.136 / 13.05 %, epoch 1 0.139 / 21.0 %, epoch 2 0.140 / 20.1 %; stopped there, because
# experiments/scripts/loss_minimum.py showed the idea wrong: on 05 the training loss's pose minimum with the
# network's depth is off by +0.026 deg/frame in yaw (+0.001 with the rendered depth), and with the
# network's depth in one band only it is +0.001 (0-10 m), +0.019 (10-30 m) and +0.004 deg (beyond
# 30 m). The far depths are not what biases PoseNet (+0.019 deg on the same pairs); the 10-30 m
# depths are, whose error differs between the image halves (median log ratio -0.029 left, +0.016
# right).
#
#   scslam train --config experiments/configs/train_synth_wide.yaml --set train.bf16=false --set train.channels_last=false
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --sequences 09 10 \
#       --weights wide=runs/train_synth_224x64_wide/best.pth
#
synth:
  width: 224
  height: 64
  moving_objects: 3
  seed: 0

train:
  dataset: synth
  root: ../../runs/synth_kitti_224x64
  synth_poses: ../../../shared/data/kitti_gt_poses
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  val_sequences: ["09", "10"]
  name: train_synth_224x64_wide
  init_weights: ../../runs/train_synth_224x64_stage4/best_half.pth  # the stage-4 file (see train_synth_stage5.yaml)
  width: 224
  height: 64
  skip: 1
  extra_skips: [2]
  epochs: 12
  epoch_size: 125
  optim:
    batch_size: 4
    lr: 0.000025
    val_samples: 100
  lr_milestones: []
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  loss:
    grid_convention: exact
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  max_depth: 80.0

runtime:
  threads: 0
  seed: 6
