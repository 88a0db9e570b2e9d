"""RGB-D frames: images, depth maps, Open3D camera intrinsics, Redwood ``.log`` trajectories,
back-projection to point clouds and fusion of posed frames.

Conventions are Open3D's: depth images hold integer units with ``depth_scale`` units per metre
(1000 for Kinect / PrimeSense / Redwood millimetres, 5000 for TUM); 0 marks an invalid pixel;
the camera looks along +z with x right and y down; poses map camera to world coordinates.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._images import image_dimensions
from scenelabel.io._limits import (
    MAX_CAMERA_VALUE,
    MAX_IMAGE_PIXELS,
    MAX_JSON_BYTES,
    check_image_size,
    check_json_text,
    existing_file,
    library_errors,
)
from scenelabel.io.atomic import write_bytes_atomic, write_text_atomic
from scenelabel.types import CameraIntrinsics, PointCloud, RGBDFrame

# ------------------------------------------------------------------------------- intrinsics


def read_intrinsics(path: str | os.PathLike) -> CameraIntrinsics:
    """Read pinhole intrinsics from an Open3D camera JSON file.

    The file holds ``width``, ``height`` and ``intrinsic_matrix``, the 3 x 3 matrix K as 9
    numbers in column-major order (``fx 0 0 0 fy 0 cx cy 1``).

    Raises
    ------
    FormatError
        The file is over 1 MiB or nested deeply, is not JSON (``NaN`` and ``Infinity`` are
        refused), lacks a key, or holds sizes that are not whole positive pixel counts (at most
        :data:`~scenelabel.io._limits.MAX_IMAGE_PIXELS` in all) or matrix entries that are not
        finite numbers within :data:`~scenelabel.io._limits.MAX_CAMERA_VALUE`.
    """
    path = existing_file(path)
    if path.stat().st_size > MAX_JSON_BYTES:
        raise FormatError(path, f"{path.stat().st_size} bytes; a camera JSON is under {MAX_JSON_BYTES}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError(path, "not a camera JSON: the file is not UTF-8 text") from None
    check_json_text(path, text)
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
        matrix = np.asarray(data["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        width, height = data["width"], data["height"]
    except (ValueError, KeyError, TypeError, OverflowError) as exc:  # OverflowError: an integer beyond float64
        raise FormatError(
            path, f"not an Open3D camera JSON (width, height, 9-number intrinsic_matrix): {exc}"
        ) from None
    width, height = _pixels(path, "width", width), _pixels(path, "height", height)
    if width * height > MAX_IMAGE_PIXELS:
        raise FormatError(path, f"{width} x {height} pixels, over the limit of {MAX_IMAGE_PIXELS}")
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    if not (np.isfinite(matrix).all() and np.abs(matrix).max() <= MAX_CAMERA_VALUE and fx > 0 and fy > 0):
        raise FormatError(
            path,
            f"invalid intrinsics: fx={fx}, fy={fy}; expected finite positive focal lengths under {MAX_CAMERA_VALUE:g}",
        )
    return CameraIntrinsics(width, height, float(fx), float(fy), float(cx), float(cy))


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a number")


def _pixels(path: Path, key: str, value) -> int:
    """A width or height from JSON: a positive whole number (``640`` or ``640.0``)."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= MAX_IMAGE_PIXELS:
        raise FormatError(path, f"{key} must be a positive whole number of pixels, got {json.dumps(value)[:40]}")
    return value


def write_intrinsics(path: str | os.PathLike, intrinsics: CameraIntrinsics) -> None:
    """Write intrinsics as an Open3D camera JSON file (column-major ``intrinsic_matrix``)."""
    data = {
        "width": intrinsics.width,
        "height": intrinsics.height,
        "intrinsic_matrix": intrinsics.matrix.T.reshape(-1).tolist(),
    }
    write_text_atomic(path, json.dumps(data, indent="\t") + "\n")


# ----------------------------------------------------------------------------- trajectories


