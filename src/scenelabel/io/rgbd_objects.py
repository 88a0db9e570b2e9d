"""The RGB-D Object Dataset of Lai et al. (ICRA 2011) in its own folder layout.

The dataset holds one folder per category and in it one folder per instance
(``apple/apple_1/``). Each view of an instance is a set of files named
``<instance>_<video>_<frame>_<part>``: ``crop.png`` (8-bit colour crop around the object),
``depthcrop.png`` (16-bit depth crop, millimetres, 0 where the sensor gave none),
``maskcrop.png`` (the object's pixels), optionally ``loc.txt`` (``x,y`` of the crop's top-left
corner in the 640 x 480 frame) and a ``.pcd`` cloud. :func:`index_views` lists and checks the
files of a root folder without decoding any image; :func:`read_view` reads one view.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._images import image_dimensions
from scenelabel.io._limits import existing_file
from scenelabel.io.rgbd import read_color, read_depth
from scenelabel.types import CameraIntrinsics

__all__ = ["ObjectView", "ViewFiles", "index_views", "read_view", "iter_views", "crop_intrinsics", "KINECT_FOCAL"]

# The dataset's Kinect: focal length and principal point in pixels of the 640 x 480 frame (the
# values of the dataset's own point-cloud code).
KINECT_FOCAL = 570.3
KINECT_CENTER = (320.0, 240.0)
_SUFFIXES = {"color": "_crop.png", "depth": "_depthcrop.png", "mask": "_maskcrop.png", "loc": "_loc.txt", "pcd": ".pcd"}


@dataclass(frozen=True)
class ViewFiles:
    """The files of one view: its category, instance, video and frame numbers and paths.

    ``loc`` and ``pcd`` are None where the view has none.
    """

    category: str
    instance: str
    video: int
    frame: int
    color: Path
    depth: Path
    mask: Path
    loc: Path | None = None
    pcd: Path | None = None


@dataclass
class ObjectView:
    """An RGB-D crop around one object.

    Attributes
    ----------
    category, instance : str
    video, frame : int
    color : ndarray, shape (H, W, 3), uint8
    depth : ndarray, shape (H, W), float32
        Metres; 0 where there is no depth.
    mask : ndarray, shape (H, W), bool
        The object's pixels.
    intrinsics : CameraIntrinsics
        Of the crop (the frame's, with the principal point moved by the crop's corner).
    """

    category: str
    instance: str
    video: int
    frame: int
    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    intrinsics: CameraIntrinsics


def crop_intrinsics(width: int, height: int, top_left: tuple[float, float] | None) -> CameraIntrinsics:
    """The dataset camera's intrinsics for a crop whose top-left frame pixel is ``top_left`` (x, y).

    Without a corner the crop is taken to be centred on the principal point.
    """
    if top_left is None:
        top_left = (KINECT_CENTER[0] - width / 2, KINECT_CENTER[1] - height / 2)
    cx, cy = KINECT_CENTER[0] - top_left[0], KINECT_CENTER[1] - top_left[1]
    return CameraIntrinsics(int(width), int(height), KINECT_FOCAL, KINECT_FOCAL, float(cx), float(cy))


def index_views(root: str | os.PathLike, *, frame_step: int = 1) -> list[ViewFiles]:
    """Every view under ``root``, sorted by category, instance, video and frame.

    Parameters
    ----------
    root : path-like
        The folder holding the category folders.
    frame_step : int, default 1
        Keep every ``frame_step``-th view of each video (5 is the dataset's usual subsampling).

    Raises
    ------
    InvalidInputError
        ``root`` is not a folder or holds no view, or ``frame_step`` is not positive.
    FormatError
        A colour crop has no depth or mask crop beside it, or its name does not follow
        ``<instance>_<video>_<frame>_crop.png``.
    """
    if int(frame_step) != frame_step or frame_step < 1:
        raise InvalidInputError(f"frame_step must be a positive integer, got {frame_step}")
    root = Path(root)
    if not root.is_dir():
        raise InvalidInputError(f"{root}: not a folder (expected the RGB-D Object Dataset's category folders)")
    views: list[ViewFiles] = []
    for category in sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")):
        for instance in sorted(d for d in category.iterdir() if d.is_dir() and not d.name.startswith(".")):
            views += _instance_views(category.name, instance)
    if not views:
        raise InvalidInputError(
            f"{root}: no views; expected <category>/<instance>/<instance>_<video>_<frame>_crop.png files"
        )
    kept, seen = [], {}
    for view in views:
        key = (view.instance, view.video)
        if seen.get(key, 0) % frame_step == 0:
            kept.append(view)
        seen[key] = seen.get(key, 0) + 1
    return kept


def _instance_views(category: str, folder: Path) -> list[ViewFiles]:
    pattern = re.compile(rf"^{re.escape(folder.name)}_(\d+)_(\d+){re.escape(_SUFFIXES['color'])}$")
    views = []
    for color in sorted(folder.glob(f"*{_SUFFIXES['color']}")):
        match = pattern.match(color.name)
        if match is None:
            raise FormatError(
                color, f"not named {folder.name}_<video>_<frame>_crop.png after its instance folder {folder.name!r}"
            )
        stem = color.name[: -len(_SUFFIXES["color"])]
        paths = {part: folder / f"{stem}{suffix}" for part, suffix in _SUFFIXES.items()}
        for part in ("depth", "mask"):
            if not paths[part].is_file():
                raise FormatError(color, f"colour crop without its {part} crop {paths[part].name}")
        views.append(
            ViewFiles(
                category,
                folder.name,
                int(match.group(1)),
                int(match.group(2)),
                color,
                paths["depth"],
                paths["mask"],
                paths["loc"] if paths["loc"].is_file() else None,
                paths["pcd"] if paths["pcd"].is_file() else None,
            )
        )
    return sorted(views, key=lambda v: (v.video, v.frame))


def read_view(files: ViewFiles) -> ObjectView:
    """Read the colour, depth and mask crops (and the corner) of one view.

    Raises
    ------
    FormatError
        An image cannot be decoded, the depth crop is not a 16-bit single-channel image, the
        crops differ in size, or ``loc.txt`` is not ``x,y``.
    """
    depth_path = existing_file(files.depth)
    _, _, bits = image_dimensions(depth_path, depth_path.read_bytes())
    if bits != 16:
        raise FormatError(
            depth_path, f"{bits} bits per pixel; a depth crop is a 16-bit single-channel image of millimetres"
        )
    depth = read_depth(depth_path, depth_scale=1000.0)
    color = read_color(files.color)
    mask = read_color(files.mask)[..., 0] > 0
    for path, image in ((files.color, color), (files.mask, mask)):
        if image.shape[:2] != depth.shape:
            raise FormatError(
                path, f"{image.shape[1]} x {image.shape[0]} pixels, its depth crop {depth.shape[1]} x {depth.shape[0]}"
            )
    top_left = None if files.loc is None else _read_loc(files.loc)
    intrinsics = crop_intrinsics(depth.shape[1], depth.shape[0], top_left)
    return ObjectView(files.category, files.instance, files.video, files.frame, color, depth, mask, intrinsics)


def _read_loc(path: Path) -> tuple[float, float]:
    text = existing_file(path).read_bytes()[:256].decode("ascii", errors="replace")
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise FormatError(path, f"expected the crop corner as 'x,y', got {text.strip()[:40]!r}") from None
    if not (np.isfinite([x, y]).all() and 0 <= x < 1 << 16 and 0 <= y < 1 << 16):
        raise FormatError(path, f"crop corner ({x}, {y}) is not a pixel of the frame")
    return x, y


def iter_views(root: str | os.PathLike, *, frame_step: int = 1) -> Iterator[ObjectView]:
    """Read every view of :func:`index_views` in turn (the index is checked before any image is read)."""
    for files in index_views(root, frame_step=frame_step):
        yield read_view(files)
