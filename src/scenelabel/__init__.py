"""scenelabel: label every point of a 3D indoor scene and recognise 3D objects with learned features.

The package follows one data flow: ``io`` (files) -> ``geometry`` (normals, voxels, planes,
segments) -> ``features`` (HMP3D, bag-of-words, histograms) -> ``learn`` (classifiers) ->
``scene`` (pipeline, MRF) -> ``cli``.  ``synth`` makes training data from CAD models,
``eval`` turns predictions into tables and plots, ``parallel`` maps work over joblib or Dask.
"""

from scenelabel.errors import FormatError, InvalidInputError, ModelFileError, ScenelabelError

__version__ = "0.1.0"

# The core types load on first use (PEP 562), so that `scenelabel --version` imports no numpy.
_TYPES = ("CameraIntrinsics", "LabelSet", "PointCloud", "RGBDFrame", "VoxelGrid", "as_point_cloud")


def __getattr__(name: str):
    if name in _TYPES:
        from scenelabel import types

        return getattr(types, name)
    raise AttributeError(f"module 'scenelabel' has no attribute {name!r}")


__all__ = [
    "CameraIntrinsics",
    "FormatError",
    "InvalidInputError",
    "LabelSet",
    "ModelFileError",
    "PointCloud",
    "RGBDFrame",
    "ScenelabelError",
    "VoxelGrid",
    "__version__",
    "as_point_cloud",
]