def read_trajectory(path: str | os.PathLike) -> list[np.ndarray]:
    """Read a Redwood / Open3D ``.log`` trajectory.

    Each frame is a line of three integers (metadata, ignored) followed by the four rows of a
    4 x 4 camera-to-world matrix.

    Returns
    -------
    list of ndarray, shape (4, 4), float64
    """
    path = existing_file(path)
    try:
        lines = [line.split() for line in path.read_text(encoding="ascii").splitlines() if line.strip()]
    except UnicodeDecodeError:
        raise FormatError(path, "not a text trajectory file") from None
    if not lines:
        raise FormatError(path, "empty trajectory: no poses")
    if len(lines) % 5:
        raise FormatError(
            path, f"{len(lines)} lines; a .log trajectory has 5 per frame (3 integers, then 4 matrix rows)"
        )
    poses = []
    for i in range(0, len(lines), 5):
        meta, rows = lines[i], lines[i + 1 : i + 5]
        if len(meta) != 3 or any(len(r) != 4 for r in rows):
            raise FormatError(path, f"frame at line {i + 1}: expected 3 integers then 4 rows of 4 numbers")
        try:
            [int(v) for v in meta]
            pose = np.array(rows, dtype=np.float64)
        except ValueError:
            raise FormatError(path, f"frame at line {i + 1} holds a value that is not a number") from None
        if not np.isfinite(pose).all():
            raise FormatError(path, f"frame at line {i + 1} holds NaN or infinite values")
        poses.append(pose)
    return poses


def write_trajectory(path: str | os.PathLike, poses: Sequence[np.ndarray]) -> None:
    """Write poses as a ``.log`` trajectory (metadata ``i i i+1`` as Open3D writes it)."""
    blocks = []
    for i, pose in enumerate(poses):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise InvalidInputError(f"pose {i} has shape {pose.shape}, expected (4, 4)")
        rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in pose)
        blocks.append(f"{i} {i} {i + 1}\n{rows}\n")
    write_text_atomic(path, "".join(blocks))


# ----------------------------------------------------------------------------------- images


def _imread(path) -> np.ndarray:
    path = existing_file(path)
    blob = path.read_bytes()
    check_image_size(path, *image_dimensions(path, blob), len(blob))
    with library_errors(path, "cannot decode the image"):
        image = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError(path, "cannot decode the image (unsupported, corrupt or truncated)")
    return image


def read_color(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image (PNG, JPEG, TIFF, BMP, PPM / PGM) as RGB.

    The header's size is checked against the file before decoding (see
    :func:`~scenelabel.io._limits.check_image_size`).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        Grey images are repeated over the channels; 16-bit images are scaled to 8 bits; alpha
        is dropped.
    """
    image = _imread(path)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise FormatError(path, f"colour image has {image.dtype} pixels; expected 8 or 16 bits")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: str | os.PathLike, *, depth_scale: float = 1000.0) -> np.ndarray:
    """Read a depth image in metres.

    Parameters
    ----------
    path : path-like
        Single-channel 16-bit PNG / TIFF / PGM (integer units), or float TIFF (already metres).
    depth_scale : float, default 1000.0
        Integer units per metre (1000: millimetres, as Kinect / Redwood; 5000 for TUM).

    Returns
    -------
    ndarray, shape (H, W), float32
        Metres; 0 where the sensor gave no depth.
    """
    if not depth_scale > 0:
        raise InvalidInputError(f"depth_scale must be positive, got {depth_scale}")
    image = _imread(path)
    if image.ndim != 2:
        raise FormatError(path, f"depth image has {image.shape[2]} channels; expected one")
    if image.dtype == np.uint16:
        return (image.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
    if image.dtype.kind == "f":
        return image.astype(np.float32)
    raise FormatError(path, f"depth image has {image.dtype} pixels; expected 16-bit integers or floats")


def _imwrite(path, image: np.ndarray) -> None:
    suffix = Path(path).suffix.lower() or ".png"
    try:
        ok, encoded = cv2.imencode(suffix, image)
    except cv2.error:
        ok = False
    if not ok:
        raise InvalidInputError(f"cannot encode an image as {suffix!r}")
    write_bytes_atomic(path, encoded.tobytes())


def write_depth(path: str | os.PathLike, depth: np.ndarray, *, depth_scale: float = 1000.0) -> None:
    """Write depth in metres as a 16-bit PNG with ``depth_scale`` units per metre (0 = invalid)."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise InvalidInputError(f"depth must be 2D, got shape {depth.shape}")
    units = np.where(np.isfinite(depth) & (depth > 0), np.rint(depth * depth_scale), 0)
    if units.max(initial=0) > np.iinfo(np.uint16).max:
        raise InvalidInputError(
            f"depth {depth[np.isfinite(depth)].max():.3f} m exceeds 16 bits at depth_scale {depth_scale}"
        )
    _imwrite(path, units.astype(np.uint16))


