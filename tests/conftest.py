"""Shared fixtures. Motion-capture data is read from ../shared/data at run time, never copied."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("DEMEANOR_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
IN_CI = os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real BVH walks; required under CI, a visible skip elsewhere."""
    if not SHARED_DATA.is_dir():
        if IN_CI:
            pytest.fail(f"the shared motion-capture data is missing at {SHARED_DATA}")
        pytest.skip(f"shared motion-capture data not found at {SHARED_DATA}")
    return SHARED_DATA
