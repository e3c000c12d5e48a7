# scslam default configuration. Every key is listed with its default; a config file given with
# --config overrides any subset of them, and --set section.key=value (section.sub.key=value for the
# nested ones) overrides on top. The defaults live in the dataclasses of scslam/config/sections.py,
# frontend/config.py and backend/config.py (tests/scslam/test_config.py keeps this file equal to them).
# The user tier, the few keys most runs set, is scslam.config.USER_KEYS (scslam config show --user,
# docs/configuration.md); every other key is an expert setting. Keys renamed or no longer settings
# are listed in scslam/config/moved.py (a file or --set that gives one is told what replaced it).
# Each comment says what its key does; the measurements behind the defaults are in
# experiments/README.md and docs/performance.md.

# data: what `scslam run` reads
data:
  kind: kitti_odometry       # reader: kitti_odometry | kitti_raw | folder | video | 7scenes
  root: ''                   # dataset root (KITTI odometry: folder holding sequences/ and poses/; else $KITTI_ODOMETRY_ROOT)
  sequence: "09"             # KITTI odometry sequence, or DATE/DRIVE for kitti_raw
  camera: 2                  # KITTI camera index: 0/1 grey (replicated to RGB), 2/3 colour
  width: 0                   # width the frames are read at, pixels; 0 = from the input's aspect at data.height (nearest multiple of 32: 640x480 -> 160, KITTI -> 416); width and height both 0 = native size. An adapted run's networks run at this size too (run.network_size overrides)
  height: 128                # height the frames are read at, pixels (0 with a width given = from the input's aspect)
  intrinsics: ''             # intrinsics YAML (fx, fy, cx, cy, optional distortion, fps) for folder / video input; example: configs/cameras/example.yaml
  pattern: ''                # folder input: glob on the file names of the camera frames, e.g. '*.color.*' (7-Scenes); '' = every image file
  mixed_images: false        # folder input: accept images that differ in format, channels, bit depth or size (refused otherwise)
  timestamps: ''             # folder / video input: text file with one time in seconds per frame ('' = frame / fps of the intrinsics file, default 10)
  ground_truth: ''           # folder / video input: pose file, one camera-to-world pose per frame (12 numbers, KITTI 3x4, or 16, a flattened 4x4); '' = none. Runs then score their trajectories
  depth: ''                  # folder input with ground_truth: folder of measured depth maps (uint16 millimetre PNGs named as the images; some images may have none); runs then score their mesh against these maps fused with the ground-truth poses (metrics.json map)
  start: 0                   # first frame to use
  stride: 1                  # use every stride-th frame
  max_frames: 0              # stop after this many frames (0 = all)
  on_bad_frame: stop         # scslam run, a frame that cannot be read (corrupt, truncated, other size): stop (naming it, after writing the frames before it) | skip (listed as skipped_frames in metrics.json and keyframes.json)

# eval: how runs and files are scored (scslam run, eval-odom, eval-depth, compare)
eval:
  align: 7dof                # trajectory alignment before metrics: none | scale | 6dof | 7dof (Umeyama)
  segment_lengths: [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0]  # KITTI metric segment lengths in metres
  segment_step: 10           # KITTI metric: a segment starts every this many frames
  rpe_delta: 1               # RPE step in frames
  depth_preset: kitti        # depth metrics: ground-truth PNG convention: kitti (metres x 256, 1e-3..80 m, Garg crop) | 7scenes (millimetres, 65535 = invalid, 0.1..10 m)
  depth_scale: 0.0           # depth metrics: ground-truth PNG value per metre (0 = the preset's: 256 kitti, 1000 7scenes)
  min_depth: 0.0             # depth metrics: ignore ground truth below this (metres; 0 = the preset's)
  max_depth: 0.0             # depth metrics: cap ground truth and prediction at this (metres; 0 = the preset's)
  garg_crop: true            # depth metrics: evaluate inside Garg's crop where the preset has one (kitti only)
  median_scaling: true       # depth metrics: scale each prediction by median(gt) / median(pred)
  mesh_threshold: 0.5        # mesh F-score (synthetic runs): distance in metres within which mesh and scene points match (runs scored against measured depth, 7-Scenes or data.depth, use 0.05 and 0.10 m)
  mesh_samples: 100000       # mesh F-score: points sampled on the scene mesh near the keyframes, or on the surface fused from measured depth (also the most mesh vertices scored)
  loop_truth_translation: 1.0  # with ground truth: a loop is true when its translation is this close to the truth (metres, after the trajectory's scale)
  loop_truth_rotation_deg: 5.0  # with ground truth: ... and its rotation this close (degrees)
  revisit_distance: 0.0      # with ground truth: keyframes closer than this (metres, < 30 deg apart) are revisits, for the loop recall (0 = from the data: 10 m on KITTI, 0.3 m on 7-Scenes, else a 40th of the ground truth's extent, 0.3-10 m)

