# Stage 4 of the synthetic experiment: stage 3's best.pth, exported in float16 (the file that
# shipped before stage 4), trained on at half stage 3's final learning rate, validated every 250
# steps. In stage 3 the frame-to-frame odometry swung from epoch to epoch (t_err on 09 from 12.5
# to 24.7 %) while abs_rel barely moved, so here best.pth follows the odometry of validation
# sequence 10 (train.val_odometry, train.select_by: odometry); 09 stays out of the choice and is
# scored afterwards.
#
#   scslam weights export runs/train_synth_224x64_stage3/best.pth \
#       --out runs/train_synth_224x64_stage3/best_half.pth --half
#   scslam train --config configs/train_synth_stage4.yaml   # 8 x 250 steps, ~45 min on 2 cores
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --weights stage4=runs/train_synth_224x64_stage4/best.pth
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
  name: train_synth_224x64_stage4
  init_weights: runs/train_synth_224x64_stage3/best_half.pth
  width: 224
  height: 64
  epochs: 8
  epoch_size: 250
  batch_size: 4
  lr: 0.000025
  lr_milestones: []
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  grid_convention: exact
  val_samples: 300
  checkpoint_every: 100
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  depth_max: 80.0

runtime:
  threads: 0
  seed: 4
