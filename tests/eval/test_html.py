"""The self-contained HTML view of a labelled scene: what the written page carries."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.eval.html import write_html_view
from scenelabel.types import LabelSet, PointCloud
from tests.eval.test_render import tabletop


def embedded(page: str) -> dict:
    """The scene data a written page carries."""
    match = re.search(r'<script type="application/json" id="scene-data">(.*?)</script>', page, re.S)
    return json.loads(match.group(1))


def test_html_view_is_self_contained_and_carries_points_legend_and_summary(tmp_path):
    cloud, labels, label_set = tabletop(6_000)
    summary = {
        "points_per_class": {"table": np.int64(1500), "ball": 1500},
        "seconds_per_stage": {"hmp3d": 12.3456, "mrf": np.float32(0.4321)},
        "energy": np.array([10.5, 8.25]),
    }
    out = write_html_view(cloud, labels, label_set, tmp_path / "view.html", summary=summary, title="My scene")
    page = out.read_text(encoding="utf-8")
    assert re.search(r"<script[^>]*\bsrc=", page) is None
    assert re.search(r"https?://", page) is None  # nothing to fetch: works offline
    assert "<title>My scene</title>" in page
    for cell in ('<th colspan="2">seconds_per_stage</th>', ">12.35<", ">0.4321<", ">1500<", ">10.5, 8.25<"):
        assert cell in page
    assert '"table": 1500' in page and '"energy": [\n' in page  # the raw JSON keeps numbers as numbers
    data = embedded(page)
    assert data["count"] == data["total"] == 6_000
    assert [c["name"] for c in data["classes"]] == ["background", "table", "ball"]
    assert [c["count"] for c in data["classes"]] == [3000, 1500, 1500]
    for entry in data["classes"]:
        assert f"<td>{entry['name']}</td>" in page  # the legend table, drawn without script too
    # The positions decode to the cloud's points (16-bit quantised) and the class indices to its labels.
    q = np.frombuffer(base64.b64decode(data["positions"]), dtype="<u2").reshape(-1, 3)
    lo, hi = np.array(data["lo"]), np.array(data["hi"])
    np.testing.assert_allclose(lo + q / 65535 * (hi - lo), cloud.xyz, atol=(hi - lo).max() / 65535)
    entry = np.frombuffer(base64.b64decode(data["classIndex"]), dtype=np.uint8)
    np.testing.assert_array_equal(entry, labels)  # here the entries are classes 0, 1, 2 in order
    rgb = np.frombuffer(base64.b64decode(data["rgb"]), dtype=np.uint8).reshape(-1, 3)
    np.testing.assert_array_equal(rgb, cloud.rgb)


def test_html_view_subsamples_reproducibly_and_counts_all_points(tmp_path):
    cloud, labels, label_set = tabletop(6_000)
    xyz = cloud.xyz.copy()
    xyz[:500] = np.nan  # 500 floor points are not drawable
    cloud = PointCloud(xyz)
    a = write_html_view(cloud, labels, label_set, tmp_path / "a.html", max_points=1_000).read_bytes()
    b = write_html_view(cloud, labels, label_set, tmp_path / "b.html", max_points=1_000).read_bytes()
    assert a == b
    data = embedded(a.decode("utf-8"))
    assert data["count"] == 1_000 and data["total"] == 5_500
    assert [c["count"] for c in data["classes"]] == [2500, 1500, 1500]
    assert sum(c["drawn"] for c in data["classes"]) == 1_000
    assert data["rgb"] is None  # the cloud has no colours
    assert "1000 of 5500 points are drawn" in a.decode("utf-8")


def test_html_view_gathers_unknown_ids_and_escapes_names(tmp_path):
    label_set = LabelSet.from_names(["</script><b>x"])
    xyz = np.random.default_rng(0).uniform(size=(50, 3))
    labels = np.r_[np.zeros(20, int), np.ones(20, int), np.full(10, -1)]
    page = write_html_view(PointCloud(xyz), labels, label_set, tmp_path / "v.html").read_text(encoding="utf-8")
    assert page.count("</script>") == 2  # the data block and the viewer; the name cannot close either
    assert "&lt;/script&gt;&lt;b&gt;x" in page
    data = embedded(page)
    assert [(c["name"], c["count"]) for c in data["classes"]] == [
        ("background", 20),
        ("</script><b>x", 20),
        ("unlabelled", 10),
    ]
    entry = np.frombuffer(base64.b64decode(data["classIndex"]), dtype=np.uint8)
    np.testing.assert_array_equal(entry, np.r_[np.zeros(20), np.ones(20), np.full(10, 2)])


def test_html_view_refuses_mismatched_labels(tmp_path):
    cloud, labels, label_set = tabletop(100)
    with pytest.raises(InvalidInputError, match="labels"):
        write_html_view(cloud, labels[:-1], label_set, tmp_path / "v.html")
    with pytest.raises(InvalidInputError, match="integer"):
        write_html_view(cloud, labels.astype(float), label_set, tmp_path / "v.html")
    assert not any(tmp_path.iterdir())


def test_html_view_inlines_the_package_viewer_files_and_keeps_slot_names_in_titles_as_text(tmp_path):
    from importlib import resources

    cloud, labels, label_set = tabletop(200)
    page = write_html_view(cloud, labels, label_set, tmp_path / "v.html", title="__DATA__ of __SCRIPT__").read_text(
        "utf-8"
    )
    viewer = resources.files("scenelabel.eval").joinpath("viewer")
    for name in ("viewer.js", "viewer.css"):
        assert viewer.joinpath(name).read_text("utf-8") in page
    assert "<title>__DATA__ of __SCRIPT__</title>" in page  # filled in one pass: a title is not a slot
    assert embedded(page)["count"] == 200
