"""The judge's part in an adaptation (:mod:`scslam.training.adapt`): its start (the reference on
the held-back blocks, the scores of the source weights) and its verdict at the end (the adapted
networks replace the source ones only where they are shown to help). The judge itself, what it
measures and what it cannot see: :mod:`scslam.training.judge`."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from scslam.training import judge

#: The adapted weights replace the source ones only where the judge's error of the run's
#: trajectory is at least this fraction below the source weights' (tracked as the run without
#: ``--adapt`` tracks: the source weights at their own size): "shown to help".
JUDGE_MARGIN = 0.02
#: Fewest reference pairs the judge needs to measure anything.
MIN_REFERENCE_PAIRS = 8
#: A better score is not enough where neither trajectory tracks the held-back frames at all (two
#: wrong trajectories rank at random): the adapted one must also find the direction of travel
#: clearly better than chance, its median error under this (a random direction's is 90 degrees).
#: Added after the HoloLens walk, whose adaptation the relative test alone kept (error 19.3 ->
#: 15.0, both far off: headings 107 and 58 degrees off; optimised ATE 1.66 -> 1.83 m).
MAX_DIRECTION_DEG = 45.0


def start_judge(job: Any, cfg: Any, say: Callable[[str], None]) -> Any:
    """Set up the judge (``adapt.holdout`` > 0): the reference on the held-back blocks, the score
    of the source networks as the adaptation starts from them and as the run without adaptation
    tracks (their own size). Returns the latter, or None (no judge, or none possible: a note says
    so and the source weights are kept)."""
    from scslam.datasets import open_from_config
    from scslam.slam.frontends import network_size_setting

    job.judge_record = None
    if cfg.adapt.holdout <= 0:
        return None
    if not job.blocks:
        job.notes.append(f"adapt: {len(job.source)} frames are too few to hold {judge.BLOCK_MIN} back for the "
                         "judge, so the adaptation cannot be shown to help; the source weights are kept")
        return None
    t0 = time.perf_counter()
    job.build_reference(open_from_config(dataclasses.replace(cfg.data, width=0, height=0)))
    blocks = [[b.start, b.stop] for b in job.blocks]
    job.judge_record = {"blocks": blocks, "gap": job.gap, "pairs": len(job.reference),
                        "direction_pairs": sum(p.t is not None for p in job.reference)}
    if len(job.reference) < MIN_REFERENCE_PAIRS:
        job.notes.append(f"adapt: the held-back frames give {len(job.reference)} pairs with a reliable epipolar "
                         f"geometry (at least {MIN_REFERENCE_PAIRS} needed), so the adaptation cannot be shown to "
                         "help; the source weights are kept")
        job.reference = None
        return None
    job.score = job.trajectory_score()
    size = network_size_setting(cfg.run.network_size)
    if size is None:
        meta = job.depth_meta
        size = (int(meta["width"]), int(meta["height"])) if meta.get("width") and meta.get("height") else job.size
    if tuple(size) == tuple(job.size):
        source = job.score
    else:
        # the networks as loaded (nothing is trained yet), copied: scored in eval mode at another size
        source = job.trajectory_score(copy.deepcopy(job.depth_net), copy.deepcopy(job.pose_net), tuple(size))
    job.judge_record.update({"source": source.as_dict(), "source_size": list(size), "start": job.score.as_dict(),
                             "seconds": round(time.perf_counter() - t0, 2)})
    say(f"adapt: judge, {len(job.reference)} epipolar pairs {job.gap} frames apart on {len(blocks)} held-back "
        f"blocks; the source weights' error {source.error:.3f}")
    return source


def verdict(job: Any, source_score: Any, source_state: list[dict]) -> None:
    """Keep the adapted networks or go back to the source ones (``source_state``): by the judge's
    final judgement where it has a reference, else by the photometric loss of consecutive frames."""
    if job.reference is not None:
        final_judgement(job, source_score, source_state)
        return
    before = job.phases[0]["photo_before"] if job.phases else math.nan
    if job.phases and job.photo_now() > before:  # nothing the frames could tell made them better explained
        job.notes.append(f"adapt: the photometric loss did not go down ({before:.4f} -> "
                         f"{job.photo_now():.4f}); the source weights are kept")
        job.restore(source_state)
        for p in job.phases:
            p["kept"] = False


def final_judgement(job: Any, source: Any, source_state: list[dict]) -> None:
    """Keep the adapted networks only where the judge's error is :data:`JUDGE_MARGIN` below the
    run without adaptation's (``source``) and their direction of travel is within
    :data:`MAX_DIRECTION_DEG` of the reference's; else restore the source networks, with a note."""
    final = job.score
    job.judge_record["adapted"] = final.as_dict()
    better = final.error < source.error * (1.0 - JUDGE_MARGIN)
    tracks = final.direction_pairs >= MIN_REFERENCE_PAIRS and final.direction_deg < MAX_DIRECTION_DEG
    kept = better and tracks
    job.judge_record["kept"] = bool(kept)
    if not better:
        job.notes.append(f"adapt: on held-back frames the adapted networks' trajectory does not agree better with "
                         f"the frames' epipolar geometry than the source weights' (error {source.error:.3f} -> "
                         f"{final.error:.3f}); the source weights are kept")
    elif not tracks:
        job.notes.append(f"adapt: on held-back frames the adapted networks' direction of travel is {final.direction_deg:.0f} "
                         f"degrees off the frames' epipolar geometry (median of {final.direction_pairs} pairs; "
                         f"{MAX_DIRECTION_DEG:.0f} at most), so they do not track the input and cannot be shown to "
                         "help; the source weights are kept")
    if not kept:
        # the refused networks' depth stays on offer for the map alone (scslam.app.map_depth
        # uses it only where points triangulated with the run's own poses agree with it better)
        job.depth_candidate = {k: v.detach().clone() for k, v in job.depth_net.state_dict().items()}
        job.restore(source_state)
        for p in job.phases:
            p["kept"] = False


def copy_file(src: Path, dst: Path) -> None:
    """``src`` copied to ``dst`` atomically (a temporary file beside it, then renamed)."""
    import shutil
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", dir=dst.parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
