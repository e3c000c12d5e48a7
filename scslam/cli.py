"""The ``scslam`` command line: the only module that parses arguments, prints or exits.

Each subcommand turns its arguments into calls of library functions and prints what they return.
Before it runs, the packages it needs (and only those: ``config show`` needs none of torch, gtsam
and open3d) are imported and their versions checked, so a missing or broken install is one line
that says what to install. Errors of the user's input (:class:`scslam.errors.ScslamError`) become
one line on stderr and exit code 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path
from typing import Callable, Sequence

from scslam import __version__
from scslam.errors import ConfigError, OutputError, ScslamError


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``416x128``) into ``(W, H)``."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 416x128, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return w, h


#: Examples and the most used settings, shown by ``scslam run --help``.
RUN_EXAMPLES = """examples:
  scslam run --sequence 09 --kitti-root /data/kitti/odometry --weights model.pth --out runs/09
  scslam run --sequence 06 --kitti-root /data/kitti/odometry --camera 0 --weights model.pth
  scslam run --input my_video.mp4 --intrinsics my_camera.yaml --weights model.pth
  scslam run --config configs/run_kitti.yaml --sequence 09 --set tracker.refine=epipolar

most used settings (--set section.key=value; all of them: scslam config show):
  tracker.refine=none|direct|epipolar   refine PoseNet's poses against the keyframe
  loops.enabled=false                   no loop closure (frame-to-frame only)
  tsdf.enabled=false                    no mesh
  data.max_frames=N, data.start=N       a part of the sequence
  run.pose_precision=fp32|bf16          PoseNet arithmetic (bf16 is fast on AMX CPUs)
  runtime.threads=N, runtime.device=cpu|cuda
