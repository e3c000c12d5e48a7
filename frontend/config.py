"""The front end's settings: one dataclass per component, each the one home of its defaults.

These classes import nothing heavier than the standard library, so that the application can build
its configuration from them without loading torch or OpenCV. Each checks its own ranges in
``__post_init__`` and raises :class:`~frontend.errors.FrontendError` as ``"<Class>.<field>: ..."``.
The application's config sections (``scslam.config``) are subclasses of these classes; the YAML
keys are their field names (``tracker.window``, ``tracker.direct.points``, ``train.loss.smooth_weight``).
A field with ``metadata={"setting": False}`` is set by the caller, not by a config file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from frontend.errors import FrontendError

#: :attr:`TrackerConfig.keyframe_mode` values.
KEYFRAME_MODES = ("motion", "every")
#: :attr:`EpipolarConfig.scale` values: where the translation's length comes from.
SCALE_SOURCES = ("posenet", "depth")
#: :attr:`LossConfig.padding_mode` values (``grid_sample`` padding of the warp).
PADDING_MODES = ("zeros", "border", "reflection")
#: :attr:`LossConfig.grid_convention` values (see :func:`frontend.geometry.inverse_warp`).
GRID_CONVENTIONS = ("release", "exact")
#: What ``best.pth`` can follow (:attr:`TrainOptions.select_by`).
SELECT_BY = ("score", "odometry")


@dataclass
class TrackerConfig:
    """How the tracker picks keyframes and estimates poses."""

    keyframe_mode: str = "motion"  # "motion": thresholds below; "every": every `keyframe_every` frames
    keyframe_every: int = 5
    keyframe_translation: float = 0.2  # translation since the last keyframe / its median depth
    keyframe_rotation_deg: float = 5.0  # rotation since the last keyframe (PoseNet's, then the refined pose's)
    keyframe_max_gap: int = 10  # a keyframe at least every this many frames ("motion" mode)
    fb_average: bool = False  # average the forward estimate with the inverted backward one
    window: int = 8  # frames per batched network call

    def __post_init__(self) -> None:
        if self.keyframe_mode not in KEYFRAME_MODES:
            raise FrontendError(f"TrackerConfig.keyframe_mode: expected one of {', '.join(KEYFRAME_MODES)}, got {self.keyframe_mode!r}")
        for name in ("keyframe_every", "keyframe_max_gap", "window"):
            if getattr(self, name) < 1:
                raise FrontendError(f"TrackerConfig.{name}: expected a positive number, got {getattr(self, name)}")


@dataclass
class AlignConfig:
    """Settings of :class:`DirectAligner`.

    Attributes:
        levels: pyramid levels (1 = full resolution only); levels whose height would fall
            below ``min_level_height`` pixels are dropped.
        iterations: Gauss-Newton iterations per level, coarsest first (the last entry repeats).
        points: keyframe pixels used per level (those of highest gradient, spread over a grid).
        min_gradient: smallest intensity gradient (0-1 intensities per pixel) of a used pixel.
        huber: Huber threshold in robust standard deviations (1.4826 MAD).
        max_rotation_deg, max_translation: largest accepted change of PoseNet's estimate
            (translation as a fraction of the keyframe's median depth).
        min_points: fewest valid points for a level to be solved.
        min_gain: least fraction by which the refinement must lower the photometric cost
            (``1 - cost_after / cost_before``) to be taken; where PoseNet's pose explains the
            frame about as well, it stays: where the alignment barely lowers the cost, its poses
            were found worse than PoseNet's (the measurements: ``experiments/README.md``).
    """

    levels: int = 3
    iterations: tuple[int, ...] = (6, 4, 3)
    points: int = 3000
    min_gradient: float = 0.01
    huber: float = 1.345
    max_rotation_deg: float = 3.0
    max_translation: float = 0.2
    min_points: int = 100
    min_level_height: int = 24
    min_gain: float = 0.2

    def __post_init__(self) -> None:
        self.iterations = tuple(int(i) for i in self.iterations)
        if not 0.0 <= self.min_gain < 1.0:
            raise FrontendError(f"AlignConfig.min_gain: expected a fraction in [0, 1), got {self.min_gain}")
        for name in ("levels", "points", "min_points", "min_level_height"):
            if int(getattr(self, name)) < 1:
                raise FrontendError(f"AlignConfig.{name}: expected a positive number, got {getattr(self, name)}")
        if not self.iterations or min(self.iterations) < 1:
            raise FrontendError(f"AlignConfig.iterations: expected positive numbers, got {list(self.iterations)}")
        for name in ("min_gradient", "huber", "max_rotation_deg", "max_translation"):
            if not float(getattr(self, name)) > 0:
                raise FrontendError(f"AlignConfig.{name}: expected a number > 0, got {getattr(self, name)}")


@dataclass
class EpipolarConfig:
    """Settings of :class:`EpipolarRefiner` (config keys ``tracker.epipolar.*``).

    Attributes:
        features: most corners detected on a keyframe.
        quality: Shi-Tomasi quality level (fraction of the strongest corner's response).
        min_distance: least distance between corners, pixels.
        lk_window: Lucas-Kanade window side, pixels; ``lk_levels``: its pyramid levels.
        fb_threshold: largest forward-backward tracking error kept, pixels.
        ransac_threshold: RANSAC's inlier distance to the epipolar line, pixels.
        min_inliers: fewest RANSAC inliers for a result to be used.
        min_parallax: least median parallax after undoing the rotation, pixels.
        scale: where the translation's length comes from, "posenet" or "depth".
        max_rotation_deg: largest accepted rotation change of PoseNet's estimate.
        max_direction_deg: largest accepted angle between PoseNet's direction of travel and the
            epipolar one.
        chain: follow the keyframe's corners frame by frame (True) or track each frame from the
            keyframe in one step (False).
        full_size: refine on the input's own frames where they are larger than the frames the
            networks read (the pixel settings above are at the read size and scale with it).
        lost_rotation_deg: ``tracker.refine: hybrid``: PoseNet counts as lost, and the epipolar
            pose is taken, where it turns PoseNet's rotation by more than this (or moves more
            than ``max_direction_deg`` from its direction of travel).
    """

    features: int = 1000
    quality: float = 0.001
    min_distance: float = 3.0
    lk_window: int = 9
    lk_levels: int = 3
    fb_threshold: float = 0.5
    ransac_threshold: float = 0.25
    min_inliers: int = 30
    min_parallax: float = 1.0
    scale: str = "depth"
    max_rotation_deg: float = 3.0
    max_direction_deg: float = 30.0
    chain: bool = True
    full_size: bool = True
    lost_rotation_deg: float = 1.5

    def __post_init__(self) -> None:
        for name in ("features", "lk_window", "min_inliers"):
            if int(getattr(self, name)) < 1:
                raise FrontendError(f"EpipolarConfig.{name}: expected a positive number, got {getattr(self, name)}")
        if int(self.lk_window) < 3:
            raise FrontendError(f"EpipolarConfig.lk_window: expected at least 3 pixels, got {self.lk_window}")
        if int(self.lk_levels) < 0:
            raise FrontendError(f"EpipolarConfig.lk_levels: expected 0 or more, got {self.lk_levels}")
        if int(self.min_inliers) < 5:
            raise FrontendError(f"EpipolarConfig.min_inliers: expected at least 5 (the five-point solver), "
                                f"got {self.min_inliers}")
        for name in ("quality", "fb_threshold", "ransac_threshold", "max_rotation_deg", "max_direction_deg",
                     "lost_rotation_deg"):
            if not float(getattr(self, name)) > 0:
                raise FrontendError(f"EpipolarConfig.{name}: expected a number > 0, got {getattr(self, name)}")
        for name in ("min_distance", "min_parallax"):
            if not float(getattr(self, name)) >= 0:
                raise FrontendError(f"EpipolarConfig.{name}: expected a number >= 0, got {getattr(self, name)}")
        if self.scale not in SCALE_SOURCES:
            raise FrontendError(f"EpipolarConfig.scale: expected one of {', '.join(SCALE_SOURCES)}, got {self.scale!r}")


@dataclass
class LossConfig:
    """Weights and switches of the SC-Depth loss (defaults: the paper's and release's recipe).

    Attributes:
        photo_weight: ``alpha``, weight of the (masked) photometric loss.
        smooth_weight: ``beta``, weight of the edge-aware smoothness loss.
        geometry_weight: ``gamma``, weight of the geometry-consistency loss.
        ssim_weight: weight of ``(1 - SSIM) / 2``; the L1 term gets ``1 - ssim_weight``.
        with_ssim: False = plain L1 photometric loss (paper's ablation "without SSIM").
        with_mask: False = no self-discovered mask ``M`` (ablation "without M").
        with_auto_mask: Monodepth2's auto-mask of pixels the warp does not explain better than
            the identity (on in the release's training scripts).
        with_gc: False = ``L_GC`` is computed and reported but not added to the total
            (ablation "without L_GC").
        num_scales: number of depth scales used (1 = the paper's single-scale supervision).
        padding_mode: ``grid_sample`` padding of the warp: ``"zeros"`` or ``"border"``.
        min_valid: a masked mean over fewer valid elements than this is 0 (release: 10000;
            counted over the expanded mask, i.e. channels times pixels for images).
        grid_convention: sampling convention of :func:`frontend.geometry.inverse_warp`.
        rotation_weight: weight of :func:`rotation_prior_loss` (0 = off, the paper's objective).
            Not one of the paper's terms: it pulls PoseNet's rotations towards those of the
            essential matrix of each training pair (:func:`frontend.epipolar.pair_rotation`),
            a self-supervised anchor for the rotation that the photometric loss leaves loose
            at low resolution.
        rotation_in_warp: with rotation priors, warp with the prior's rotation (and PoseNet's
            translation) wherever a pair has one, so that the depth learns under those rotations
            and PoseNet's rotation learns from :func:`rotation_prior_loss` alone there.
        teacher_weight: weight of :func:`frontend.losses.teacher_pose_loss` (0 = off, the
            paper's objective). Not one of the paper's terms: it pulls PoseNet's relative poses
            towards a teacher's, e.g. the tracker's geometric refinement of the same frames
            (label-free), for adapting PoseNet to footage where the photometric loss alone
            does not teach it (handheld rotation).
        teacher_in_warp: warp with the batch's teacher poses (every pair must have one) instead
            of PoseNet's, which is then neither run nor trained: the depth alone learns, from
            the teacher's geometry (adaptation's depth phase). Excludes ``teacher_weight``.
    """

    photo_weight: float = 1.0
    smooth_weight: float = 0.1
    geometry_weight: float = 0.5
    ssim_weight: float = 0.85
    with_ssim: bool = True
    with_mask: bool = True
    with_auto_mask: bool = True
    with_gc: bool = True
    num_scales: int = 1
    padding_mode: str = "zeros"
    min_valid: int = 10000
    grid_convention: str = "release"
    rotation_weight: float = 0.0
    rotation_in_warp: bool = False
    # set by the code that has teacher poses (adaptation), not by a config file
    teacher_weight: float = field(default=0.0, metadata={"setting": False})
    teacher_in_warp: bool = field(default=False, metadata={"setting": False})

    def __post_init__(self) -> None:
        for name in ("rotation_weight", "teacher_weight"):
            if not getattr(self, name) >= 0.0:
                raise FrontendError(f"LossConfig.{name}: expected >= 0, got {getattr(self, name)}")
        if self.teacher_in_warp and (self.teacher_weight > 0 or self.rotation_weight > 0):
            raise FrontendError("LossConfig.teacher_in_warp: PoseNet is not run then, so teacher_weight and "
                                f"rotation_weight must be 0 (got {self.teacher_weight}, {self.rotation_weight})")
        if self.num_scales < 1:
            raise FrontendError(f"LossConfig.num_scales: expected >= 1, got {self.num_scales}")
        if self.padding_mode not in PADDING_MODES:
            raise FrontendError(f"LossConfig.padding_mode: expected one of {', '.join(PADDING_MODES)}, got {self.padding_mode!r}")
        if self.grid_convention not in GRID_CONVENTIONS:
            raise FrontendError(
                f"LossConfig.grid_convention: expected one of {', '.join(GRID_CONVENTIONS)}, got {self.grid_convention!r}"
            )
        if not 0.0 <= self.ssim_weight <= 1.0:
            raise FrontendError(f"LossConfig.ssim_weight: expected a value in [0, 1], got {self.ssim_weight}")
        if self.min_valid < 0:
            raise FrontendError(f"LossConfig.min_valid: expected >= 0, got {self.min_valid}")


@dataclass
class OptimOptions:
    """The optimiser block (Adam, its warm-up, batches, batch norm and validation size) that
    ``scslam train`` (:attr:`TrainOptions.optim`, config ``train.optim``) and adaptation
    (``adapt.optim``, with its own defaults) share: each key defined once.

    Attributes:
        lr: Adam learning rate.
        betas: Adam betas.
        weight_decay: Adam weight decay.
        batch_size: snippets per batch and process.
        warmup_steps: raise the learning rate linearly from ``lr / warmup_steps`` to ``lr`` over
            the first this many steps (0 = none): Adam's first steps move every weight by about
            the learning rate, which throws fine-tuned networks off their optimum.
        freeze_bn: keep the batch-norm layers' running statistics as they are (eval mode while
            training; their scales and shifts still learn): for fine-tuning with small batches of
            one scene, whose batch statistics are too noisy to replace the trained ones.
        val_samples: validation snippets used at each validation (0 = all), evenly spread.
    """

    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    batch_size: int = 4
    warmup_steps: int = 0
    freeze_bn: bool = False
    val_samples: int = 200

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise FrontendError(f"OptimOptions.batch_size: expected >= 1, got {self.batch_size}")
        for name in ("val_samples", "warmup_steps"):
            if getattr(self, name) < 0:
                raise FrontendError(f"OptimOptions.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise FrontendError(f"OptimOptions.lr: expected > 0, got {self.lr}")
        if not self.weight_decay >= 0:
            raise FrontendError(f"OptimOptions.weight_decay: expected >= 0, got {self.weight_decay}")


@dataclass
class TrainOptions:
    """Hyper-parameters of :func:`frontend.train.train` (defaults: the paper's recipe); the seed
    and the weights files' meta are arguments of ``train`` itself.

    Attributes:
        epochs: epochs to run in total (a resumed run continues up to this number).
        epoch_size: batches per epoch (0 = one pass over the training snippets).
        lr_milestones: epochs at which the learning rate is multiplied by ``lr_gamma``.
        lr_gamma: factor of each milestone.
        workers: DataLoader worker processes (0 = load in the training process).
        bf16: run the networks under bfloat16 autocast (the losses stay float32).
        channels_last: channels-last memory format for the networks and their inputs.
        checkpoint_every: also write ``resume.pt`` every this many batches (0 = at epoch ends).
        log_every: TensorBoard scalars every this many steps (the CSV gets every step).
        tensorboard: write TensorBoard events.
        validate_first: validate the initial networks before the first step (logged as epoch 0
            in ``val.csv``; the "before" figure of a fine-tuning run). Not repeated on resume.
        keep_epochs: also keep each epoch's networks as ``epoch_NNN.pth`` (to pick a checkpoint
            afterwards by something validation does not measure, such as odometry error).
        average_from: from this epoch on (1 = all epochs, 0 = off), also keep the equal-weight
            average of the networks at each epoch end (weights and batch-norm statistics) and
            write it as ``average.pth``,
            validated after every epoch it changes. It equals :func:`frontend.networks.checkpoints.average_weights`
            of those epochs' files; training itself never uses it.
        min_depth, max_depth: validation depth range (ground truth outside is ignored,
            predictions are clamped into it after median scaling).
        max_minutes: stop after the step that passes this many minutes of training (0 = no
            limit); the epoch is then closed as if it had ended (validated, written).
        optim: the optimiser, batches and validation size (:class:`OptimOptions`).
        loss: loss weights and switches.
    """

    epochs: int = 200
    epoch_size: int = 1000
    lr_milestones: tuple[int, ...] = ()
    lr_gamma: float = 0.1
    workers: int = 0
    bf16: bool = False
    channels_last: bool = False
    checkpoint_every: int = 0
    log_every: int = 10
    tensorboard: bool = True
    validate_first: bool = False
    keep_epochs: bool = False
    #: what ``best.pth`` follows: ``"score"`` (validation abs_rel, or the photometric loss without
    #: ground-truth depth) or ``"odometry"`` (the mean f2f t_err that ``train``'s ``odometry``
    #: callable returns as ``odometry_t_err``)
    select_by: str = "score"
    average_from: int = 0
    min_depth: float = 1e-3
    max_depth: float = 80.0
    max_minutes: float = 0.0
    optim: OptimOptions = field(default_factory=OptimOptions)
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise FrontendError(f"TrainOptions.epochs: expected >= 1, got {self.epochs}")
        for name in ("epoch_size", "workers", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise FrontendError(f"TrainOptions.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.max_minutes >= 0:
            raise FrontendError(f"TrainOptions.max_minutes: expected >= 0 (0 = no limit), got {self.max_minutes}")
        if self.log_every < 1:
            raise FrontendError(f"TrainOptions.log_every: expected >= 1, got {self.log_every}")
        if not 0 <= self.average_from <= self.epochs:
            raise FrontendError(f"TrainOptions.average_from: expected 0 (off) or an epoch in 1..{self.epochs} "
                                f"(epochs), got {self.average_from}")
        if self.select_by not in SELECT_BY:
            raise FrontendError(f"TrainOptions.select_by: expected one of {', '.join(SELECT_BY)}, got {self.select_by!r}")
