"""Contact sheets of sampled models, one PNG per class, so a person can check them by eye."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.io.atomic import atomic_path
from scenelabel.progress import progress
from scenelabel.synth.capture import look_at, make_caster, pixel_rays
from scenelabel.synth.models import ModelLibrary, ObjectModel
from scenelabel.types import CameraIntrinsics

_FOV = np.radians(35.0)
_VIEW_AZIMUTH = np.radians(55.0)  # from the front right (+x, +y; chairs and sofas face +y), a little above
_VIEW_ELEVATION = np.radians(28.0)


def render_model(model: ObjectModel, size: int = 192) -> np.ndarray:
    """A shaded ray-cast picture of a model, shape (size, size, 3), uint8, on white.

    Face colours are lit by a headlight plus light from above (Lambert), so shape reads.
    """
    mesh = model.mesh
    center = mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(mesh.extents)) / 2
    distance = radius / np.sin(_FOV / 2) * 1.05
    eye = center + distance * np.array(
        [
            np.cos(_VIEW_ELEVATION) * np.cos(_VIEW_AZIMUTH),
            np.cos(_VIEW_ELEVATION) * np.sin(_VIEW_AZIMUTH),
            np.sin(_VIEW_ELEVATION),
        ]
    )
    f = size / (2 * np.tan(_FOV / 2))
    directions, _ = pixel_rays(CameraIntrinsics(size, size, f, f, (size - 1) / 2, (size - 1) / 2))
    pose = look_at(eye, center)
    rays = directions @ pose[:3, :3].T
    face, _ = make_caster(mesh)(np.broadcast_to(eye, rays.shape), rays)
    hit = face >= 0
    normals = np.asarray(mesh.face_normals)[face[hit]]
    unit = rays[hit] / np.linalg.norm(rays[hit], axis=1, keepdims=True)
    light = 0.3 + 0.5 * np.abs(np.einsum("ij,ij->i", normals, unit)) + 0.2 * np.abs(normals[:, 2])
    image = np.full((len(rays), 3), 255.0)
    image[hit] = np.asarray(mesh.visual.face_colors)[face[hit], :3] * np.minimum(light, 1.0)[:, None]
    return np.clip(image, 0, 255).astype(np.uint8).reshape(size, size, 3)


def render_gallery(
    library: ModelLibrary,
    out_dir,
    *,
    per_class: int = 6,
    seed: int = 0,
    classes: Sequence[str] | None = None,
    image_size: int = 192,
) -> list[Path]:
    """Write ``out_dir/<class>.png``: a grid of ``per_class`` sampled models of each class.

    Each tile is titled with the model's size (width x depth x height, cm). Classes default
    to every class of the library (targets and distractors).

    Returns
    -------
    list of Path
        The PNG files, one per class.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if per_class < 1:
        raise InvalidInputError(f"per_class must be at least 1, got {per_class}")
    classes = list(library.classes if classes is None else classes)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = min(per_class, 3)
    rows = -(-per_class // columns)
    written = []
    for index, name in enumerate(progress(classes, total=len(classes), desc="gallery")):
        rng = np.random.default_rng([seed, index])
        fig, axes = plt.subplots(rows, columns, figsize=(2.6 * columns, 2.8 * rows + 0.4), squeeze=False)
        for k, ax in enumerate(axes.ravel()):
            ax.axis("off")
            if k >= per_class:
                continue
            model = library.sample(name, rng)
            ax.imshow(render_model(model, image_size))
            ax.set_title(" x ".join(f"{s * 100:.0f}" for s in model.size) + " cm", fontsize=9)
        fig.suptitle(name.replace("_", " "), fontsize=13)
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=80)
        plt.close(fig)
        written.append(path)
    return written