# synth: rendered synthetic sequences (scslam synth, scslam demo, train.dataset: synth)
synth:
  trajectory: loop           # loop | straight | path to a KITTI pose file to build the town around
  frames: 0                  # number of frames to render (0 = the whole trajectory)
  width: 416                 # rendered image width
  height: 128                # rendered image height
  moving_objects: 2          # cars driving through the scene (their masks are written out)
  seed: 0                    # seed of the town's layout and textures
  aliasing: 0.0              # 0, or the length in metres of identical blocks the roadside repeats (perceptual aliasing)

# output: where runs are written
output:
  dir: runs                  # folder under which runs are written
  overwrite: false           # allow writing into an existing, non-empty output folder

# runtime: device, threads, seeds, memory
runtime:
  device: auto               # auto | cpu | cuda | cuda:N | mps (auto = cuda when available, else cpu)
  threads: 0                 # torch CPU threads (0 = torch's default)
  seed: 0                    # seed of torch, numpy and random for this run
  prefetch: 16               # scslam run: frames read and decoded ahead on a background thread (0 = read in the frame loop)
  trim_memory: true          # scslam run: return freed heap memory to the system every 32 frames (after a window of frames; glibc), so the RSS stays flat on long runs
  engine: auto               # network inference (run, infer, evaluation; not training): auto (torch on a GPU; on a CPU per network: ncnn for the fp32 pose network on CPUs without AVX-512, else openvino; see docs/performance.md) | torch | openvino (falls back to torch, saying so, where OpenVINO is not installed) | ncnn (Winograd convolution, fp32 only; falls back to openvino, saying so, where ncnn is not installed)
  precision: auto            # inference arithmetic of both networks: auto (fp32 PoseNet; DispResNet bf16 where the CPU runs bf16 natively, AVX512-BF16/AMX, else fp32) | fp32 | bf16 | int8 (openvino + NNCF, calibrated on the sequence's first frames)
  cache_dir: ''              # converted networks, one folder per weights hash, size and precision ('' = $SCSLAM_CACHE_DIR, else $XDG_CACHE_HOME/scslam, else ~/.cache/scslam)

