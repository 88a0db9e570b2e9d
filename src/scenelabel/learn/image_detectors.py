"""Sliding-window object detectors over RGB-D frames and their per-pixel class distributions.

HMP3D section V.A.1 runs HMP2D sliding-window detectors (a root template only, as its
reference [16]) on the frames of the RGB-D video and carries their responses to the 3D points.
Here each class has a linear SVM over a ``4 x 4`` grid of pooled cells of a dense feature map:

- ``"hmp2d"``: the one-layer HMP2D codes of every pixel (grayscale and depth, 5 x 5 patches,
  100 atoms each), max pooled per cell;
- ``"hog"``: histograms of oriented gradients (Dalal and Triggs: 9 unsigned orientation bins,
  magnitude weighted, of the grayscale and of the relative depth), summed per cell and
  L2 normalised per window (Dalal and Triggs found L2 and L2-Hys alike): the Det3DMRF
  baseline's features.

Every pixel has a depth, so a window's size in pixels follows from its class's physical size
and the depth at its centre: no image pyramid is searched. The cells of all windows are read
from the feature map max pooled (or summed) over power-of-two cells, whose cell sizes are the
nearest to the window's quarter sides. OpenCV's HOG descriptor needs a fixed window in pixels
(one resize per window and class); the shared cell maps give both feature kinds the same
windows at a fraction of the cost, which is why the histograms are computed here.

A window's calibrated score is painted on the pixels inside it whose depth lies within the
class's size of the centre's; each pixel keeps the best window of each class, and the classes'
odds against background give the pixel's distribution ``p_im(y | x)``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.features.hmp2d import HMP2D, ImageStack, image_stack
from scenelabel.features.pooling import l2_normalize
from scenelabel.io.modelfile import load_model, save_model
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.schema import List, Num, Obj, Str
from scenelabel.types import CameraIntrinsics, LabelSet, RGBDFrame

__all__ = ["FEATURE_KINDS", "FrameView", "ImageDetectors", "frame_view", "train_detectors"]

KIND = "ImageDetectors"
KIND_VERSION = 1
FEATURE_KINDS = ("hmp2d", "hog")

# Frames are looked at no wider than this (pixels): a coffee mug at 2 m is still 13 pixels wide.
WORK_WIDTH = 320
CELLS = 4  # a window is CELLS x CELLS pooled cells
_STEP = 4  # pixels between window centres
_MAX_LEVEL = 6  # cells of at most 2^6 pixels
_HOG_BINS = 9
# Pixels start at this probability and only better windows paint over it: below it a
# detector's say is not told apart (and no pixel's image term rules a class out for good).
_PAINT_MIN = 0.05
_FLOOR = 1e-3


@dataclass
class FrameView:
    """A frame at the detectors' working resolution.

    Attributes
    ----------
    stack : ImageStack
        Grayscale and depth images.
    intrinsics : CameraIntrinsics
        Of the working image (scaled from the frame's).
    factor : int
        Frame pixels per working pixel along each axis.
    fields : dict of str -> ndarray
        The frame's per-pixel annotations, subsampled alike.
    """

    stack: ImageStack
    intrinsics: CameraIntrinsics
    factor: int
    fields: dict[str, np.ndarray]

    @property
    def depth(self) -> np.ndarray:
        return self.stack.channels["depth"][..., 0]


def frame_view(frame: RGBDFrame) -> FrameView:
    """The working view of a frame: every ``factor``-th pixel, at most :data:`WORK_WIDTH` wide."""
    if frame.color is None:
        raise InvalidInputError("image detectors need colour frames (grayscale is one of their channels)")
    h, w = frame.depth.shape
    factor = max(1, math.ceil(w / WORK_WIDTH))
    depth = frame.depth[::factor, ::factor]
    if factor > 1:
        color = cv2.resize(frame.color, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)
    else:
        color = frame.color
    k = frame.intrinsics
    scaled = CameraIntrinsics(
        depth.shape[1], depth.shape[0], k.fx / factor, k.fy / factor, k.cx / factor, k.cy / factor
    )
    fields = {n: np.asarray(v)[::factor, ::factor] for n, v in frame.fields.items()}
    return FrameView(image_stack(color, depth, scaled, names=("gray", "depth")), scaled, factor, fields)


# --------------------------------------------------------------------------- feature maps


def _hog_map(stack: ImageStack) -> np.ndarray:
    """Per-pixel orientation histograms (H, W, 2 * 9): magnitude in the pixel's unsigned bin."""
    depth = stack.channels["depth"][..., 0]
    safe = np.where(stack.valid, depth, 1.0)
    parts = []
    # Depth gradients relative to the depth, so a shape reads the same near and far.
    for image in (stack.channels["gray"][..., 0], np.log(safe) * stack.valid):
        gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1)
        gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1)
        magnitude, angle = cv2.cartToPolar(gx, gy)
        bins = np.minimum((np.mod(angle, np.pi) / np.pi * _HOG_BINS).astype(np.int64), _HOG_BINS - 1)
        hist = np.zeros(image.shape + (_HOG_BINS,), np.float32)
        np.put_along_axis(hist, bins[..., None], (magnitude * stack.valid)[..., None], axis=2)
        parts.append(hist)
    return np.concatenate(parts, axis=2)


