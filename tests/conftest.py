"""Shared test setup: Warp's kernel cache inside the repository, paths to the shared data."""

import os
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(REPOSITORY / ".warp_cache"))
os.environ.setdefault("MPLBACKEND", "Agg")


def shared_data_folder() -> Path:
    """../shared/data beside the checkout (or $ATMOS_WARP_SHARED/data)."""
    root = Path(os.environ.get("ATMOS_WARP_SHARED", REPOSITORY.parent / "shared"))
    return root / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    folder = shared_data_folder()
    if not folder.exists():
        pytest.skip(f"shared data not found at {folder}")
    return folder
