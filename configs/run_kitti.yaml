# SLAM on a KITTI odometry sequence with trained SC-Depth weights (left colour camera, 416x128).
#
#   scslam run --sequence 09 --kitti-root DATA/kitti_odometry --weights WEIGHTS.pth \
#       --config configs/run_kitti.yaml --out runs/slam_09
#
# Keyframes every ~0.2 median depths of motion (or 5 degrees, at least every 10 frames); loop
# candidates come from keyframes more than 20 keyframes old; the map fuses every keyframe.
data:
  kind: kitti_odometry
  camera: 2
  width: 416
  height: 128

tracker:
  keyframe_mode: motion
  keyframe_translation: 0.2
  keyframe_rotation_deg: 5.0
  keyframe_max_gap: 10

pose_graph:
  optimizer: gnc
  similarity: false

loops:
  enabled: true
  exclude_recent: 20

tsdf:
  enabled: true
  voxels_per_depth: 64.0
  max_depth_factor: 3.0

eval:
  align: 7dof
