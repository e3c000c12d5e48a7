# SC-Depth's depth recipe on KITTI raw (Eigen split), from the prepared format:
#
#   scslam prepare kitti_raw --root KITTI_RAW --out data/kitti_raw_416x128 --size 416x128 ...
#   scslam train --config configs/train_kitti_raw.yaml
#
# train.txt / val.txt of the prepared folder choose the scenes; validation scenes prepared with
# ground-truth depth (.npy) give depth metrics, otherwise the photometric loss is used.
train:
  dataset: prepared
  root: ../data/kitti_raw_416x128
  name: train_kitti_raw_416x128
  width: 416
  height: 128
  epochs: 200
  epoch_size: 1000
  optim:
    batch_size: 4
    lr: 0.0001
  workers: 2
  bf16: true
  channels_last: true

eval:
  max_depth: 80.0
