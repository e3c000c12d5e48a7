# SC-Depth on an indoor handheld sequence (7-Scenes colour frames only; 30 Hz, so snippet
# frames are 3 apart). 256x192 keeps the 4:3 aspect of the 640x480 frames.
#
#   scslam train --config configs/train_7scenes.yaml
train:
  dataset: 7scenes
  root: ../shared/data
  train_sequences: ["7scenes_redkitchen"]
  name: train_7scenes_256x192
  width: 256
  height: 192
  skip: 3
  epochs: 50
  epoch_size: 1000
  batch_size: 4
  lr: 0.0001
  workers: 1
  bf16: true
  channels_last: true

eval:
  depth_max: 10.0
