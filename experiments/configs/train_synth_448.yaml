# The synthetic experiment at twice the resolution (448x128, an experiment): the stage-4
# weights (trained at 224x64) trained on with stage 4's settings on the same towns rendered at
# 448x128. At 224x64 a pose network's rotation bias of 0.03 deg/frame, which is what fails its
# odometry, moves pixels by under 0.1 px, so the photometric loss hardly sees it; at 448x128 the
# same bias moves them twice as far. best.pth follows validation sequence 10's odometry; 09 stays
# out of the choice.
#
# Measured (fp32 on a 2-core AVX2 CPU, 7 s a step, 100 min; validation abs_rel / PoseNet f2f
# t_err on 10 per epoch of 125 steps): before 0.442 / 36.0 % (the 224x64 weights run at 448x128),
# then 0.219 / 35.2, 0.185 / 25.9 (best.pth), 0.166 / 37.2, 0.153 / 31.2, 0.150 / 28.2 and
# 0.146 / 34.0 %. On 09: best.pth 23.0 % t_err (abs_rel 0.182), the last epoch 34.8 % (0.145),
# against the stage-4 224x64 file's 11.6 %. The depth network adapts to the new size within 750
# steps; the pose network does not, so this is not shipped.
#
#   scslam train --config experiments/configs/train_synth_448.yaml     # renders ~26k frames on first use
#   .venv/bin/python experiments/scripts/eval_synth_odometry.py --root runs/synth_kitti_448x128 \
#       --weights hr=runs/train_synth_448x128/best.pth
#
synth:
  width: 448
  height: 128
  moving_objects: 3
  seed: 0

train:
  dataset: synth
  root: ../../runs/synth_kitti_448x128
  synth_poses: ../../../shared/data/kitti_gt_poses
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  val_sequences: ["09", "10"]
  name: train_synth_448x128
  init_weights: ../../runs/train_synth_224x64_stage4/best_half.pth  # the stage-4 file (see train_synth_stage5.yaml)
  width: 448
  height: 128
  epochs: 6
  epoch_size: 125
  optim:
    batch_size: 4
    lr: 0.000025
    val_samples: 300
  lr_milestones: []
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  loss:
    grid_convention: exact
  checkpoint_every: 50
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

eval:
  max_depth: 80.0

runtime:
  threads: 0
  seed: 4
