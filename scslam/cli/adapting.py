"""``scslam adapt`` and what ``scslam run --adapt`` shows: the training bar with the loss, a line
per phase, the photometric loss before and after."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from scslam.cli.console import Console, Progress
from scslam.errors import ConfigError, OutputError

#: ``--size`` of ``scslam run`` and ``scslam adapt``.
SIZE_HELP = ("the one size of the run, e.g. 832x256 (multiples of 32): the frames are read at it and the networks "
             "run (and adapt) at it (data.width, data.height, run.network_size; default: the frames 128 high at the "
             "input's aspect, the networks at their weights' training size, or the frames' when adapting)")


class TrainBar:
    """A tqdm bar over training steps with the loss on it, fed :class:`frontend.train.TrainProgress`;
    validations are printed as lines (the bar is not drawn under ``--quiet``: :attr:`Progress.hidden`)."""

    def __init__(self, desc: str = "train"):
        self.desc, self.bar = desc, None

    def __call__(self, p) -> None:
        from tqdm import tqdm

        if p.phase in ("val", "average"):
            shown = ", ".join(f"{k} {v:.4g}" for k, v in (p.metrics or {}).items() if isinstance(v, (int, float)))
            what = "validation" if p.phase == "val" else "average.pth validation"
            if shown:  # nothing to show without validation sequences
                (self.bar.write if self.bar else print)(f"epoch {p.epoch}/{p.epochs} {what}: {shown}")
            return
        if Progress.hidden:
            return
        if self.bar is None or p.step <= self.bar.n:  # a new phase starts its own bar
            self.close()
            tty = sys.stderr.isatty()
            self.bar = tqdm(total=p.total_steps, initial=p.step - 1, desc=self.desc, unit="it", file=sys.stderr,
                            dynamic_ncols=tty, mininterval=0.2 if tty else 30.0)
        self.bar.update(p.step - self.bar.n)
        self.bar.set_postfix(epoch=f"{p.epoch}/{p.epochs}", loss=f"{p.loss:.4f}", lr=f"{p.lr:.2g}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def shipped_weights_note(cfg) -> str | None:
    """Use the shipped weights when none are given (``run.front_end: network``), and the line
    that says so; None when weights were given or the front end needs none."""
    from scslam.config import SHIPPED_WEIGHTS

    if cfg.run.front_end != "network" or cfg.run.weights:
        return None
    cfg.run.weights = str(SHIPPED_WEIGHTS)
    return (f"weights: none given, so the shipped ones ({SHIPPED_WEIGHTS.name}), trained on synthetic streets "
            "only; on real footage --adapt (or scslam adapt) fits them to it first")


def adaptation_lines(adaptation: dict) -> list[str]:
    """What an adaptation did, for the console."""
    how = "reused (same input, weights and settings)" if adaptation["reused"] else f"{adaptation['seconds']:.0f} s"
    judged = adaptation.get("judge") or {}
    verdict = ""
    if judged.get("source") and judged.get("adapted"):
        verdict = (f"; judge on held-back frames: error {judged['source']['error']:.3f} with the source weights, "
                   f"{judged['adapted']['error']:.3f} adapted")
    if adaptation.get("source_kept"):
        lines = [f"adaptation not used ({how}{verdict}): the run uses the source weights unchanged"]
        choice = adaptation.get("map_depth_choice")
        if choice:
            lines.append(f"map depth: {choice['why']}")
        elif adaptation.get("map_depth"):
            lines.append(f"the refused depth network is kept for the map alone: {adaptation['map_depth']} "
                         "(scslam run --adapt on this input uses it where the held-back keyframes prefer it)")
        return lines
    line = (f"adapted: {adaptation['steps']} steps, {how}; photometric loss {adaptation['photo_before']:.4f} -> "
            f"{adaptation['photo_after']:.4f} on {adaptation['frames']} frames{verdict}; weights {adaptation['weights']}")
    return [line]


_SEQUENCE_ID = re.compile(r"^\d{1,3}$")


def adapt_source(args: argparse.Namespace) -> dict:
    """``scslam adapt SOURCE``: a video or folder (``input_path``) or a KITTI sequence id."""
    src = str(args.source)
    if Path(src).exists():
        return {"input_path": Path(src), "intrinsics": args.intrinsics}
    if _SEQUENCE_ID.match(src):
        return {"sequence": src, "kitti_root": args.kitti_root}
    raise ConfigError(f"scslam adapt {src}: no such video file or image folder, nor a KITTI sequence number")


def cmd_adapt(args: argparse.Namespace) -> int:
    from scslam.app.settings import resolve_run_config
    from scslam.config import load_config
    from scslam.runtime import resolve_device, seed_everything, set_threads
    from scslam.training.adapt import adapt_weights, find_reusable

    console = getattr(args, "console", None) or Console()
    cfg = resolve_run_config(load_config(args.config, args.overrides), weights=args.weights, size=args.size,
                             **adapt_source(args))
    note = shipped_weights_note(cfg)
    if note:
        console.info(note)
    if args.steps is not None:
        cfg.adapt.steps = args.steps
    if args.minutes is not None:
        cfg.adapt.minutes = args.minutes
    out = Path(args.out)
    if out.suffix != ".pth":
        raise ConfigError(f"--out {out}: the adapted weights file must end in .pth")
    if out.exists() and not args.overwrite and find_reusable(out, cfg, cfg.run.weights) is None:
        raise OutputError(f"--out {out}: exists and was not adapted from these weights on this input with these "
                          "settings (--overwrite replaces it)")
    set_threads(cfg.runtime.threads)
    seed_everything(cfg.runtime.seed)
    bar = TrainBar("adapt")
    try:
        res = adapt_weights(cfg, cfg.run.weights, out, work_dir=out.parent / f"{out.stem}_adapt",
                            reuse=not args.overwrite, progress=bar, device=resolve_device(cfg.runtime.device),
                            stage=console.info)
    finally:
        bar.close()
    for warning in res.warnings:
        console.warn(warning)
    for line in adaptation_lines(res.summary()):
        console.always(line)
    return 0


def add_adapt_parser(add, add_config_args) -> None:
    """The ``adapt`` subcommand (``add`` and ``add_config_args`` are :func:`scslam.cli.app.build_parser`'s)."""
    p = add("adapt", cmd_adapt, "fine-tune the networks on a video or sequence itself, without labels (the "
            "paper's losses, then PoseNet taught by the tracker's geometric refinement)", needs=("torch", "gtsam", "open3d", "cv2"))
    p.add_argument("source", help="video file or image folder (with --intrinsics, or a 7-Scenes folder), or a "
                                  "KITTI odometry sequence number (with --kitti-root)")
    p.add_argument("--weights", type=Path, help="weights to start from (default: the shipped ones)")
    p.add_argument("--out", type=Path, required=True, help="adapted weights file to write (.pth; its record "
                                                           "goes beside it as .json)")
    p.add_argument("--steps", type=int, help="optimisation steps (default: adapt.steps)")
    p.add_argument("--minutes", type=float, help="time budget in minutes (default: adapt.minutes)")
    p.add_argument("--intrinsics", type=Path, help="intrinsics YAML for a video or image folder")
    p.add_argument("--size", metavar="WxH", help=SIZE_HELP)
    p.add_argument("--kitti-root", type=Path, help="KITTI odometry root for a sequence number")
    p.add_argument("--overwrite", action="store_true", help="adapt again and replace --out")
    add_config_args(p)
