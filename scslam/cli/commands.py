"""One function per subcommand: arguments into library calls, what they return printed."""

from __future__ import annotations

import argparse
import math
import signal
import sys

from scslam.cli.adapting import TrainBar, adaptation_lines, shipped_weights_note
from scslam.cli.console import Console, Progress
from scslam.errors import ConfigError, OutputError


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``416x128``) into ``(W, H)``."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 416x128, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return w, h


def load_cfg(args: argparse.Namespace):
    from scslam.config import load_config

    return load_config(args.config, args.overrides)


def cmd_config_show(args: argparse.Namespace) -> int:
    from scslam.config import USER_KEYS, USER_TIER_NOTE, dump_config, key_comments, setting_keys

    cfg = load_cfg(args)
    total = len(setting_keys(cfg))
    if args.user:
        print(f"# the user tier: {len(USER_KEYS)} of the {total} settings (scslam config show lists them all)")
        print(f"# {USER_TIER_NOTE}")
        print(dump_config(cfg, key_comments(), keys=USER_KEYS), end="")
    else:
        print(f"# all {total} settings; scslam config show --user shows the {len(USER_KEYS)} most runs set")
        print(dump_config(cfg, key_comments()), end="")
    return 0


def cmd_eval_odom(args: argparse.Namespace) -> int:
    from scslam.evaluation import (
        evaluate_odometry_files,
        format_odometry_table,
        write_odometry_report,
    )

    report = evaluate_odometry_files(args.gt, args.est, fmt=args.format, align=args.align)
    if args.format is None:
        print(f"format: {report.sources['format']} (told from {args.est.name}; --format overrides)")
    if report.associated is not None:
        a = report.associated
        print(f"associated by timestamp: {a['poses']} of {a['estimate_poses']} estimated poses "
              f"({a['ground_truth_poses']} in the ground truth)")
    print(format_odometry_table(report))
    if args.out:
        from scslam.io import prepare_run_dir

        out = prepare_run_dir(args.out, overwrite=args.overwrite)
        for path in write_odometry_report(out, report).values():
            print(f"wrote {path}")
    for warning in report.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def cmd_eval_depth(args: argparse.Namespace) -> int:
    from scslam.evaluation import (
        evaluate_depth_folders,
        format_depth_table,
        write_depth_report,
    )

    ev = load_cfg(args).eval  # flags < eval.* keys < the preset (0 = the preset's value)

    def pick(flag: float | None, key: float) -> float | None:
        value = flag if flag is not None else key
        return value or None

    result = evaluate_depth_folders(
        args.pred, args.gt, preset=args.preset or ev.depth_preset,
        gt_png_scale=pick(args.depth_scale, ev.depth_scale), min_depth=pick(args.min_depth, ev.min_depth),
        max_depth=pick(args.max_depth, ev.max_depth), garg_crop=None if args.garg_crop and ev.garg_crop else False,
        median_scaling=args.median_scaling and ev.median_scaling,
    )
    print(format_depth_table(result))
    if args.out:
        from scslam.io import prepare_run_dir

        out = prepare_run_dir(args.out, overwrite=args.overwrite)
        print(f"wrote {write_depth_report(out, result)}")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from scslam.synth import synthesize_sequence

    cfg = load_cfg(args).synth
    size = args.size or (cfg.width, cfg.height)
    frames = args.frames if args.frames is not None else cfg.frames
    frames = frames or None  # 0 = the whole trajectory, as the help says
    with Progress(f"synth {args.name}") as bar:
        summary = synthesize_sequence(
            args.out, args.name,
            trajectory=args.trajectory or cfg.trajectory, frames=frames, size=size,
            moving_objects=cfg.moving_objects if args.moving_objects is None else args.moving_objects,
            seed=cfg.seed if args.seed is None else args.seed,
            progress=bar, overwrite=args.overwrite,
            aliasing=cfg.aliasing if args.aliasing is None else args.aliasing,
        )
    print(f"wrote {summary.frames} frames of {size[0]}x{size[1]} ({summary.path_length_m:.0f} m) to "
          f"{summary.sequence_dir} at {summary.fps:.1f} frames/s; poses in {summary.poses_path}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from scslam.runtime import check_dependencies, resolve_device
    from scslam.training import bf16_warning, run_dir, run_name_warning, run_training

    cfg = load_cfg(args)
    warning = bf16_warning(cfg, resolve_device(cfg.runtime.device))
    if warning:
        print(warning, file=sys.stderr)
    warning = run_name_warning(cfg)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    if cfg.train.dataset == "synth":  # synthetic sequences are rendered with open3d when missing
        check_dependencies(["open3d"], "scslam train (train.dataset synth)")
    if args.pretrained_encoder:
        if not args.pretrained_encoder.is_file():
            raise ConfigError(f"--pretrained-encoder {args.pretrained_encoder}: file not found")
        cfg.train.encoder_weights = str(args.pretrained_encoder)
    bar = TrainBar("train")
    from scslam.cli.viz import training_viz

    try:
        with training_viz(args, cfg) as viz:
            result = run_training(cfg, resume=args.resume, progress=bar if viz is None else viz.wrap(bar))
    finally:
        bar.close()
    data = result.data
    if data:
        loaded = [f"{data[f'{k}_snippets']} {what} snippets" + (f" of {data[f'{k}_frames']} frames"
                                                                 if data[f"{k}_frames"] is not None else "")
                  for k, what in (("train", "training"), ("val", "validation"))]
        print(f"loaded {loaded[0]}, " + (loaded[1] if data["val_snippets"] else "no validation snippets"))
    print(f"trained {result.epochs_done} epochs ({result.steps} steps) in {run_dir(cfg)}")
    name, score = result.best_metric
    if result.best is not None and math.isfinite(score):
        print(f"best weights (validation {name} {score:.4g}): {result.best}")
    elif result.best is not None:
        print(f"no validation sequences, so best.pth is the last epoch's: {result.best}")
    if result.last is not None:
        print(f"last weights: {result.last}")
    if result.average is not None:
        ep = result.average_epochs
        print(f"average of epochs {ep[0]}-{ep[-1]}: {result.average}")
    return 0


def cmd_prepare(args: argparse.Namespace) -> int:
    from scslam.training import prepare_dataset

    with Progress(f"prepare {args.kind}") as bar:
        summary = prepare_dataset(
            args.kind, args.root, args.out, args.sequences, size=args.size, val_sequences=args.val,
            cameras=args.cameras, static_threshold=args.static_threshold, max_frames=args.max_frames,
            overwrite=args.overwrite, progress=bar,
        )
    kept = [s for s in summary.scenes if getattr(s, "written", True)]
    print(f"wrote {len(kept)} scene(s) to {summary.out_dir}")
    return 0


def cmd_infer(args: argparse.Namespace) -> int:
    from scslam.infer import run_inference
    from scslam.runtime import resolve_device

    cfg = load_cfg(args)
    with Progress("infer") as bar:
        summary = run_inference(
            args.input, args.weights, args.out, size=args.size, batch_size=args.batch_size, bf16=args.bf16,
            progress=bar, overwrite=args.overwrite or cfg.output.overwrite,
            device=resolve_device(cfg.runtime.device), full_size=args.full_size,
            engine=cfg.runtime.engine, precision=cfg.runtime.precision, cache_dir=cfg.runtime.cache_dir,
            pattern=cfg.data.pattern, mixed_images=cfg.data.mixed_images,
        )
    for warning in summary["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    fps = summary["frames_per_second"]
    print(f"wrote depth for {summary['frames']} frame(s) to {summary['out_dir']} "
          f"({'n/a' if fps is None else f'{fps:.1f}'} frames/s, {summary['device']}, bf16 {summary['bf16']}); "
          f"16-bit PNG: {summary['depth_png']} (network units; scales in {summary['depth_png_scales']})")
    return 0


def format_weights_info(info: dict) -> str:
    lines = [f"{info['path']}: {info['format']} weights file"]
    for kind, net in info.get("nets", {}).items():
        state = "loads" if net.get("loads", True) else "does NOT load"
        lines.append(f"  {kind}: {net['description']}, {net['num_params'] / 1e6:.2f} M parameters, {state}")
        if net.get("ignored_keys"):
            lines.append(f"    ignored keys: {', '.join(net['ignored_keys'][:5])}"
                         + (f" (+{len(net['ignored_keys']) - 5} more)" if len(net["ignored_keys"]) > 5 else ""))
    for other in info.get("other_nets", []):
        lines.append(f"  also holds: {other}")
    meta = info.get("meta") or {}
    if meta:
        lines.append("  meta: " + ", ".join(f"{k}={v}" for k, v in meta.items()))
    return "\n".join(lines)


def cmd_weights(args: argparse.Namespace) -> int:
    from frontend.networks.checkpoints import (
        average_weights,
        export_weights,
        inspect_weights,
    )

    if args.action == "inspect":
        if args.out is not None or args.half:
            raise ConfigError("weights inspect: --out and --half belong to 'weights export' and 'weights average'")
        print("\n".join(format_weights_info(inspect_weights(f)) for f in args.file))
        return 0
    if args.out is None:
        raise ConfigError(f"weights {args.action}: --out FILE is required")
    if args.action == "average" and len(args.file) < 2:
        raise ConfigError(f"weights average: expected at least two weights files, got {len(args.file)}")
    if args.out.exists() and not args.overwrite:
        raise OutputError(f"{args.out}: already exists (pass --overwrite to replace it)")
    if args.out.resolve() in {f.resolve() for f in args.file}:
        raise ConfigError(f"weights {args.action}: --out {args.out} is one of the input files")
    if args.action == "average":
        info = average_weights(list(args.file), args.out, half=args.half)
    else:
        info = export_weights(list(args.file), args.out, half=args.half)
    print(format_weights_info(info))
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.1f} MB{', float16' if args.half else ''})")
    return 0


