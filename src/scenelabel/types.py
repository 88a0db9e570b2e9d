"""Core data types: plain dataclasses of numpy arrays.

Units are metres, coordinates right-handed; once a scene is levelled, z points up.
Meshes are ``trimesh.Trimesh`` objects and need no type of their own.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Iterable, Mapping

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.schema import Int, List, Obj, Str


@dataclass
class PointCloud:
    """A set of 3D points with optional colour, normals and any per-point fields.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3), float32 or float64
        Coordinates in metres. May hold NaN rows for the invalid pixels of an organised cloud.
    rgb : ndarray, shape (N, 3), uint8, optional
        Colour per point.
    normals : ndarray, shape (N, 3), float32, optional
        Unit surface normals.
    fields : dict of str -> ndarray, shape (N,) or (N, k)
        Any other per-point values, kept with their file dtype (``label``, ``segment``,
        ``instance``, ``intensity`` ...). Insertion order is the file's field order.
    width, height : int, optional
        The image size of an organised cloud (``width * height == N``), row-major.
    viewpoint : ndarray, shape (7,), optional
        Sensor pose as in PCD files: ``tx ty tz qw qx qy qz``.
    metadata : dict of str -> object
        What is known about the cloud as a whole, kept by :meth:`select` and
        :meth:`with_fields`: ``pcd_header``, the header of the PCD file it was read from
        (:func:`~scenelabel.io.pcd.read_pcd`), with which writing it back keeps the file's layout.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None = None
    normals: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    width: int | None = None
    height: int | None = None
    viewpoint: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz)
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise InvalidInputError(f"xyz must have shape (N, 3), got {self.xyz.shape}")
        if self.xyz.dtype not in (np.float32, np.float64):
            self.xyz = self.xyz.astype(np.float64)
        n = len(self.xyz)
        if self.rgb is not None:
            self.rgb = np.asarray(self.rgb)
            if self.rgb.shape != (n, 3):
                raise InvalidInputError(f"rgb must have shape ({n}, 3), got {self.rgb.shape}")
            if self.rgb.dtype != np.uint8:
                self.rgb = np.clip(np.rint(self.rgb), 0, 255).astype(np.uint8)
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float32)
            if self.normals.shape != (n, 3):
                raise InvalidInputError(f"normals must have shape ({n}, 3), got {self.normals.shape}")
        for name, values in list(self.fields.items()):
            values = np.asarray(values)
            if len(values) != n:
                raise InvalidInputError(f"field {name!r} has {len(values)} values for {n} points")
            self.fields[name] = values
        if (self.width is None) != (self.height is None):
            raise InvalidInputError("an organised cloud needs both width and height")
        if self.width is not None and self.width * self.height != n:
            raise InvalidInputError(f"organised size {self.width} x {self.height} does not match {n} points")

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def is_organized(self) -> bool:
        """Whether the points form an image (``height > 1``)."""
        return self.height is not None and self.height > 1

    def finite_mask(self) -> np.ndarray:
        """Boolean mask, shape (N,), of points whose three coordinates are finite."""
        return np.isfinite(self.xyz).all(axis=1)

    def select(self, index: np.ndarray) -> "PointCloud":
        """The points at ``index`` (boolean mask or integer indices) as a new, unorganised cloud."""
        index = np.asarray(index)
        return PointCloud(
            xyz=self.xyz[index],
            rgb=None if self.rgb is None else self.rgb[index],
            normals=None if self.normals is None else self.normals[index],
            fields={name: values[index] for name, values in self.fields.items()},
            viewpoint=self.viewpoint,
            metadata=dict(self.metadata),
        )

    def with_fields(self, **fields: np.ndarray) -> "PointCloud":
        """A copy with the given per-point fields added or replaced."""
        return replace(self, fields={**self.fields, **fields}, metadata=dict(self.metadata))

    def to_array(self) -> np.ndarray:
        """The points as a plain array: (N, 3) ``x y z``, or (N, 6) ``x y z r g b`` (0-255) with colour.

        Float64; the inverse of :func:`as_point_cloud` for arrays.
        """
        xyz = self.xyz.astype(np.float64)
        return xyz if self.rgb is None else np.concatenate([xyz, self.rgb.astype(np.float64)], axis=1)

    def to_open3d(self, colors: np.ndarray | None = None):
        """The points as an ``open3d.geometry.PointCloud`` (Open3D is an optional dependency).

        Parameters
        ----------
        colors : ndarray, shape (N, 3), uint8, optional
            Colours to show instead of ``rgb`` (class colours, say). Non-finite points are kept;
            Open3D skips them when drawing.
        """
        o3d = _open3d()
        out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.xyz.astype(np.float64)))
        shown = self.rgb if colors is None else np.asarray(colors)
        if shown is not None:
            out.colors = o3d.utility.Vector3dVector(shown.astype(np.float64) / 255.0)
        if self.normals is not None:
            out.normals = o3d.utility.Vector3dVector(self.normals.astype(np.float64))
        return out

    @staticmethod
    def concatenate(clouds: Iterable["PointCloud"]) -> "PointCloud":
        """Stack clouds; optional attributes are kept only where every cloud has them."""
        clouds = list(clouds)
        if not clouds:
            raise InvalidInputError("cannot concatenate zero clouds")
        keep_rgb = all(c.rgb is not None for c in clouds)
        keep_normals = all(c.normals is not None for c in clouds)
        names = [n for n in clouds[0].fields if all(n in c.fields for c in clouds)]
        return PointCloud(
            xyz=np.concatenate([c.xyz for c in clouds]),
            rgb=np.concatenate([c.rgb for c in clouds]) if keep_rgb else None,
            normals=np.concatenate([c.normals for c in clouds]) if keep_normals else None,
            fields={n: np.concatenate([c.fields[n] for c in clouds]) for n in names},
        )


