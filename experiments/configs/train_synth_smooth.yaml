# Weaker smoothness (an experiment): the stage-4 weights (shipped until the rotation-prior stage) trained on with stage 4's settings
# but beta = 0.01 instead of the paper's 0.1. experiments/scripts/loss_minimum.py traced PoseNet's yaw bias
# to the network's depths at 10-30 m, which err in opposite directions in the two image halves
# (the facades of the two sides of the street). The edge-aware smoothness penalises the depth
# gradient of slanted surfaces such as facades seen along a street; at 224x64 there are few pixels
# to spread that gradient over. best.pth follows validation sequence 10's odometry; 09 stays out
# of the choice.
#
# Measured (fp32, 2-core AVX2 CPU; validation abs_rel / PoseNet f2f t_err on 10, epochs of 125
# steps; the stage-4 file: 0.136 / 13.05 %): 0.138 / 10.31 % (best.pth; 10.98 % on 09 against the
# stage-4 file's 11.63 %), 0.138 / 20.4 %, 0.135 / 19.6 %, 0.132 / 19.9 %; stopped after four epochs.
# The same with runtime.seed 7 and validation every 75 steps (--set runtime.seed=7 --set
# train.epoch_size=75): 0.137 / 20.0 %, 0.138 / 18.6 %, 0.134 / 19.5 %. So the first epoch's
# 10.3 % was a lucky draw, not beta's doing: the odometry goes the way of every other run on from
# the stage-4 file while the depth improves. And at the true poses the objective leaves the rendered depth where it
# is with beta 0.1 as with 0 (experiments/scripts/loss_minimum.py --depth-steps), so the smoothness is not
# what tilts the network's depth.
#
#   scslam train --config experiments/configs/train_synth_smooth.yaml --set train.bf16=false --set train.channels_last=false
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --sequences 09 10 \
#       --weights smooth=runs/train_synth_224x64_smooth/best.pth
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
  name: train_synth_224x64_smooth
  init_weights: ../../runs/train_synth_224x64_stage4/best_half.pth  # the stage-4 file (see train_synth_stage5.yaml)
  width: 224
  height: 64
  skip: 1
  epochs: 8
  epoch_size: 125
  optim:
    batch_size: 4
    lr: 0.000025
    val_samples: 100
  loss:
    smooth_weight: 0.01
    grid_convention: exact
  lr_milestones: []
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  validate_first: false
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  max_depth: 80.0

runtime:
  threads: 0
  seed: 6
