"""Shared test fixtures: the real data in ../shared/data and the CPU-only torch settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture
def shared_data() -> Path:
    """The shared real-data folder; skipped when absent, a failure under CI (CI=true)."""
    path = shared_data_dir()
    if not path.is_dir():
        msg = f"real data folder {path} is absent (set SCSLAM_SHARED_DATA)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path
