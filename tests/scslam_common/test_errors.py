"""One error root: ``except ScslamError`` catches the errors of every layer."""

from __future__ import annotations

import pytest

import scslam.errors
import scslam_common.errors
from backend.errors import BackendError
from frontend.errors import CheckpointError, FrontendError
from scslam.errors import ConfigError, ScslamError


def test_scslam_errors_reexports_the_one_root():
    assert scslam.errors.ScslamError is scslam_common.errors.ScslamError
    assert not hasattr(scslam.errors, "USER_ERRORS")


@pytest.mark.parametrize("error", [CheckpointError, FrontendError, BackendError, ConfigError])
def test_except_scslam_error_catches_every_layers_error(error):
    caught = None
    try:
        raise error("bad input")
    except ScslamError as exc:  # what the CLI and users write
        caught = exc
    assert type(caught) is error and str(caught) == "bad input"
