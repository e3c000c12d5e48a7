# Experiment: the shipped synthetic weights fine-tuned with the paper's losses plus the epipolar
# rotation prior (train.rotation_prior_weight, not one of the paper's terms). PoseNet's yaw
# drifts along a direction the photometric loss hardly sees at 224x64 (a tilt of the 10-30 m
# depths against a yaw bias, benchmarks/loss_minimum.py); the essential matrix of each training
# pair fixes the rotation without any depth. Here the warp also uses the prior's rotation
# (train.rotation_prior_warp), so the depth learns under it and PoseNet's rotation learns from
# the prior alone. Same data and settings as stage 4 otherwise; best.pth follows the f2f odometry
# of sequence 10, and 09 is scored afterwards.
#
#   scslam train --config configs/train_synth_rotprior.yaml --set train.bf16=false --set train.channels_last=false
#   .venv/bin/python benchmarks/eval_synth_odometry.py --weights rotwarp=runs/train_synth_224x64_rotwarp_w100/best.pth
#
# Measured (seed 11, 6 x 125 steps, ~35 min on 2 cores): PoseNet f2f t_err on 10 by epoch 11.9,
# 12.2, 10.8, 12.3, 14.0, 11.0 %; best.pth = epoch 3: t_err 9.22 % on 09 (10.81 % on 10), abs_rel
# 0.124 / 0.126, scale CV 6.9 / 9.4 %. On 09 the epochs give 16.0, 11.4, 9.2, 8.3, 11.6, 9.0 %.
# A replicate with seed 12 (3 epochs): 10 at 9.7, 11.3, 18.5 %, 09 at 13.2, 16.2, 9.3 %; the rule
# picks 13.2 % on 09, so the 9.22 % is not yet robust.
# Without the warp (--set train.rotation_prior_warp=false) the yaw bias came back after 875 steps;
# with weights 1 and 10 it stayed (README, "Shipped weights").
#
synth:
  width: 224
  height: 64
  moving_objects: 3
  seed: 0

train:
  dataset: synth
  root: runs/synth_kitti_224x64
  synth_poses: ../shared/data/kitti_gt_poses
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  val_sequences: ["09", "10"]
  name: train_synth_224x64_rotwarp_w100
  init_weights: weights/scslam-synth-r18-224x64.pth
  width: 224
  height: 64
  epochs: 6
  epoch_size: 125
  batch_size: 4
  lr: 0.000025
  lr_milestones: []
  bf16: true
  channels_last: true
  workers: 0
  grid_convention: exact
  rotation_prior_weight: 100.0
  rotation_prior_warp: true
  val_samples: 300
  checkpoint_every: 25
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 11
