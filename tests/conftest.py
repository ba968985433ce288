"""Shared fixtures: the location of ../shared/realdata and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE_DATA = REPO / "sample_data"


def _find_realdata() -> Path | None:
    env = os.environ.get("DICPIPE_REALDATA")
    candidates = [Path(env)] if env else []
    candidates += [REPO.parent / "shared" / "realdata"]
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    return None


REALDATA = _find_realdata()


@pytest.fixture
def realdata() -> Path:
    """The folder of external image sets; skips the test when it is absent."""
    if REALDATA is None:
        pytest.skip("../shared/realdata is absent (a user's fresh clone); set DICPIPE_REALDATA to run")
    return REALDATA
