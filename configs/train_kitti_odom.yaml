# SC-Depth's visual-odometry recipe: KITTI odometry 00-08 for training, 09-10 for validation
# (photometric loss; the odometry benchmark has no depth), frames read and resized on the fly.
#
#   scslam train --config configs/train_kitti_odom.yaml --set train.root=/path/to/kitti_odometry
#
# For faster epochs, write the prepared format once (scslam prepare kitti_odometry ...) and
# use train.dataset: prepared.
data:
  camera: 2

train:
  dataset: kitti_odometry
  root: ../data/kitti_odometry
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  val_sequences: ["09", "10"]
  name: train_kitti_odom_416x128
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
