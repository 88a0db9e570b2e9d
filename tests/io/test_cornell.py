import numpy as np
import pytest
from conftest import data_path

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.cornell import load_cornell, read_label_map

RAW_NAMES = ["wall", "floor", "tableTop", "shelfRack", "chairBackRest", "cpuFront", "monitor", "clutter"]
# raw id -> class: wall 1, window(none here) ...; tableTop 2, floor 3, monitor 4; the rest unmapped
OFFICE_MAP = "1 1\n3 2\n2 3\n7 4\n"


def write_label_maps(folder):
    (folder / "semantic_label_3d").mkdir(parents=True)
    (folder / "svm-python-v204").mkdir()
    (folder / "semantic_label_3d" / "labels.txt").write_text("\n".join(RAW_NAMES) + "\n")
    (folder / "svm-python-v204" / "office_labelmap.txt").write_text(OFFICE_MAP)
    return folder


def write_cornell_pcd(path, segments):
    """A binary PCD in the Cornell stitched-cloud layout; segments = [(segment id, raw label, n points)]."""
    dtype = np.dtype(
        [
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("rgb", "<f4"),
            ("cameraIndex", "<u4"),
            ("distance", "<f4"),
            ("segment", "<u4"),
            ("label", "<u4"),
        ]
    )
    rng = np.random.default_rng(0)
    rows = []
    for seg, label, n in segments:
        block = np.zeros(n, dtype)
        block["x"], block["y"], block["z"] = (rng.uniform(0, 1, (3, n)) + seg).astype("<f4")
        packed = (np.uint32(200) << 16) | (np.uint32(seg * 20) << 8) | np.uint32(label * 10)
        block["rgb"] = np.full(n, packed, "<u4").view("<f4")
        block["cameraIndex"], block["distance"] = 1, 2.5
        block["segment"], block["label"] = seg, label
        rows.append(block)
    data = np.concatenate(rows)
    header = (
        "# .PCD v.7 - Point Cloud Data file format\nVERSION .7\n"
        "FIELDS x y z rgb cameraIndex distance segment label\nSIZE 4 4 4 4 4 4 4 4\n"
        "TYPE F F F F U F U U\nCOUNT 1 1 1 1 1 1 1 1\n"
        f"WIDTH {len(data)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(data)}\nDATA binary\n"
    )
    path.write_bytes(header.encode("ascii") + data.tobytes())
    return path


def test_label_map_names_and_everything_else(tmp_path):
    mapping, names = read_label_map(write_label_maps(tmp_path / "maps"), "office")
    assert mapping == {1: 1, 3: 2, 2: 3, 7: 4}
    assert names == ["everything else", "wall", "tableTop", "floor", "monitor"]
    with pytest.raises(InvalidInputError):
        read_label_map(tmp_path / "maps", "garage")
    with pytest.raises(InvalidInputError):
        read_label_map(tmp_path / "maps", "home")  # no home map in this folder


def test_cornell_layout_pcd_loads_with_the_right_classes(tmp_path):
    maps = write_label_maps(tmp_path / "maps")
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    # segment 1 wall, 2 tableTop, 3 clutter (unmapped -> everything else), 4 unlabelled (skipped), 5 monitor
    write_cornell_pcd(scenes / "scene1.pcd", [(1, 1, 50), (2, 3, 40), (3, 8, 30), (4, 0, 60), (5, 7, 20)])
    write_cornell_pcd(scenes / "scene2.pcd", [(7, 2, 25)])
    data = load_cornell(scenes, maps, "office")
    assert data.class_names[0] == "everything else" and data.background == 0 and data.paper == "office"
    got = {(s.scene, s.segment_id): data.class_names[s.label] for s in data.segments}
    assert got == {
        ("scene1", 1): "wall",
        ("scene1", 2): "tableTop",
        ("scene1", 3): "everything else",
        ("scene1", 5): "monitor",
        ("scene2", 7): "floor",
    }
    wall = data.segments[0]
    assert len(wall) == 50 and wall.points.shape == (50, 3)
    np.testing.assert_array_equal(wall.rgb[0], [200, 20, 10])
    assert set(data.bounds) == {"scene1", "scene2"}
    np.testing.assert_allclose(data.bounds["scene1"][0], [1, 1, 1], atol=0.05)  # includes unlabelled points


def test_cloud_without_a_segment_field_is_refused(tmp_path):
    maps = write_label_maps(tmp_path / "maps")
    path = tmp_path / "bad.pcd"
    path.write_bytes(
        b"VERSION .7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 1\n"
        b"HEIGHT 1\nPOINTS 1\nDATA ascii\n0 0 0 1\n"
    )
    with pytest.raises(FormatError, match="segment"):
        load_cornell(path, maps)


def test_real_label_maps_give_the_papers_17_classes():
    root = data_path("cornell-scene-labelling-labelmaps")
    office = read_label_map(root, "office")[1]
    home = read_label_map(root, "home")[1]
    assert len(office) == len(home) == 18
    assert office[1:5] == ["wall", "tableTop", "floor", "monitor"] and office[-1] == "book"
    assert home[1:5] == ["wall", "floor", "tableTop", "bed"] and home[14] == "book" and home[-1] == "tableDrawer"
