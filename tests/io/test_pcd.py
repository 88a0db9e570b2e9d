"""PCD reader and writer: every real file, round trips of all DATA kinds and types, quirks, errors."""

from __future__ import annotations

import warnings

import lzf
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.pcd import DATA_KINDS, PCDHeader, read_pcd, read_pcd_header, write_pcd
from scenelabel.types import PointCloud
from tests.conftest import data_path


def pcd_bytes(fields, sizes, types, counts, points, data, body, *, width=None, height=1, extra=()) -> bytes:
    """A hand-made PCD file."""
    width = points if width is None else width
    lines = [
        "VERSION .7",
        "FIELDS " + " ".join(fields),
        "SIZE " + " ".join(map(str, sizes)),
        "TYPE " + " ".join(types),
        "COUNT " + " ".join(map(str, counts)),
        f"WIDTH {width}",
        f"HEIGHT {height}",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {points}",
        *extra,
        f"DATA {data}",
    ]
    return ("\n".join(lines) + "\n").encode() + body


def xyz_binary(n: int) -> bytes:
    return np.arange(n * 3, dtype="<f4").tobytes()


def compressed(raw: bytes) -> bytes:
    packed = lzf.compress(raw)
    return np.array([len(packed), len(raw)], dtype="<u4").tobytes() + packed


