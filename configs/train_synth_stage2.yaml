# Shipped-weights recipe, stage 2 of 5: an overlay on configs/train_synth.yaml (stage 1), holding
# only what differs from it. Continues stage 1's best.pth at half its learning rate with a new
# data order (seed 1); keeps every epoch's networks (epoch_NNN.pth). The whole recipe and its
# measurements: weights/README.md and experiments/README.md.
#
#   .venv/bin/scslam train --config configs/train_synth.yaml --config configs/train_synth_stage2.yaml
#
train:
  name: train_synth_224x64_stage2
  init_weights: ../runs/train_synth_224x64/best.pth
  epochs: 6
  optim:
    lr: 0.0001
  lr_milestones: [3, 5]
  validate_first: true
  keep_epochs: true

runtime:
  seed: 1
