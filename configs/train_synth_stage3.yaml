# Shipped-weights recipe, stage 3 of 5: an overlay on configs/train_synth.yaml (stage 1), holding
# only what differs from it. Continues stage 2's best.pth with the warp's exact sampling
# convention (train.loss.grid_convention: exact) at a lower learning rate (seed 2).
# The whole recipe and its measurements: weights/README.md and experiments/README.md.
#
#   .venv/bin/scslam train --config configs/train_synth.yaml --config configs/train_synth_stage3.yaml
#
train:
  name: train_synth_224x64_stage3
  init_weights: ../runs/train_synth_224x64_stage2/best.pth
  epochs: 4
  optim:
    lr: 0.00005
  lr_milestones: [2, 3]
  loss:
    grid_convention: exact
  validate_first: true
  keep_epochs: true

runtime:
  seed: 2
