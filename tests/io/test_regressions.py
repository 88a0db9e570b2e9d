"""Reproducers of past reader crashes (``tests/io/regressions``): each is refused with one clear line.

Each file once crashed a reader (a traceback, SIGFPE, SIGSEGV, or tens of GB of memory); its
name says which reader, the exception and the frame. Now the reader raises a FormatError naming
the file, and ``scenelabel info`` exits 2 with that one line on stderr.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from scenelabel.cli import main
from scenelabel.errors import FormatError
from scenelabel.io.clouds import read_cloud
from scenelabel.io.rgbd import read_color, read_depth, read_intrinsics

REGRESSIONS = Path(__file__).parent / "regressions"
FILES = sorted(p for p in REGRESSIONS.iterdir() if p.suffix in (".pcd", ".ply", ".off", ".obj"))
IMAGES = sorted(REGRESSIONS.glob("*.png"))
CAMERAS = sorted(REGRESSIONS.glob("*.json"))


def _info_error(path: Path, capsys) -> str:
    """The stderr of ``scenelabel info path``, checked to be exit code 2, one line and no warning."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["info", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and not caught
    assert err.count("\n") == 1 and err.startswith("scenelabel: error: ") and path.name in err
    return err


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_cloud_and_mesh_reproducers_give_one_line(path, capsys):
    _info_error(path, capsys)


@pytest.mark.parametrize("path", IMAGES, ids=lambda p: p.name)
@pytest.mark.parametrize("reader", [read_depth, read_color])
def test_image_reproducers_are_refused(path, reader):
    with pytest.raises(FormatError, match=path.name):
        reader(path)


@pytest.mark.parametrize("path", CAMERAS, ids=lambda p: p.name)
def test_camera_reproducers_are_refused(path):
    with pytest.raises(FormatError, match=path.name):
        read_intrinsics(path)


@pytest.mark.parametrize(
    "text, match",
    [
        ("[" * 100_000 + "]" * 100_000, "nested"),  # the 200 000-byte reproducer, made here
        ('{"width": 640, "height": 480, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, NaN]}', "NaN"),
        ('{"width": 640, "height": Infinity, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}', "Infinity"),
        ('{"width": 640, "height": 1e400, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}', "height"),
        ('{"width": 64e9, "height": 480, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}', "width"),
        ('{"width": true, "height": 480, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}', "width"),
        ('{"width": 640, "height": 480, "intrinsic_matrix": [1e300, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}', "fx"),
        (
            json.dumps(
                {
                    "width": 640,
                    "height": 480,
                    "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1],
                    "pad": "x" * (1 << 20),
                }
            ),
            "bytes",
        ),
    ],
)
def test_camera_json_limits(tmp_path, text, match):
    path = tmp_path / "camera.json"
    path.write_text(text)
    with pytest.raises(FormatError, match=match):
        read_intrinsics(path)


@pytest.mark.parametrize(
    "header, match",
    [
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
            b"property float x\nproperty float y\nproperty float z\n"
            b"element face 2147483647\nproperty list uchar int vertex_indices\nend_header\n" + bytes(36),
            "truncated",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n0 0\n",
            "truncated",
        ),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty floaty x\nend_header\n0\n", "header line"),
    ],
)
def test_ply_header_checks(tmp_path, header, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(header)
    with pytest.raises(FormatError, match=match):
        read_cloud(path)
