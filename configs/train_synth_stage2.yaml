# Stage 2 of the synthetic experiment: continue configs/train_synth.yaml's result at a lower
# learning rate with a new data order (its validation abs_rel was still falling at epoch 8).
# Same data, size and loss; starts from stage 1's best.pth.
#
#   scslam train --config configs/train_synth.yaml          # stage 1 (8 x 500 steps)
#   scslam train --config configs/train_synth_stage2.yaml   # stage 2 (6 x 500 steps)
#
# Every epoch's networks are kept (epoch_NNN.pth) so a checkpoint can also be judged by
# odometry error (experiments/scripts/eval_synth_odometry.py).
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
  name: train_synth_224x64_stage2
  init_weights: runs/train_synth_224x64/best.pth
  width: 224
  height: 64
  epochs: 6
  epoch_size: 500
  batch_size: 4
  lr: 0.0001
  lr_milestones: [3, 5]
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  val_samples: 300
  checkpoint_every: 100
  validate_first: true
  keep_epochs: true

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 1