# train: scslam train. Data, augmentation and networks here; the schedule and validation are
# frontend.config.TrainOptions, the optimiser block (train.optim) frontend.config.OptimOptions, the
# losses (train.loss) frontend.config.LossConfig
train:
  dataset: synth             # training data: synth | prepared | kitti_odometry | kitti_raw | folder | video | 7scenes
  root: ''                   # dataset root (synth: folder the sequences are rendered into when missing)
  train_sequences: []        # training sequences: KITTI ids, raw DATE/DRIVE, synthetic names, folders or videos
  val_sequences: []          # validation sequences, same form (none: no validation, best.pth = last.pth)
  synth_poses: ''            # synth: folder of KITTI pose files NAME.txt the sequences follow ("" = synth.trajectory)
  max_frames: 0              # use at most this many frames of each sequence (0 = all)
  name: ''                   # run folder under output.dir (checkpoints, logs, resolved config); '' = train_<dataset>_<width>x<height> of the size trained at
  width: 416                 # training image width (multiple of 32)
  height: 128                # training image height (multiple of 32)
  sequence_length: 3         # frames per snippet (odd; the middle one is the target)
  skip: 1                    # frame step between the frames of a snippet (>= 1; unlike adapt.skip no 0 = auto: that measures the motion with trained networks, which training has not yet)
  scale_crop: true           # augmentation: random zoom in [1, max_scale] and crop, intrinsics adjusted
  max_scale: 1.15            # augmentation: largest zoom factor
  flip: true                 # augmentation: random horizontal flip, intrinsics adjusted
  depth_arch: dispresnet     # depth network: dispresnet | dispnet | dispresnet_cc
  pose_arch: poseresnet      # pose network: poseresnet | posenet
  num_layers: 18             # ResNet depth of the dispresnet encoder: 18 | 50
  decoder: sc_v1             # parameter names of the ResNet decoders: sc_v1 | sc_depth_pl
  encoder_weights: ''        # optional local torchvision ResNet weights (ImageNet) for the encoders
  init_weights: ''           # optional weights file to start from (scslam, SC-Depth or sc_depth_pl format)
  rotation_prior_min_parallax: 1.0  # no prior for a pair with less translation parallax than this, pixels
  val_odometry: []           # validation sequences (of val_sequences, with ground-truth poses) whose whole PoseNet f2f chain is scored at every validation: t_err, r_err, ATE (7-DoF)
  epochs: 200                # epochs in total (a resumed run continues up to this)
  epoch_size: 1000           # batches per epoch (0 = one pass over the training snippets)
  lr_milestones: []          # epochs after which the learning rate is multiplied by lr_gamma
  lr_gamma: 0.1              # learning-rate factor at each milestone
  workers: 0                 # data-loading worker processes (0 = in the training process)
  bf16: false                # bfloat16 autocast for the networks (faster on recent CPUs); losses stay float32
  channels_last: false       # channels-last memory format (pairs well with bf16 on CPUs)
  checkpoint_every: 0        # also write resume.pt every this many batches (0 = at the end of each epoch)
  log_every: 10              # TensorBoard scalars every this many steps (log.csv gets every step)
  tensorboard: true          # write TensorBoard events to RUN/tb (needs the tensorboard package)
  validate_first: false      # validate the initial networks first (epoch 0 in val.csv: the "before" of fine-tuning)
  keep_epochs: false         # also keep every epoch's networks as epoch_NNN.pth (best.pth follows select_by)
  select_by: score           # what best.pth follows: score (abs_rel, or the photometric loss without depth) | odometry (the mean f2f t_err over val_odometry)
  average_from: 0            # from this epoch on (1 = all, 0 = off), average the networks of every epoch end with equal weights into RUN/average.pth, validated each epoch (val_average.csv)
  min_depth: 0.001           # validation depth metrics: ignore ground truth below this (metres)
  max_depth: 80.0            # validation depth metrics: cap ground truth and prediction at this (metres)
  max_minutes: 0.0           # stop after the step that passes this many minutes of training, closing the epoch (0 = no limit)
  optim:  # OptimOptions: the optimiser block train and adapt share (adapt.optim)
    lr: 0.0001               # Adam learning rate
    betas: [0.9, 0.999]      # Adam (beta1, beta2)
    weight_decay: 0.0        # Adam weight decay
    batch_size: 4            # snippets per batch (and per process under torchrun)
    warmup_steps: 0          # raise the learning rate linearly over the first this many steps (0 = none)
    freeze_bn: false         # keep the batch-norm running statistics (true) or let the batches' own replace them (false)
    val_samples: 200         # validation snippets per validation, evenly spread (0 = all)
  loss:  # LossConfig
    photo_weight: 1.0        # alpha: weight of the masked photometric loss
    smooth_weight: 0.1       # beta: weight of the edge-aware smoothness loss
    geometry_weight: 0.5     # gamma: weight of the geometry-consistency loss
    ssim_weight: 0.85        # weight of (1 - SSIM) / 2 in the photometric loss; L1 gets the rest (the paper: 0.85)
    with_ssim: true          # photometric loss mixes SSIM (ssim_weight) with L1 (false: L1 only)
    with_mask: true          # weight the photometric loss by the self-discovered mask M = 1 - D_diff
    with_auto_mask: true     # Monodepth2 auto-mask of pixels the warp does not explain better than no motion
    with_gc: true            # add the geometry-consistency loss to the total (false: ablation without L_GC)
    num_scales: 1            # depth scales in the loss (1 = SC-Depth's single scale; more are upsampled)
    padding_mode: zeros      # warp padding outside the source image: zeros | border | reflection
    min_valid: 10000         # a masked mean over fewer valid elements than this counts as 0 (the release's rule)
    grid_convention: release  # warp sampling: release (SC-SfMLearner's align_corners=False reading, a half-pixel stretch at the borders) | exact (reads the projected pixel; identity pose = identity warp)
    rotation_weight: 0.0     # not in the paper (0 = off): L1 pull (radians) of PoseNet's rotations towards the essential matrix's of each training pair (corners, Lucas-Kanade, USAC)
    rotation_in_warp: false  # with the prior: warp with its rotation (PoseNet's translation) where a pair has one

