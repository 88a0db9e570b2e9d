"""The ceilings every reader checks before it allocates, and the checks themselves.

A reader compares each count a header declares with what the bytes that follow could hold,
and with a ceiling far beyond any real file, before it allocates anything for it; so no input
takes more memory than a small multiple of its own size plus what its valid content needs.
Exceptions that a library raises on a broken file become :class:`~scenelabel.errors.FormatError`
naming the file.
"""

from __future__ import annotations

import re
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from scenelabel.errors import FormatError, ScenelabelError

# Points, vertices, faces or rows of one element in one file. Labels, voxel maps and face
# indices downstream are 32-bit, and 2^31 points of float32 xyz alone are 24 GiB.
MAX_ELEMENTS = 2**31 - 1
# Bytes per PCD point or PLY row: 1 MiB holds 262 144 floats, far beyond any PCL descriptor
# (a 3D shape context is 1980 floats).
MAX_ROW_BYTES = 1 << 20
# Pixels of one image: 16384 x 16384, a quarter of OpenCV's own limit (2^30); depth sensors give
# under 2^21.
MAX_IMAGE_PIXELS = 1 << 28
# Decoded bytes per byte of an image file: deflate (PNG, TIFF) expands at most 1032:1, LZW and
# JPEG about as much; 2048 leaves room for headers and chroma upsampling.
IMAGE_EXPANSION = 2048
# A camera JSON holds three keys and nine numbers.
MAX_JSON_BYTES = 1 << 20
MAX_JSON_DEPTH = 16
# Camera parameters in pixels: a focal length or principal point beyond 1e9 pixels is not a camera.
MAX_CAMERA_VALUE = 1e9


def existing_file(path, expected: str = "a file") -> Path:
    """``path`` as a Path, or a FormatError when it is a directory or does not exist.

    ``expected`` names the file in the message for a directory, e.g. ``"a PCD file"``.
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(path, f"is a directory, expected {expected}")
    if not path.is_file():
        raise FormatError(path, "no such file")
    return path


def check_count(path: Path, what: str, count: int, *, available: int, bytes_each: int) -> int:
    """Refuse a declared count that is negative, over :data:`MAX_ELEMENTS`, or more than the data can hold.

    Parameters
    ----------
    path : Path
        The file, for the message.
    what : str
        What is counted (``"vertices"``, ``"points"``), for the message.
    count : int
        The count the header declares.
    available : int
        Bytes of data left in the file for these items.
    bytes_each : int
        The fewest bytes one item can take in the file (at least 1).

    Returns
    -------
    int
        ``count``, checked.
    """
    if count < 0:
        raise FormatError(path, f"the header declares {count} {what}; a count cannot be negative")
    if count > MAX_ELEMENTS:
        raise FormatError(path, f"the header declares {count} {what}, over the limit of {MAX_ELEMENTS}")
    if count * max(bytes_each, 1) > available:
        raise FormatError(
            path,
            f"truncated or corrupt: {count} {what} need at least {count * max(bytes_each, 1)} bytes, "
            f"the file holds {available} after the header",
        )
    return count


def check_image_size(path: Path, width: int, height: int, bits_per_pixel: int, file_size: int) -> None:
    """Refuse image dimensions that are not positive, over :data:`MAX_IMAGE_PIXELS`, or more than the file
    can encode."""
    if width <= 0 or height <= 0:
        raise FormatError(path, f"the image header declares {width} x {height} pixels")
    if width * height > MAX_IMAGE_PIXELS:
        raise FormatError(
            path, f"the image header declares {width} x {height} pixels, over the limit of {MAX_IMAGE_PIXELS}"
        )
    raw = width * height * max(bits_per_pixel, 1) // 8
    if raw > IMAGE_EXPANSION * file_size + (1 << 16):
        raise FormatError(
            path,
            f"truncated or corrupt: {width} x {height} pixels ({raw} bytes) "
            f"cannot be encoded in a file of {file_size} bytes",
        )


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


def check_json_text(path: Path, text: str) -> None:
    """Refuse JSON text over :data:`MAX_JSON_BYTES` or nested deeper than :data:`MAX_JSON_DEPTH`, before parsing it."""
    if len(text) > MAX_JSON_BYTES:
        raise FormatError(path, f"{len(text)} characters; a camera JSON is under {MAX_JSON_BYTES}")
    depth = deepest = 0
    for char in _JSON_STRING.sub('""', text):
        if char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    if deepest > MAX_JSON_DEPTH:
        raise FormatError(path, f"JSON nested {deepest} levels deep; expected at most {MAX_JSON_DEPTH}")


@contextmanager
def library_errors(path: Path, what: str) -> Iterator[None]:
    """Turn any exception a third-party parser raises on a broken file into a FormatError.

    MemoryError is let through: the checks above are meant to refuse an input before it can
    exhaust memory, so one that does is a bug to report, not the user's mistake.
    """
    try:
        yield
    except (ScenelabelError, MemoryError):
        raise
    except Exception as exc:  # parsers raise arbitrary types on bad input
        problem = " ".join(str(exc).split()) or type(exc).__name__
        raise FormatError(path, f"{what}: {problem[:200]}") from None
