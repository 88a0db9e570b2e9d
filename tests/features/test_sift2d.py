import numpy as np

from scenelabel.features.sift2d import VIEWS, image_sift, render_views, segment_sift2d


def _checker_box(n=40000, seed=0):
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    uv = rng.uniform(-1, 1, (n, 2))
    pts = np.zeros((n, 3))
    for f in range(6):
        axis, sign = divmod(f, 2)
        others = [a for a in range(3) if a != axis]
        pts[face == f, axis] = 1.0 if sign else -1.0
        pts[np.ix_(face == f, others)] = uv[face == f]
    pts *= [0.4, 0.3, 0.2]
    checker = ((np.floor(uv[:, 0] * 4) + np.floor(uv[:, 1] * 4)) % 2).astype(np.uint8)
    rgb = np.repeat((40 + 200 * checker)[:, None], 3, axis=1).astype(np.uint8)
    return pts, rgb


def test_six_views_cover_the_field_of_view():
    pts, rgb = _checker_box()
    images, filled = render_views(pts, rgb[:, 0].astype(float), size=180)
    assert images.shape == (6, 180, 180) and filled.shape == (6, 180, 180) and len(VIEWS) == 6
    for v in range(6):
        rows, cols = np.nonzero(filled[v])
        # the near face fills the view along its longer side
        assert max(np.ptp(rows), np.ptp(cols)) >= 170
    assert images[filled].min() >= 40 and images[filled].max() <= 240
    assert np.all(images[~filled] == 0)


def test_pixels_average_their_points():
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    images, filled = render_views(pts, np.array([10.0, 30.0, 0.0, 0.0]), size=9)
    assert 20.0 in images[4]  # the two coincident points average to 20 in the +z view


def test_keypoints_only_in_the_interior():
    pts, rgb = _checker_box()
    images, filled = render_views(pts, rgb[:, 0].astype(float))
    image = images[0].astype(np.uint8)
    full = image_sift(image, np.ones_like(filled[0]))
    inner = image_sift(image, filled[0])
    assert len(inner) <= len(full) and inner.shape[1:] == (128,)
    assert len(image_sift(image, np.zeros_like(filled[0]))) == 0


def test_segment_descriptors_from_both_images():
    pts, rgb = _checker_box()
    desc = segment_sift2d(pts, rgb)
    assert set(desc) == {"color", "distance"}
    assert len(desc["color"]) > 0 and desc["color"].shape[1] == 128 and desc["color"].dtype == np.float32
