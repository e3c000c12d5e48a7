"""What the command line shows: progress bars, and the lines of a command at its verbosity
(``--quiet``, ``--verbose``), kept for the run's log."""

from __future__ import annotations

import logging
import sys


class Progress:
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

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Console:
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

    def error(self, text: str) -> None:
        """One line on stderr, shown even with ``-q`` (the caller then exits non-zero)."""
        self._emit(text, True, sys.stderr)

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


class _ConsoleHandler(logging.Handler):
    """Records of a library logger as console lines: warnings as ``warn``, the rest as ``info``."""

    def __init__(self, console: Console):
        super().__init__(logging.INFO)
        self.console = console

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        (self.console.warn if record.levelno >= logging.WARNING else self.console.info)(text)


#: Library loggers whose lines a command shows: the inference engines (conversions, fallbacks).
LIBRARY_LOGGERS = ("frontend.engines",)


def route_library_log(console: Console) -> None:
    """Show the records of :data:`LIBRARY_LOGGERS` on ``console`` (replacing an earlier console)."""
    for name in LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        for handler in [h for h in logger.handlers if isinstance(h, _ConsoleHandler)]:
            logger.removeHandler(handler)
        logger.addHandler(_ConsoleHandler(console))
        logger.setLevel(logging.INFO)

