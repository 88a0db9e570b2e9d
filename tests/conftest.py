"""Shared fixtures: where the real public data lives, and skipping cleanly when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The real data sits beside the repository (../shared/data) on development machines and in CI;
# a user's fresh clone has none, and the tests that need it skip.
DATA_ROOT = Path(os.environ.get("SCENELABEL_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


@pytest.fixture(scope="session")
def data_root() -> Path:
    """The real-data folder, or a skip when it is not there."""
    if not DATA_ROOT.is_dir():
        pytest.skip(f"real data not present at {DATA_ROOT}")
    return DATA_ROOT


def data_path(*parts: str) -> Path:
    """A path under the real-data folder; skips the calling test when it is absent."""
    path = DATA_ROOT.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not present: {path}")
    return path
