"""Annotated RGB-D frames of virtual scenes: the training views of the image detectors.

HMP3D section V.A.1 trains its HMP2D detectors on RGB-D views; like the voxel classifiers'
windows, these come from scenes composed of the CAD library, captured with the Kinect-like
camera of :mod:`scenelabel.synth.capture`, each frame carrying the class and instance of every
pixel.
"""

from __future__ import annotations

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.synth.capture import capture
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.scenes import make_scene
from scenelabel.types import RGBDFrame

__all__ = ["annotated_frames"]

_KINDS = ("tabletop", "furniture")


def annotated_frames(
    counts: tuple[int, int],
    *,
    library: ModelLibrary,
    seed: int,
    views_per_scene: int = 3,
    stride: int = 2,
    depth_noise: bool = True,
) -> list[RGBDFrame]:
    """Frames of ``counts`` tabletop and furniture scenes, with ``label`` and ``instance`` fields.

    Parameters
    ----------
    counts : (int, int)
        Tabletop and furniture scenes.
    library : ModelLibrary
    seed : int
        Seeds the layouts and viewpoints (scene ``i`` of a kind has its own stream).
    views_per_scene : int, default 3
    stride : int, default 2
        Pixel stride of the capture (2: the detectors' 320 x 240 working resolution).
    depth_noise : bool, default True
        Kinect depth noise along the rays (else 2 mm isotropic noise).
    """
    if min(counts) < 0 or views_per_scene < 1:
        raise InvalidInputError(f"scene counts must be >= 0 and views >= 1, got {counts}, {views_per_scene}")
    frames = []
    for k, (kind, count) in enumerate(zip(_KINDS, counts)):
        for i in range(count):
            rng = np.random.default_rng([seed, k, i])
            scene = make_scene(kind, library, rng)
            shot = capture(
                scene,
                n_views=views_per_scene,
                stride=stride,
                depth_noise=depth_noise,
                random_state=rng,
                return_frames=True,
            )
            frames.extend(shot.frames)
    return frames
