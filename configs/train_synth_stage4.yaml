# Shipped-weights recipe, stage 4 of 5: an overlay on configs/train_synth.yaml (stage 1), holding
# only what differs from it. Starts from stage 3's best.pth exported in float16, 250-step epochs
# at a constant low learning rate (seed 4); best.pth follows the frame-to-frame odometry of
# validation sequence 10 (train.val_odometry, train.select_by: odometry).
# The whole recipe and its measurements: weights/README.md and experiments/README.md.
#
#   .venv/bin/scslam weights export runs/train_synth_224x64_stage3/best.pth \
#       --out runs/train_synth_224x64_stage3/best_half.pth --half
#   .venv/bin/scslam train --config configs/train_synth.yaml --config configs/train_synth_stage4.yaml
#
train:
  name: train_synth_224x64_stage4
  init_weights: ../runs/train_synth_224x64_stage3/best_half.pth
  epoch_size: 250
  optim:
    lr: 0.000025
  lr_milestones: []
  loss:
    grid_convention: exact
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry

runtime:
  seed: 4
