"""Shared fixtures: where the real public data lives, and skipping cleanly when it is absent; the
tiny HMP3D the model tests train in seconds."""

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


# 3^3 patches, 3^3 pooling cells, 2^3 layer-2 patches, 8 and 16 atoms: trains in a second or two.
TINY_HMP3D = dict(
    n_atoms=(8, 16),
    n_nonzero_coefs=(2, 3),
    patch_size=3,
    pool_size=3,
    layer2_patch=2,
    n_patches=(2000, 500),
    ksvd_iter=(2, 2),
    random_state=0,
)


def tiny_hmp3d(**changes):
    """An unfitted HMP3D of :data:`TINY_HMP3D`, with ``changes`` to its settings."""
    from scenelabel.features.hmp import HMP3D

    return HMP3D(**{**TINY_HMP3D, **changes})
