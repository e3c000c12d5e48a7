# SC-Depth on your own monocular video: one or more video files (or image folders with
# train.dataset: folder), read and resized on the fly, with the camera's intrinsics YAML
# (fx, fy, cx, cy at the video's native size; optional distortion). Relative paths in a config
# file are relative to the file's folder; `shipped` names the weights scslam ships. Start from them (fine-tuning converges in far fewer steps than from scratch);
# without validation data best.pth follows last.pth.
#
#   scslam train --config configs/train_video.yaml \
#       --set train.root=/path/to/videos --set "train.train_sequences=['drive1.mp4','drive2.mp4']" \
#       --set data.intrinsics=/path/to/camera.yaml
#
# Then: scslam run --input /path/to/videos/drive3.mp4 --intrinsics /path/to/camera.yaml \
#           --weights runs/train_video_416x128/best.pth
data:
  intrinsics: camera.yaml

train:
  dataset: video
  root: videos
  train_sequences: ["drive1.mp4"]
  name: train_video_416x128
  width: 416
  height: 128
  skip: 1                  # frames between snippet frames: raise it for high frame rates or slow motion
  init_weights: shipped
  epochs: 20
  epoch_size: 1000
  optim:
    batch_size: 4
    lr: 0.0001
  bf16: true
  channels_last: true
