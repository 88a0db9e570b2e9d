"""The multi-view PNG render of a labelled scene."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from scenelabel.errors import InvalidInputError
from scenelabel.eval import render
from scenelabel.eval.render import class_legend, render_views
from scenelabel.types import LabelSet, PointCloud

WHITE = np.array([255, 255, 255])


def tabletop(n: int = 20_000, seed: int = 0) -> tuple[PointCloud, np.ndarray, LabelSet]:
    """A 2 x 2 m floor (background), a table top at 0.75 m and a ball on it, z up."""
    rng = np.random.default_rng(seed)
    n_floor, n_table = n // 2, n // 4
    n_ball = n - n_floor - n_table
    floor = np.c_[rng.uniform(0, 2, (n_floor, 2)), np.zeros(n_floor)]
    table = np.c_[rng.uniform(0.6, 1.4, (n_table, 2)), np.full(n_table, 0.75)]
    ball = rng.normal(size=(n_ball, 3))
    ball = ball / np.linalg.norm(ball, axis=1, keepdims=True) * 0.12 + [1.0, 1.0, 0.9]
    labels = np.repeat([0, 1, 2], [n_floor, n_table, n_ball])
    rgb = rng.integers(40, 90, (n, 3)).astype(np.uint8)
    return PointCloud(np.concatenate([floor, table, ball]), rgb=rgb), labels, LabelSet.from_names(["table", "ball"])


def pixels_of(image: np.ndarray, color, tol: int = 0) -> int:
    """How many pixels have ``color`` (within ``tol`` per channel)."""
    return int(np.count_nonzero(np.all(np.abs(image.astype(int) - np.asarray(color)) <= tol, axis=-1)))


def test_render_views_png_has_the_size_and_shows_the_class_colours(tmp_path):
    cloud, labels, label_set = tabletop()
    out = render_views(cloud, label_set.colors_of(labels), tmp_path / "scene.png", size=(640, 480), title="scene")
    image = np.asarray(Image.open(out).convert("RGB"))
    assert out == tmp_path / "scene.png"
    assert image.shape == (480, 640, 3)
    total = image.shape[0] * image.shape[1]
    assert pixels_of(image, WHITE) > 0.3 * total  # background around the scene
    for color in label_set.colors:
        assert pixels_of(image, color) > 0.002 * total
    assert [p.name for p in tmp_path.iterdir()] == ["scene.png"]  # no temporary left behind


def test_render_views_ignores_non_finite_rows(tmp_path):
    cloud, labels, label_set = tabletop(5_000)
    xyz = cloud.xyz.copy()
    xyz[::3] = np.nan
    xyz[1::7, 2] = np.inf
    colors = label_set.colors_of(labels)
    out = render_views(PointCloud(xyz), colors, tmp_path / "nan.png", views=2, size=(400, 200))
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (200, 400, 3)
    assert pixels_of(image, label_set.colors[1]) > 100


def test_render_views_panels_see_the_scene_from_different_sides(tmp_path):
    cloud, labels, label_set = tabletop(10_000)
    out = render_views(cloud, label_set.colors_of(labels), tmp_path / "views.png", views=4, size=(600, 600))
    image = np.asarray(Image.open(out).convert("RGB"))
    panels = [image[r : r + 300, c : c + 300] for r in (0, 300) for c in (0, 300)]
    masks = [np.any(p != 255, axis=-1) for p in panels]
    for a in range(4):
        assert masks[a].mean() > 0.1
        for b in range(a + 1, 4):
            assert np.mean(masks[a] != masks[b]) > 0.02  # not the same picture twice


def test_render_views_draws_the_legend_and_title(tmp_path):
    cloud, labels, label_set = tabletop(5_000)
    legend = {**class_legend(label_set, labels), "marker": (3, 200, 101)}
    plain = np.asarray(
        Image.open(render_views(cloud, label_set.colors_of(labels), tmp_path / "a.png", size=(500, 400))).convert("RGB")
    )
    marked = np.asarray(
        Image.open(
            render_views(
                cloud, label_set.colors_of(labels), tmp_path / "b.png", size=(500, 400), legend=legend, title="T"
            )
        ).convert("RGB")
    )
    assert pixels_of(plain, (3, 200, 101)) == 0
    assert pixels_of(marked, (3, 200, 101)) > 20  # the swatch of a colour no point has


def test_nearest_point_wins_each_pixel():
    sx = np.array([5.2, 5.7, 1.0])
    sy = np.array([3.1, 3.4, 1.0])
    depth = np.array([2.0, 1.0, 5.0])
    colors = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0]], dtype=np.uint8)
    image, zbuf = render._splat(sx, sy, depth, colors, 8, 6, np.ones(3, dtype=int))
    assert tuple(image[3, 5]) == (0, 0, 255) and zbuf[3, 5] == 1.0
    assert tuple(image[1, 1]) == (0, 255, 0)
    assert np.isinf(zbuf).sum() == 8 * 6 - 2


def test_top_view_shows_the_higher_surface(tmp_path):
    # A red plate 1 m above a blue plate of the same extent: from above only red is seen.
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 1, (8000, 2))
    xyz = np.r_[np.c_[xy[:4000], np.ones(4000)], np.c_[xy[4000:], np.zeros(4000)]]
    colors = np.repeat(np.array([[255, 0, 0], [0, 0, 255]], dtype=np.uint8), 4000, axis=0)
    image = np.asarray(
        Image.open(render_views(PointCloud(xyz), colors, tmp_path / "top.png", views=2, size=(400, 200))).convert("RGB")
    )
    top = image[:, 200:]
    assert pixels_of(top, (255, 0, 0), tol=120) > 8 * pixels_of(top, (0, 0, 255), tol=120)


def test_render_views_refuses_bad_input(tmp_path):
    cloud, labels, label_set = tabletop(1_000)
    with pytest.raises(InvalidInputError, match="colors"):
        render_views(cloud, label_set.colors_of(labels)[:10], tmp_path / "x.png")
    with pytest.raises(InvalidInputError, match="finite"):
        render_views(PointCloud(np.full((4, 3), np.nan)), np.zeros((4, 3), np.uint8), tmp_path / "x.png")
    with pytest.raises(InvalidInputError, match="views"):
        render_views(cloud, label_set.colors_of(labels), tmp_path / "x.png", views=0)
    assert not any(tmp_path.iterdir())


def test_class_legend_lists_present_classes_in_id_order():
    label_set = LabelSet.from_names(["table", "chair", "ball"])
    legend = class_legend(label_set, np.array([3, 1, 1, 3]))
    assert list(legend) == ["table", "ball"]
    assert legend["ball"] == tuple(int(c) for c in label_set.colors[3])
    assert list(class_legend(label_set, np.array([0, -1]))) == ["background", "unlabelled"]
