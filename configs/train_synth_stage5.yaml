# Stage 5 of the synthetic experiment: the shipped stage-4 weights (the float16 file in weights/),
# trained on at stage 4's learning rate with an exponential moving average of the weights
# (train.ema_decay 0.995, a window of about 200 steps). In stages 3 and 4 the frame-to-frame
# odometry moved by several points of t_err within 100 steps while abs_rel barely changed, so
# picking one epoch's raw weights was partly picking noise; the average is validated and saved
# instead. best.pth follows the odometry of validation sequence 10 (09 stays out of the choice).
#
#   scslam train --config configs/train_synth_stage5.yaml   # 12 x 125 steps, ~50 min on 2 cores
#   .venv/bin/python benchmarks/eval_synth_odometry.py --weights stage5=runs/train_synth_224x64_stage5/best.pth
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
  name: train_synth_224x64_stage5
  init_weights: weights/scslam-synth-r18-224x64.pth
  width: 224
  height: 64
  epochs: 12
  epoch_size: 125
  batch_size: 4
  lr: 0.000025
  lr_milestones: []
  lr_gamma: 0.5
  bf16: false             # fp32: this recipe ran on a CPU without AVX-512 / AMX, where bf16 is
  channels_last: false    # emulated (16 s a step against 1.6 s in fp32, contiguous memory)
  workers: 0
  grid_convention: exact
  val_samples: 200
  checkpoint_every: 125
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry
  ema_decay: 0.995

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 5
