# SC-Depth fine-tuned on real indoor frames: 7-Scenes redkitchen, colour only (30 Hz, so snippet
# frames are 3 apart). Frames 0-399 train, frames 400-499 validate against the Kinect depth.
# It starts from the weights scslam ships (synthetic streets, weights/); train.validate_first
# scores them before the first step, so val.csv holds "before" (epoch 0) and "after" rows.
# 160x128 (multiples of 32, close to the frames' 4:3) keeps a CPU run to minutes.
#
#   scslam train --config configs/train_7scenes.yaml
train:
  dataset: 7scenes
  root: ../../shared/data
  train_sequences: ["7scenes_redkitchen[0:400]"]
  val_sequences: ["7scenes_redkitchen[400:500]"]
  name: train_7scenes_160x128
  width: 160
  height: 128
  skip: 3
  init_weights: shipped
  validate_first: true
  epochs: 2
  epoch_size: 150
  optim:
    batch_size: 4
    lr: 0.0001
    val_samples: 0
  workers: 0
  bf16: true
  channels_last: true
  min_depth: 0.1          # validation against the Kinect depth: 0.1-10 m
  max_depth: 10.0
