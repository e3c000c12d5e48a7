"""The ``scslam`` command line: the only module that parses arguments, prints or exits.

Each subcommand turns its arguments into calls of library functions and prints what they return.
Errors of the user's input (:data:`scslam.errors.USER_ERRORS`) become one line on stderr and exit
code 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from scslam import __version__
from scslam.errors import USER_ERRORS


def _size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``416x128``) into ``(W, H)``."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 416x128, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return w, h


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML config file (repeatable; later files override earlier ones)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one config key (repeatable; applied after the files)")


def _load_cfg(args: argparse.Namespace):
    from scslam.config import load_config

    return load_config(args.config, args.overrides)


class _Progress:
    """A tqdm bar driven by library ``progress(done, total)`` callbacks."""

    def __init__(self, desc: str, unit: str = "frame"):
        self.desc, self.unit, self.bar = desc, unit, None

    def __call__(self, done: int, total: int | None) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, file=sys.stderr, dynamic_ncols=True)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> "_Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# Subcommands


def cmd_config_show(args: argparse.Namespace) -> int:
    import yaml

    from scslam.config import config_to_dict

    cfg = _load_cfg(args)
    print(yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=None), end="")
    return 0


def cmd_eval_odom(args: argparse.Namespace) -> int:
    from scslam.evaluation import evaluate_odometry_files, format_odometry_table, write_odometry_report

    report = evaluate_odometry_files(args.gt, args.est, fmt=args.format, align=args.align)
    print(format_odometry_table(report))
    if args.out:
        from scslam.io import prepare_run_dir

        out = prepare_run_dir(args.out, overwrite=args.overwrite)
        for path in write_odometry_report(out, report).values():
            print(f"wrote {path}")
    return 0


def cmd_eval_depth(args: argparse.Namespace) -> int:
    from scslam.evaluation import evaluate_depth_folders, format_depth_table, write_depth_report

    result = evaluate_depth_folders(
        args.pred, args.gt, min_depth=args.min_depth, max_depth=args.max_depth,
        garg_crop=args.garg_crop, median_scaling=args.median_scaling,
    )
    print(format_depth_table(result))
    if args.out:
        from scslam.io import prepare_run_dir

        out = prepare_run_dir(args.out, overwrite=args.overwrite)
        print(f"wrote {write_depth_report(out, result)}")
    return 0


# ----------------------------------------------------------------------------------------------
# Parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scslam",
        description="Monocular SLAM with a self-supervised, scale-consistent learned front end (SC-Depth).",
    )
    parser.add_argument("--version", action="version", version=f"scslam {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name: str, func: Callable[[argparse.Namespace], int], help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    p = add("config", cmd_config_show, "print the resolved configuration (defaults < files < --set)")
    p.add_argument("action", choices=["show"], help="what to do with the configuration")
    _add_config_args(p)

    p = add("eval-odom", cmd_eval_odom, "evaluate a trajectory against ground truth (KITTI metric, ATE, RPE)")
    p.add_argument("--gt", required=True, type=Path, help="ground-truth trajectory file")
    p.add_argument("--est", required=True, type=Path, help="estimated trajectory file")
    p.add_argument("--align", default="7dof", choices=["none", "scale", "6dof", "7dof"],
                   help="alignment of the estimate before the metrics (default: 7dof, Umeyama with scale)")
    p.add_argument("--format", default="kitti", choices=["kitti", "tum"], help="trajectory file format")
    p.add_argument("--out", type=Path, help="folder for metrics.json and plots")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")

    p = add("eval-depth", cmd_eval_depth, "evaluate predicted depth maps against ground truth (Eigen metrics)")
    p.add_argument("--pred", required=True, type=Path, help="folder of predicted depth maps (.npy)")
    p.add_argument("--gt", required=True, type=Path, help="folder of ground-truth depth (.npy metres or 16-bit PNG metres*256)")
    p.add_argument("--min-depth", type=float, default=1e-3, help="ignore ground truth below this (default 1e-3 m)")
    p.add_argument("--max-depth", type=float, default=80.0, help="cap depths at this (default 80 m; indoor: 10)")
    p.add_argument("--no-garg-crop", dest="garg_crop", action="store_false", help="evaluate the whole image")
    p.add_argument("--no-median-scaling", dest="median_scaling", action="store_false",
                   help="do not scale predictions by median(gt)/median(pred)")
    p.add_argument("--out", type=Path, help="folder for metrics.json")
    p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty --out")

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"scslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"scslam {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