# tracker: frontend.config.TrackerConfig; tracker.direct: AlignConfig, tracker.epipolar: EpipolarConfig
tracker:
  keyframe_mode: motion      # keyframes by motion thresholds (motion) or every keyframe_every frames (every)
  keyframe_every: 5          # "every" mode: a keyframe every this many frames
  keyframe_translation: 0.2  # "motion" mode: translation since the last keyframe / its median depth
  keyframe_rotation_deg: 5.0  # "motion" mode: rotation since the last keyframe, degrees (PoseNet's; with a refinement also the refined pose's, which makes a keyframe of a frame PoseNet underestimated the turn of)
  keyframe_max_gap: 10       # "motion" mode: a keyframe at least every this many frames
  fb_average: false          # average the forward pose with the inverted backward one (twice the PoseNet calls)
  window: 8                  # frames per batched network call (results come out up to window - 1 frames late)
  refine: hybrid             # poses the graph is built on: none (PoseNet's) | direct (photometric alignment to the keyframe's predicted depth, taken where it lowers the cost by direct.min_gain) | epipolar (rotation and heading from the essential matrix of tracked corners, length from the depth) | hybrid (direct, with the epipolar pose where it turns PoseNet's by more than epipolar.lost_rotation_deg or epipolar.max_direction_deg); trajectory_f2f stays PoseNet's chain
  direct:  # AlignConfig
    levels: 3                # direct: pyramid levels (coarse to fine)
    iterations: [6, 4, 3]    # direct: Gauss-Newton iterations per level, coarsest first
    points: 3000             # direct: keyframe pixels used per pyramid level (highest gradient)
    min_gradient: 0.01       # direct: smallest intensity gradient (0-1 intensities per pixel) of a used pixel
    huber: 1.345             # direct: Huber threshold in robust standard deviations (1.4826 MAD)
    max_rotation_deg: 3.0    # direct: largest accepted change of PoseNet's rotation, degrees
    max_translation: 0.2     # direct: largest accepted change of PoseNet's translation (fraction of the keyframe's median depth)
    min_points: 100          # direct: fewest valid points for a pyramid level to be solved
    min_level_height: 24     # direct: coarser levels than this many pixels high are dropped
    min_gain: 0.2            # direct: a refinement is taken only where it lowers the photometric cost by this fraction (else PoseNet's pose stays)
  epipolar:  # EpipolarConfig
    features: 1000           # epipolar: most Shi-Tomasi corners per keyframe
    quality: 0.001           # epipolar: Shi-Tomasi quality level (fraction of the strongest corner's response)
    min_distance: 3.0        # epipolar: least distance between corners, pixels
    lk_window: 9             # epipolar: Lucas-Kanade window side, pixels
    lk_levels: 3             # epipolar: Lucas-Kanade pyramid levels
    fb_threshold: 0.5        # epipolar: largest forward-backward tracking error kept, pixels
    ransac_threshold: 0.25   # epipolar: RANSAC inlier distance to the epipolar line, pixels
    min_inliers: 30          # epipolar: fewest RANSAC inliers for a result to be used (>= 5)
    min_parallax: 1.0        # epipolar: least median parallax (pixels, rotation undone) to trust the heading
    scale: depth             # epipolar: translation length from the keyframe's depth (depth) or PoseNet's (posenet)
    max_rotation_deg: 3.0    # epipolar: largest accepted change of PoseNet's rotation, degrees
    max_direction_deg: 30.0  # epipolar: largest accepted angle between PoseNet's and the epipolar direction of travel, degrees
    chain: true              # epipolar: follow the keyframe's corners frame by frame (false: track each frame from the keyframe in one step)
    full_size: true          # epipolar: track on the input's own frames where they are larger than the read size (pixel settings above are at the read size and scale with it)
    lost_rotation_deg: 1.5   # hybrid: where the epipolar pose turns PoseNet's by more than this (or moves more than max_direction_deg from its direction), PoseNet is lost and the epipolar pose is taken, degrees

