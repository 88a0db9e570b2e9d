"""3D SIFT descriptors of a segment's colour voxel image (Scovanner, Ali and Shah, 2007).

The segment paper (section 3.4.2) voxelises each segment into a 75 x 75 x 75 image of mean
colour, samples 40 non-blank voxels uniformly at random, and computes a 640-valued 3D SIFT
descriptor at each: 2 x 2 x 2 sub-cubes around the voxel, each a histogram of gradient
orientations over 80 bins that tessellate the sphere, weighted by gradient magnitude and a
Gaussian of the distance to the keypoint, then normalised, clipped at 0.2 and renormalised as in
Lowe's SIFT. The descriptors are pooled into a bag of words (:mod:`scenelabel.features.bow`).
"""

from __future__ import annotations

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.geometry.voxelize import voxelize
from scenelabel.types import PointCloud


def icosahedron_face_centres(subdivisions: int = 1) -> np.ndarray:
    """Unit directions of the face centres of a (subdivided) icosahedron.

    Parameters
    ----------
    subdivisions : int, default 1
        Times each triangle is split into four (midpoints pushed onto the sphere): 0 gives 20
        faces, 1 gives 80.

    Returns
    -------
    ndarray, shape (20 * 4**subdivisions, 3), float64
        Unit vectors; together their nearest-direction cells tessellate the sphere into
        nearly equal areas.
    """
    t = (1.0 + 5.0**0.5) / 2.0
    vertices = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=np.float64,
    )
    vertices /= np.linalg.norm(vertices, axis=1, keepdims=True)
    faces = [
        (0, 11, 5),
        (0, 5, 1),
        (0, 1, 7),
        (0, 7, 10),
        (0, 10, 11),
        (1, 5, 9),
        (5, 11, 4),
        (11, 10, 2),
        (10, 7, 6),
        (7, 1, 8),
        (3, 9, 4),
        (3, 4, 2),
        (3, 2, 6),
        (3, 6, 8),
        (3, 8, 9),
        (4, 9, 5),
        (2, 4, 11),
        (6, 2, 10),
        (8, 6, 7),
        (9, 8, 1),
    ]
    triangles = vertices[np.array(faces)]  # (F, 3 corners, 3)
    for _ in range(subdivisions):
        a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
        ab, bc, ca = [m / np.linalg.norm(m, axis=1, keepdims=True) for m in (a + b, b + c, c + a)]
        triangles = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    centres = triangles.mean(axis=1)
    return centres / np.linalg.norm(centres, axis=1, keepdims=True)


# The 80 orientation bins of the paper's 640-valued descriptor (8 sub-cubes x 80).
ORIENTATION_BINS = icosahedron_face_centres(1)


def voxel_image(points: np.ndarray, rgb: np.ndarray, *, size: int = 75) -> tuple[np.ndarray, np.ndarray]:
    """A segment as a dense cubic image of mean grayscale colour.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Segment points in metres.
    rgb : ndarray, shape (N, 3), uint8
    size : int, default 75
        Voxels along each side (the paper's 75).

    Returns
    -------
    image : ndarray, shape (size, size, size), float32
        Mean gray (ITU-R 601 luma of the mean colour, in [0, 1]) of the points in each voxel; 0
        where no point fell (blank).
    occupied : ndarray, shape (size, size, size), bool
        The voxels holding at least one point (black points are not blank).

    Notes
    -----
    The voxels are cubes: the segment's longest bounding-box side spans ``size`` voxels and the
    segment sits centred in the cube, so its shape is not stretched. The paper voxelises mean
    RGB; the gradients of 3D SIFT need one channel, so we use its gray value.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InvalidInputError(f"a segment needs points of shape (N, 3) with N >= 1, got {points.shape}")
    lo, hi = points.min(axis=0), points.max(axis=0)
    side = float((hi - lo).max())
    voxel = side / size if side > 0 else 1.0
    origin = (lo + hi) / 2 - voxel * size / 2
    cloud = PointCloud(points, rgb=rgb)
    grid = voxelize(cloud, voxel_size=voxel * (1 + 1e-9), origin=origin, shape=(size, size, size), attributes=("gray",))
    return grid.dense("gray")[..., 0], grid.occupancy()


def _window_offsets(subcube: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel offsets of the 2 x 2 x 2 sub-cube window, their sub-cube index and squared radius."""
    r = np.arange(-subcube, subcube)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    sub = ((off >= 0).astype(np.int64) * np.array([4, 2, 1])).sum(axis=1)
    # The window's centre is the keypoint voxel's centre shifted by half a voxel to the corner.
    dist2 = ((off + 0.5) ** 2).sum(axis=1)
    return off, sub, dist2


