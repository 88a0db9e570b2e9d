"""The RGB-D Object Dataset layout: indexing, reading, and refusing malformed folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.rgbd_objects import KINECT_FOCAL, crop_intrinsics, index_views, iter_views, read_view

CATEGORIES = {"ball": (200, 40, 40), "food_box": (40, 60, 200)}


def write_fake_dataset(root: Path, *, videos: int = 2, frames: int = 2, size: int = 24, loc: bool = True) -> Path:
    """Two categories of two instances each: a red ball and a blue box before a grey wall."""
    rng = np.random.default_rng(0)
    rows, cols = np.mgrid[:size, :size]
    for category, rgb in CATEGORIES.items():
        for n in (1, 2):
            folder = root / category / f"{category}_{n}"
            folder.mkdir(parents=True)
            for video in range(1, videos + 1):
                for frame in range(1, frames + 1):
                    r = size / 3 + rng.uniform(-2, 2)
                    if category == "ball":
                        mask = (rows - size / 2) ** 2 + (cols - size / 2) ** 2 < r**2
                        bulge = np.sqrt(np.maximum(r**2 - (rows - size / 2) ** 2 - (cols - size / 2) ** 2, 0))
                        depth = np.where(mask, 800 - 2 * bulge, 1000)
                    else:
                        mask = (np.abs(rows - size / 2) < r) & (np.abs(cols - size / 2) < r)
                        depth = np.where(mask, 800 + cols, 1000)
                    color = np.where(mask[..., None], np.add(rgb, 10 * n), 128) + rng.integers(0, 20, (size, size, 3))
                    stem = folder / f"{category}_{n}_{video}_{frame}"
                    cv2.imwrite(f"{stem}_crop.png", np.clip(color, 0, 255).astype(np.uint8)[..., ::-1])
                    cv2.imwrite(f"{stem}_depthcrop.png", depth.astype(np.uint16))
                    cv2.imwrite(f"{stem}_maskcrop.png", (255 * mask).astype(np.uint8))
                    if loc:
                        Path(f"{stem}_loc.txt").write_text(f"{300 + frame},{200 + video}\n")
    return root


@pytest.fixture()
def dataset(tmp_path):
    return write_fake_dataset(tmp_path / "rgbd-dataset")


def test_index_and_read(dataset):
    views = index_views(dataset)
    assert len(views) == 2 * 2 * 2 * 2
    first = views[0]
    assert (first.category, first.instance, first.video, first.frame) == ("ball", "ball_1", 1, 1)
    assert first.loc is not None and first.pcd is None
    assert [v.category for v in views].count("food_box") == 8  # a category name with an underscore
    view = read_view(first)
    assert view.color.shape == (24, 24, 3) and view.color.dtype == np.uint8
    assert view.depth.dtype == np.float32 and view.depth.max() == pytest.approx(1.0)
    assert view.mask.dtype == bool and 0 < view.mask.sum() < 24 * 24
    assert view.color[12, 12, 0] > view.color[12, 12, 2]  # RGB order: the ball is red
    # loc.txt says the crop starts at frame pixel (301, 201): the principal point moves with it.
    assert (view.intrinsics.cx, view.intrinsics.cy) == (320 - 301, 240 - 201)
    assert view.intrinsics.fx == KINECT_FOCAL
    assert len(list(iter_views(dataset))) == 16


def test_frame_step_and_views_without_corner(tmp_path):
    root = write_fake_dataset(tmp_path / "d", frames=4, loc=False)
    views = index_views(root, frame_step=2)
    assert len(views) == 2 * 2 * 2 * 2 and {v.frame for v in views} == {1, 3}
    view = read_view(views[0])
    assert view.intrinsics == crop_intrinsics(24, 24, None)
    assert (view.intrinsics.cx, view.intrinsics.cy) == (12.0, 12.0)
    with pytest.raises(InvalidInputError, match="frame_step"):
        index_views(root, frame_step=0)


def test_malformed_folders_are_refused(dataset, tmp_path):
    with pytest.raises(InvalidInputError, match="not a folder"):
        index_views(tmp_path / "missing")
    (tmp_path / "empty" / "cat" / "cat_1").mkdir(parents=True)
    with pytest.raises(InvalidInputError, match="no views"):
        index_views(tmp_path / "empty")
    stem = dataset / "ball" / "ball_2" / "ball_2_1_2"
    Path(f"{stem}_depthcrop.png").unlink()
    with pytest.raises(FormatError, match="without its depth crop ball_2_1_2_depthcrop.png"):
        index_views(dataset)
    cv2.imwrite(f"{stem}_depthcrop.png", np.zeros((24, 24), np.uint16))
    Path(f"{stem}_maskcrop.png").unlink()
    with pytest.raises(FormatError, match="mask crop"):
        index_views(dataset)
    cv2.imwrite(f"{stem}_maskcrop.png", np.zeros((24, 24), np.uint8))
    (dataset / "ball" / "ball_2" / "apple_1_1_1_crop.png").write_bytes(b"")
    with pytest.raises(FormatError, match="after its instance folder"):
        index_views(dataset)


def test_unreadable_and_wrong_images_are_refused(dataset):
    views = {(v.instance, v.video, v.frame): v for v in index_views(dataset)}
    view = views[("ball_1", 1, 1)]
    cv2.imwrite(str(view.depth), np.zeros((24, 24), np.uint8))
    with pytest.raises(FormatError, match="8 bits per pixel; a depth crop is a 16-bit"):
        read_view(view)
    view = views[("ball_1", 1, 2)]
    view.color.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with pytest.raises(FormatError, match="ball_1_1_2_crop.png"):
        read_view(view)
    view = views[("ball_1", 2, 1)]
    cv2.imwrite(str(view.mask), np.zeros((20, 24), np.uint8))
    with pytest.raises(FormatError, match="24 x 20 pixels, its depth crop 24 x 24"):
        read_view(view)
    view = views[("ball_1", 2, 2)]
    view.loc.write_text("three\n")
    with pytest.raises(FormatError, match="'x,y'"):
        read_view(view)