# pose_graph: backend.config.PoseGraphConfig, plus online
pose_graph:
  odometry_sigmas: [0.01, 0.01, 0.01, 0.05, 0.05, 0.05]  # keyframe odometry edge sigmas (rx, ry, rz in rad, tx, ty, tz in depth units)
  loop_sigmas: [0.02, 0.02, 0.02, 0.1, 0.1, 0.1]  # loop edge sigmas, same order and units
  prior_sigmas: [1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06]  # prior on the first keyframe, same order
  robust_loss: huber         # loss on loop edges for lm and iSAM2: none | huber | cauchy
  robust_threshold: 3.0      # robust loss parameter on the whitened residual (sigmas)
  optimizer: gnc             # final batch solve: gnc (graduated non-convexity, rejects false loops) | lm
  gnc_loss: gm               # GNC surrogate loss: gm (Geman-McClure) | tls (truncated least squares)
  gnc_inlier_probability: 0.99  # chi-square probability setting GNC's inlier threshold
  gnc_step: 2.0              # GNC: factor by which the control parameter moves towards the true loss each step
  gnc_inner_iterations: 10   # GNC: Levenberg-Marquardt iterations per step
  similarity: false          # Sim(3) keyframe poses that absorb scale drift (false: SE(3))
  odometry_scale_sigma: 0.01  # Sim(3): sigma of the log scale change along an odometry edge
  loop_scale_sigma: 0.05     # Sim(3): sigma of the log scale of a loop edge
  prior_scale_sigma: 1.0e-06  # Sim(3): sigma of the first keyframe's log scale
  max_iterations: 100        # Levenberg-Marquardt (and GNC outer) iteration limit
  relative_error_tol: 1.0e-05  # Levenberg-Marquardt: stop when the relative error decrease is below this
  absolute_error_tol: 1.0e-05  # Levenberg-Marquardt: stop when the absolute error decrease is below this
  isam2_relinearize_threshold: 0.01  # iSAM2 relinearises a variable whose update exceeds this
  isam2_relinearize_skip: 1  # iSAM2 checks for relinearisation every this many updates
  isam2_loop_iterations: 1   # iSAM2 steps when loop edges arrive (1: the correction completes over the next updates, at a fraction of the cost)
  posenet_sigma_factor: 1.0  # with a refiner: PoseNet's keyframe-to-keyframe motion enters the graph beside the refined one, its sigmas this times the odds s/(1-s) of the refiner's recent acceptance share s times the refined one's, the two adding up to one edge of odometry_sigmas (0 = the refined motion only)
  refine_share_frames: 30    # refined frames over which that acceptance share is taken
  online: true               # iSAM2 update after every keyframe; the batch solve at the end starts from it

