"""What the README and the docs say of the code, checked against it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from scenelabel.experiments.default_model import MODEL_REVISION

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("doc", ["README.md", "docs/scene.md"])
def test_the_default_model_folder_named_is_the_current_revision(doc):
    path = ROOT / doc
    if not path.is_file():
        pytest.skip(f"{doc} is not in this checkout")
    named = set(re.findall(r"models/default-r(\d+)", path.read_text(encoding="utf-8")))
    assert named == {str(MODEL_REVISION)}
