# Stage 5 of the synthetic experiment (an experiment, not shipped): the stage-4 weights,
# trained on for 3 x 125 steps at stage 4's learning rate without the horizontal flip.
# SC-Depth's flip mirrors the intrinsics too (cx' = W - 1 - cx), so with the synthetic camera's
# off-centre principal point it shows PoseNet, which never sees K, images of a camera it never
# meets at test time. best.pth follows validation sequence 10's odometry; 09 stays out of it.
#
# Measured (PoseNet f2f t_err, 10 / 09): epoch 1 12.6 / 11.0 % (best.pth), epoch 2 14.0 / 11.5 %,
# epoch 3 15.0 / 9.6 % (a fourth epoch: 19.8 / 13.5 %); the stage-4 file 13.1 / 11.6 %. Restarts from stage 4 with the
# flip gave 14.2-21.5 % on 10 (raw weights, 6 x 100 steps) and 14.9-17.1 % (moving average,
# 5 x 125 steps). A gain of about 0.5 points, inside the epoch-to-epoch spread, and the
# odometry drifts away without the flip too, so the stage-4 file shipped on.
#
#   git show c58cada:weights/scslam-synth-r18-224x64.pth > runs/train_synth_224x64_stage4/best_half.pth
#   (the stage-4 file, shipped until the rotation-prior stage; or export stage 4's best.pth with --half, as in train_synth_stage4.yaml)
#   scslam train --config experiments/configs/train_synth_stage5.yaml   # 3 x 125 steps, ~20 min on 2 cores
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --weights stage5=runs/train_synth_224x64_stage5/best.pth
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
  name: train_synth_224x64_stage5
  init_weights: ../../runs/train_synth_224x64_stage4/best_half.pth
  width: 224
  height: 64
  epochs: 3
  epoch_size: 125
  optim:
    batch_size: 4
    lr: 0.000025
    val_samples: 100
  lr_milestones: []
  bf16: false             # fp32: this recipe ran on a CPU without AVX-512 / AMX, where bf16 is
  channels_last: false    # emulated (16 s a step against 1.6-2.6 s in fp32, contiguous memory)
  workers: 0
  loss:
    grid_convention: exact
  flip: false
  validate_first: false
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  max_depth: 80.0

runtime:
  threads: 0
  seed: 6
