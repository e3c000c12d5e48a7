# SLAM on a synthetic sequence with the ground-truth front end: the rendered poses and depth,
# with seeded odometry drift (run.gt_*), drive the tracker; loop closure, the pose graph and the
# TSDF map run as with the networks. A default loop does 1.1 laps, so its end revisits its start.
#
#   scslam synth --out runs/synth --name loop00
#   scslam run --sequence loop00 --kitti-root runs/synth --config configs/run_synth.yaml --out runs/loop00
data:
  kind: kitti_odometry
  camera: 2
  width: 416
  height: 128

tracker:
  refine: none               # the seeded drift is what loop closure and the graph are to correct here (the exact depth would let the direct refinement remove it first)

run:
  front_end: ground_truth
  gt_rotation_noise_deg: 0.1
  gt_translation_noise: 0.01
  gt_scale_drift: 0.0002

eval:
  segment_lengths: [50, 100, 200, 400]
