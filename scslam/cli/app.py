"""The parser of every subcommand, and :func:`main`: dependency checks, one-line errors, exit codes."""

from __future__ import annotations

import argparse
import re
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from scslam import __version__
from scslam.app.stopping import raise_on_stop_signals, signal_name, signal_of
from scslam.cli.adapting import SIZE_HELP, add_adapt_parser
from scslam.cli.commands import (
    cmd_compare,
    cmd_config_show,
    cmd_demo,
    cmd_eval_depth,
    cmd_eval_odom,
    cmd_export,
    cmd_infer,
    cmd_prepare,
    cmd_run,
    cmd_synth,
    cmd_train,
    cmd_weights,
    parse_size,
)
from scslam.cli.console import Console, Progress, route_library_log
from scslam.cli.viz import add_view_parser, add_viz_args
from scslam.errors import ScslamError
from scslam.openmp import OMP_WAIT_POLICY, prefer_passive_wait  # noqa: F401 - OMP_WAIT_POLICY re-exported

#: Examples and the most used settings, shown by ``scslam run --help``.
RUN_EXAMPLES = """examples:
  scslam run --sequence 09 --kitti-root /data/kitti/odometry --weights model.pth --out runs/09
  scslam run --sequence 06 --kitti-root /data/kitti/odometry --camera 0 --weights model.pth
  scslam run --input my_video.mp4 --intrinsics my_camera.yaml --weights model.pth
  scslam run --sequence 09 --weights dispnet_model_best.pth.tar --pose-weights exp_pose_model_best.pth.tar --size 832x256
  scslam run --config configs/run_kitti.yaml --sequence 09 --set tracker.refine=epipolar

most used settings (--set section.key=value; all of them: scslam config show):
  tracker.refine=none|direct|epipolar   refine PoseNet's poses against the keyframe
  loops.enabled=false                   no loop closure (frame-to-frame only)
  tsdf.enabled=false                    no mesh
  data.max_frames=N, data.start=N       a part of the sequence
  runtime.precision=fp32|bf16|int8      both networks' arithmetic (default auto: fp32 PoseNet, bf16 depth on AMX CPUs)
  runtime.threads=N, runtime.device=cpu|cuda
"""


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML config file (repeatable; later files override earlier ones)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one config key (repeatable; applied after the files)")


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


#: ``add(name, func, help, needs=())``: a subcommand's parser, made by :func:`build_parser`.
Adder = Callable[..., argparse.ArgumentParser]