def _settings_summary(cfg) -> str:
    """The settings of a run that decide most of what it does (``--verbose``)."""
    from scslam.datasets import reads_key

    d, r = cfg.data, cfg.run
    source = f"sequence {d.sequence} of {d.root}" if reads_key(d.kind, "sequence") else str(d.root)
    camera = f", camera {d.camera}" if reads_key(d.kind, "camera") else ""  # a video or folder has one
    weights = f" ({r.weights})" if r.front_end == "network" and r.weights else ""
    return "\n".join([
        f"settings: data {d.kind}, {source}{camera}, {d.width}x{d.height}, max_frames {d.max_frames}",
        f"settings: front end {r.front_end}{weights}, device {cfg.runtime.device}, threads {cfg.runtime.threads}",
        f"settings: tracker refine {cfg.tracker.refine}, keyframes {cfg.tracker.keyframe_mode}; loops "
        f"{'on' if cfg.loops.enabled else 'off'}; map {'on' if cfg.tsdf.enabled else 'off'}",
    ])


def cmd_run(args: argparse.Namespace) -> int:
    from scslam.app.run import LOG_FILE, run_slam
    from scslam.app.settings import resolve_run_config
    from scslam.io import write_text

    console = getattr(args, "console", None) or Console()
    if not (args.sequence or args.input or args.kitti_root or args.config
            or any(o.strip().startswith("data.") for o in args.overrides)):
        raise ConfigError(
            "scslam run: nothing to run: give --sequence NN (KITTI odometry, with --kitti-root DIR), "
            "--input VIDEO|DIR --intrinsics FILE (your own footage) or --config FILE; scslam demo runs "
            "a synthetic loop"
        )
    cfg = resolve_run_config(
        load_cfg(args), sequence=args.sequence, kitti_root=args.kitti_root, input_path=args.input,
        intrinsics=args.intrinsics, weights=args.weights, size=args.size,
    )
    if args.pose_weights:
        cfg.run.pose_weights = str(args.pose_weights)
    if args.camera is not None:
        cfg.data.camera = args.camera
    note = shipped_weights_note(cfg)
    if note:
        console.info(note)
    console.detail(_settings_summary(cfg))
    from scslam.cli.viz import run_observer

    adapt_bar = TrainBar("adapt")
    adapt = {"progress": adapt_bar, "stage": console.info} if args.adapt else False
    try:
        with run_observer(args, cfg) as observer, Progress("run - tracking") as bar:  # its rate: the frame loop alone
            result = run_slam(cfg, args.out, overwrite=True if args.overwrite else None, progress=bar,
                              observer=observer, adapt=adapt)
    finally:
        adapt_bar.close()
    if result.adaptation:
        for line in adaptation_lines(result.adaptation):
            console.info(line)
    by = f" by {result.signal}" if result.signal not in (None, "SIGINT") else ""
    if result.interrupted and result.frames:
        console.always(f"interrupted{by} after {result.frames} of {result.total_frames} frames; "
                       "the outputs hold the frames tracked so far")
    elif result.interrupted:
        console.always(f"interrupted{by} before the first frame was tracked: no trajectory written "
                       f"({result.total_frames} frames)")
    for warning in result.warnings:
        console.warn(warning)
    found = result.metrics.get("run", {}).get("frames_found", result.total_frames)
    console.info(f"input: {found} frames found, {result.total_frames} used (data.start, data.stride, data.max_frames)")
    console.info(f"{result.frames} frames, {result.keyframes} keyframes, loops: {result.loops_verified} verified, "
                 f"{result.loops_accepted} accepted, {result.loops_used} kept by the optimiser; {result.fps:.1f} frames/s overall "
                 f"(tracking {result.tracking_fps:.1f} frames/s)")
    shares = ", ".join(f"{k} {v:.0%}" for k, v in result.stage_shares().items() if v >= 0.005)
    console.info(f"time per stage: {shares}")
    console.detail("seconds per stage: " + ", ".join(f"{k} {v:.2f}" for k, v in result.timings.items()))
    if result.table:
        console.info(result.table)
    console.always(f"\nrun folder: {result.out_dir}")
    log = result.out_dir / LOG_FILE
    for label, path in {**result.outputs, "log": log}.items():
        console.info(f"  {label}: {path}")
    if result.failures:
        console.error(f"scslam run: error: {'; '.join(result.failures)}; everything else is written to "
                       f"{result.out_dir} (report.md, metrics.json name what failed)")
    write_text(log, console.text())
    if result.interrupted:  # the shell's convention, 128 + the signal: 130 for Ctrl-C, 143 for SIGTERM
        return 128 + int(getattr(signal, result.signal or "SIGINT"))
    return 2 if result.failures else 0


