"""The HTML scene view opened in headless Chromium (Debian's package, driven by Playwright): it draws.

Playwright's own browser download is not used; the system Chromium is launched through
``executable_path``. The tests skip when Chromium or the ``playwright`` package is missing.
"""

from __future__ import annotations

import io
import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

from scenelabel.eval.html import write_html_view
from scenelabel.types import LabelSet, PointCloud

pytestmark = pytest.mark.browser


def _chromium() -> str | None:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


CHROMIUM = _chromium()
if CHROMIUM is None:
    pytest.skip("Chromium is not installed (/usr/bin/chromium or chromium on PATH)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")

ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 900, "height": 600}
DRAWN = "() => window.__sceneView && (window.__sceneView.frames > 0 || window.__sceneView.error !== null)"


@pytest.fixture(scope="module")
def scene_page(tmp_path_factory):
    """A written page of a floor, a table top and a ball (z up), 12 000 points of which 10 000 are drawn."""
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(0, 2, (6000, 2)), np.zeros(6000)]
    table = np.c_[rng.uniform(0.6, 1.4, (3000, 2)), np.full(3000, 0.75)]
    ball = rng.normal(size=(3000, 3))
    ball = ball / np.linalg.norm(ball, axis=1, keepdims=True) * 0.15 + [1.0, 1.0, 0.95]
    labels = np.repeat([0, 1, 2], [6000, 3000, 3000])
    rgb = rng.integers(40, 90, (12000, 3)).astype(np.uint8)  # dark greys, unlike every class colour
    label_set = LabelSet.from_names(["table", "ball"])
    path = write_html_view(
        PointCloud(np.concatenate([floor, table, ball]), rgb=rgb),
        labels,
        label_set,
        tmp_path_factory.mktemp("html") / "scene.html",
        max_points=10_000,
        summary=label_summary(),
    )
    return path, label_set


def label_summary() -> dict:
    """A summary shaped as ``scenelabel label`` writes it: nested counts, blobs, a 4 x 4 transform."""
    names = [
        "background",
        "bowl",
        "cap",
        "cereal_box",
        "coffee_mug",
        "soda_can",
        "chair",
        "coffee_table",
        "sofa",
        "table",
    ]
    counts = dict(zip(names, [118002, 0, 9671, 16208, 0, 0, 0, 0, 0, 163319]))
    blob = {
        "n_voxels": 490,
        "group": "tabletop",
        "label": "cereal_box",
        "support_height": 0.0,
        "probabilities": {n: 0.0123 for n in names[1:6]},
    }
    return {
        "scene": "a_scene_with_a_rather_long_name_that_does_not_break_by_itself",
        "classes": names,
        "mode": "tabletop",
        "n_points": 307200,
        "points_per_class": counts,
        "points_per_class_without_mrf": counts,
        "energy_initial": 3645.1421400647646,
        "seconds": {"level": 0.3797, "normals": 1.9735, "total": 3.39},
        "blobs": [blob] * 3,
        "transform": np.eye(4).round(6).tolist(),
    }


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, timeout=30_000)
        yield browser
        browser.close()


class View:
    """A page showing the scene, with what it logged and what it asked the network for."""

    def __init__(self, browser, url: str):
        self.page = browser.new_page(viewport=VIEWPORT)
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(url)
        self.page.wait_for_function(DRAWN, timeout=15_000)

    def state(self) -> dict:
        return self.page.evaluate("window.__sceneView")

    def data(self) -> dict:
        return json.loads(self.page.evaluate("document.getElementById('scene-data').textContent"))

    def pixels(self) -> np.ndarray:
        """The canvas as it is on screen, shape (H, W, 3) uint8 (the status line over it hidden)."""
        self.page.evaluate("document.getElementById('status').style.visibility = 'hidden'")
        shot = self.page.locator("#canvas").screenshot()
        self.page.evaluate("document.getElementById('status').style.visibility = ''")
        return np.asarray(Image.open(io.BytesIO(shot)).convert("RGB"))

    def wait_frames(self, more_than: int) -> None:
        self.page.wait_for_function(f"window.__sceneView.frames > {more_than}", timeout=5_000)

    def check_clean(self) -> None:
        assert self.errors == []
        assert all(url.startswith(("file:", "data:", "about:")) for url in self.requests), self.requests


def share_of(image: np.ndarray, color, tol: int = 3) -> float:
    return float(np.mean(np.all(np.abs(image.astype(int) - np.asarray(color)) <= tol, axis=-1)))


def check_drawn(image: np.ndarray, label_set: LabelSet) -> None:
    """The canvas shows a white background and every class colour, not one flat colour."""
    assert image.shape[0] > 100 and image.shape[1] > 100
    assert 0.2 < share_of(image, (255, 255, 255)) < 0.98
    for color in label_set.colors:
        assert share_of(image, color) > 0.002, color


