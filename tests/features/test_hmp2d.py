"""HMP2D: attribute images, one- and two-layer features, the model folder, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.features.hmp2d import HMP2D, IMAGE_CHANNELS, ImageStack, image_stack
from scenelabel.types import CameraIntrinsics

SIZE = 20
INTRINSICS = CameraIntrinsics(SIZE, SIZE, 25.0, 25.0, (SIZE - 1) / 2, (SIZE - 1) / 2)
# Tiny settings: 3 x 3 patches, 8 and 16 atoms, 2 x 2 pooling cells and layer-2 patches.
ONE = dict(n_atoms=(8,), n_nonzero_coefs=(2,), patch_size=3, n_patches=(1500,), ksvd_iter=(2,), random_state=0)
TWO = dict(
    n_atoms=(8, 16),
    n_nonzero_coefs=(2, 3),
    patch_size=3,
    pool_size=2,
    layer2_patch=2,
    n_patches=(1500, 300),
    ksvd_iter=(2, 2),
    random_state=0,
)
ALL = tuple((name,) for name in IMAGE_CHANNELS)


def _view(seed: int) -> ImageStack:
    """A textured ball in front of a slanted wall, every attribute image, some pixels without depth."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[:SIZE, :SIZE].astype(np.float32)
    depth = 1.0 + 0.01 * cols + 0.005 * rows
    centre, radius = rng.uniform(7, 13, 2), rng.uniform(4, 7)
    inside = (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2 < radius**2
    bulge = np.sqrt(np.maximum(radius**2 - (rows - centre[0]) ** 2 - (cols - centre[1]) ** 2, 0.0))
    depth[inside] = 0.8 - 0.002 * bulge[inside]
    depth[rng.random(depth.shape) < 0.05] = 0.0
    color = rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)
    color[inside] = rng.integers(0, 256, 3)
    return image_stack(color, depth, INTRINSICS)


@pytest.fixture(scope="module")
def stacks():
    return [_view(seed) for seed in range(4)]


@pytest.fixture(scope="module")
def one_layer(stacks):
    return HMP2D(attributes=(("gray",), ("depth", "normal")), **ONE).fit(stacks)


@pytest.fixture(scope="module")
def two_layer(stacks):
    return HMP2D(attributes=ALL, **TWO).fit(stacks)


def test_image_stack_channels():
    stack = _view(0)
    assert stack.shape == (SIZE, SIZE)
    for name, channels in IMAGE_CHANNELS.items():
        image = stack.channels[name]
        assert image.shape == (SIZE, SIZE, channels) and image.dtype == np.float32
        assert not image[~stack.valid].any()  # zero where there is no depth
    assert 0.0 <= stack.channels["gray"].min() and stack.channels["rgb"].max() <= 1.0
    # Unit normals toward the camera (which looks along +z) wherever a pixel has a valid
    # neighbour along both axes; zero at a pixel cut off by missing depth.
    normals = stack.channels["normal"][stack.valid]
    norms = np.linalg.norm(normals, axis=1)
    defined = norms > 0
    np.testing.assert_allclose(norms[defined], 1.0, atol=1e-5)
    assert defined.mean() > 0.95 and (normals[defined, 2] < 0).all()
    depth_only = image_stack(None, stack.channels["depth"][..., 0], names=("depth",))
    assert set(depth_only.channels) == {"depth"}


def test_normal_image_of_a_plane_is_constant():
    # The plane n . X = d seen by a pinhole camera: each pixel's depth is where its ray meets it.
    normal = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    rows, cols = np.mgrid[:SIZE, :SIZE]
    rays = np.stack(
        [(cols - INTRINSICS.cx) / INTRINSICS.fx, (rows - INTRINSICS.cy) / INTRINSICS.fy, np.ones((SIZE, SIZE))], -1
    )
    depth = -1.5 / (rays @ normal)
    stack = image_stack(None, depth, INTRINSICS, names=("normal",))
    np.testing.assert_allclose(stack.channels["normal"].reshape(-1, 3), np.tile(normal, (SIZE * SIZE, 1)), atol=1e-5)


def test_one_layer_code_map_and_features(one_layer, stacks):
    assert one_layer.n_layers == 1 and one_layer.map_width_ == 16
    codes = one_layer.code_map(stacks[0])
    assert codes.shape == (SIZE, SIZE, 16) and codes.dtype == np.float32
    assert not codes[~stacks[0].valid].any() and codes[stacks[0].valid].any()
    assert (codes >= 0).all()  # absolute values, as HMP pools them
    features = one_layer.transform(stacks)
    assert features.shape == (4, 2 * 14 * 8) and features.dtype == np.float32
    for part in np.split(features, 2, axis=1):  # each attribute set's pyramid has unit norm
        np.testing.assert_allclose(np.linalg.norm(part, axis=1), 1.0, atol=1e-3)


def test_two_layer_features(two_layer, stacks):
    assert two_layer.n_layers == 2
    assert [[d.shape for d in layers] for layers in two_layer.dictionaries_] == [
        [(8, 9 * c), (16, 4 * 8)] for c in IMAGE_CHANNELS.values()
    ]
    features = two_layer.transform(stacks)
    assert features.shape == (4, len(IMAGE_CHANNELS) * 14 * (8 + 16))
    assert np.isfinite(features).all()
    # Each set gives a unit layer-1 and a unit layer-2 pyramid.
    for part in np.split(features, len(IMAGE_CHANNELS), axis=1):
        np.testing.assert_allclose(np.linalg.norm(part[:, : 14 * 8], axis=1), 1.0, atol=1e-3)
        np.testing.assert_allclose(np.linalg.norm(part[:, 14 * 8 :], axis=1), 1.0, atol=1e-3)
    assert not np.allclose(features[0], features[1])


