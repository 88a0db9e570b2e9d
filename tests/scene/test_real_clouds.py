"""Every real cloud folder at hand, as ``scenelabel label`` takes it in: its files found without
a clash of output names or a README taken for a scene, each read, and given a labelling mode."""

from __future__ import annotations

from scenelabel.errors import FormatError
from scenelabel.io.clouds import read_cloud
from scenelabel.scene.batch import find_scenes
from scenelabel.scene.pipeline import resolve_mode
from tests.conftest import data_path

FOLDERS = [
    ("pcl-data-tutorials",),
    ("pcl-data-tutorials", "pairwise"),
    ("pcl-data-tutorials", "template_alignment"),
    ("pcl-test",),
    ("pcl-test", "grabber_sequences", "pcd"),
    ("open3d-testdata",),
    ("open3d-testdata", "Feature"),
    ("pcl-mosd", "test"),
    ("pcl-mosd", "learn"),
    ("bobkov-office-segmentation",),
]
# What the frames at hand show, by file name: a table view or a room.
TABLE_FRAMES = {"table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox", "test0", "learn0"}
ROOM_FRAMES = {"region_growing_rgb_tutorial", "capture0001", "five_people", "office1"}


def test_every_real_cloud_folder_is_found_read_and_given_a_mode():
    paths = find_scenes([data_path(*parts) for parts in FOLDERS])
    assert not [p for p in paths if p.name.lower().startswith("readme")]
    modes = {}
    for path in paths:
        try:
            cloud = read_cloud(path)
        except FormatError as exc:  # refused with what is wrong, never a crash
            assert str(path) in str(exc)
            continue
        modes[path.stem] = resolve_mode(cloud)[0]
    assert len(modes) >= 40
    assert {modes[name] for name in TABLE_FRAMES} == {"tabletop"}
    assert {modes[name] for name in ROOM_FRAMES} == {"floor"}
