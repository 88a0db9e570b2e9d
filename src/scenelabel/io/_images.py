"""Image dimensions read from a file's header, so that a size can be checked before decoding.

OpenCV allocates the whole pixel buffer a header declares before it decodes a byte, so
:func:`image_dimensions` reads width, height and bits per pixel of the formats RGB-D data comes
in (PNG, JPEG, TIFF, BMP, PNM / PFM) and :func:`~scenelabel.io._limits.check_image_size`
compares them with the file's size first. Other formats are refused.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

from scenelabel.errors import FormatError

FORMATS = "PNG, JPEG, TIFF, BMP, PGM/PPM/PBM or PFM"
# JPEG start-of-frame markers: every SOFn except DHT (C4), JPG (C8) and DAC (CC).
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_PNM = re.compile(rb"P([1-6fF])(?:\s+|#[^\n]*\n)+(\d+)(?:\s+|#[^\n]*\n)+(\d+)(?:(?:\s+|#[^\n]*\n)+(\S+))?")
_PNM_BITS = {b"1": 1, b"4": 1, b"2": 8, b"5": 8, b"3": 24, b"6": 24, b"f": 32, b"F": 96}


def image_dimensions(path: Path, blob: bytes) -> tuple[int, int, int]:
    """Width, height and bits per pixel (as stored) that the header of an image file declares.

    Raises
    ------
    FormatError
        The format is not one of :data:`FORMATS`, or its header is cut short.
    """
    try:
        if blob.startswith(b"\x89PNG\r\n\x1a\n"):
            return _png(path, blob)
        if blob.startswith(b"\xff\xd8"):
            return _jpeg(path, blob)
        if blob[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff(path, blob)
        if blob.startswith(b"BM"):
            width, height, _, bits = struct.unpack_from("<iiHH", blob, 18)
            return width, abs(height), bits
    except struct.error:
        raise FormatError(path, "truncated image header") from None
    match = _PNM.match(blob[:4096])
    if match:
        kind, width, height, maxval = match.groups()
        deep = kind in b"2356" and maxval is not None and maxval.isdigit() and int(maxval) > 255
        return int(width), int(height), _PNM_BITS[kind] * (2 if deep else 1)
    raise FormatError(path, f"unsupported or corrupt image: expected {FORMATS}")


def _png(path: Path, blob: bytes) -> tuple[int, int, int]:
    if blob[12:16] != b"IHDR":
        raise FormatError(path, "corrupt PNG: it does not start with an IHDR chunk")
    width, height, depth, colour = struct.unpack_from(">IIBB", blob, 16)
    if colour not in _PNG_CHANNELS:
        raise FormatError(path, f"corrupt PNG: colour type {colour}")
    return width, height, depth * _PNG_CHANNELS[colour]


def _jpeg(path: Path, blob: bytes) -> tuple[int, int, int]:
    pos = 2
    while pos + 4 <= len(blob):
        if blob[pos] != 0xFF:
            break
        marker = blob[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_SOF:
            precision, height, width, components = struct.unpack_from(">BHHB", blob, pos + 4)
            return width, height, precision * components
        (length,) = struct.unpack_from(">H", blob, pos + 2)
        pos += 2 + length
    raise FormatError(path, "corrupt JPEG: no frame header before the image data")


def _tiff(path: Path, blob: bytes) -> tuple[int, int, int]:
    """The first image of a TIFF: ImageWidth (256), ImageLength (257), BitsPerSample (258), SamplesPerPixel (277)."""
    order = "<" if blob[:2] == b"II" else ">"
    (ifd,) = struct.unpack_from(order + "I", blob, 4)
    (n,) = struct.unpack_from(order + "H", blob, ifd)
    tags = {}
    for k in range(n):
        tag, kind, count, value = struct.unpack_from(order + "HHI4s", blob, ifd + 2 + 12 * k)
        # SHORT (3) values sit in the first two bytes of the field; one LONG (4) fills it; more
        # than fit in four bytes lie at the offset it holds, and the first of them is enough here.
        size = 2 if kind == 3 else 4
        if count * size > 4:
            offset = struct.unpack(order + "I", value)[0]
            value = blob[offset : offset + size]
        tags[tag] = struct.unpack_from(order + ("H" if kind == 3 else "I"), value)[0]
    if 256 not in tags or 257 not in tags:
        raise FormatError(path, "corrupt TIFF: no image width or length")
    return tags[256], tags[257], tags.get(258, 1) * tags.get(277, 1)
