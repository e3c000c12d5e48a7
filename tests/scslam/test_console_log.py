"""The CLI shows the lines of the library loggers (the engines' conversions and fallbacks)."""

from __future__ import annotations

import logging

from scslam.cli.console import Console, route_library_log


def test_engine_lines_reach_the_console(capsys):
    first, console = Console(), Console(quiet=True)
    route_library_log(first)
    route_library_log(console)  # a second command replaces the first console
    logger = logging.getLogger("frontend.engines")
    try:
        logger.info("converting the pose network for OpenVINO")
        logger.warning("OpenVINO is not installed: the networks run in torch")
    finally:
        for h in list(logger.handlers):
            logger.removeHandler(h)
    assert first.lines == []
    assert console.lines == ["converting the pose network for OpenVINO",
                             "warning: OpenVINO is not installed: the networks run in torch"]
    out = capsys.readouterr()
    assert "converting" not in out.out  # --quiet: info kept for the log only
    assert "warning: OpenVINO is not installed" in out.err