class _CellMaps:
    """A dense feature map pooled over cells of ``2^a x 2^b`` pixels, made on demand."""

    def __init__(self, base: np.ndarray, reduce: str):
        self.reduce = np.maximum if reduce == "max" else np.add
        self.channels = base.shape[2]
        self._maps = {(0, 0): base}
        self._energy: dict[tuple[int, int], np.ndarray] = {}

    def get(self, a: int, b: int) -> np.ndarray:
        if (a, b) not in self._maps:
            if a > 0:
                self._maps[(a, b)] = self._halve(self.get(a - 1, b), 0)
            else:
                self._maps[(a, b)] = self._halve(self.get(a, b - 1), 1)
        return self._maps[(a, b)]

    def energy(self, a: int, b: int) -> np.ndarray:
        """The squared norm of every cell of level ``(a, b)``, float64."""
        if (a, b) not in self._energy:
            cells = self.get(a, b)
            self._energy[(a, b)] = np.einsum("ijc,ijc->ij", cells, cells, dtype=np.float64)
        return self._energy[(a, b)]

    def _halve(self, m: np.ndarray, axis: int) -> np.ndarray:
        """Pool pairs of cells along ``axis``; an odd last cell stands alone (its pair is empty)."""
        even = m[0::2] if axis == 0 else m[:, 0::2]
        odd = m[1::2] if axis == 0 else m[:, 1::2]
        out = even.copy()
        paired = out[: len(odd)] if axis == 0 else out[:, : odd.shape[1]]
        self.reduce(paired, odd, out=paired)
        if self.reduce is np.maximum and odd.shape[axis] < even.shape[axis]:
            # The lone cell's empty partner counts as zero codes, as everywhere else.
            lone = out[-1:] if axis == 0 else out[:, -1:]
            np.maximum(lone, 0.0, out=lone)
        return out


@dataclass
class _Windows:
    """Windows of one class in one view: centres (rows, cols), depths and pixel sizes."""

    rows: np.ndarray
    cols: np.ndarray
    depth: np.ndarray
    height: np.ndarray
    width: np.ndarray


def _windows_at(view: FrameView, rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, size: np.ndarray) -> _Windows:
    """Windows of physical ``size`` (width, height metres) centred at pixels at ``depth``."""
    k = view.intrinsics
    return _Windows(rows, cols, depth, k.fy * size[1] / depth, k.fx * size[0] / depth)