def test_page_draws_with_webgl_where_the_browser_has_it(browser, scene_page):
    path, label_set = scene_page
    view = View(browser, path.as_uri())
    state = view.state()
    has_webgl = view.page.evaluate(
        "() => { const c = document.createElement('canvas'); "
        "return !!(c.getContext('webgl2') || c.getContext('webgl')); }"
    )
    print(f"renderer: {state['renderer']}")  # which path ran, for the log
    assert state["error"] is None
    assert state["renderer"] in (("webgl", "webgl2") if has_webgl else ("canvas2d",))
    assert state["pointsDrawn"] == view.data()["count"] == 10_000
    assert f"10000 of 12000 points drawn with {state['renderer']}" in view.page.inner_text("#status")
    check_drawn(view.pixels(), label_set)
    view.check_clean()
    view.page.close()


def test_page_draws_with_the_2d_canvas_fallback(browser, scene_page):
    path, label_set = scene_page
    view = View(browser, path.as_uri() + "#renderer=canvas2d")
    state = view.state()
    assert state["error"] is None and state["renderer"] == "canvas2d"
    assert state["pointsDrawn"] == state["pointsOnScreen"] == 10_000  # the reset view frames the whole scene
    check_drawn(view.pixels(), label_set)
    view.check_clean()
    view.page.close()


@pytest.mark.parametrize("fragment", ["", "#renderer=canvas2d"])
def test_drag_orbits_legend_hides_and_scan_colours_show(browser, scene_page, fragment):
    path, label_set = scene_page
    view = View(browser, path.as_uri() + fragment)
    before = view.pixels()
    box = view.page.locator("#canvas").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    frames = view.state()["frames"]
    view.page.mouse.move(x, y)
    view.page.mouse.down()
    view.page.mouse.move(x + 120, y + 40, steps=4)  # round and higher up
    view.page.mouse.up()
    view.wait_frames(frames)
    after = view.pixels()
    assert np.mean(np.any(before != after, axis=-1)) > 0.05  # the camera moved

    ball = next(i for i, c in enumerate(view.data()["classes"]) if c["name"] == "ball")
    drawn_balls = view.data()["classes"][ball]["drawn"]
    frames = view.state()["frames"]
    view.page.click(f"#legend tr[data-index='{ball}']")
    view.wait_frames(frames)
    assert view.state()["pointsDrawn"] == 10_000 - drawn_balls
    hidden = view.pixels()
    assert share_of(hidden, label_set.colors[2]) == 0.0 and share_of(hidden, label_set.colors[1]) > 0.002

    frames = view.state()["frames"]
    view.page.check("#mode-scan")
    view.wait_frames(frames)
    scan = view.pixels()
    assert all(share_of(scan, color) == 0.0 for color in label_set.colors)
    assert np.mean(np.all((scan >= 37) & (scan <= 93), axis=-1)) > 0.02  # the scan's dark greys
    assert view.state()["error"] is None
    view.check_clean()
    view.page.close()


def test_side_panel_content_fits_the_panel(browser, scene_page):
    path, _ = scene_page
    view = View(browser, path.as_uri())
    side = view.page.evaluate(
        "() => { const s = document.getElementById('side'); return {client: s.clientWidth, scroll: s.scrollWidth}; }"
    )
    assert side["client"] >= 300 and side["scroll"] <= side["client"], side  # nothing cut off at the right
    assert view.page.locator("#side table.matrix").count() == 1  # the transform as a 4 x 4 table
    view.check_clean()
    view.page.close()


def test_start_view_frames_the_focus_points(browser, tmp_path):
    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(-3, 3, (8000, 2)), np.zeros(8000)]  # a 6 m floor around a 30 cm box
    box = np.c_[rng.uniform(-0.15, 0.15, (2000, 2)), rng.uniform(0, 0.3, 2000)]
    labels = np.repeat([0, 1], [8000, 2000])
    label_set = LabelSet.from_names(["box"])
    cloud = PointCloud(np.concatenate([floor, box]))
    shares = []
    for focus in (None, np.flatnonzero(labels == 1)):
        path = write_html_view(cloud, labels, label_set, tmp_path / f"{focus is None}.html", focus=focus)
        view = View(browser, path.as_uri() + "#renderer=canvas2d")
        state = view.state()
        assert state["error"] is None
        shares.append((state["pointsOnScreen"], share_of(view.pixels(), label_set.colors[1])))
        view.check_clean()
        view.page.close()
    (all_on_screen, box_share), (focused_on_screen, focused_share) = shares
    assert all_on_screen == 10_000 and focused_on_screen < 10_000  # the floor runs off the framed view
    assert focused_share > 5 * box_share  # the box is no speck