# loops: backend.config.LoopClosureConfig, plus enabled, descriptor, background
loops:
  exclude_recent: 10         # the most recent keyframes never proposed as loop candidates (they overlap by odometry, not by a loop)
  num_candidates: 5          # best-ranked keyframes verified per new keyframe
  candidate_separation: 3    # verified candidates are at least this many keyframes apart (1 = the plain top ranks)
  min_score: 0.0             # minimum descriptor cosine similarity for a candidate to be verified
  thumbnail_size: [16, 12]   # (width, height) of the thumbnail descriptor
  orb_features: 3000         # ORB features per keyframe image, at the input's own size
  ratio: 0.8                 # Lowe's ratio test threshold for ORB matches
  min_depth: 1.0e-06         # depth at or below which a pixel is invalid (depth units)
  max_depth: .inf            # depth above which a pixel is invalid (.inf keeps all)
  reprojection_error: 3.0    # PnP RANSAC inlier threshold in pixels of the input's own frames (loops are matched at the input's size, not the networks')
  ransac_iterations: 200     # PnP RANSAC iterations
  ransac_confidence: 0.999   # PnP RANSAC confidence
  min_inliers: 30            # accept a loop only with at least this many PnP inliers
  min_inlier_ratio: 0.3      # accept a loop only with inliers / matches at least this
  max_position_sigma: 0.02   # accept a loop only if the std of its position (PnP covariance) is at most this fraction of the candidate's median depth
  max_depth_step: 0.05       # ORB features whose depth jumps by more than this fraction within 3x3 pixels (depth edges) get no 3-D point; 0 = keep all
  max_drift: 0.5             # accept a loop only if it differs from the odometry by at most this fraction of the path between the keyframes (+ median depth)
  max_baseline: 0.3          # accept a loop only if its translation is at most this fraction of the candidate's median depth (two views of one place)
  min_depth_consistency: 0.7  # accept a loop only if this fraction of the candidate's depth agrees with the query's
  depth_tolerance: 0.1       # relative depth difference counted as agreement
  grid_size: [40, 30]        # (width, height) of the coarse depth grid kept per keyframe for the depth-consistency check
  loop_pose: pnp             # a loop's pose: pnp (PnP on the candidate's depth, vetted by the epipolar rotation: max_rotation_gap_deg) | epipolar (rotation and translation direction from the matches' essential matrix, the depth for the length only)
  epipolar_threshold: 1.0    # essential-matrix (MAGSAC++) inlier threshold, pixels of the input's own frames
  min_parallax_deg: 3.0      # below this median parallax (degrees) the essential matrix is not trusted and the loop keeps PnP's pose, which bends little with the depth on so short a baseline
  max_rotation_gap_deg: 6.0  # reject a loop whose PnP rotation differs from the epipolar one by more than this, degrees: the depth is badly wrong there (.inf = no check)
  mutual: true               # accept a loop only if it also verifies the other way round (the candidate's features into the query, PnP on the query's depth)
  best_only: true            # of a keyframe's loops to neighbouring keyframes (fewer than 2 x candidate_separation apart: one visit), accept only the one with the most PnP inliers
  enabled: true              # detect and verify loop closures
  descriptor: encoder        # retrieval: encoder (pooled depth-encoder features; thumbnails where the front end has none, e.g. ground_truth) | thumbnail (grey thumbnail) | orb (votes of the keyframes' ORB features at the input's size, faiss; docs/performance.md)
  background: true           # detect and verify loops on a background thread, overlapped with the networks (applied in keyframe order: same results)

# tsdf: backend.config.TSDFConfig, plus enabled, every, max_blocks
tsdf:
  voxel_size: null           # voxel edge in depth units (null = median depth of the first keyframe / voxels_per_depth)
  voxels_per_depth: 64.0     # voxels per median depth of the first keyframe when voxel_size is null
  truncation_voxels: 4.0     # TSDF truncation distance in voxels
  max_depth: null            # ignore depth beyond this, depth units (null = max_depth_factor * median depth of the first keyframe)
  max_depth_factor: 3.0      # see max_depth
  min_depth: 0.0             # ignore depth at or below this, depth units
  min_observations: 1        # surface only from voxels seen by at least this many keyframes
  block_resolution: 8        # voxels per edge of a hashed voxel block
  enabled: true              # fuse the keyframes into a TSDF map and write mesh.ply and cloud.ply
  every: 1                   # fuse every this many keyframes
  max_blocks: 8000           # voxel blocks (8^3 voxels, 10 kB each; 8000 = 80 MB) one TSDF volume holds: a full one is meshed into mesh.ply/cloud.ply and emptied, so memory stays bounded (0 = one volume)

# run: scslam run, its front end and weights
run:
  weights: ''                # weights file with depth and pose networks (scslam, SC-Depth or sc_depth_pl); --weights overrides
  pose_weights: ''           # separate pose-network file (SC-SfMLearner-Release's exp_pose_model_best.pth.tar); --pose-weights overrides
  front_end: network         # network (PoseNet + DispResNet) | ground_truth (dataset poses and depth plus the noise below)
  gt_rotation_noise_deg: 0.08  # ground_truth front end: rotation noise per frame and axis, degrees
  gt_translation_noise: 0.01  # ground_truth front end: relative translation noise per frame
  gt_scale_drift: 0.0002     # ground_truth front end: random-walk step of the scale per frame
  keep_keyframes: false      # keep the spilled keyframe images and depths (RUN/keyframes/*.npz) after the run
  network_size: []           # [W, H] the networks run at (multiples of 32); [] = an adapted run (--adapt): the frames' size (data.width x data.height); otherwise the weights file's training size, else the frames' size; an aspect change over 10 % is warned
  partial_every: 100         # while tracking, rewrite RUN/trajectory_f2f.partial.txt (+ .tum), the frame-to-frame poses so far, every this many frames (0 = never): what a kill -9 or a power cut leaves; removed once the run's trajectories are written

