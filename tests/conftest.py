"""Shared fixtures: paths to the real recordings in ../shared/data (skip when absent)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
#: the map-reference cache of the test session (never the user's ~/.cache/voxslam)
TEST_CACHE = tempfile.mkdtemp(prefix="voxslam-test-cache-")
os.environ["VOXSLAM_CACHE_DIR"] = TEST_CACHE
atexit.register(shutil.rmtree, TEST_CACHE, ignore_errors=True)

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


def shared_path(*parts: str) -> Path:
    """Path inside ../shared/data; skips the calling test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: ../shared/data/{'/'.join(parts)}")
    return path


@pytest.fixture(scope="session")
def sevenscenes_dir() -> Path:
    return shared_path("7scenes")


@pytest.fixture(scope="session")
def trajectories_dir() -> Path:
    return shared_path("trajectories")