def cmd_compare(args: argparse.Namespace) -> int:
    from scslam.compare import compare_runs, write_comparison

    cmp = compare_runs(args.runs, align=args.align, gt=args.gt)
    for warning in cmp.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(cmp.table)
    if args.out:
        from scslam.io import prepare_run_dir

        out = prepare_run_dir(args.out, overwrite=args.overwrite)
        for path in write_comparison(out, cmp).values():
            print(f"wrote {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from scslam.export import export

    path = export(args.src, args.dst, fmt=args.format, timestamps=args.timestamps, overwrite=args.overwrite)
    print(f"wrote {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from scslam.app.demo import run_demo
    from scslam.cli.viz import run_observer
    from scslam.config import Config

    with run_observer(args, Config()) as observer, Progress("demo: rendering") as bar, \
            Progress("demo: SLAM") as run_bar:
        result = run_demo(args.out, frames=args.frames, seed=args.seed, overwrite=args.overwrite, progress=bar,
                          run_progress=run_bar, weights=args.weights, ground_truth=args.ground_truth_front_end,
                          observer=observer)
    print(result.table)
    print(f"\nrun folder: {result.out_dir}")
    for label, path in result.outputs.items():
        print(f"  {label}: {path}")
    stopped_by = (result.metrics.get("run") or {}).get("signal")  # Ctrl-C, SIGTERM, SIGHUP: as scslam run
    if stopped_by:
        print(f"interrupted: the outputs hold the frames tracked so far ({stopped_by})")
        return 128 + int(getattr(signal, stopped_by))
    return 0