def test_save_load_round_trip_gives_identical_features(tmp_path, two_layer, one_layer, stacks):
    for name, model in (("two", two_layer), ("one", one_layer)):
        model.save(tmp_path / name)
        loaded = HMP2D.load(tmp_path / name)
        assert loaded.get_params() == model.get_params()
        np.testing.assert_array_equal(loaded.transform(stacks), model.transform(stacks))
        np.testing.assert_array_equal(loaded.code_map(stacks[1]), model.code_map(stacks[1]))


def test_a_foreign_or_cut_model_folder_is_refused(tmp_path, one_layer):
    one_layer.save(tmp_path / "m")
    arrays = tmp_path / "m" / "arrays.npz"
    if arrays.exists():
        arrays.write_bytes(arrays.read_bytes()[:40])
        with pytest.raises(ModelFileError):
            HMP2D.load(tmp_path / "m")
    with pytest.raises(ModelFileError):
        HMP2D.load(tmp_path)  # no model there


def test_constant_images_have_zero_codes_after_dc_removal(one_layer):
    flat = image_stack(np.full((SIZE, SIZE, 3), 90, np.uint8), np.full((SIZE, SIZE), 1.2), names=("gray", "depth"))
    codes = HMP2D(attributes=(("gray",), ("depth",)), **ONE).fit([_view(0)]).code_map(flat)
    assert not codes.any()


def test_crop_and_resize():
    stack = _view(1)
    part = stack.crop(slice(2, 12), slice(4, 18))
    assert part.shape == (10, 14)
    np.testing.assert_array_equal(part.channels["depth"], stack.channels["depth"][2:12, 4:18])
    small = stack.crop(slice(0, SIZE), slice(0, SIZE), size=(8, 12))
    assert small.shape == (8, 12)
    for name, channels in IMAGE_CHANNELS.items():
        assert small.channels[name].shape == (8, 12, channels)
        assert not small.channels[name][~small.valid].any()
    # Depth is resampled (nearest), not averaged across the ball's edge.
    assert set(np.unique(small.channels["depth"])) <= set(np.unique(stack.channels["depth"]))
    with pytest.raises(InvalidInputError, match="empty"):
        stack.crop(slice(5, 5), slice(0, 4))
    with pytest.raises(InvalidInputError, match="size"):
        stack.crop(slice(0, 4), slice(0, 4), size=(0, 4))


def test_unfitted_model_is_refused(stacks):
    model = HMP2D(**ONE)
    with pytest.raises(InvalidInputError, match="not fitted"):
        model.transform(stacks)
    with pytest.raises(InvalidInputError, match="not fitted"):
        model.code_map(stacks[0])
    with pytest.raises(InvalidInputError, match="not fitted"):
        model.save("unused")


@pytest.mark.parametrize(
    "params, match",
    [
        (dict(attributes=(("infrared",),)), "infrared"),
        (dict(attributes=("gray",)), "attributes"),
        (dict(n_atoms=(8, 16)), "one value per layer"),
        (dict(ksvd_iter=(2, 2)), "one value per layer"),
        (dict(n_atoms=(8, 16, 32), n_nonzero_coefs=(1, 1, 1), n_patches=(9, 9, 9), ksvd_iter=(1, 1, 1)), "n_atoms"),
        (dict(patch_size=0), "patch_size"),
    ],
)
def test_bad_parameters_are_refused(stacks, params, match):
    with pytest.raises(InvalidInputError, match=match):
        HMP2D(**{**ONE, **params}).fit(stacks)


def test_bad_inputs_are_refused(one_layer, stacks):
    with pytest.raises(InvalidInputError, match="single ImageStack"):
        one_layer.transform(stacks[0])
    with pytest.raises(InvalidInputError, match="no images"):
        one_layer.transform([])
    with pytest.raises(InvalidInputError, match="expected ImageStack"):
        one_layer.transform([np.zeros((SIZE, SIZE))])
    depth_only = image_stack(None, np.ones((SIZE, SIZE)), names=("depth",))
    with pytest.raises(InvalidInputError, match="no 'gray' image"):
        one_layer.transform([depth_only])
    with pytest.raises(InvalidInputError, match="no 'normal' image"):
        HMP2D(attributes=(("normal",),), **ONE).fit([depth_only])
    with pytest.raises(InvalidInputError, match="unknown image attributes"):
        image_stack(None, np.ones((4, 4)), names=("heat",))
    with pytest.raises(InvalidInputError, match="colour image"):
        image_stack(np.zeros((4, 5, 3), np.uint8), np.ones((4, 4)), names=("gray",))
    with pytest.raises(InvalidInputError, match="intrinsics"):
        image_stack(None, np.ones((4, 4)), names=("normal",))
    with pytest.raises(InvalidInputError, match=r"\(H, W\)"):
        image_stack(None, np.ones((4, 4, 1)), names=("depth",))
    with pytest.raises(InvalidInputError, match="non-empty"):
        HMP2D(attributes=(("depth",),), **ONE).fit([image_stack(None, np.ones((SIZE, SIZE)), names=("depth",))])
