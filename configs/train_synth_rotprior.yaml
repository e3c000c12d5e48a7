# Shipped-weights recipe, stage 5 of 5 (the last): an overlay on configs/train_synth.yaml
# (stage 1), holding only what differs from it. Fine-tunes the stage-4 file (stage 4's best.pth
# in float16) with the paper's losses plus the epipolar rotation prior in the loss and in the
# warp (train.loss.rotation_weight, train.loss.rotation_in_warp; not one of the paper's terms),
# seed 11, and writes average.pth, the equal-weight average of its six epoch ends
# (train.average_from: 1), which is what ships. best.pth still follows sequence 10's odometry,
# for comparison. The whole recipe and its measurements: weights/README.md and
# experiments/README.md. It was run in float32 (bf16 is emulated on the CPU it ran on):
#
#   .venv/bin/scslam weights export runs/train_synth_224x64_stage4/best.pth \
#       --out runs/train_synth_224x64_stage4/best_half.pth --half
#   (or: git show c58cada:weights/scslam-synth-r18-224x64.pth > runs/train_synth_224x64_stage4/best_half.pth)
#   .venv/bin/scslam train --config configs/train_synth.yaml --config configs/train_synth_rotprior.yaml \
#       --set train.bf16=false --set train.channels_last=false
#   .venv/bin/scslam weights export runs/train_synth_224x64_rotwarp_w100/average.pth \
#       --out weights/scslam-synth-r18-224x64.pth --half
#
train:
  name: train_synth_224x64_rotwarp_w100
  init_weights: ../runs/train_synth_224x64_stage4/best_half.pth  # the stage-4 file (see the header)
  epochs: 6
  epoch_size: 125
  optim:
    lr: 0.000025
  lr_milestones: []
  lr_gamma: 0.1            # the default; stage 1 sets 0.5 (no milestones here, so it changes nothing)
  loss:
    grid_convention: exact
    rotation_weight: 100.0
    rotation_in_warp: true
  checkpoint_every: 25
  validate_first: true
  keep_epochs: true
  val_odometry: ["10"]
  select_by: odometry
  average_from: 1

runtime:
  seed: 11