def write_color(path: str | os.PathLike, color: np.ndarray) -> None:
    """Write an RGB uint8 image (PNG, JPG ... by suffix)."""
    color = np.asarray(color)
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise InvalidInputError(f"colour must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    _imwrite(path, cv2.cvtColor(color, cv2.COLOR_RGB2BGR))


# ------------------------------------------------------------------------- frames and clouds


def read_frame(
    color_path: str | os.PathLike | None,
    depth_path: str | os.PathLike,
    intrinsics: CameraIntrinsics,
    *,
    depth_scale: float = 1000.0,
    pose: np.ndarray | None = None,
) -> RGBDFrame:
    """Read a colour + depth pair as one frame (``color_path`` may be None for depth only).

    Raises
    ------
    FormatError
        An image cannot be read, or its size differs from the intrinsics'.
    """
    depth = read_depth(depth_path, depth_scale=depth_scale)
    expected = (intrinsics.height, intrinsics.width)
    if depth.shape != expected:
        raise FormatError(
            depth_path,
            f"depth is {depth.shape[1]} x {depth.shape[0]}, the intrinsics say {expected[1]} x {expected[0]}",
        )
    color = None
    if color_path is not None:
        color = read_color(color_path)
        if color.shape[:2] != expected:
            raise FormatError(
                color_path, f"colour is {color.shape[1]} x {color.shape[0]}, the depth is {expected[1]} x {expected[0]}"
            )
    return RGBDFrame(depth=depth, intrinsics=intrinsics, color=color, pose=np.eye(4) if pose is None else pose)


def frame_to_cloud(frame: RGBDFrame, *, max_depth: float | None = None, organized: bool = True) -> PointCloud:
    """Back-project a frame's depth into world coordinates.

    Parameters
    ----------
    frame : RGBDFrame
    max_depth : float, optional
        Depths beyond this many metres count as invalid.
    organized : bool, default True
        Keep the image layout (``width`` x ``height``, NaN at invalid pixels) or keep only the
        valid pixels.

    Returns
    -------
    PointCloud
        float32 ``xyz`` in the world frame through ``frame.pose``; ``rgb`` when the frame has colour.
    """
    intr = frame.intrinsics
    depth = frame.depth
    height, width = depth.shape
    if (height, width) != (intr.height, intr.width):
        raise InvalidInputError(f"depth is {width} x {height}, the intrinsics say {intr.width} x {intr.height}")
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        valid &= depth <= max_depth
    valid = valid.reshape(-1)
    # The ray through each pixel, scaled by its depth (float32: sensor depth has ~1 mm precision).
    ray_x = np.broadcast_to(
        (np.arange(width, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx), (height, width)
    )
    ray_y = np.broadcast_to(
        ((np.arange(height, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy))[:, None], (height, width)
    )
    rays = np.stack([ray_x.reshape(-1), ray_y.reshape(-1), np.ones(height * width, dtype=np.float32)], axis=1)
    z = depth.reshape(-1).astype(np.float32)
    rgb = None if frame.color is None else frame.color.reshape(-1, 3)
    if not organized:
        rays, z, rgb = rays[valid], z[valid], None if rgb is None else rgb[valid]
    rotation, translation = frame.pose[:3, :3].astype(np.float32), frame.pose[:3, 3].astype(np.float32)
    world = (rays * z[:, None]) @ rotation.T + translation
    if not organized:
        return PointCloud(xyz=world, rgb=rgb)
    world[~valid] = np.nan
    return PointCloud(xyz=world, rgb=rgb, width=width, height=height)


def fuse_frames(frames: Iterable[RGBDFrame], *, voxel_size: float | None = None) -> PointCloud:
    """Back-project posed frames into one world-frame cloud.

    Parameters
    ----------
    frames : iterable of RGBDFrame
    voxel_size : float, optional
        Average the points (and colours) falling in each cube of this edge (metres), which thins
        the duplicates where views overlap. Without it the valid points are concatenated and
        ``fields["frame"]`` (int32) says which frame each came from.
    """
    clouds = []
    for index, frame in enumerate(frames):
        cloud = frame_to_cloud(frame, organized=False)
        clouds.append(cloud.with_fields(frame=np.full(len(cloud), index, dtype=np.int32)))
    if not clouds:
        raise InvalidInputError("no frames to fuse")
    fused = PointCloud.concatenate(clouds)
    if len(fused) == 0:
        raise InvalidInputError("the frames hold no valid depth")
    if voxel_size is None:
        return fused
    if not voxel_size > 0:
        raise InvalidInputError(f"voxel_size must be positive, got {voxel_size}")
    return _voxel_average(fused, voxel_size)


def _voxel_average(cloud: PointCloud, voxel_size: float) -> PointCloud:
    """One point per occupied cube: the mean position and colour of the points in it."""
    cells = np.floor(cloud.xyz.astype(np.float64) / voxel_size).astype(np.int64)
    cells -= cells.min(axis=0)
    # one integer per cube: a 1D unique is far faster than a row-wise one
    keys = np.ravel_multi_index(cells.T, tuple(cells.max(axis=0) + 1))
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)

    def mean(values: np.ndarray) -> np.ndarray:
        sums = np.stack(
            [np.bincount(inverse, weights=values[:, k], minlength=len(counts)) for k in range(values.shape[1])], axis=1
        )
        return sums / counts[:, None]

    rgb = None if cloud.rgb is None else mean(cloud.rgb.astype(np.float64))
    return PointCloud(xyz=mean(cloud.xyz.astype(np.float64)).astype(np.float32), rgb=rgb)


# ------------------------------------------------------------------------------- sequences

# Folder names of the colour and depth images in the layouts read by read_sequence.
_COLOR_FOLDERS = ("color", "image", "rgb")
_DEPTH_FOLDERS = ("depth",)


def read_sequence(
    folder: str | os.PathLike, *, depth_scale: float = 1000.0, intrinsics: CameraIntrinsics | None = None
) -> list[RGBDFrame]:
    """Read a posed RGB-D sequence folder.

    The layout is Open3D's reconstruction system's and Redwood's, and what ``scenelabel synth
    scenes --frames`` writes: ``color/`` (or ``image/``, ``rgb/``) and ``depth/`` with one PNG
    per frame, paired in name order; ``intrinsics.json`` (Open3D ``PinholeCameraIntrinsic``;
    the Kinect default when absent and no ``intrinsics`` are given); ``trajectory.log`` (one
    camera-to-world pose per frame).

    Raises
    ------
    FormatError
        A piece is missing or unreadable, or the frame and pose counts differ.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(folder, "an RGB-D sequence is a folder (color/, depth/, trajectory.log)")
    colors = _images(folder, _COLOR_FOLDERS)
    depths = _images(folder, _DEPTH_FOLDERS)
    if not depths:
        raise FormatError(folder, "no depth/ folder of PNG images")
    if not colors:
        raise FormatError(folder, f"no colour images (one of {', '.join(f + '/' for f in _COLOR_FOLDERS)})")
    if len(colors) != len(depths):
        raise FormatError(folder, f"{len(colors)} colour and {len(depths)} depth images; they pair one to one")
    if intrinsics is None:
        path = folder / "intrinsics.json"
        intrinsics = read_intrinsics(path) if path.is_file() else CameraIntrinsics.kinect()
    trajectory = folder / "trajectory.log"
    if not trajectory.is_file():
        raise FormatError(folder, "no trajectory.log: the frames' poses are needed to place their pixels")
    poses = read_trajectory(trajectory)
    if len(poses) != len(depths):
        raise FormatError(trajectory, f"{len(poses)} poses for {len(depths)} frames")
    return [read_frame(c, d, intrinsics, depth_scale=depth_scale, pose=p) for c, d, p in zip(colors, depths, poses)]


def _images(folder: Path, names: Sequence[str]) -> list[Path]:
    for name in names:
        if (folder / name).is_dir():
            return sorted(p for p in (folder / name).iterdir() if p.suffix.lower() == ".png")
    return []