def _adder(sub: argparse._SubParsersAction) -> Adder:
    """The function that adds a subcommand to ``sub``: its parser, with the command's function,
    the packages it needs and the verbosity flags (also after the command: ``scslam run -q``)."""

    def add(name: str, func: Callable[[argparse.Namespace], int], help: str,
            needs: Sequence[str] | Callable[[argparse.Namespace], Sequence[str]] = ()) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func, needs=needs)
        _add_verbosity_args(p, default=argparse.SUPPRESS)
        return p

    return add


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``scslam`` and every subcommand, in the order ``scslam --help`` lists them."""
    parser = argparse.ArgumentParser(
        prog="scslam",
        description="Monocular SLAM with a self-supervised, scale-consistent learned front end (SC-Depth).",
    )
    parser.add_argument("--version", action="version", version=f"scslam {__version__}")
    _add_verbosity_args(parser, default=False)
    add = _adder(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    _add_config_parser(add)
    _add_eval_parsers(add)
    _add_synth_parser(add)
    _add_train_parsers(add)
    _add_infer_parser(add)
    _add_weights_parser(add)
    _add_run_parser(add)
    add_adapt_parser(add, _add_config_args)
    _add_compare_parser(add)
    _add_export_parser(add)
    _add_demo_parser(add)
    add_view_parser(add, _add_config_args)
    return parser


def _add_config_parser(add: Adder) -> None:
    p = add("config", cmd_config_show, "print the resolved configuration (defaults < files < --set)")
    p.add_argument("action", choices=["show"], help="what to do with the configuration")
    p.add_argument("--user", action="store_true",
                   help="only the user tier: the ~15 keys most runs set (scslam.config.USER_KEYS); the rest are expert settings")
    _add_config_args(p)


def _add_eval_parsers(add: Adder) -> None:
    """``eval-odom`` and ``eval-depth``."""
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
                        "1e-3..80 m, Garg crop; 7scenes = PNG millimetres, 65535 invalid, 0.1..10 m, pairs "
                        "frame-N.color.npy with frame-N.depth.png")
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


def _add_synth_parser(add: Adder) -> None:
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


def _add_train_parsers(add: Adder) -> None:
    """``train`` and ``prepare``."""
    p = add("train", cmd_train, "train depth and pose networks self-supervised on monocular video (SC-Depth)",
            needs=("torch", "cv2"))
    _add_config_args(p)
    p.add_argument("--resume", action="store_true", help="continue the run in output.dir/train.name from resume.pt")
    p.add_argument("--pretrained-encoder", type=Path, metavar="PATH",
                   help="ImageNet initialisation from a local torchvision ResNet state-dict file (train.encoder_weights)")
    add_viz_args(p, "the loss curves and sample depth predictions")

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


def _add_infer_parser(add: Adder) -> None:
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


def _add_weights_parser(add: Adder) -> None:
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


def _add_run_parser(add: Adder) -> None:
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
    p.add_argument("--size", metavar="WxH", help=SIZE_HELP)
    p.add_argument("--pose-weights", type=Path,
                   help="separate pose-network file, e.g. SC-SfMLearner-Release's exp_pose_model_best.pth.tar")
    p.add_argument("--camera", type=int, choices=[0, 1, 2, 3],
                   help="KITTI camera: 0/1 grey, 2/3 colour (default: data.camera, 2)")
    p.add_argument("--out", type=Path,
                   help="run folder (default: output.dir/run_<sequence>, or run_<video or folder name> for --input)")
    p.add_argument("--overwrite", action="store_true", help="replace the outputs of an existing run folder")
    p.add_argument("--adapt", action="store_true",
                   help="first fine-tune the networks on this input itself, without labels (adapt.* settings; the "
                        "adapted weights are kept in the run folder and reused by a rerun with --overwrite)")
    add_viz_args(p, "the run (images, depth, trajectories, loops, map)")
    _add_config_args(p)


def _add_compare_parser(add: Adder) -> None:
    p = add("compare", cmd_compare, "compare frame-to-frame against optimised odometry of one or more runs "
            "(against ground truth, or with each other when there is none)", needs=("evo",))
    p.add_argument("runs", nargs="+", type=Path, help="run folders written by scslam run")
    p.add_argument("--align", choices=["none", "scale", "6dof", "7dof"], help="alignment (default: each run's eval.align)")
    p.add_argument("--gt", type=Path, metavar="FILE",
                   help="KITTI (one pose per frame) or TUM (matched by time to the runs' .tum) ground truth for "
                        "all runs (default: each run's ground_truth.txt; without one, runs are compared with the first)")
    p.add_argument("--out", type=Path, help="folder for comparison.md, comparison.json and comparison_top_view.png")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")


def _add_export_parser(add: Adder) -> None:
    p = add("export", cmd_export, "write a mesh, point cloud or trajectory in another format", needs=_export_needs)
    p.add_argument("src", type=Path, help="mesh.ply / cloud.ply / trajectory file of a run")
    p.add_argument("dst", type=Path, help="output file; its extension picks the format (.ply .obj .pcd .xyz .txt .tum)")
    p.add_argument("--format", choices=["kitti", "tum"], help="trajectory format of dst (default: from the extension)")
    p.add_argument("--timestamps", type=Path, help="times file for KITTI -> TUM (default: the .tum beside src)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dst")


def _add_demo_parser(add: Adder) -> None:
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
    add_viz_args(p, "the demo's run")


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (paths or library messages may hold newlines)."""
    return re.sub(r"\s*[\r\n]+\s*", " ", str(exc)).strip() or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    prefer_passive_wait()  # as ``import scslam`` did (scslam.openmp)
    from scslam.runtime import check_dependencies

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:
        parser.error("--quiet and --verbose exclude each other")
    Progress.hidden = bool(args.quiet)
    args.console = Console(quiet=args.quiet, verbose=args.verbose)
    route_library_log(args.console)
    try:
        # SIGTERM (kill, timeout, a container stop, a scheduler's time limit) and SIGHUP stop a
        # command as Ctrl-C does; scslam run records them instead while it tracks and finishes
        with raise_on_stop_signals():
            needs = args.needs(args) if callable(args.needs) else args.needs
            check_dependencies(needs, f"scslam {args.command}")
            return int(args.func(args) or 0)
    except ScslamError as exc:
        print(f"scslam {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        signum = signal_of(exc)
        by = "" if signum == signal.SIGINT else f" by {signal_name(signum)}"
        print(f"scslam {args.command}: interrupted{by}", file=sys.stderr)
        return 128 + signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP

