# Stage 3 of the synthetic experiment: stage 2's best.pth trained on with the warp's
# exact sampling convention (train.grid_convention: exact). The release's align_corners=False
# reading stretches every warp by half a pixel at the borders; at 224x64 that is 1/63 of the
# height, and the photometric loss of the rendered depth and true pose is 0.20 with it against
# 0.15 without it (sequence 00, every 15th pair). Validation abs_rel went 0.148 -> 0.131.
# Its best.pth, exported in float16, is where stage 4 (configs/train_synth_stage4.yaml) starts.
#
#   scslam train --config configs/train_synth_stage3.yaml   # after stage 2; 4 x 500 steps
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
  name: train_synth_224x64_stage3
  init_weights: runs/train_synth_224x64_stage2/best.pth
  width: 224
  height: 64
  epochs: 4
  epoch_size: 500
  batch_size: 4
  lr: 0.00005
  lr_milestones: [2, 3]
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  grid_convention: exact
  val_samples: 300
  checkpoint_every: 100
  validate_first: true
  keep_epochs: true

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 2