def _grid_windows(view: FrameView, size: np.ndarray) -> _Windows:
    """Windows centred every :data:`_STEP` pixels on valid depth."""
    h, w = view.stack.shape
    rows, cols = np.meshgrid(np.arange(_STEP // 2, h, _STEP), np.arange(_STEP // 2, w, _STEP), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    depth = view.depth[rows, cols]
    keep = depth > 0
    return _windows_at(view, rows[keep], cols[keep], depth[keep], size)


def _levels(windows: _Windows) -> tuple[np.ndarray, np.ndarray]:
    """Each window's cell map: the power-of-two cell sides nearest its quarter height and width."""
    level_r = np.clip(np.rint(np.log2(np.maximum(windows.height / CELLS, 1.0))), 0, _MAX_LEVEL).astype(int)
    level_c = np.clip(np.rint(np.log2(np.maximum(windows.width / CELLS, 1.0))), 0, _MAX_LEVEL).astype(int)
    return level_r, level_c


def _by_cell_map(maps: _CellMaps, windows: _Windows):
    """Per cell map in use: the windows on it, the map and its cells' squared norms, the rows and
    columns (n, CELLS) of each window's cells clipped into the map, and which cells lie inside
    it (n, CELLS, CELLS): windows reach past the image, where cells count as empty."""
    level_r, level_c = _levels(windows)
    steps = np.arange(CELLS)
    for a, b in sorted(set(zip(level_r.tolist(), level_c.tolist()))):
        chosen = np.flatnonzero((level_r == a) & (level_c == b))
        cells = maps.get(a, b)
        r = np.rint((windows.rows[chosen] - windows.height[chosen] / 2) / 2**a).astype(int)[:, None] + steps
        c = np.rint((windows.cols[chosen] - windows.width[chosen] / 2) / 2**b).astype(int)[:, None] + steps
        inside = ((r >= 0) & (r < cells.shape[0]))[:, :, None] & ((c >= 0) & (c < cells.shape[1]))[:, None, :]
        r = np.clip(r, 0, cells.shape[0] - 1)
        c = np.clip(c, 0, cells.shape[1] - 1)
        yield chosen, cells, maps.energy(a, b), r, c, inside


def _window_features(maps: _CellMaps, windows: _Windows) -> np.ndarray:
    """L2-normalised features (n, CELLS^2 * C) of windows: their cells read from their cell map."""
    n = len(windows.rows)
    out = np.zeros((n, CELLS, CELLS, maps.channels), np.float32)
    for chosen, cells, _, r, c, inside in _by_cell_map(maps, windows):
        out[chosen] = cells[r[:, :, None], c[:, None, :]] * inside[..., None]
    return l2_normalize(out.reshape(n, -1))


def _window_scores(maps: _CellMaps, windows: _Windows, clf: VoxelClassifier) -> np.ndarray:
    """``clf``'s decision values of the windows' features, without building them.

    A window's score is ``sum_ij <cell_ij, w_ij> / ||cells|| + b``: each cell map is multiplied
    once by the template's ``CELLS^2`` parts, and a window adds up ``CELLS^2`` of those products
    and of the cells' squared norms (the same eps as :func:`l2_normalize`).
    """
    out = np.zeros(len(windows.rows))
    template = np.asarray(clf.coef_, np.float32).reshape(CELLS * CELLS, -1)
    k = np.arange(CELLS * CELLS).reshape(CELLS, CELLS)
    for chosen, cells, energy, r, c, inside in _by_cell_map(maps, windows):
        products = cells @ template.T  # (h, w, CELLS^2)
        rr, cc = r[:, :, None], c[:, None, :]
        dots = (products[rr, cc, k] * inside).sum(axis=(1, 2), dtype=np.float64)
        out[chosen] = dots / np.sqrt((energy[rr, cc] * inside).sum(axis=(1, 2)) + 1e-8)
    return out + clf.intercept_


# --------------------------------------------------------------------------- detectors

PARAMS_SCHEMA = Obj(
    {
        "kind": Str(choices=FEATURE_KINDS),
        "classes": List(Str(min_len=1, max_len=255), 1, 4096),
        "sizes": List(List(Num(1e-3, 1e3), 2, 2), 1, 4096),
        "classifier": Obj({}, extra=True),
    }
)


class ImageDetectors:
    """Per-class sliding-window detectors over RGB-D frames.

    Parameters
    ----------
    kind : {"hmp2d", "hog"}
        The feature map (see the module notes).
    hmp : HMP2D, optional
        The fitted one-layer HMP2D of ``"hmp2d"`` detectors.
    classifiers : dict of str -> VoxelClassifier
        A calibrated linear SVM per class over window features.
    sizes : dict of str -> ndarray, shape (2,)
        Each class's window (width, height) in metres.
    """

    def __init__(
        self,
        kind: str,
        classifiers: dict[str, VoxelClassifier],
        sizes: dict[str, np.ndarray],
        hmp: HMP2D | None = None,
    ):
        if kind not in FEATURE_KINDS:
            raise InvalidInputError(f"unknown detector features {kind!r}; kinds are {', '.join(FEATURE_KINDS)}")
        if kind == "hmp2d" and hmp is None:
            raise InvalidInputError("hmp2d detectors need their fitted HMP2D")
        if set(classifiers) != set(sizes):
            raise InvalidInputError(f"classifiers {sorted(classifiers)} and window sizes {sorted(sizes)} differ")
        self.kind = kind
        self.hmp = hmp
        self.classifiers = dict(classifiers)
        self.sizes = {c: np.asarray(s, np.float64).reshape(2) for c, s in sizes.items()}

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.classifiers)

    def cell_maps(self, view: FrameView) -> _CellMaps:
        """The view's feature map, ready to be pooled over cells."""
        return cell_maps(view, self.kind, self.hmp)

    def responses(self, view: FrameView) -> dict[str, np.ndarray]:
        """Per class, each working pixel's best calibrated window probability, shape (H, W)."""
        maps = self.cell_maps(view)
        out = {}
        for name, clf in self.classifiers.items():
            windows = _grid_windows(view, self.sizes[name])
            p = clf.probability(_window_scores(maps, windows, clf))
            out[name] = _paint(view, windows, p, float(self.sizes[name].max()))
        return out

    def probabilities(self, view: FrameView, label_set: LabelSet) -> np.ndarray:
        """``p_im(y | x)`` per working pixel, shape (H, W, len(label_set)), float32.

        Each class of the label set that has a detector gets the odds of its best window, every
        other label (background, ``object``, classes without a detector) the weight 1; the
        weights are normalised per pixel. Pixels without depth get the uniform distribution.
        """
        responses = self.responses(view)
        h, w = view.stack.shape
        weights = np.ones((h, w, len(label_set)), np.float32)
        for name, p in responses.items():
            if name in label_set.names:
                p = np.clip(p, _FLOOR, 1 - _FLOOR)
                weights[..., label_set.id_of(name)] = p / (1 - p)
        weights[~view.stack.valid] = 1.0
        return weights / weights.sum(axis=2, keepdims=True)

    # -- persistence -------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the detectors as a model folder, their HMP2D in the sub-folder ``hmp2d``."""
        arrays = {}
        for i, clf in enumerate(self.classifiers.values()):
            arrays.update({f"class{i}_{k}": v for k, v in clf.to_arrays().items()})
        params = {
            "kind": self.kind,
            "classes": list(self.classifiers),
            "sizes": [[float(v) for v in self.sizes[c]] for c in self.classifiers],
            "classifier": next(iter(self.classifiers.values())).get_params(),
        }
        parts = {} if self.hmp is None else {"hmp2d": self.hmp}
        save_model(path, kind=KIND, kind_version=KIND_VERSION, params=params, arrays=arrays, parts=parts)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ImageDetectors":
        """Read detectors written by :meth:`save`; a foreign or corrupt folder raises ModelFileError."""
        data = load_model(path, kind=KIND, max_kind_version=KIND_VERSION, params_schema=PARAMS_SCHEMA)
        params = data.params
        if len(params["sizes"]) != len(params["classes"]):
            raise data.error(f"{len(params['sizes'])} window sizes for {len(params['classes'])} classes")
        classifiers = {}
        for i, name in enumerate(params["classes"]):
            prefix = f"class{i}_"
            arrays = {k[len(prefix) :]: v for k, v in data.arrays.items() if k.startswith(prefix)}
            classifiers[name] = VoxelClassifier.from_arrays(arrays, params["classifier"])
        hmp = None
        if params["kind"] == "hmp2d":
            folder = data.sub_folder("hmp2d")
            if not folder.is_dir():
                raise data.error("the HMP2D dictionaries (hmp2d/) are missing")
            hmp = HMP2D.load(folder)
        try:
            return cls(params["kind"], classifiers, dict(zip(params["classes"], params["sizes"])), hmp=hmp)
        except InvalidInputError as exc:
            raise data.error(f"inconsistent image detectors ({exc})") from None


def cell_maps(view: FrameView, kind: str, hmp: HMP2D | None) -> _CellMaps:
    """The feature map of ``kind`` of a view (HMP2D codes max pooled, histograms summed)."""
    if kind == "hmp2d":
        return _CellMaps(hmp.code_map(view.stack), "max")
    return _CellMaps(_hog_map(view.stack), "sum")


def _paint(view: FrameView, windows: _Windows, p: np.ndarray, extent: float) -> np.ndarray:
    """Each pixel's best ``p`` over the windows that hold it at a depth near the window's.

    The windows are taken a depth band at a time (bands of half the class's ``extent``): in a band
    they have about one size, so the best window over every pixel is one max filter (a grey
    dilation) of the windows' probabilities at their centres, kept where the pixel's depth lies
    within half the extent of the band.
    """
    h, w = view.stack.shape
    out = np.full((h, w), _PAINT_MIN, np.float32)
    depth = view.depth
    keep = np.flatnonzero(p > _PAINT_MIN)
    band = extent / 2
    bands = np.floor(windows.depth[keep] / band).astype(np.int64)
    for b in np.unique(bands):
        chosen = keep[bands == b]
        centres = np.zeros((h, w), np.float32)
        np.maximum.at(centres, (windows.rows[chosen], windows.cols[chosen]), p[chosen].astype(np.float32))
        size = (int(np.median(windows.width[chosen])) | 1, int(np.median(windows.height[chosen])) | 1)
        best = cv2.dilate(centres, cv2.getStructuringElement(cv2.MORPH_RECT, size))
        near = (depth >= (b - 1) * band) & (depth <= (b + 2) * band)
        np.maximum(out, np.where(near, best, 0.0), out=out)
    return out


# --------------------------------------------------------------------------- training


def image_window_size(size3d: np.ndarray) -> np.ndarray:
    """A class's image window (width, height) in metres from its 3D window (x, y, z)."""
    size3d = np.asarray(size3d, np.float64)
    return np.array([max(size3d[0], size3d[1]), size3d[2]])


def _instances(view: FrameView, min_pixels: int) -> list[tuple[int, int, np.ndarray]]:
    """(instance, label, pixel coordinates) of the instances well inside the view."""
    inst = view.fields["instance"]
    label = view.fields["label"]
    out = []
    h, w = inst.shape
    for i in np.unique(inst[inst > 0]):
        where = np.argwhere(inst == i)
        if len(where) < min_pixels:
            continue
        (r0, c0), (r1, c1) = where.min(axis=0), where.max(axis=0)
        if r0 == 0 or c0 == 0 or r1 == h - 1 or c1 == w - 1:  # cut by the image border
            continue
        out.append((int(i), int(label[where[0, 0], where[0, 1]]), where))
    return out


def _view_examples(
    view: FrameView,
    maps: _CellMaps,
    target: int,
    size: np.ndarray,
    rng: np.random.Generator,
    negatives: int,
    scorer: VoxelClassifier | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Window features and 0/1 targets of the class ``target`` in one training view.

    Positives are centred on the class's instances (and one pixel step off); negatives are
    grid windows whose centre is on no instance of the class: drawn at random, or, with a
    ``scorer``, the best-scoring ones (hard negatives; then no positives are returned).
    """
    features, ys = [], []
    rows, cols, depths = [], [], []
    for _, label, where in _instances(view, 30) if scorer is None else ():
        if label != target:
            continue
        r, c = (where.min(axis=0) + where.max(axis=0)) / 2
        z = float(np.median(view.depth[where[:, 0], where[:, 1]]))
        for dr, dc in ((0, 0), (-_STEP, 0), (_STEP, 0), (0, -_STEP), (0, _STEP)):
            rows.append(r + dr)
            cols.append(c + dc)
            depths.append(z)
    if rows:
        pos = _windows_at(view, np.array(rows), np.array(cols), np.array(depths), size)
        features.append(_window_features(maps, pos))
        ys.append(np.ones(len(rows), np.int64))
    grid = _grid_windows(view, size)
    candidates = np.flatnonzero(view.fields["label"][grid.rows, grid.cols] != target)
    if len(candidates):
        if scorer is None:
            chosen = rng.choice(candidates, size=min(negatives, len(candidates)), replace=False)
        else:
            sub = _Windows(*(getattr(grid, f)[candidates] for f in ("rows", "cols", "depth", "height", "width")))
            chosen = candidates[np.argsort(-_window_scores(maps, sub, scorer))[:negatives]]
        neg = _Windows(*(getattr(grid, f)[chosen] for f in ("rows", "cols", "depth", "height", "width")))
        features.append(_window_features(maps, neg))
        ys.append(np.zeros(len(chosen), np.int64))
    return features, ys


def _examples(
    views: Sequence[FrameView],
    kind: str,
    hmp: HMP2D | None,
    targets: dict[str, int],
    sizes: dict[str, np.ndarray],
    random_state: int,
    negatives: int,
    scorers: dict[str, VoxelClassifier] | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every class's window features and targets over the training views (:func:`_view_examples`);
    classes without a window are left out.

    One view's cell maps are held at a time (a few hundred MB each at 640 x 480), so memory does
    not grow with the number of frames; each view and class draws from its own random stream.
    """
    gathered = {name: ([], []) for name in targets}
    for i, view in enumerate(views):
        maps = cell_maps(view, kind, hmp)
        for j, (name, target) in enumerate(targets.items()):
            rng = np.random.default_rng([random_state, i, j])
            scorer = None if scorers is None else scorers[name]
            features, ys = _view_examples(view, maps, target, sizes[name], rng, negatives, scorer)
            gathered[name][0].extend(features)
            gathered[name][1].extend(ys)
    return {
        name: (np.concatenate(features), np.concatenate(ys)) for name, (features, ys) in gathered.items() if features
    }


def train_detectors(
    frames: Sequence[RGBDFrame],
    label_set: LabelSet,
    window_sizes: dict[str, np.ndarray],
    *,
    kind: str = "hmp2d",
    hmp: HMP2D | None = None,
    negatives_per_view: int = 20,
    C: float = 1.0,
    random_state: int = 0,
    log: Callable[[str], None] | None = None,
) -> ImageDetectors:
    """Train one detector per class on annotated RGB-D frames (synthetic captures).

    Parameters
    ----------
    frames : sequence of RGBDFrame
        Colour frames with ``label`` and ``instance`` fields (``capture(return_frames=True)``).
    label_set : LabelSet
        Gives the ids of the ``label`` field.
    window_sizes : dict of str -> ndarray, shape (3,)
        The classes to detect and their 3D windows (a scene model's ``window_sizes``).
    kind : {"hmp2d", "hog"}
    hmp : HMP2D, optional
        For ``"hmp2d"``: a one-layer HMP2D over ``(("gray",), ("depth",))``; fitted on the
        frames here when not fitted yet (default :class:`HMP2D` with ``random_state``).
    negatives_per_view : int, default 20
        Random negatives per frame and class, and as many hard negatives in the second round.
    C : float
        SVM regularisation.
    """
    say = log or (lambda message: None)
    if kind not in FEATURE_KINDS:
        raise InvalidInputError(f"unknown detector features {kind!r}; kinds are {', '.join(FEATURE_KINDS)}")
    frames = list(frames)
    if not frames:
        raise InvalidInputError("no frames to train image detectors on")
    missing = [n for n in ("label", "instance") if any(n not in f.fields for f in frames)]
    if missing:
        raise InvalidInputError(f"training frames need per-pixel {' and '.join(missing)} fields")
    views = [frame_view(f) for f in frames]
    if kind == "hmp2d":
        hmp = HMP2D(random_state=random_state) if hmp is None else hmp
        if hmp.n_layers != 1:
            raise InvalidInputError("detectors pool one-layer HMP2D codes; give an HMP2D with one layer")
        if not hasattr(hmp, "dictionaries_"):
            say(f"  HMP2D dictionaries from {len(views)} frames")
            hmp.fit([v.stack for v in views])
    sizes = {name: image_window_size(size3d) for name, size3d in window_sizes.items()}
    targets = {name: label_set.id_of(name) for name in window_sizes}
    first = _examples(views, kind, hmp, targets, sizes, random_state, negatives_per_view)
    seen = {}
    for name in targets:
        x, y = first.get(name, (None, np.zeros(0)))
        if y.sum() < 2:
            say(f"  {name}: {int(y.sum())} instances seen in the frames, no detector")
            continue
        # The first SVM only searches for hard negatives: no held-out calibration for it.
        seen[name] = VoxelClassifier(C=C, calibration_cv=0, random_state=random_state).fit(x, y)
    if not seen:
        raise InvalidInputError("no class was seen often enough in the frames to train a detector")
    hard = _examples(
        views, kind, hmp, {n: targets[n] for n in seen}, sizes, random_state + 1, negatives_per_view, scorers=seen
    )
    classifiers = {}
    for name in seen:
        (x, y), (hard_x, hard_y) = first[name], hard.get(name, (np.zeros((0, first[name][0].shape[1])), np.zeros(0)))
        y_all = np.concatenate([y, hard_y])
        clf = VoxelClassifier(C=C, random_state=random_state).fit(np.concatenate([x, hard_x]), y_all)
        # Calibrated at equal priors, as the voxel classifiers' half-positive windows are: a
        # window's probability then says how much it looks like the class, not how rare the class is.
        clf.shift_prior(np.log((y_all == 0).sum() / y_all.sum()))
        say(f"  {name}: {int(y.sum())} positive windows, {int((y == 0).sum()) + len(hard_y)} negatives")
        classifiers[name] = clf
    return ImageDetectors(kind, classifiers, {n: sizes[n] for n in classifiers}, hmp=hmp if kind == "hmp2d" else None)
