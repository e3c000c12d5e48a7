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

train:
  dataset: synth           # training data: synth | prepared | kitti_odometry | kitti_raw | folder | video | 7scenes
  root: ""                 # dataset root (synth: folder the sequences are rendered into when missing)
  train_sequences: []      # training sequences: KITTI ids, raw DATE/DRIVE, synthetic names, folders or videos
  val_sequences: []        # validation sequences, same form (none: no validation, best.pth = last.pth)
  synth_poses: ""          # synth: folder of KITTI pose files NAME.txt the sequences follow ("" = synth.trajectory)
  max_frames: 0            # use at most this many frames of each sequence (0 = all)
  name: train              # run folder under output.dir (checkpoints, logs, resolved config)
  width: 416               # training image width (multiple of 32)
  height: 128              # training image height (multiple of 32)
  sequence_length: 3       # frames per snippet (odd; the middle one is the target)
  skip: 1                  # frame step between the frames of a snippet
  scale_crop: true         # augmentation: random zoom in [1, max_scale] and crop, intrinsics adjusted
  max_scale: 1.15          # augmentation: largest zoom factor
  flip: true               # augmentation: random horizontal flip, intrinsics adjusted
  depth_arch: dispresnet   # depth network: dispresnet | dispnet | dispresnet_cc
  pose_arch: poseresnet    # pose network: poseresnet | posenet
  num_layers: 18           # ResNet depth of the dispresnet encoder: 18 | 50
  decoder: sc_v1           # parameter names of the ResNet decoders: sc_v1 | sc_depth_pl
  encoder_weights: ""      # optional local torchvision ResNet weights (ImageNet) for the encoders
  init_weights: ""         # optional weights file to start from (scslam, SC-Depth or sc_depth_pl format)
  epochs: 200              # epochs in total (a resumed run continues up to this)
  epoch_size: 1000         # batches per epoch (0 = one pass over the training snippets)
  batch_size: 4            # snippets per batch (and per process under torchrun)
  lr: 0.0001               # Adam learning rate
  beta1: 0.9               # Adam beta1
  beta2: 0.999             # Adam beta2
  weight_decay: 0.0        # Adam weight decay
  lr_milestones: []        # epochs after which the learning rate is multiplied by lr_gamma
  lr_gamma: 0.1            # learning-rate factor at each milestone
  photo_weight: 1.0        # alpha: weight of the masked photometric loss
  smooth_weight: 0.1       # beta: weight of the edge-aware smoothness loss
  geometry_weight: 0.5     # gamma: weight of the geometry-consistency loss
  with_ssim: true          # photometric loss 0.15 L1 + 0.85 SSIM (false: L1 only)
  with_mask: true          # weight the photometric loss by the self-discovered mask M = 1 - D_diff
  with_auto_mask: true     # Monodepth2 auto-mask of pixels the warp does not explain better than no motion
  with_gc: true            # add the geometry-consistency loss to the total (false: ablation without L_GC)
  num_scales: 1            # depth scales in the loss (1 = SC-Depth's single scale; more are upsampled)
  padding_mode: zeros      # warp padding outside the source image: zeros | border
  min_valid: 10000         # a masked mean over fewer valid elements than this counts as 0 (the release's rule)
  workers: 0               # data-loading worker processes (0 = in the training process)
  bf16: false              # bfloat16 autocast for the networks (faster on recent CPUs); losses stay float32
  channels_last: false     # channels-last memory format (pairs well with bf16 on CPUs)
  val_samples: 200         # validation snippets per epoch, evenly spread (0 = all)
  checkpoint_every: 0      # also write resume.pt every this many batches (0 = at the end of each epoch)
  log_every: 10            # TensorBoard scalars every this many steps (log.csv gets every step)
  tensorboard: true        # write TensorBoard events to RUN/tb (needs the tensorboard package)
