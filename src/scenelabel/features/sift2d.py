"""2D SIFT descriptors of a segment rendered to six images (the segment paper, section 3.4.1).

The segment is centred and rotated so that its bounding box is as small as possible, then seen
from the six faces of that box, each through a 90-degree-wide and -high field of view into a
180 x 180 image whose pixels average the values of the points that fall in them. Two images per
face: the points' colour (as gray) and, after Sehgal et al., their distance from the origin.
OpenCV's SIFT finds keypoints, restricted to interior ones (surrounded by non-blank pixels), and
their 128-valued descriptors are pooled per segment for a bag of words.
"""

from __future__ import annotations

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.features.shape import minimum_bounding_box

# ITU-R BT.601 luma, as the voxel grids use.
_GRAY = np.array([0.299, 0.587, 0.114])

# The 6 views: (viewing axis, sign of the side the camera is on).
VIEWS = tuple((axis, sign) for axis in range(3) for sign in (1, -1))


def render_views(
    points: np.ndarray,
    values: np.ndarray,
    *,
    size: int = 180,
    fov_deg: float = 90.0,
    box: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Perspective images of a segment from the six faces of its minimum bounding box.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Segment points in metres.
    values : ndarray, shape (N,) or (N, k)
        What a pixel shows: the mean of the values of every point projected into it.
    size : int, default 180
        Image side in pixels (the paper's 180).
    fov_deg : float, default 90
        Horizontal and vertical field of view (the paper's 90 degrees).
    box : (rotation, extents, centre), optional
        The segment's :func:`~scenelabel.features.shape.minimum_bounding_box`, if known.

    Returns
    -------
    images : ndarray, shape (6, size, size) or (6, size, size, k), float64
        One image per view of :data:`VIEWS` (0 where blank).
    filled : ndarray, shape (6, size, size), bool
        Pixels with at least one point.

    Notes
    -----
    Each camera sits on a box axis outside a face, looking at the box centre, far enough back
    that the face just fills the field of view; images from the negative side are mirrored so
    that none is seen from behind. As the paper says, a pixel averages all the points assigned to
    it, without a depth test.
    """
    points = np.asarray(points, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InvalidInputError(f"a segment needs points of shape (N, 3) with N >= 1, got {points.shape}")
    if len(values) != len(points):
        raise InvalidInputError(f"{len(values)} values for {len(points)} points")
    flat_values = values.reshape(len(points), -1)
    rotation, extents, centre = box if box is not None else minimum_bounding_box(points)
    local = (points - centre) @ rotation
    half = np.maximum(extents / 2, 1e-9)
    tan = np.tan(np.deg2rad(fov_deg) / 2)
    k = flat_values.shape[1]
    images = np.zeros((len(VIEWS), size * size, k))
    counts = np.zeros((len(VIEWS), size * size))
    for v, (axis, sign) in enumerate(VIEWS):
        i, j = [a for a in range(3) if a != axis]
        distance = max(half[i], half[j]) / tan  # from the near face
        depth = half[axis] + distance - sign * local[:, axis]
        u = sign * local[:, i] / (depth * tan)
        w = local[:, j] / (depth * tan)
        col = np.clip(np.floor((u + 1) / 2 * size), 0, size - 1).astype(np.int64)
        row = np.clip(np.floor((1 - w) / 2 * size), 0, size - 1).astype(np.int64)
        pixel = row * size + col
        counts[v] = np.bincount(pixel, minlength=size * size)
        for c in range(k):
            images[v, :, c] = np.bincount(pixel, weights=flat_values[:, c], minlength=size * size)
    filled = counts > 0
    images = np.divide(images, counts[..., None], out=np.zeros_like(images), where=filled[..., None])
    shape = (len(VIEWS), size, size)
    images = images.reshape(shape + (k,))
    return (images[..., 0] if values.ndim == 1 else images), filled.reshape(shape)


def _interior(filled: np.ndarray) -> np.ndarray:
    """Pixels whose 8 neighbours are all filled (and that are filled themselves), as uint8 255/0."""
    import cv2

    return cv2.erode(filled.astype(np.uint8) * 255, np.ones((3, 3), np.uint8), borderValue=0)


def image_sift(image: np.ndarray, filled: np.ndarray, sift=None) -> np.ndarray:
    """SIFT descriptors at the interior keypoints of one 8-bit image.

    Parameters
    ----------
    image : ndarray, shape (H, W), uint8
    filled : ndarray, shape (H, W), bool
        Non-blank pixels; keypoints are kept only where a pixel and its 8 neighbours are filled.
    sift : cv2.SIFT, optional
        A detector to reuse (``cv2.SIFT_create()`` by default).

    Returns
    -------
    ndarray, shape (M, 128), float32
    """
    import cv2

    sift = sift if sift is not None else cv2.SIFT_create()
    _, descriptors = sift.detectAndCompute(np.ascontiguousarray(image, dtype=np.uint8), _interior(filled))
    return np.zeros((0, 128), np.float32) if descriptors is None else descriptors.astype(np.float32)


def segment_sift2d(
    points: np.ndarray,
    rgb: np.ndarray,
    *,
    size: int = 180,
    fov_deg: float = 90.0,
) -> dict[str, np.ndarray]:
    """The paper's 2D SIFT descriptors of one segment, from its colour and distance images.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    rgb : ndarray, shape (N, 3), uint8
    size, fov_deg
        See :func:`render_views`.

    Returns
    -------
    dict
        ``"color"``: descriptors, shape (M1, 128), float32, pooled over the six gray images of
        the colours; ``"distance"``: shape (M2, 128), over the six distance images.

    Notes
    -----
    The distance image shows each point's distance from the origin once the segment has been
    centred (its box centre), scaled so that the farthest point is 255: the paper takes
    "the distance from the origin to the point" after Sehgal et al. without saying which origin,
    and the sensor origin would make a nearly flat image of a small segment, while the centred
    origin shows its shape. The colour image is the mean colour's gray value.
    """
    import cv2

    points = np.asarray(points, dtype=np.float64)
    rgb = np.asarray(rgb)
    if rgb.shape != points.shape:
        raise InvalidInputError(f"rgb of shape {rgb.shape} does not match points of shape {points.shape}")
    box = minimum_bounding_box(points)
    distance = np.linalg.norm(points - box[2], axis=1)
    scale = 255.0 / distance.max() if distance.max() > 0 else 0.0
    channels = np.c_[rgb.astype(np.float64) @ _GRAY, distance * scale]
    images, filled = render_views(points, channels, size=size, fov_deg=fov_deg, box=box)
    images = np.clip(np.rint(images), 0, 255).astype(np.uint8)
    sift = cv2.SIFT_create()
    out = {}
    for c, name in enumerate(("color", "distance")):
        found = [image_sift(images[v, ..., c], filled[v], sift) for v in range(len(VIEWS))]
        out[name] = np.concatenate(found) if found else np.zeros((0, 128), np.float32)
    return out