# adapt: self-supervised adaptation to the input itself (scslam adapt, scslam run --adapt): the paper's losses on
# the input's own frames, then a teacher pass (the tracker's refinement) whose poses PoseNet learns from; the loss
# weights and augmentation are train's, the optimiser block (adapt.optim) is train.optim's with its own defaults
adapt:
  steps: 150                 # optimisation steps of the paper's losses (0 = as many as adapt.minutes allow)
  minutes: 0.0               # time budget in minutes, the teacher pass included (0 = adapt.steps decide)
  teacher: direct            # refinement whose trajectory of the frames teaches PoseNet after the paper's losses: none | direct | epipolar | hybrid
  pose_fit_epochs: 30        # epochs of fitting PoseNet's decoder (encoder frozen) to the teacher's frame-to-frame motion (0 = off); undone if it raises the photometric loss of consecutive frames
  teacher_smoothing: 4.0     # Gaussian smoothing of the teacher's trajectory before the fit, sigma in frames (0 = none): the refinement's per-frame jitter is not motion to learn
  depth_steps: 100           # after the fits: steps of the paper's losses for the depth alone, warped with the last kept teacher's (smoothed) poses; PoseNet is not run, so a step costs about half (0 = none)
  freeze_pose_encoder: true  # the paper's-loss phases train PoseNet's decoder only (its encoder's batch-norm statistics still follow the input): cheaper steps, and the fits train the decoder alone anyway
  holdout: 0.2               # fraction of the frames held back from training, in blocks, on which the judge tracks the input with and without the adaptation; the adapted weights are used only where their trajectory agrees better with the frames' own epipolar geometry (0 = no judge: every phase kept unless it raises the photometric loss)
  second_teacher: epipolar   # after a fit that is kept: a second teacher pass with this refinement from the fitted PoseNet (epipolar's checks against PoseNet's motion pass more often then), and a second fit, judged against the loss before the first: none | direct | epipolar | hybrid
  teacher_weight: 0.0        # > 0: a second phase of the paper's losses plus this weight of the teacher's pose term (the budget after adapt.teacher_from); 0 = none
  teacher_from: 0.5          # with teacher_weight > 0: fraction of the budget spent before the teacher pass
  skip: 0                    # frame step between the frames of a snippet (0 = auto: the smallest step whose parallax, PoseNet's translation over the median depth, reaches 0.01, at most 4)
  optim:  # OptimOptions, as train.optim, with adaptation's defaults
    lr: 0.0001               # Adam learning rate
    betas: [0.9, 0.999]      # Adam (beta1, beta2)
    weight_decay: 0.0        # Adam weight decay
    batch_size: 4            # snippets per step
    warmup_steps: 20         # raise the learning rate linearly over the first this many steps of each phase (0 = none)
    freeze_bn: false         # keep the batch-norm running statistics (true) or let the input's own replace them (false)
    val_samples: 64          # snippets (no augmentation) on which the photometric loss before and after each phase is measured (0 = all)

# viz: what scslam run --viz / --record, scslam view and scslam train --viz log to Rerun (pip install "scslam[viz]")
viz:
  image_every: 2             # log the camera image every this many frames (0 = never; depth and poses are logged regardless)
  jpeg_quality: 0            # 0 = raw pixels; 1-100 = JPEG-compress the logged images (smaller recordings, more CPU)
  trajectory_every: 1        # re-log the growing frame-to-frame path every this many frames
  map: mesh                  # at the end: mesh (mesh.ply) | cloud (cloud.ply) | none
  max_map_points: 200000     # at most this many mesh vertices or cloud points are logged (evenly subsampled beyond)
  memory_limit: 25%          # memory the viewer that --viz starts may use before it drops the oldest data
  train_samples: 3           # scslam train --viz: validation frames whose depth is logged after every epoch
