"""Built-in label mappings of the data sets the project knows, by name (``evaluate --map NAME``)."""

from __future__ import annotations

from scenelabel.eval.mapping import LabelMapping
from scenelabel.experiments.mosd import MOSD_MAPPING

MAPPING_PRESETS: dict[str, LabelMapping] = {"mosd": MOSD_MAPPING}
