# SC-Depth on synthetic streets rendered along the KITTI odometry ground-truth paths:
# 00-08 for training, 09 and 10 for validation (depth metrics against the rendered depth).
# 224x64 (the ResNet encoder needs multiples of 32; 224/64 is close to KITTI's aspect) with
# bf16 autocast + channels_last (see benchmarks/bench_train.py for the step time).
# The sequences are rendered into train.root on first use (~23k frames, several minutes).
#
#   scslam train --config configs/train_synth.yaml            # then --resume to continue
#
# Paths in this file are relative to this folder (configs/); runs go under the working directory
# (output.dir), so run it from the repository root for the later stages to find this one's runs.
synth:
  width: 224
  height: 64
  moving_objects: 3
  seed: 0

train:
  dataset: synth
  root: ../runs/synth_kitti_224x64
  synth_poses: ../../shared/data/kitti_gt_poses
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  val_sequences: ["09", "10"]
  name: train_synth_224x64
  width: 224
  height: 64
  epochs: 8
  epoch_size: 500
  optim:
    batch_size: 4
    lr: 0.0002
    val_samples: 300
  lr_milestones: [6, 7]
  lr_gamma: 0.5
  bf16: true
  channels_last: true
  workers: 0
  checkpoint_every: 100

eval:
  max_depth: 80.0

runtime:
  threads: 0               # torch default (all cores); set 1 on a shared machine
