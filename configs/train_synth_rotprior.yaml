# The last stage of the shipped synthetic weights: the stage-4 file fine-tuned with the paper's
# losses plus the epipolar rotation prior (train.rotation_prior_weight, not one of the paper's
# terms), and the equal-weight average of its six epoch ends (train.average_from: 1) as the
# result. PoseNet's yaw drifts along a direction the photometric loss hardly sees at 224x64 (a
# tilt of the 10-30 m depths against a yaw bias, experiments/scripts/loss_minimum.py); the essential matrix
# of each training pair fixes the rotation without any depth. The warp also uses the prior's
# rotation (train.rotation_prior_warp), so the depth learns under it and PoseNet's rotation
# learns from the prior alone. Same data and settings as stage 4 otherwise. Even so the odometry
# swings from epoch to epoch, so no epoch is picked: average.pth averages all six. (best.pth
# still follows sequence 10's f2f odometry, for comparison.)
#
#   git show c58cada:weights/scslam-synth-r18-224x64.pth > runs/train_synth_224x64_stage4/best_half.pth
#   (the stage-4 file; or export stage 4's best.pth with --half, as in weights/README.md)
#   scslam train --config configs/train_synth_rotprior.yaml --set train.bf16=false --set train.channels_last=false
#   scslam weights export runs/train_synth_224x64_rotwarp_w100/average.pth --out weights/scslam-synth-r18-224x64.pth --half
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --weights avg=runs/train_synth_224x64_rotwarp_w100/average.pth
#
# Measured (float32 on 2 AVX2 cores, 35-45 min a run; PoseNet f2f t_err, 7-DoF alignment):
#   seed 11 (the shipped file): epochs on 10 11.9, 12.2, 10.8, 12.3, 14.0, 11.0 %, on 09 16.0,
#     11.4, 9.2, 8.3, 11.6, 9.0 %; average.pth 10.19 % on 10, 7.62 % on 09 (abs_rel 0.124 / 0.122).
#     This run predates train.average_from: its average.pth is `scslam weights average` of its
#     six epoch_NNN.pth, which equals what the option writes (tests/frontend/test_train.py).
#   seed 12: epochs on 10 9.7, 11.3, 18.5, 14.3, 15.0, 15.5 %, on 09 13.2, 16.2, 9.3, 9.6, 9.1,
#     27.0 %; the average of the six 9.67 % on 10, 8.63 % on 09 (same, averaged afterwards).
#   seed 13 (run as written here, --set runtime.seed=13): epochs on 10 10.9, 14.0, 11.2, 10.6,
#     10.1, 8.7 %, on 09 7.6, 14.4, 17.2, 9.6, 9.8, 8.8 %; average.pth 9.52 % on 10 (after epochs
#     1..6 on 10: 10.9, 10.3, 10.5, 10.2, 10.0, 9.5 %), 8.21 % on 09 (abs_rel 0.125 / 0.124).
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
  init_weights: runs/train_synth_224x64_stage4/best_half.pth  # the stage-4 file (see the header)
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
  average_from: 1

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 11