def assert_same_cloud(a: PointCloud, b: PointCloud) -> None:
    assert a.xyz.dtype == b.xyz.dtype
    np.testing.assert_array_equal(a.xyz, b.xyz)
    for name in ("rgb", "normals"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
    # alpha travels packed in rgba, so it sits where the rgba field is
    assert [f for f in a.fields if f != "alpha"] == [f for f in b.fields if f != "alpha"]
    assert set(a.fields) == set(b.fields)
    for name in a.fields:
        assert a.fields[name].dtype == b.fields[name].dtype, name
        np.testing.assert_array_equal(a.fields[name], b.fields[name])
    assert (a.width, a.height) == (b.width, b.height)


# ----------------------------------------------------------------------------------- real data


def test_every_real_pcd_reads_with_its_header_count(data_root):
    files = sorted(data_root.rglob("*.pcd"))
    assert files
    kinds = set()
    for path in files:
        header = read_pcd_header(path)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # PCL's own files must read without complaint
            cloud = read_pcd(path)
        kinds.add(header.data)
        assert len(cloud) == header.points, path
        named = [
            f for f in header.fields if f not in ("_", "x", "y", "z", "rgb", "rgba") and not f.startswith("normal_")
        ]
        assert [f for f in cloud.fields if f != "alpha"] == named, path
        for name, dtype, count in zip(header.fields, header.dtypes, header.counts):
            if name in cloud.fields:
                assert cloud.fields[name].dtype == dtype
                assert cloud.fields[name].shape == ((len(cloud),) if count == 1 else (len(cloud), count))
        if "x" in header.fields:
            assert cloud.xyz.dtype == header.dtypes[header.fields.index("x")]
        assert (cloud.rgb is not None) == any(c in header.fields for c in ("rgb", "rgba"))
    assert kinds == set(DATA_KINDS)


def test_mosd_scene_layout_and_values():
    path = data_path("pcl-mosd", "test", "test0.pcd")
    header = read_pcd_header(path)
    assert header.fields == ("label", "x", "y", "z", "rgba")
    cloud = read_pcd(path)
    assert (cloud.width, cloud.height) == (640, 480) and cloud.is_organized
    assert cloud.xyz.dtype == np.float32 and cloud.fields["label"].dtype == np.uint32
    nan = ~cloud.finite_mask()
    assert 0 < nan.sum() < len(cloud)
    dense = read_pcd(path, keep_nan=False)
    assert len(dense) == len(cloud) - nan.sum() and not dense.is_organized and dense.width is None
    np.testing.assert_array_equal(dense.fields["label"], cloud.fields["label"][~nan])


def test_padding_field_file_reads(tmp_path):
    path = data_path("pcl-data-tutorials", "template_alignment", "object_template_0.pcd")
    cloud = read_pcd(path)
    assert "_" not in cloud.fields and len(cloud) == 1397
    out = tmp_path / "copy.pcd"
    write_pcd(out, cloud, data="binary")
    assert read_pcd_header(out).fields == ("x", "y", "z", "_")
    assert_same_cloud(cloud, read_pcd(out))


def test_rgba_only_cloud_round_trips(tmp_path):
    cloud = read_pcd(data_path("pcl-test", "stereo_left.pcd"))
    assert np.isnan(cloud.xyz).all() and cloud.rgb is not None
    out = tmp_path / "s.pcd"
    write_pcd(out, cloud)
    assert read_pcd_header(out).fields == ("rgba",)
    assert_same_cloud(cloud, read_pcd(out))


# ------------------------------------------------------------------------------- round trips

_TYPES = [("I", 1), ("I", 2), ("I", 4), ("I", 8), ("U", 1), ("U", 2), ("U", 4), ("U", 8), ("F", 4), ("F", 8)]


@st.composite
def clouds(draw):
    n = draw(st.integers(1, 12))
    organised = n % 3 == 0 and n >= 6 and draw(st.booleans())  # height 1 is not organised
    xyz_type = draw(st.sampled_from([np.float32, np.float64]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    xyz = rng.normal(size=(n, 3)).astype(xyz_type) * 10 ** draw(st.integers(-3, 3))
    if organised:
        xyz[rng.random(n) < 0.3] = np.nan
    fields = {}
    for i, (kind, size) in enumerate(draw(st.lists(st.sampled_from(_TYPES), max_size=4))):
        dtype = np.dtype(f"{kind.lower() if kind != 'F' else 'f'}{size}")
        count = draw(st.integers(1, 3))
        if dtype.kind == "f":
            values = rng.normal(size=(n, count)).astype(dtype) * 1e3
        else:
            info = np.iinfo(dtype)
            values = rng.integers(info.min, info.max, size=(n, count), dtype=dtype, endpoint=True)
        fields[f"field{i}"] = values[:, 0] if count == 1 else values
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8) if draw(st.booleans()) else None
    if rgb is not None and draw(st.booleans()):
        fields["alpha"] = rng.integers(0, 256, size=n, dtype=np.uint8)
    normals = rng.normal(size=(n, 3)).astype(np.float32) if draw(st.booleans()) else None
    return PointCloud(
        xyz=xyz,
        rgb=rgb,
        normals=normals,
        fields=fields,
        width=3 if organised else None,
        height=n // 3 if organised else None,
        viewpoint=np.array([1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0]),
    )


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cloud=clouds(), data=st.sampled_from(DATA_KINDS))
def test_round_trip_all_data_kinds_and_types(tmp_path, cloud, data):
    path = tmp_path / f"c_{data}.pcd"
    write_pcd(path, cloud, data=data)
    back = read_pcd(path)
    assert_same_cloud(cloud, back)
    np.testing.assert_array_equal(back.viewpoint, cloud.viewpoint)
    # a second cycle reproduces the file byte for byte
    again = tmp_path / f"again_{data}.pcd"
    write_pcd(again, back, data=data)
    assert again.read_bytes() == path.read_bytes()


def test_read_write_keeps_file_field_order_and_packing(tmp_path):
    n = 4
    body = np.zeros(
        n,
        dtype=[
            ("label", "<u2"),
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("rgb", "<f4"),
            ("pad", "u1", (3,)),
            ("h", "<i8", (2,)),
        ],
    )
    body["x"] = np.arange(n)
    body["rgb"] = np.array([0x00FF8010] * n, dtype="<u4").view("<f4")
    body["h"] = [[-(2**62), 2**62]] * n
    path = tmp_path / "in.pcd"
    path.write_bytes(
        pcd_bytes(
            ["label", "x", "y", "z", "rgb", "_", "h"],
            [2, 4, 4, 4, 4, 1, 8],
            list("UFFFFUI"),
            [1, 1, 1, 1, 1, 3, 2],
            n,
            "binary",
            body.tobytes(),
        )
    )
    cloud = read_pcd(path)
    np.testing.assert_array_equal(cloud.rgb, [[0xFF, 0x80, 0x10]] * n)
    assert cloud.fields["h"].shape == (n, 2) and cloud.fields["h"][0, 0] == -(2**62)
    for data in DATA_KINDS:
        out = tmp_path / f"out_{data}.pcd"
        write_pcd(out, cloud, data=data)
        header = read_pcd_header(out)
        assert header.fields == ("label", "x", "y", "z", "rgb", "_", "h")
        assert header.types == tuple("UFFFFUI") and header.sizes == (2, 4, 4, 4, 4, 1, 8)
        assert header.counts == (1, 1, 1, 1, 1, 3, 2)
        assert_same_cloud(cloud, read_pcd(out))
    assert (tmp_path / "out_binary.pcd").read_bytes().endswith(body.tobytes())  # padding written as zeros
    # The header rides in the metadata, which selections and added fields keep.
    part = cloud.select(np.array([True, False, True, True])).with_fields(extra=np.ones(3, np.float32))
    assert part.metadata["pcd_header"] is cloud.metadata["pcd_header"]
    write_pcd(tmp_path / "part.pcd", part, data="binary")
    assert read_pcd_header(tmp_path / "part.pcd").fields == ("label", "x", "y", "z", "rgb", "_", "h", "extra")


def test_ascii_packed_colour_as_integer_and_as_float(tmp_path):
    bits = 0x00FF8010
    as_float = np.array([bits], dtype="<u4").view("<f4")[0]
    text = f"0 0 0 {bits}\n1 1 1 {float(as_float)!r}\n".encode()
    path = tmp_path / "c.pcd"
    path.write_bytes(pcd_bytes(["x", "y", "z", "rgb"], [4] * 4, "FFFF", [1] * 4, 2, "ascii", text))
    np.testing.assert_array_equal(read_pcd(path).rgb, [[0xFF, 0x80, 0x10]] * 2)


def test_organised_cloud_keeps_size_and_nan(tmp_path):
    xyz = np.arange(18, dtype=np.float32).reshape(6, 3)
    xyz[2] = np.nan
    cloud = PointCloud(xyz, width=3, height=2)
    path = tmp_path / "o.pcd"
    write_pcd(path, cloud, data="ascii")
    header = read_pcd_header(path)
    assert (header.width, header.height, header.points) == (3, 2, 6)
    back = read_pcd(path)
    assert back.is_organized and np.isnan(back.xyz[2]).all()
    assert len(read_pcd(path, keep_nan=False)) == 5


# ------------------------------------------------------------------------------ tolerated quirks


def test_points_and_width_disagree_uses_count_the_data_holds(tmp_path):
    # A stitched cloud whose WIDTH x HEIGHT is stale while POINTS matches the data.
    path = tmp_path / "stitched.pcd"
    path.write_bytes(pcd_bytes("xyz", [4] * 3, "FFF", [1] * 3, 5, "binary", xyz_binary(5), width=640, height=480))
    with pytest.warns(UserWarning, match="stitched.pcd.*disagree"):
        cloud = read_pcd(path)
    assert len(cloud) == 5 and not cloud.is_organized


def test_more_points_than_header_promises_are_read_with_warning(tmp_path):
    fields = ["x", "y", "z", "rgb", "cameraIndex", "distance", "segment", "label"]
    record = np.zeros(
        7,
        dtype=[
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("rgb", "<f4"),
            ("cameraIndex", "<u4"),
            ("distance", "<f4"),
            ("segment", "<u4"),
            ("label", "<u4"),
        ],
    )
    record["segment"] = np.arange(7)
    record["label"] = 3
    path = tmp_path / "scene.pcd"
    path.write_bytes(pcd_bytes(fields, [4] * 8, "FFFFUFUU", [1] * 8, 6, "binary", record.tobytes()))
    with pytest.warns(UserWarning, match="scene.pcd.*holds 7"):
        cloud = read_pcd(path)
    assert len(cloud) == 7
    assert list(cloud.fields) == ["cameraIndex", "distance", "segment", "label"]
    np.testing.assert_array_equal(cloud.fields["segment"], np.arange(7))


def test_trailing_garbage_warns_and_zero_padding_is_silent(tmp_path):
    path = tmp_path / "t.pcd"
    path.write_bytes(pcd_bytes("xyz", [4] * 3, "FFF", [1] * 3, 2, "binary", xyz_binary(2) + b"junk"))
    with pytest.warns(UserWarning, match="t.pcd.*ignoring 4 bytes"):
        assert len(read_pcd(path)) == 2
    path.write_bytes(
        pcd_bytes(
            "xyz", [4] * 3, "FFF", [1] * 3, 2, "binary_compressed", compressed(xyz_binary(2)) + b"\0" * 100 + b"\n"
        )
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(read_pcd(path)) == 2


def test_minimal_old_header_with_crlf(tmp_path):
    path = tmp_path / "old.pcd"
    path.write_bytes(
        b"# .PCD v.5\r\nCOLUMNS x y z\r\nSIZE 4 4 4\r\nTYPE F F F\r\nWIDTH 2\r\nPOINTS 2\r\n"
        b"DATA ascii\r\n1 2 3\r\n4 5 6\r\n"
    )
    cloud = read_pcd(path)
    np.testing.assert_array_equal(cloud.xyz, [[1, 2, 3], [4, 5, 6]])
    assert read_pcd_header(path) == PCDHeader(
        "0.7", tuple("xyz"), (4, 4, 4), tuple("FFF"), (1, 1, 1), 2, 1, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 2, "ascii"
    )


# ------------------------------------------------------------------------------------- errors

_XYZ = ("xyz", [4] * 3, "FFF", [1] * 3)


@pytest.mark.parametrize(
    "content, match",
    [
        (pcd_bytes(*_XYZ, 10, "binary", xyz_binary(10)[:-7]), "truncated"),
        (pcd_bytes(*_XYZ, 10, "binary", xyz_binary(9)), "truncated"),
        (pcd_bytes(*_XYZ, 10, "binary_compressed", compressed(xyz_binary(10))[:-20]), "truncated"),
        (pcd_bytes(*_XYZ, 10, "binary_compressed", compressed(xyz_binary(10))[:5]), "truncated"),
        (pcd_bytes(*_XYZ, 2, "binary_compressed", np.array([8, 24], "<u4").tobytes() + b"\xff" * 8), "LZF"),
        (pcd_bytes(*_XYZ, 2, "binary_compressed", np.array([4, 20], "<u4").tobytes() + b"abcd"), "whole number"),
        (pcd_bytes("xyz", [4, 4, 3], "FFF", [1] * 3, 1, "binary", b""), "unsupported TYPE F with SIZE 3"),
        (pcd_bytes("xyz", [4] * 3, "FFQ", [1] * 3, 1, "binary", b""), "unsupported TYPE Q"),
        (pcd_bytes("xyz", [4] * 2, "FFF", [1] * 3, 1, "binary", b""), "SIZE has 2 entries for 3 FIELDS"),
        (pcd_bytes(*_XYZ, 1, "zipped", b""), "unknown DATA kind"),
        (pcd_bytes(*_XYZ, 0, "binary", b""), "empty cloud"),
        (pcd_bytes(*_XYZ, 2, "ascii", b"1 2 3\n4 5\n"), "do not all hold 3"),
        (pcd_bytes(*_XYZ, 2, "ascii", b"1 2 3\n4 5 x\n"), "not a number"),
        (pcd_bytes(*_XYZ, 2, "ascii", b"1 2 3\n"), "truncated"),
        (pcd_bytes(*_XYZ, 2, "ascii", b"1 2 3\n4 5 inf\n"), "infinite"),
        (pcd_bytes(["x", "y", "l"], [4, 4, 1], "FFU", [1] * 3, 1, "ascii", b"1 2 300\n"), "not a uint8"),
        (pcd_bytes(["x", "y", "l"], [4, 4, 1], "FFU", [1] * 3, 1, "ascii", b"1 2 3\n"), "not all of x y z"),
        (pcd_bytes(["x", "y", "x"], [4] * 3, "FFF", [1] * 3, 1, "ascii", b"1 2 3\n"), "repeat"),
        (pcd_bytes(*_XYZ, 1, "ascii", b"", extra=["HELLO 1"]), "unexpected header line"),
        (b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\n", "no DATA line"),
        (b"\x89PNG\r\n\x1a\n\0\0\0", "not a PCD file"),
        (pcd_bytes(*_XYZ, 1, "ascii", b"1 2 3\n", width=-1), "negative"),
    ],
)
def test_malformed_files_raise_format_error(tmp_path, content, match):
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    with pytest.raises(FormatError, match=match) as info:
        read_pcd(path)
    assert "bad.pcd" in str(info.value) and "\n" not in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_pcd(tmp_path / "absent.pcd")
    with pytest.raises(FormatError, match="is a directory"):
        read_pcd(tmp_path)
    with pytest.raises(FormatError, match="is a directory"):
        read_pcd_header(tmp_path)


def test_bad_writes_leave_nothing(tmp_path):
    cloud = PointCloud(np.zeros((2, 3)), fields={"bad": np.zeros((2, 2, 2))})
    for kwargs, obj in [
        ({}, cloud),
        ({"data": "zip"}, PointCloud(np.zeros((2, 3)))),
        ({}, PointCloud(np.zeros((0, 3)))),
    ]:
        with pytest.raises(InvalidInputError):
            write_pcd(tmp_path / "out.pcd", obj, **kwargs)
    assert list(tmp_path.iterdir()) == []
