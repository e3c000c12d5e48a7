"""The viewer's side of the command line: ``--viz`` / ``--record`` of ``run`` and ``train``, and
``scslam view``. rerun-sdk is imported only when one of them is given."""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from scslam.errors import ConfigError


def add_viz_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--viz`` and ``--record FILE.rrd`` (both need ``pip install "scslam[viz]"``)."""
    p.add_argument("--viz", action="store_true",
                   help=f"show {what} live in the Rerun viewer (started when none runs; needs a display and "
                        "pip install \"scslam[viz]\")")
    p.add_argument("--record", type=Path, metavar="FILE.rrd",
                   help=f"write {what} as a Rerun recording (no display needed; open it with: rerun FILE.rrd)")


def _check_record(path: Path | None, overwrite: bool) -> None:
    if path is None:
        return
    if path.suffix != ".rrd":
        raise ConfigError(f"--record {path}: expected a .rrd file name")
    if path.exists() and not overwrite:
        raise ConfigError(f"--record {path}: already exists (pass --overwrite to replace it)")


@contextlib.contextmanager
def run_observer(args: argparse.Namespace, cfg: Any) -> Iterator[Any]:
    """The :class:`scslam.viz.RerunObserver` that ``--viz``/``--record`` ask for (None without
    them), closed when the block ends, also after an error or Ctrl-C."""
    viz, record = getattr(args, "viz", False), getattr(args, "record", None)
    if not viz and record is None:
        yield None
        return
    _check_record(record, getattr(args, "overwrite", False))
    from scslam.viz.observer import RerunObserver, default_blueprint
    from scslam.viz.stream import import_rerun, open_stream

    import_rerun()
    stream = open_stream("scslam", record=record, viewer=viz, memory_limit=cfg.viz.memory_limit,
                         blueprint=default_blueprint())
    observer = RerunObserver(stream, cfg.viz)
    try:
        yield observer
    finally:
        observer.close()
        if record is not None and observer.frames_logged == 0:  # failed before the first frame: no file
            record.unlink(missing_ok=True)


@contextlib.contextmanager
def training_viz(args: argparse.Namespace, cfg: Any) -> Iterator[Any]:
    """The :class:`scslam.viz.TrainingViz` of ``scslam train --viz/--record`` (None without them)."""
    viz, record = getattr(args, "viz", False), getattr(args, "record", None)
    if (not viz and record is None) or os.environ.get("RANK", "0") != "0":  # torchrun: rank 0 logs
        yield None
        return
    _check_record(record, getattr(args, "overwrite", False) or cfg.output.overwrite)
    from scslam.viz.stream import open_stream
    from scslam.viz.training import TrainingViz

    stream = open_stream("scslam_train", record=record, viewer=viz, memory_limit=cfg.viz.memory_limit)
    tv = TrainingViz(stream, cfg)
    try:
        yield tv
    finally:
        tv.close()


def cmd_view(args: argparse.Namespace) -> int:
    """``scslam view RUN_DIR [--record FILE.rrd]``: a finished run, logged from its files."""
    from scslam.config import load_config
    from scslam.viz.replay import replay_run

    _check_record(args.record, args.overwrite)
    cfg = load_config(args.config, args.overrides)
    summary = replay_run(args.run_dir, record=args.record, viewer=args.record is None, config=cfg.viz,
                         images=not args.no_images)
    print(f"logged {summary['frames']} frames, {summary['keyframes']} keyframes, {summary['loops']} loops"
          + (f", the map ({summary['map']})" if summary["map"] else "")
          + (f" to {args.record}" if args.record else " to the Rerun viewer"))
    for warning in summary["warnings"]:
        print(f"warning: {warning}")
    return 0


def add_view_parser(add, add_config_args) -> None:
    """The ``view`` subcommand (``add``: app.build_parser's helper)."""
    p = add("view", cmd_view, "replay a finished run folder in the Rerun viewer (or into a .rrd recording)")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a folder written by scslam run (or scslam demo's run/)")
    p.add_argument("--record", type=Path, metavar="FILE.rrd",
                   help="write the replay as a Rerun recording instead of showing it (no display needed)")
    p.add_argument("--no-images", action="store_true",
                   help="do not read the sequence's images again (poses, loops, map and saved depth only)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --record file")
    add_config_args(p)