"""


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML config file (repeatable; later files override earlier ones)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one config key (repeatable; applied after the files)")


def _load_cfg(args: argparse.Namespace):
    from scslam.config import load_config

    return load_config(args.config, args.overrides)


class _Progress:
    """A tqdm bar driven by library ``progress(done, total)`` callbacks (none under ``--quiet``)."""

    #: Set by :func:`main` from ``--quiet``: no bar is drawn.
    hidden = False

    def __init__(self, desc: str, unit: str = "frame"):
        self.desc, self.unit, self.bar = desc, unit, None

    def __call__(self, done: int, total: int | None) -> None:
        from tqdm import tqdm

        if self.hidden:
            return
        if self.bar is None:
            tty = sys.stderr.isatty()
            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, file=sys.stderr, dynamic_ncols=tty,
                            mininterval=0.2 if tty else 10.0)
        self.bar.update(done - self.bar.n)
        if total and done >= total:
            self.bar.close()  # finished: its rate stops here, not when the command moves on

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()  # a second close does nothing

    def __enter__(self) -> "_Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Console:
    """What a command prints, as ``--quiet`` and ``--verbose`` ask, and a copy of every line (all
    levels, warnings included) for the run folder's log file.

    ``info``: the usual output (not under ``--quiet``); ``detail``: ``--verbose`` only; ``always``:
    printed at every level; ``warn``: ``warning: ...`` on stderr, at every level.
    """

    def __init__(self, quiet: bool = False, verbose: bool = False):
        self.quiet, self.verbose, self.lines = quiet, verbose, []

    def _emit(self, text: str, show: bool, file=None) -> None:
        self.lines.extend(text.splitlines() or [""])
        if show:
            print(text, file=file or sys.stdout)

    def info(self, text: str) -> None:
        self._emit(text, not self.quiet)

    def detail(self, text: str) -> None:
        self._emit(text, self.verbose)

    def always(self, text: str) -> None:
        self._emit(text, True)

    def warn(self, text: str) -> None:
        self._emit(f"warning: {text}", True, sys.stderr)

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Subcommands


def cmd_config_show(args: argparse.Namespace) -> int:
    from scslam.config import dump_config, key_comments

    print(dump_config(_load_cfg(args), key_comments()), end="")
    return 0


def cmd_eval_odom(args: argparse.Namespace) -> int:
    from scslam.evaluation import evaluate_odometry_files, format_odometry_table, write_odometry_report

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
    from scslam.evaluation import evaluate_depth_folders, format_depth_table, write_depth_report

    ev = _load_cfg(args).eval  # flags < eval.* keys < the preset (0 = the preset's value)

    def pick(flag: float | None, key: float) -> float | None:
        value = flag if flag is not None else key
        return value or None

    result = evaluate_depth_folders(
        args.pred, args.gt, preset=args.preset or ev.depth_preset,
        gt_png_scale=pick(args.depth_scale, ev.depth_scale), min_depth=pick(args.min_depth, ev.depth_min),
        max_depth=pick(args.max_depth, ev.depth_max), garg_crop=None if args.garg_crop and ev.garg_crop else False,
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

    cfg = _load_cfg(args).synth
    size = args.size or (cfg.width, cfg.height)
    frames = args.frames if args.frames is not None else cfg.frames
    frames = frames or None  # 0 = the whole trajectory, as the help says
    with _Progress(f"synth {args.name}") as bar:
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

    cfg = _load_cfg(args)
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
    bar = None

    def progress(p) -> None:
        nonlocal bar
        from tqdm import tqdm

        if p.phase in ("val", "average"):
            shown = ", ".join(f"{k} {v:.4g}" for k, v in (p.metrics or {}).items() if isinstance(v, (int, float)))
            what = "validation" if p.phase == "val" else "average.pth validation"
            if shown:  # nothing to show without validation sequences
                (bar.write if bar else print)(f"epoch {p.epoch}/{p.epochs} {what}: {shown}")
            return
        if bar is None:
            tty = sys.stderr.isatty()
            bar = tqdm(total=p.total_steps, initial=p.step - 1, desc="train", unit="it", file=sys.stderr,
                       dynamic_ncols=tty, mininterval=0.2 if tty else 30.0)
        bar.update(p.step - bar.n)
        bar.set_postfix(epoch=f"{p.epoch}/{p.epochs}", loss=f"{p.loss:.4f}", lr=f"{p.lr:.2g}", refresh=False)

    try:
        result = run_training(cfg, resume=args.resume, progress=progress)
    finally:
        if bar is not None:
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

    with _Progress(f"prepare {args.kind}") as bar:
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

    cfg = _load_cfg(args)
    with _Progress("infer") as bar:
        summary = run_inference(
            args.input, args.weights, args.out, size=args.size, batch_size=args.batch_size, bf16=args.bf16,
            progress=bar, overwrite=args.overwrite or cfg.output.overwrite,
            device=resolve_device(cfg.runtime.device), full_size=args.full_size,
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
    from frontend.networks.checkpoints import average_weights, export_weights, inspect_weights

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
    d, r = cfg.data, cfg.run
    source = f"sequence {d.sequence} of {d.root}" if d.kind in ("kitti_odometry", "kitti_raw") else str(d.root)
    weights = f" ({r.weights})" if r.front_end == "network" and r.weights else ""
    return "\n".join([
        f"settings: data {d.kind}, {source}, camera {d.camera}, {d.width}x{d.height}, max_frames {d.max_frames}",
        f"settings: front end {r.front_end}{weights}, device {cfg.runtime.device}, threads {cfg.runtime.threads}",
        f"settings: tracker refine {cfg.tracker.refine}, keyframes {cfg.tracker.keyframe_mode}; loops "
        f"{'on' if cfg.loops.enabled else 'off'}; map {'on' if cfg.tsdf.enabled else 'off'}",
    ])


def cmd_run(args: argparse.Namespace) -> int:
    from scslam.io import write_text
    from scslam.slam.run import LOG_FILE, run_slam
    from scslam.slam.settings import resolve_run_config

    console = getattr(args, "console", None) or _Console()
    if not (args.sequence or args.input or args.kitti_root or args.config
            or any(o.strip().startswith("data.") for o in args.overrides)):
        raise ConfigError(
            "scslam run: nothing to run: give --sequence NN (KITTI odometry, with --kitti-root DIR), "
            "--input VIDEO|DIR --intrinsics FILE (your own footage) or --config FILE; scslam demo runs "
            "a synthetic loop"
        )
    cfg = resolve_run_config(
        _load_cfg(args), sequence=args.sequence, kitti_root=args.kitti_root, input_path=args.input,
        intrinsics=args.intrinsics, weights=args.weights,
    )
    if args.pose_weights:
        cfg.run.pose_weights = str(args.pose_weights)
    if args.camera is not None:
        cfg.data.camera = args.camera
    console.detail(_settings_summary(cfg))
    with _Progress("run - tracking") as bar:  # its rate: the frame loop alone (result.tracking_fps)
        result = run_slam(cfg, args.out, overwrite=True if args.overwrite else None, progress=bar)
    if result.interrupted and result.frames:
        console.always(f"interrupted after {result.frames} of {result.total_frames} frames; "
                       "the outputs hold the frames tracked so far")
    elif result.interrupted:
        console.always(f"interrupted before the first frame was tracked: no trajectory written "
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
    write_text(log, console.text())
    return 130 if result.interrupted else 0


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
    from scslam.demo import run_demo

    with _Progress("demo: rendering") as bar, _Progress("demo: SLAM") as run_bar:
        result = run_demo(args.out, frames=args.frames, seed=args.seed, overwrite=args.overwrite, progress=bar,
                          run_progress=run_bar, weights=args.weights, ground_truth=args.ground_truth_front_end)
    print(result.table)
    print(f"\nrun folder: {result.out_dir}")
    for label, path in result.outputs.items():
        print(f"  {label}: {path}")
    return 0


# ----------------------------------------------------------------------------------------------
# Parser

#: Packages of the whole system (networks, pose graph, map, evaluation).
SLAM_NEEDS = ("torch", "gtsam", "open3d", "cv2", "evo")
#: File extensions of meshes and point clouds (open3d reads and writes them).
_GEOMETRY_SUFFIXES = (".ply", ".obj", ".pcd", ".xyz", ".stl", ".off")


def _export_needs(args: argparse.Namespace) -> tuple[str, ...]:
    """Meshes and point clouds need open3d; trajectories need nothing beyond numpy."""
    suffixes = {Path(args.src).suffix.lower(), Path(args.dst).suffix.lower()}
    return ("open3d",) if suffixes & set(_GEOMETRY_SUFFIXES) else ()


def _add_verbosity_args(p: argparse.ArgumentParser, default) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="no progress bars; only warnings, errors and the run folder (run's log.txt keeps the rest)")
    g.add_argument("-v", "--verbose", action="store_true", default=default,
                   help="also the settings summary and the seconds per stage")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scslam",
        description="Monocular SLAM with a self-supervised, scale-consistent learned front end (SC-Depth).",
    )
    parser.add_argument("--version", action="version", version=f"scslam {__version__}")
    _add_verbosity_args(parser, default=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name: str, func: Callable[[argparse.Namespace], int], help: str,
            needs: Sequence[str] | Callable[[argparse.Namespace], Sequence[str]] = ()) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func, needs=needs)
        _add_verbosity_args(p, default=argparse.SUPPRESS)  # also after the command: scslam run -q ...
        return p

    p = add("config", cmd_config_show, "print the resolved configuration (defaults < files < --set)")
    p.add_argument("action", choices=["show"], help="what to do with the configuration")
    _add_config_args(p)

    p = add("eval-odom", cmd_eval_odom, "evaluate a trajectory against ground truth (KITTI metric, ATE, RPE)",
            needs=("evo",))
    p.add_argument("--gt", required=True, type=Path, help="ground-truth trajectory file")
    p.add_argument("--est", required=True, type=Path, help="estimated trajectory file")
    p.add_argument("--align", default="7dof", choices=["none", "scale", "6dof", "7dof"],
                   help="alignment of the estimate before the metrics (default: 7dof, Umeyama with scale)")
    p.add_argument("--format", default=None, choices=["kitti", "tum"],
                   help="trajectory file format (default: from --est: .tum tum, .kitti kitti, .txt by its columns, "
                        "12 KITTI or 8 TUM)")
    p.add_argument("--out", type=Path, help="folder for metrics.json and plots")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")

    p = add("eval-depth", cmd_eval_depth, "evaluate predicted depth maps against ground truth (Eigen metrics)",
            needs=("cv2",))
    p.add_argument("--pred", required=True, type=Path, help="folder of predicted depth maps (.npy)")
    p.add_argument("--gt", required=True, type=Path,
                   help="folder of ground-truth depth (.npy metres, or 16-bit PNG: metres x --depth-scale)")
    p.add_argument("--preset", choices=["kitti", "7scenes"],
                   help="ground-truth convention (default: eval.depth_preset, kitti): kitti = PNG metres x 256, "
                        "1e-3..80 m, Garg crop; 7scenes = PNG millimetres, 65535 invalid, 0.1..10 m")
    p.add_argument("--depth-scale", type=float, metavar="VALUE_PER_M",
                   help="ground-truth PNG value per metre (default: eval.depth_scale, else the preset's)")
    p.add_argument("--min-depth", type=float, help="ignore ground truth below this, metres (default: the preset's)")
    p.add_argument("--max-depth", type=float, help="cap depths at this, metres (default: the preset's, 80 or 10)")
    p.add_argument("--no-garg-crop", dest="garg_crop", action="store_false",
                   help="evaluate the whole image (the crop applies to the kitti preset only)")
    p.add_argument("--no-median-scaling", dest="median_scaling", action="store_false",
                   help="do not scale predictions by median(gt)/median(pred)")
    p.add_argument("--out", type=Path, help="folder for depth_metrics.json")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")
    _add_config_args(p)

    p = add("synth", cmd_synth, "render a synthetic KITTI-like sequence with exact depth, poses and moving-object masks",
            needs=("torch", "open3d", "cv2"))
    p.add_argument("--out", required=True, type=Path, help="dataset root (sequences/NAME and poses/NAME.txt are written)")
    p.add_argument("--name", required=True, help="sequence name, e.g. synth00")
    p.add_argument("--trajectory", help="loop | straight | a KITTI pose file to build the town around (default: synth.trajectory)")
    p.add_argument("--frames", type=int, help="number of frames (default: synth.frames, 0 = the whole trajectory)")
    p.add_argument("--size", type=parse_size, help="WIDTHxHEIGHT (default: synth.width x synth.height, 416x128)")
    p.add_argument("--moving-objects", type=int, help="number of moving cars (default: synth.moving_objects)")
    p.add_argument("--seed", type=int, help="town seed (default: synth.seed)")
    p.add_argument("--aliasing", type=float, metavar="METRES",
                   help="build the roadside from identical blocks of this length (default: synth.aliasing, 0 = off)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing sequence of that name")
    _add_config_args(p)

    p = add("train", cmd_train, "train depth and pose networks self-supervised on monocular video (SC-Depth)",
            needs=("torch", "cv2"))
    _add_config_args(p)
    p.add_argument("--resume", action="store_true", help="continue the run in output.dir/train.name from resume.pt")
    p.add_argument("--pretrained-encoder", type=Path, metavar="PATH",
                   help="ImageNet initialisation from a local torchvision ResNet state-dict file (train.encoder_weights)")

    p = add("prepare", cmd_prepare, "write SC-Depth's prepared training format from KITTI raw or odometry",
            needs=("torch", "cv2"))
    p.add_argument("kind", choices=["kitti_raw", "kitti_odometry"], help="source data set")
    p.add_argument("--root", required=True, type=Path, help="data set root")
    p.add_argument("--out", required=True, type=Path, help="output folder of scene folders")
    p.add_argument("--sequences", nargs="+", required=True,
                   help="odometry sequence ids (e.g. 00 01) or raw drives (DATE/DRIVE)")
    p.add_argument("--val", nargs="*", default=[], help="sequences written to val.txt instead of train.txt")
    p.add_argument("--size", type=parse_size, default=(416, 128), help="WIDTHxHEIGHT of the frames (default 416x128)")
    p.add_argument("--cameras", type=int, nargs="+", default=[2, 3], help="KITTI cameras (default 2 3)")
    p.add_argument("--static-threshold", type=float, default=0.5,
                   help="drop frames whose mean optical flow to the last kept frame is below this (pixels)")
    p.add_argument("--max-frames", type=int, default=0, help="at most this many frames per scene (0 = all)")
    p.add_argument("--overwrite", action="store_true", help="write into an existing output folder")

    p = add("infer", cmd_infer, "predict depth for an image folder, an image or a video", needs=("torch", "cv2"))
    p.add_argument("--input", required=True, type=Path, help="image folder, single image or video file")
    p.add_argument("--weights", required=True, type=Path,
                   help="weights file (scslam, SC-SfMLearner-Release .pth.tar or sc_depth_pl .ckpt)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--size", type=parse_size, help="network input WIDTHxHEIGHT (default: the weights' training size)")
    p.add_argument("--batch-size", type=int, default=8, help="frames per network call (default 8)")
    bf = p.add_mutually_exclusive_group()
    bf.add_argument("--bf16", dest="bf16", action="store_true", default=None, help="force bf16 (a bf16 copy of the network)")
    bf.add_argument("--no-bf16", dest="bf16", action="store_false", help="force fp32")
    p.add_argument("--full-size", action="store_true", help="write depth at the input image size")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")
    _add_config_args(p)

    p = add("weights", cmd_weights, "say what a weights file is (inspect), rewrite it in scslam's format (export) "
            "or average several (average)", needs=("torch",))
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    for action, about in (
            ("inspect", "say which networks and architecture each weights file builds"),
            ("export", "write the networks of the file(s) (e.g. the official depth + pose pair) into one "
                       "scslam weights file"),
            ("average", "write the equal-weight average of two or more files of the same networks (e.g. a "
                        "run's epoch_NNN.pth) as one scslam weights file")):
        a = actions.add_parser(action, help=about, description=about)
        a.add_argument("file", type=Path, nargs="+", help="weights file(s)")
        a.add_argument("--out", type=Path, help="export, average: the scslam weights file to write")
        a.add_argument("--half", action="store_true", help="export, average: store float16 parameters (half the size)")
        a.add_argument("--overwrite", action="store_true", help="export, average: replace an existing --out")

    p = add("run", cmd_run, "run the SLAM system on a KITTI odometry sequence or your own video", needs=SLAM_NEEDS)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = RUN_EXAMPLES
    src = p.add_mutually_exclusive_group()
    src.add_argument("--sequence", help="KITTI odometry sequence, e.g. 09 (default: data.sequence)")
    src.add_argument("--input", type=Path, help="your own video file or image folder (needs --intrinsics)")
    p.add_argument("--kitti-root", type=Path,
                   help="KITTI odometry root holding sequences/ and poses/ (else data.root, else $KITTI_ODOMETRY_ROOT)")
    p.add_argument("--intrinsics", type=Path, help="intrinsics YAML (fx, fy, cx, cy[, distortion]) for --input")
    p.add_argument("--weights", type=Path, help="weights file with depth and pose networks (else run.weights)")
    p.add_argument("--pose-weights", type=Path,
                   help="separate pose-network file, e.g. SC-SfMLearner-Release's exp_pose_model_best.pth.tar")
    p.add_argument("--camera", type=int, choices=[0, 1, 2, 3],
                   help="KITTI camera: 0/1 grey, 2/3 colour (default: data.camera, 2)")
    p.add_argument("--out", type=Path,
                   help="run folder (default: output.dir/run_<sequence>, or run_<video or folder name> for --input)")
    p.add_argument("--overwrite", action="store_true", help="replace the outputs of an existing run folder")
    _add_config_args(p)

    p = add("compare", cmd_compare, "compare frame-to-frame against optimised odometry of one or more runs "
            "(against ground truth, or with each other when there is none)", needs=("evo",))
    p.add_argument("runs", nargs="+", type=Path, help="run folders written by scslam run")
    p.add_argument("--align", choices=["none", "scale", "6dof", "7dof"], help="alignment (default: each run's eval.align)")
    p.add_argument("--gt", type=Path, metavar="FILE",
                   help="KITTI (one pose per frame) or TUM (matched by time to the runs' .tum) ground truth for "
                        "all runs (default: each run's ground_truth.txt; without one, runs are compared with the first)")
    p.add_argument("--out", type=Path, help="folder for comparison.md, comparison.json and comparison_top_view.png")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")

    p = add("export", cmd_export, "write a mesh, point cloud or trajectory in another format", needs=_export_needs)
    p.add_argument("src", type=Path, help="mesh.ply / cloud.ply / trajectory file of a run")
    p.add_argument("dst", type=Path, help="output file; its extension picks the format (.ply .obj .pcd .xyz .txt .tum)")
    p.add_argument("--format", choices=["kitti", "tum"], help="trajectory format of dst (default: from the extension)")
    p.add_argument("--timestamps", type=Path, help="times file for KITTI -> TUM (default: the .tum beside src)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dst")

    p = add("demo", cmd_demo, "render a synthetic loop with moving cars and run the whole system on it with the shipped weights",
            needs=SLAM_NEEDS)
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="run folder (default: runs/demo)")
    p.add_argument("--frames", type=int, default=560, help="frames to render (default 560: a little over one lap)")
    p.add_argument("--seed", type=int, default=7, help="seed of the town and of the noise (default 7)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    fe = p.add_mutually_exclusive_group()
    fe.add_argument("--weights", type=Path, help="weights of the network front end (default: the shipped weights/)")
    fe.add_argument("--ground-truth-front-end", action="store_true",
                    help="ground-truth motion and depth with seeded drift instead of the networks")

    return parser


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (paths or library messages may hold newlines)."""
    return re.sub(r"\s*[\r\n]+\s*", " ", str(exc)).strip() or type(exc).__name__


#: OpenMP wait policy set for torch unless the environment gives one (read when torch loads).
#: Spinning threads stall whenever another thread wants the core (the run's reader and loop
#: detector, any other process): on 2 busy cores the plain VO loop fell from 12 to 1 frames/s.
OMP_WAIT_POLICY = "PASSIVE"


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", OMP_WAIT_POLICY)
    from scslam.runtime import check_dependencies

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:
        parser.error("--quiet and --verbose exclude each other")
    _Progress.hidden = bool(args.quiet)
    args.console = _Console(quiet=args.quiet, verbose=args.verbose)
    try:
        needs = args.needs(args) if callable(args.needs) else args.needs
        check_dependencies(needs, f"scslam {args.command}")
        return int(args.func(args) or 0)
    except ScslamError as exc:
        print(f"scslam {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"scslam {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
