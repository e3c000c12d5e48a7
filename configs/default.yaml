# scslam default configuration. Every key is listed with its default; a config file given with
# --config overrides any subset of them, and --set section.key=value overrides on top.

data:
  kind: kitti_odometry     # reader: kitti_odometry | kitti_raw | folder | video | 7scenes
  root: ""                 # dataset root (KITTI odometry: folder holding sequences/ and poses/; else $KITTI_ODOMETRY_ROOT)
  sequence: "09"           # KITTI odometry sequence, or DATE/DRIVE for kitti_raw
  camera: 2                # KITTI camera index: 0/1 grey (replicated to RGB), 2/3 colour
  width: 416               # network input width in pixels (0 = native size)
  height: 128              # network input height in pixels (0 = native size)
  intrinsics: ""           # intrinsics YAML (fx, fy, cx, cy, optional distortion) for folder / video input
  start: 0                 # first frame to use
  stride: 1                # use every stride-th frame
  max_frames: 0            # stop after this many frames (0 = all)

eval:
  align: 7dof              # trajectory alignment before metrics: none | scale | 6dof | 7dof (Umeyama)
  segment_lengths: [100, 200, 300, 400, 500, 600, 700, 800]  # KITTI metric segment lengths in metres
  segment_step: 10         # KITTI metric: a segment starts every this many frames
  rpe_delta: 1             # RPE step in frames
  depth_min: 0.001         # depth metrics: ignore ground truth below this (metres)
  depth_max: 80.0          # depth metrics: cap ground truth and prediction at this (metres)
  garg_crop: true          # depth metrics: evaluate inside KITTI's Garg crop only
  median_scaling: true     # depth metrics: scale each prediction by median(gt) / median(pred)

synth:
  trajectory: loop         # loop | straight | path to a KITTI pose file to build the town around
  frames: 0                # number of frames to render (0 = the whole trajectory)
  width: 416               # rendered image width
  height: 128              # rendered image height
  moving_objects: 2        # cars driving through the scene (their masks are written out)
  seed: 0                  # seed of the town's layout and textures

output:
  dir: runs                # folder under which runs are written
  overwrite: false         # allow writing into an existing, non-empty output folder

runtime:
  device: auto             # auto | cpu | cuda | cuda:N | mps (auto = cuda when available, else cpu)
  threads: 0               # torch CPU threads (0 = torch's default)
  seed: 0                  # seed of torch, numpy and random for this run