def sift3d_descriptors(
    image: np.ndarray,
    keypoints: np.ndarray,
    *,
    subcube: int = 4,
    clip: float = 0.2,
    bins: np.ndarray = ORIENTATION_BINS,
) -> np.ndarray:
    """3D SIFT descriptors at voxels of a dense image.

    Parameters
    ----------
    image : ndarray, shape (X, Y, Z)
        Intensity (blank voxels 0).
    keypoints : ndarray, shape (K, 3), int
        Voxel indices.
    subcube : int, default 4
        Edge of a sub-cube in voxels; the window is ``2 * subcube`` voxels wide.
    clip : float, default 0.2
        Lowe's clipping of the normalised descriptor.
    bins : ndarray, shape (B, 3)
        Unit orientation directions; a gradient goes to the nearest one (default the 80 face
        centres of a once-subdivided icosahedron).

    Returns
    -------
    ndarray, shape (K, 8 * B), float32
        Sub-cube major (sub-cube ``4 * [dx >= 0] + 2 * [dy >= 0] + [dz >= 0]``), then bin. Unit
        L2 norm, or zero where the window holds no gradient.

    Notes
    -----
    Gradients are central differences (zero outside the image). Each gradient adds its magnitude,
    weighted by a Gaussian of its distance to the keypoint with sigma half the window width (as
    Lowe), to the bin of the nearest direction: the tessellation's cells have nearly equal solid
    angles, so Scovanner et al.'s solid-angle correction is not needed. Scovanner et al. also
    rotate each window to its dominant orientation; the segment paper does not mention it and we
    do not, so a rotated pattern moves to other bins.
    """
    image = np.asarray(image, dtype=np.float32)
    keypoints = np.asarray(keypoints, dtype=np.int64).reshape(-1, 3)
    if image.ndim != 3:
        raise InvalidInputError(f"a 3D SIFT image must be 3D, got shape {image.shape}")
    n_bins = len(bins)
    if len(keypoints) == 0:
        return np.zeros((0, 8 * n_bins), dtype=np.float32)
    pad = subcube + 1
    padded = np.pad(image, pad)
    sx, sy, sz = padded.shape
    flat = padded.ravel()
    off, sub, dist2 = _window_offsets(subcube)
    centre = (keypoints + pad) @ np.array([sy * sz, sz, 1])
    index = centre[:, None] + off @ np.array([sy * sz, sz, 1])  # (K, W)
    grad = np.stack(
        [(flat[index + step] - flat[index - step]) * 0.5 for step in (sy * sz, sz, 1)], axis=-1
    )  # (K, W, 3)
    magnitude = np.linalg.norm(grad, axis=-1)
    nearest = np.argmax(grad @ bins.T.astype(np.float32), axis=-1)  # direction of a zero gradient is irrelevant
    sigma = float(subcube)  # half the window width
    weight = magnitude * np.exp(-dist2 / (2 * sigma**2)).astype(np.float32)
    hist = np.zeros((len(keypoints), 8 * n_bins), dtype=np.float64)
    cell = sub[None, :] * n_bins + nearest
    np.add.at(hist, (np.arange(len(keypoints))[:, None], cell), weight)
    return _normalise_clip(hist, clip).astype(np.float32)


def _unit_rows(hist: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(hist, axis=1, keepdims=True)
    return np.divide(hist, norm, out=np.zeros_like(hist), where=norm > 0)


def _normalise_clip(hist: np.ndarray, clip: float) -> np.ndarray:
    """Lowe's normalisation: unit length, clip large values, unit length again."""
    return _unit_rows(np.minimum(_unit_rows(hist), clip))


def segment_sift3d(
    points: np.ndarray,
    rgb: np.ndarray,
    *,
    size: int = 75,
    n_keypoints: int = 40,
    subcube: int = 4,
    random_state=None,
) -> np.ndarray:
    """The paper's 3D SIFT descriptors of one segment.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    rgb : ndarray, shape (N, 3), uint8
    size : int, default 75
        Voxel image side (the paper's 75).
    n_keypoints : int, default 40
        Non-blank voxels sampled uniformly at random without replacement (the paper's 40;
        fewer when the image has fewer).
    subcube : int, default 4
        Sub-cube edge in voxels (window ``2 * subcube``).
    random_state : int, Generator or None
        The keypoint sample.

    Returns
    -------
    ndarray, shape (K, 640), float32
    """
    image, mask = voxel_image(points, rgb, size=size)
    occupied = np.argwhere(mask)
    rng = np.random.default_rng(random_state)
    chosen = occupied[rng.choice(len(occupied), size=min(n_keypoints, len(occupied)), replace=False)]
    return sift3d_descriptors(image, chosen, subcube=subcube)