def _open3d():
    try:
        import open3d
    except ImportError:
        raise InvalidInputError(
            "Open3D is not installed (pip install open3d); it is needed only to exchange clouds with it"
        ) from None
    return open3d


def as_point_cloud(points) -> PointCloud:
    """A :class:`PointCloud` from what a user holds: the front door of every function taking a cloud.

    Parameters
    ----------
    points : PointCloud, array-like of shape (N, 3) or (N, 6), or open3d.geometry.PointCloud
        An array holds ``x y z`` in metres and optionally ``r g b``: colours in 0-255, or in
        [0, 1] (Open3D's convention) when the array is floating point and all colours lie there.
        An Open3D cloud brings its colours and normals.

    Returns
    -------
    PointCloud
        ``points`` itself when it already is one.

    Raises
    ------
    InvalidInputError
        For anything else, or an array of another shape.
    """
    if isinstance(points, PointCloud):
        return points
    if hasattr(points, "points") and hasattr(points, "has_colors"):  # open3d.geometry.PointCloud
        colors = np.asarray(points.colors) if points.has_colors() else None
        return PointCloud(
            np.asarray(points.points),
            rgb=None if colors is None else colors * 255.0,
            normals=np.asarray(points.normals) if points.has_normals() else None,
        )
    if isinstance(points, (str, bytes)) or not hasattr(points, "__len__"):
        raise InvalidInputError(
            f"expected a PointCloud, an (N, 3) or (N, 6) array or an Open3D point cloud, "
            f"got {type(points).__name__} (read files with scenelabel.io.clouds.read_cloud)"
        )
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] not in (3, 6) or array.dtype.kind not in "iuf":
        raise InvalidInputError(
            f"a point array must be numeric with shape (N, 3) or (N, 6), got {array.dtype} {array.shape}"
        )
    rgb = None
    if array.shape[1] == 6:
        rgb = array[:, 3:].astype(np.float64)
        if array.dtype.kind == "f" and rgb.size and rgb.min() >= 0 and rgb.max() <= 1:
            rgb = rgb * 255.0
        if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
            raise InvalidInputError("colour columns must lie in 0-255 (or all in [0, 1])")
    return PointCloud(array[:, :3], rgb=rgb)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (the Open3D ``PinholeCameraIntrinsic`` content)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def kinect(cls) -> "CameraIntrinsics":
        """The Kinect / PrimeSense default: 640 x 480, fx = fy = 525, centre (319.5, 239.5)."""
        return cls(640, 480, 525.0, 525.0, 319.5, 239.5)

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class RGBDFrame:
    """One posed RGB-D image.

    Parameters
    ----------
    depth : ndarray, shape (H, W), float32
        Depth along the optical axis in metres; 0 or NaN where invalid.
    intrinsics : CameraIntrinsics
    color : ndarray, shape (H, W, 3), uint8, optional
    pose : ndarray, shape (4, 4)
        Camera-to-world transform (the camera looks along +z, x right, y down).
    fields : dict of str -> ndarray, shape (H, W)
        Per-pixel annotations (a synthetic capture's ``label`` and ``instance``).
    """

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    color: np.ndarray | None = None
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.depth = np.asarray(self.depth, dtype=np.float32)
        if self.depth.ndim != 2:
            raise InvalidInputError(f"depth must be 2D, got shape {self.depth.shape}")
        if self.color is not None and self.color.shape[:2] != self.depth.shape:
            raise InvalidInputError(f"colour {self.color.shape[:2]} and depth {self.depth.shape} sizes differ")
        self.pose = np.asarray(self.pose, dtype=np.float64)
        if self.pose.shape != (4, 4):
            raise InvalidInputError(f"pose must be 4 x 4, got {self.pose.shape}")
        for name, values in self.fields.items():
            if np.shape(values) != self.depth.shape:
                raise InvalidInputError(f"field {name!r} has shape {np.shape(values)}, the depth {self.depth.shape}")


