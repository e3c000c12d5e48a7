"""The frame loop of a run (:func:`scslam.app.run.run_slam`): a sequence's frames, read ahead,
through a :class:`~scslam.slam.api.Slam` until they end, a read error stops them or a stop
signal asks, then the solve; the partial trajectory rewritten on the way."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from scslam.app.run_folder import PartialTrajectory
from scslam.app.stopping import StopSignals
from scslam.config import Config
from scslam.datasets import Frame, Sequence
from scslam.errors import ConfigError, DatasetError
from scslam.slam.api import Slam, SlamResult
from scslam.slam.threads import Prefetcher

Progress = Callable[[int, int | None], Any] | None


def read_frames(seq: Sequence, on_bad_frame: str = "stop",
                skipped: list[dict] | None = None) -> Iterator[tuple[int, Frame]]:
    """Yield ``(position, frame)`` for the frames of ``seq`` in order, one read at a time.

    A frame that cannot be read (corrupt or truncated image, another size than the first...:
    a :class:`DatasetError` of the reader) stops the iteration with that error when
    ``on_bad_frame`` is ``"stop"``; under ``"skip"`` it is left out and appended to ``skipped``
    as ``{"index": position, "reason": message}``.
    """
    if on_bad_frame not in ("stop", "skip"):
        raise ConfigError(f"data.on_bad_frame: expected stop or skip, got {on_bad_frame!r}")
    for i in range(len(seq)):
        try:
            frame = seq[i]
        except DatasetError as exc:
            if on_bad_frame == "stop":
                raise DatasetError(f"{exc} (frame {i} of {len(seq)})") from None
            if skipped is not None:
                skipped.append({"index": i, "reason": str(exc)})
            continue
        yield i, frame


@dataclass
class Tracked:
    """What the frame loop saw: the position in the sequence of every frame handed to the
    system, the frames skipped as unreadable, the read error that stopped it, a stop signal."""

    positions: list[int] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    stopped: DatasetError | None = None
    interrupted: bool = False
    signal: str | None = None  # the first stop signal's name
    second_signal: str | None = None  # the second one's: the steps after the loop were cut short
    seconds: float = 0.0  # wall-clock seconds of the frame loop, its last flush included


def track(slam: Slam, seq: Sequence, cfg: Config, progress: Progress, stop: StopSignals, seen: Tracked,
          partial: PartialTrajectory) -> SlamResult:
    """Every readable frame of ``seq`` through ``slam`` (read ahead on a thread with
    ``runtime.prefetch``), then solved; a stop signal (or a KeyboardInterrupt) stops the reading
    after the frame at hand and solves what was tracked. ``partial`` is rewritten as it falls due."""
    source = read_frames(seq, cfg.data.on_bad_frame, seen.skipped)
    frames = Prefetcher(source, cfg.runtime.prefetch) if cfg.runtime.prefetch else source
    start = time.perf_counter()
    try:
        try:
            while not stop.requested:
                with slam.timer.stage("read"):
                    try:
                        item = next(frames, None)
                    except DatasetError as exc:  # data.on_bad_frame: stop
                        seen.stopped, item = exc, None
                if item is None:
                    break
                position, frame = item
                slam.add_frame(frame, position)
                seen.positions.append(position)
                if progress is not None:
                    progress(position + 1, len(seq))
                if partial.due(len(slam.system.f2f)):
                    with slam.timer.stage("write"):
                        partial.write(slam.system.f2f, seen.positions)
            if stop.requested:
                seen.interrupted = True
            else:
                slam.flush()
        except KeyboardInterrupt:
            seen.interrupted = True
        finally:
            seen.seconds = time.perf_counter() - start
            if isinstance(frames, Prefetcher):
                frames.close()
        return slam.finish(flush=False)
    finally:
        slam.close()  # the background loop detector, also when reading or tracking failed