# Background grey, then one hue per HMP3D class in class order (bowl red, cap green, cereal box
# blue, coffee mug yellow, soda can cyan, chair pink, coffee table purple, sofa lime, table
# orange): their HSV hues lie at least 25 degrees apart, so no two classes read as shades of
# one colour (a navy table beside a blue cereal box did). Then distinct extra colours.
_PALETTE = np.array(
    [
        [160, 160, 160],
        [230, 25, 25],
        [30, 180, 60],
        [30, 60, 230],
        [240, 220, 20],
        [20, 220, 230],
        [245, 130, 200],
        [145, 30, 180],
        [130, 210, 20],
        [245, 130, 20],
        [140, 90, 40],
        [0, 0, 128],
        [0, 128, 128],
        [128, 0, 0],
        [128, 128, 0],
        [255, 215, 180],
        [170, 255, 195],
        [220, 190, 255],
        [60, 60, 60],
        [255, 250, 200],
    ],
    dtype=np.uint8,
)


@dataclass(frozen=True, eq=False)
class LabelSet:
    """Class names <-> integer ids <-> display colours; id ``background`` is the background class.

    Parameters
    ----------
    names : tuple of str
        Class names; a class's id is its position.
    colors : ndarray, shape (K, 3), uint8
        Display colour per class.
    background : int, default 0
        Id of the background ("everything else") class.
    """

    names: tuple[str, ...]
    colors: np.ndarray
    background: int = 0

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            raise InvalidInputError(f"class names repeat: {self.names}")
        if np.asarray(self.colors).shape != (len(self.names), 3):
            raise InvalidInputError("one RGB colour per class is needed")
        if not 0 <= self.background < len(self.names):
            raise InvalidInputError(f"background id {self.background} is not a class id")

    @classmethod
    def from_names(cls, names: Iterable[str], background: str | None = "background") -> "LabelSet":
        """A label set with default colours; ``background`` is prepended as id 0 unless present or None."""
        names = list(names)
        if background is not None and background not in names:
            names = [background] + names
        colors = np.array([_PALETTE[i % len(_PALETTE)] for i in range(len(names))], dtype=np.uint8)
        return cls(tuple(names), colors, names.index(background) if background is not None else 0)

    def __len__(self) -> int:
        return len(self.names)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LabelSet):
            return NotImplemented
        return (
            self.names == other.names
            and self.background == other.background
            and np.array_equal(self.colors, other.colors)
        )

    __hash__ = None  # mutable numpy colours: not hashable

    def id_of(self, name: str) -> int:
        """The id of class ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InvalidInputError(f"unknown class {name!r}; classes are {', '.join(self.names)}") from None

    def colors_of(self, ids: np.ndarray) -> np.ndarray:
        """Display colours, shape (N, 3) uint8, of label ids (unknown ids get grey)."""
        ids = np.asarray(ids)
        out = np.full(ids.shape + (3,), 128, dtype=np.uint8)
        valid = (ids >= 0) & (ids < len(self.names))
        out[valid] = np.asarray(self.colors)[ids[valid]]
        return out

    def to_dict(self) -> dict:
        """A JSON-ready description."""
        return {"names": list(self.names), "colors": np.asarray(self.colors).tolist(), "background": self.background}

    @classmethod
    def from_dict(cls, data: Mapping, where: str = "label_set") -> "LabelSet":
        """Inverse of :meth:`to_dict`; ``data`` is checked against :data:`LABEL_SET_SCHEMA` first.

        Raises
        ------
        InvalidInputError
            Naming the field (prefixed with ``where``) that is missing or malformed.
        """
        LABEL_SET_SCHEMA.check(data, where)
        return cls(tuple(data["names"]), np.asarray(data["colors"], dtype=np.uint8), data["background"])


# The JSON form of a LabelSet (its ids are label values: at most 65536 classes).
LABEL_SET_SCHEMA = Obj(
    {
        "names": List(Str(min_len=1, max_len=200), 1, 1 << 16),
        "colors": List(List(Int(0, 255), 3, 3), 1, 1 << 16),
        "background": Int(0, (1 << 16) - 1),
    }
)


@dataclass
class VoxelGrid:
    """A sparse regular grid of voxels with per-voxel attributes.

    Parameters
    ----------
    origin : ndarray, shape (3,)
        World position (metres) of the minimum corner of voxel ``(0, 0, 0)``.
    voxel_size : float
        Edge length of a voxel in metres.
    shape : tuple of 3 int
        Extent of the grid in voxels along x, y, z.
    coords : ndarray, shape (V, 3), int32
        Integer indices of the occupied voxels, sorted lexicographically.
    attributes : dict of str -> ndarray, shape (V, k), float32
        Per-occupied-voxel attributes, e.g. ``occupancy`` (k=1), ``rgb`` (k=3, in [0, 1]),
        ``gray`` (k=1, in [0, 1]), ``normal`` (k=3, unit), ``count`` (k=1).
    point_voxel : ndarray, shape (N,), int64, optional
        For each point of the source cloud, the row of ``coords`` it fell in (-1 if outside).
    """

    origin: np.ndarray
    voxel_size: float
    shape: tuple[int, int, int]
    coords: np.ndarray
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    point_voxel: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.shape = tuple(int(s) for s in self.shape)
        self.coords = np.asarray(self.coords, dtype=np.int32).reshape(-1, 3)
        for name, values in list(self.attributes.items()):
            values = np.asarray(values, dtype=np.float32)
            if values.ndim == 1:
                values = values[:, None]
            if len(values) != len(self.coords):
                raise InvalidInputError(f"attribute {name!r} has {len(values)} rows for {len(self.coords)} voxels")
            self.attributes[name] = values

    def __len__(self) -> int:
        return len(self.coords)

    def dense(self, name: str) -> np.ndarray:
        """Attribute ``name`` as a dense array, shape (X, Y, Z, k), float32, zero where empty."""
        values = self.attributes[name]
        out = np.zeros(self.shape + (values.shape[1],), dtype=np.float32)
        out[self.coords[:, 0], self.coords[:, 1], self.coords[:, 2]] = values
        return out

    def dense_stack(self, names: Iterable[str]) -> np.ndarray:
        """Several attributes concatenated along the last axis, shape (X, Y, Z, sum k)."""
        return np.concatenate([self.dense(n) for n in names], axis=-1)

    def occupancy(self) -> np.ndarray:
        """Dense boolean occupancy, shape (X, Y, Z)."""
        out = np.zeros(self.shape, dtype=bool)
        out[self.coords[:, 0], self.coords[:, 1], self.coords[:, 2]] = True
        return out

    def centers(self) -> np.ndarray:
        """World coordinates, shape (V, 3), of the occupied voxels' centres."""
        return self.origin + (self.coords + 0.5) * self.voxel_size
