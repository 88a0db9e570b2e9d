"""Label every point of a scene: HMP3D voxel classifiers on segmented blobs, then the voxel MRF.

HMP3D section V.A.1, as a function of a cloud and a trained :class:`~scenelabel.learn.model.SceneModel`:

1. surface normals where the cloud has none;
2. level the scene: the ground plane (RANSAC, or given) becomes z = 0, up is +z;
3. remove the ground and cut what stands on it into isolated blobs of voxels (26-connected
   components of the occupied voxels of a ``voxel_size`` grid); in floor mode a blob whose top
   stands higher than seats do has the furniture drawn up to it (chairs at a table) cut away
   (:func:`cut_drawn_up`);
4. evaluate every furniture classifier on each blob: a window of the class's size, centred on
   the blob in x/y and at its mid-height (as the training windows are centred on objects),
   turned along the blob's principal axis and across it (the better response counts); the
   responses go to all the blob's voxels, and a blob wider than one object of a class has that
   class's window slid over it (:mod:`scenelabel.scene.blob_windows`);
5. where a blob may be a table or a coffee table, find its top (the highest large horizontal
   surface), cut the voxels above the top into blobs the same way, and those further where
   their points part (objects a few millimetres apart share voxels), and evaluate the tabletop
   classifiers on them, their windows standing on the top; a blob whose top holds objects so
   recognised, each the size of its class, is read as the table, and one with a back rising
   along its top's edge as a seat; blobs under a table's top (its legs or base, parted from it
   where the top hid its own underside) are the table (:mod:`scenelabel.scene.tables`);
6. turn the responses into a distribution over background + classes per voxel and minimise the
   MRF of equations 1-3 over the occupied voxels; every point takes its voxel's label, except
   the points of a support's voxels that lie above its surface's noise (the lowest centimetres
   of what stands there), which take the label of what stands above them
   (:mod:`scenelabel.scene.contacts`).

A second mode, ``"tabletop"``, is for a view of a table top without a floor (a single Kinect
frame such as those of mOSD): the dominant plane is the support, its points are ``table``, and
the blobs above it get the tabletop classifiers.

:func:`label_scene` runs the steps as stage functions, each of which can be called alone:
:func:`level_scene` (2), :func:`scene_normals` (1), :func:`voxelize_scene` and
:func:`~scenelabel.geometry.segment.blobs` (3), :func:`classify_blobs` (4, 5),
:func:`voxel_data_term` and the MRF (6); the seconds of each are in the labelling's ``timings``.

Memory stays proportional to the number of points: per-point arrays are a few columns wide and
the windows are voxelised and coded a few at a time.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.geometry.normals import SCENE_NORMALS_K, SCENE_NORMALS_SPACING, orient_outward, surface_normals
from scenelabel.geometry.planes import NoPlaneFoundError, Plane, find_ground_plane, fit_plane_ransac, level_transform
from scenelabel.geometry.segment import blobs as segment_blobs
from scenelabel.geometry.segment import split_blob
from scenelabel.geometry.voxelize import MAX_VOXELS_PER_AXIS, voxelize
from scenelabel.learn.model import SUPPORT_CLASSES, SceneModel
from scenelabel.scene.blob_windows import BlobWindows, blob_placement
from scenelabel.scene.contacts import Contacts, find_contacts
from scenelabel.scene.fusion import image_evidence
from scenelabel.scene.mrf import PAPER_ALPHA, PAPER_EPSILON, data_term, label_voxels_mrf
from scenelabel.scene.tables import (
    CLUSTER_SIZE,
    SEAT_HEIGHT,
    above_top,
    cut_at_top,
    favour,
    fits,
    flat_levels,
    has_back,
    is_object,
    leg_of_table,
    piece_radius,
    surrounded,
    table_top,
    tops_at_level,
)
from scenelabel.types import LabelSet, PointCloud, RGBDFrame, VoxelGrid, as_point_cloud

MODES = ("floor", "tabletop")
# Up in the input when no hint is given: +z, or the camera's -y for a single organised frame
# (a Kinect camera frame: x right, y down, z forward).
_UP = (0.0, 0.0, 1.0)
_CAMERA_UP = (0.0, -1.0, 0.0)
# A table's top seen in one frame spans at most this (metres, its longer side as support_span
# measures it; `scenelabel info` prints 1.04-1.30 m for mOSD's frames), where a floor seen from a
# robot's or a person's height runs on for metres (2.95 m in PCL's organised floor frame).
_TABLE_SPAN = 2.0
# The support of an organised frame is told apart on this many of its points at most.
_SPAN_SAMPLE = 50_000

# Lambda for models that do not carry one: chosen on validation scenes (see label_scene's Notes).
DEFAULT_LAMBDA = 3.0

# The ground without a floor plane ("min-z", or a scan without its floor) lies at this
# percentile of the heights: the lowest points less a few strays.
_LOWEST_PERCENTILE = 0.1
# Smallest probability any label keeps, so that -ln p stays finite in the MRF data term.
PROBABILITY_FLOOR = 1e-4
OBJECT_LABEL = "object"
"""The label of things that stand on the ground or a support but fit none of the model's classes."""
_OBJECT_COLOR = (150, 120, 200)

# Metres of the surroundings that pictures show around what was labelled, per mode.
_FRAME_MARGIN = {"floor": 0.5, "tabletop": 0.1}


@dataclass
class BlobResult:
    """What the classifiers said about one blob.

    Attributes
    ----------
    voxels : ndarray, shape (B,), int64
        Rows of the scene grid's occupied voxels.
    group : str
        ``"furniture"`` or ``"tabletop"``: which classifiers looked at it.
    probabilities : dict of str -> float
        ``p_vox(class | window)`` of each classifier of the group (best of the tried yaws).
    label : str
        The most likely label of the blob before the MRF (a class or the background name).
    support_height : float
        z (levelled frame, metres) of the surface the windows stood on.
    """

    voxels: np.ndarray
    group: str
    probabilities: dict[str, float]
    label: str
    support_height: float

    def to_dict(self) -> dict:
        """A JSON-ready summary (voxel count instead of the voxel list)."""
        return {
            "n_voxels": int(len(self.voxels)),
            "group": self.group,
            "label": self.label,
            "support_height": round(float(self.support_height), 4),
            "probabilities": {c: round(float(p), 4) for c, p in self.probabilities.items()},
        }


@dataclass
class SceneLabeling:
    """The labelling of one scene.

    Attributes
    ----------
    labels : ndarray, shape (N,), int32
        Final label id per input point (after the MRF when it ran); invalid (non-finite)
        points hold background but are left out of :meth:`points_per_class`.
    labels_unary : ndarray, shape (N,), int32
        Per-point labels from the classifiers alone (each voxel's most likely label).
    label_set : LabelSet
    point_voxel : ndarray, shape (N,), int64
        Scene-grid voxel of each point (-1 for invalid points).
    voxel_probabilities : ndarray, shape (V, L), float32
        The distribution over labels of each occupied voxel, the MRF's evidence.
    voxel_labels_initial, voxel_labels : ndarray, shape (V,), int32
        Voxel labels before and after the MRF.
    voxel_coords : ndarray, shape (V, 3), int32
    voxel_normals : ndarray, shape (V, 3), float32
    voxel_unary : ndarray, shape (V, L), float32
        The MRF's data term (eq. 2).
    mrf_nodes : ndarray, int64
        The voxels that take part in the MRF (all but the ground's in floor mode).
    voxel_size : float
    transform : ndarray, shape (4, 4)
        The levelling transform applied to the input (input -> levelled frame).
    energy_initial, energy_final : float or None
        MRF energy (eq. 1) of the classifiers' labelling and of the MRF's; None without MRF.
    blobs : list of BlobResult
    timings : dict of str -> float
        Seconds per stage, and ``total``.
    mode : str
    image : dict or None
        How the image evidence was made (alpha, frames, seconds), None without it.
    voxel_image_unary : ndarray, shape (V, L), float32, optional
        The image term alone: ``-mean ln p_im`` over each voxel's points.
    mrf_params : (float, float)
        The lambda and epsilon the MRF ran with.
    contacts : Contacts
        Points of the supports' voxels above their surfaces (the feet of what stands there),
        which take the label of what stands above them (:mod:`scenelabel.scene.contacts`).
    """

    labels: np.ndarray
    labels_unary: np.ndarray
    label_set: LabelSet
    point_voxel: np.ndarray
    voxel_probabilities: np.ndarray
    voxel_labels_initial: np.ndarray
    voxel_labels: np.ndarray
    voxel_coords: np.ndarray
    voxel_normals: np.ndarray
    voxel_unary: np.ndarray
    mrf_nodes: np.ndarray
    voxel_size: float
    transform: np.ndarray
    energy_initial: float | None
    energy_final: float | None
    blobs: list[BlobResult] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    mode: str = "floor"
    image: dict | None = None
    voxel_image_unary: np.ndarray | None = None
    mrf_params: tuple[float, float] = (DEFAULT_LAMBDA, PAPER_EPSILON)
    contacts: Contacts = field(default_factory=Contacts.empty)

    def point_labels(self, voxel_labels: np.ndarray) -> np.ndarray:
        """Per-point labels, shape (N,), int32, from per-voxel ones: each point takes its voxel's,
        the supports' contact points that of what stands on them."""
        return _point_labels(voxel_labels, self.point_voxel, self.label_set.background, self.contacts)

    @property
    def probabilities(self) -> np.ndarray:
        """Per-point distribution over labels, shape (N, L), float32 (invalid points: background)."""
        out = np.zeros((len(self.point_voxel), len(self.label_set)), dtype=np.float32)
        valid = self.point_voxel >= 0
        out[valid] = self.voxel_probabilities[self.point_voxel[valid]]
        out[~valid, self.label_set.background] = 1.0
        return out

    @property
    def point_blobs(self) -> np.ndarray:
        """Per-point blob id, shape (N,), int32: the index into :attr:`blobs` (and the summary's
        ``blobs``) of the blob holding the point's voxel, -1 for none (ground, specks, invalid).

        An object on a table top is a blob of its own inside the table's blob and comes after it
        in :attr:`blobs`, so its points carry the object's id and the table keeps the rest.
        """
        voxel_blob = np.full(len(self.voxel_labels) + 1, -1, dtype=np.int32)  # the last entry: invalid points
        for i, blob in enumerate(self.blobs):
            voxel_blob[blob.voxels] = i
        return voxel_blob[self.point_voxel]

    def with_mrf(self, *, lam: float, epsilon: float = PAPER_EPSILON) -> "SceneLabeling":
        """The same classifier evidence through the MRF with other parameters (a new labelling)."""
        final, e0, e1 = _solve(
            self.voxel_coords,
            self.voxel_normals,
            self.voxel_unary,
            self.mrf_nodes,
            self.voxel_labels_initial,
            lam,
            epsilon,
        )
        return replace(
            self,
            labels=self.point_labels(final),
            voxel_labels=final,
            energy_initial=e0,
            energy_final=e1,
            mrf_params=(lam, epsilon),
        )

    def with_image(self, log_probabilities: np.ndarray, *, alpha: float | None = None) -> "SceneLabeling":
        """The same voxel evidence with other image evidence, ``ln p_im`` per input point (N, L).

        ``alpha`` defaults to the one this labelling used (else the paper's).
        """
        log_p = np.asarray(log_probabilities, dtype=np.float64)
        if log_p.shape != (len(self.point_voxel), len(self.label_set)):
            raise InvalidInputError(
                f"image log probabilities must have shape ({len(self.point_voxel)}, {len(self.label_set)}), "
                f"got {log_p.shape}"
            )
        valid = self.point_voxel >= 0
        voxel_image = data_term(self.point_voxel[valid], len(self.voxel_labels), log_p[valid])
        alpha = float((self.image or {}).get("alpha", PAPER_ALPHA)) if alpha is None else alpha
        return replace(self, voxel_image_unary=voxel_image.astype(np.float32)).with_image_weight(alpha)

    def with_image_weight(self, alpha: float, *, use_mrf: bool = True) -> "SceneLabeling":
        """The same evidence with the voxel term weighted ``alpha`` against the image term (eq. 2).

        ``alpha = 0`` labels from the image detectors alone (the HMP2D row of Table I), 1 from
        the voxel classifiers alone.
        """
        if self.voxel_image_unary is None:
            raise InvalidInputError("this labelling has no image evidence to weigh")
        unary = _unary(self.voxel_probabilities.astype(np.float64), self.voxel_image_unary.astype(np.float64), alpha)
        initial = np.argmin(unary, axis=1).astype(np.int32)
        final, e0, e1 = initial, None, None
        if use_mrf:
            final, e0, e1 = _solve(
                self.voxel_coords, self.voxel_normals, unary, self.mrf_nodes, initial, *self.mrf_params
            )
        return replace(
            self,
            labels=self.point_labels(final),
            labels_unary=self.point_labels(initial),
            voxel_labels_initial=initial,
            voxel_labels=final,
            voxel_unary=unary.astype(np.float32),
            energy_initial=e0,
            energy_final=e1,
            image={**(self.image or {}), "alpha": float(alpha)},
        )

    def points_per_class(self, labels: np.ndarray | None = None) -> dict[str, int]:
        """Number of valid points of each label name (final labels unless others are given).

        Invalid (non-finite) input points are not counted: they have no place and no class,
        although ``labels`` must hold a value for them; :meth:`summary` counts them apart.
        """
        labels = self.labels if labels is None else labels
        counts = np.bincount(labels[self.point_voxel >= 0], minlength=len(self.label_set))
        return {name: int(counts[i]) for i, name in enumerate(self.label_set.names)}

    def summary(self) -> dict:
        """A JSON-ready summary: points per class (valid points only), invalid points, seconds per
        stage, energies, blobs."""
        return {
            "mode": self.mode,
            "n_points": int(len(self.labels)),
            "n_valid_points": int((self.point_voxel >= 0).sum()),
            "n_invalid_points": int((self.point_voxel < 0).sum()),
            "n_voxels": int(len(self.voxel_labels)),
            "voxel_size": float(self.voxel_size),
            "points_per_class": self.points_per_class(),
            "points_per_class_without_mrf": self.points_per_class(self.labels_unary),
            "energy_initial": self.energy_initial,
            "energy_final": self.energy_final,
            "seconds": {k: round(v, 4) for k, v in self.timings.items()},
            "blobs": [b.to_dict() for b in self.blobs],
            "transform": np.asarray(self.transform).round(6).tolist(),
            "image_evidence": self.image,
        }

    def to_open3d(self, cloud: PointCloud | np.ndarray):
        """The labelled ``cloud`` as an ``open3d.geometry.PointCloud`` in class colours.

        ``labels`` (ids, ``label_set.names`` names them) and :attr:`probabilities` are the same
        result as plain arrays, one row per input point.
        """
        cloud = as_point_cloud(cloud)
        if len(cloud) != len(self.labels):
            raise InvalidInputError(f"the cloud has {len(cloud)} points but the labelling {len(self.labels)}")
        return cloud.to_open3d(colors=self.label_set.colors_of(self.labels))

    @staticmethod
    def output_paths(out_dir: str | os.PathLike, name: str) -> dict[str, Path]:
        """Where :meth:`write` puts the files of scene ``name``: ``ply``, ``summary``, ``png``, ``html``."""
        out = Path(out_dir)
        return {
            kind: out / f"{name}{suffix}"
            for kind, suffix in (
                ("ply", ".labelled.ply"),
                ("summary", ".summary.json"),
                ("png", ".png"),
                ("html", ".html"),
            )
        }

    def framed(self, levelled_xyz: np.ndarray) -> np.ndarray:
        """Indices of the points a picture of the labelling frames, shape (M,), ascending.

        In floor mode: what stands on the ground and half a metre around it; in tabletop mode:
        the support and its objects (every point not labelled background) and 10 cm around them.
        Both as an x/y box in the levelled frame (:func:`scenelabel.eval.render.frame_points`).

        Parameters
        ----------
        levelled_xyz : ndarray, shape (N, 3)
            The input's points through :attr:`transform`.
        """
        from scenelabel.eval.render import frame_points

        if self.mode == "floor":
            standing = np.zeros(len(self.voxel_labels) + 1, dtype=bool)  # the last entry: invalid points
            standing[self.mrf_nodes] = True
            keep = standing[self.point_voxel]
        else:
            keep = self.labels != self.label_set.background
        return frame_points(levelled_xyz, keep, margin=_FRAME_MARGIN[self.mode])

    def write(
        self, out_dir: str | os.PathLike, name: str, cloud: PointCloud, *, probabilities: bool = False
    ) -> dict[str, Path]:
        """Write the labelling of ``cloud`` as four files in ``out_dir``, which land together
        (:func:`~scenelabel.io.atomic.output_unit`): all four or, after an error, none.

        ``<name>.labelled.ply`` (the input's finite points in their order and frame, as PLY cannot
        hold NaN; red/green/blue the class colours, ``label`` the class id, ``blob`` the
        :attr:`point_blobs` id, the scan colours as ``scan_red``...; with ``probabilities`` also
        ``prob_<class>``, float32, each point's :attr:`probabilities`; the class names in the
        header, read back by :func:`scenelabel.io.ply.read_ply_label_set`),
        ``<name>.summary.json`` (:meth:`summary` plus the class names), ``<name>.png`` (four
        views of the levelled scene, framing what was labelled: :meth:`framed`) and
        ``<name>.html`` (an interactive 3D view, offline, starting on the same frame, with the
        scan's colours when the cloud has them).

        Returns
        -------
        dict of str -> Path
            ``ply``, ``summary``, ``png``, ``html``.
        """
        from scenelabel.eval.html import write_html_view
        from scenelabel.eval.render import class_legend, render_views
        from scenelabel.eval.report import write_json
        from scenelabel.geometry.planes import transform_cloud
        from scenelabel.io.atomic import output_unit
        from scenelabel.io.ply import write_ply

        if len(cloud) != len(self.labels):
            raise InvalidInputError(f"the cloud has {len(cloud)} points but the labelling {len(self.labels)}")
        paths = self.output_paths(out_dir, name)
        summary = {"scene": name, "classes": list(self.label_set.names), **self.summary()}
        finite = cloud.finite_mask()
        fields = {"label": self.labels.astype(np.int32), "blob": self.point_blobs}
        if probabilities:
            # Property names are single words: "coffee mug" becomes prob_coffee_mug.
            fields.update(
                {
                    "prob_" + re.sub(r"\W", "_", label): column
                    for label, column in zip(self.label_set.names, self.probabilities.T)
                }
            )
        level = transform_cloud(PointCloud(cloud.xyz, rgb=cloud.rgb), self.transform)
        counts = {k: v for k, v in summary["points_per_class"].items() if v}
        title = f"{name}: " + ", ".join(
            f"{k} {v}" for k, v in counts.items() if k != self.label_set.names[self.label_set.background]
        )
        view = self.framed(level.xyz)
        with output_unit(paths.values()) as staged:
            write_ply(staged[paths["ply"]], cloud.with_fields(**fields).select(finite), labels=self.label_set)
            write_json(staged[paths["summary"]], summary)
            render_views(
                level.select(view),
                self.label_set.colors_of(self.labels[view]),
                staged[paths["png"]],
                title=title[:160],
                legend=class_legend(self.label_set, self.labels[view]),
            )
            write_html_view(level, self.labels, self.label_set, staged[paths["html"]], summary=summary, focus=view)
        return paths


def resolve_mode(
    cloud: PointCloud, mode: str = "auto", up_hint: Sequence[float] | None = None
) -> tuple[str, tuple[float, ...]]:
    """The labelling mode and up hint :func:`label_scene` uses for ``cloud``.

    Parameters
    ----------
    cloud : PointCloud
    mode : {"auto", "floor", "tabletop"}
        ``"auto"`` is floor for a cloud fused from many views; for an organised (single-frame)
        cloud it is tabletop, unless the frame's largest plane spans more than a table's top
        (:data:`_TABLE_SPAN`): a frame of a room's floor.
    up_hint : (3,) float, optional
        Kept when given; else the camera's -y for an organised cloud, +z for any other.

    Returns
    -------
    mode : str
        ``"floor"`` or ``"tabletop"``.
    up_hint : tuple of float
    """
    if mode == "auto":
        mode = auto_mode(cloud)[0]
    if mode not in MODES:
        raise InvalidInputError(f"unknown labelling mode {mode!r}; modes are auto, {', '.join(MODES)}")
    if up_hint is None:
        up_hint = _CAMERA_UP if cloud.is_organized else _UP
    return mode, tuple(up_hint)


def auto_mode(cloud: PointCloud) -> tuple[str, float | None]:
    """The mode ``"auto"`` takes for ``cloud`` (see :func:`resolve_mode`), and for an organised
    cloud the span of its largest plane (:func:`support_span`) that decides it (else None)."""
    if not cloud.is_organized:
        return "floor", None
    span = support_span(cloud.xyz)
    return ("tabletop" if span <= _TABLE_SPAN else "floor"), span


def support_span(xyz: np.ndarray, tolerance: float = 0.01) -> float:
    """The longer side (metres) of the largest plane among the points, as tabletop mode finds its
    support (RANSAC within ``tolerance``), measured between its 1st and 99th percentiles.

    Returns 0 when the points hold no plane.
    """
    finite = xyz[np.isfinite(xyz).all(axis=1)]
    sample = finite[:: max(1, len(finite) // _SPAN_SAMPLE)]
    try:
        plane, inliers = fit_plane_ransac(sample, distance_threshold=tolerance, random_state=0)
    except NoPlaneFoundError:
        return 0.0
    # Two directions in the plane.
    axes = np.linalg.svd(plane.normal[None, :])[2][1:]
    flat = sample[inliers] @ axes.T
    return float((np.percentile(flat, 99, axis=0) - np.percentile(flat, 1, axis=0)).max())


def label_scene(
    cloud: PointCloud | np.ndarray,
    model: SceneModel,
    *,
    mode: str = "floor",
    ground: str | Plane | None = None,
    up_hint: Sequence[float] | None = None,
    voxel_size: float | None = None,
    use_mrf: bool = True,
    image_log_probabilities: np.ndarray | None = None,
    frames: Sequence[RGBDFrame] | None = None,
    use_images: bool = True,
    alpha: float | None = None,
    epsilon: float = PAPER_EPSILON,
    lam: float | None = None,
    ground_tolerance: float = 0.02,
    min_blob_voxels: int = 15,
    normals_k: int = SCENE_NORMALS_K,
    normals_method: str = "auto",
    other_objects: bool = True,
    random_state: int | None = 0,
    log: Callable[[str], None] | None = None,
) -> SceneLabeling:
    """Label every point of ``cloud`` with the classes of ``model``.

    Parameters
    ----------
    cloud : PointCloud, (N, 3) or (N, 6) array, or open3d.geometry.PointCloud
        The scene in metres (arrays: ``x y z [r g b]``, see
        :func:`~scenelabel.types.as_point_cloud`). Non-finite points are allowed (organised clouds) and come out
        background. Normals are used when present (NaN rows are re-estimated with the rest),
        otherwise estimated (oriented toward ``cloud.viewpoint`` when it has one).
    model : SceneModel
    mode : {"floor", "tabletop", "auto"}
        ``"floor"``: a room; furniture stands on the ground, tabletop objects on tables.
        ``"tabletop"``: a view of a table top; the dominant plane is the support (``table``).
        ``"auto"``: tabletop for an organised (single-frame) cloud whose largest plane is no
        larger than a table's top, floor otherwise, as ``scenelabel label`` does
        (:func:`resolve_mode`).
    ground : None, "auto", "min-z" or Plane
        The plane things stand on (the floor, or the support in tabletop mode). None and
        ``"auto"`` find it by RANSAC (the lowest large plane facing ``up_hint`` with little
        under it in floor mode, else, in a room scanned without its floor, the lowest points;
        the largest plane, facing the sensor, in tabletop mode); ``"min-z"`` takes the scene as
        already level with the plane at the lowest z (0.1st percentile, against stray points);
        a :class:`Plane` is used as given.
    up_hint : (3,) float, optional
        Roughly which way is up in the input (for a Kinect camera frame, ``(0, -1, 0)``).
        Default +z, or the camera's -y for an organised cloud.
    voxel_size : float, optional
        Edge of the scene grid (segmentation and MRF), metres; default 0.02 in floor mode and
        0.01 in tabletop mode (close-range views of small objects).
    use_mrf : bool, default True
        Minimise the MRF; False keeps the classifiers' labelling.
    image_log_probabilities : ndarray, shape (N, L), optional
        ``ln p_im(y | x)`` per input point from RGB-D image detectors (eq. 2), in label-id
        order. Without it, a model with image detectors makes it from ``frames``, or from the
        cloud itself when it is organised (:func:`scenelabel.scene.fusion.image_evidence`);
        otherwise ``p_im`` is uniform.
    frames : sequence of RGBDFrame, optional
        Posed colour frames of the scene, in the cloud's coordinates, for the image detectors.
    use_images : bool, default True
        False ignores the model's image detectors.
    alpha : float, optional
        Weight of the voxel classifiers against the image detectors (eq. 2): by default the one
        stored with the model (chosen on validation scenes), else the paper's 1/6. Used only
        with image evidence.
    epsilon : float
        The pairwise term's epsilon, the paper's 1/4.
    lam : float, optional
        MRF smoothness weight: by default the model's ``mrf_lambda`` (chosen on validation
        scenes, see :func:`scenelabel.experiments.demo.choose_lambda`), else
        :data:`DEFAULT_LAMBDA`. The paper's is 50 (:data:`~scenelabel.scene.mrf.PAPER_LAMBDA`); see Notes.
    ground_tolerance : float, default 0.02
        Points within this height of the ground (or support) belong to it, metres.
    min_blob_voxels : int, default 15
        Smaller blobs are left to the background.
    normals_k : int, default 20
        Neighbours for estimated normals.
    normals_method : {"auto", "knn", "image"}
        Estimator of missing normals (:func:`scenelabel.geometry.normals.surface_normals`):
        ``"auto"`` takes the image-space one for organised clouds, the k-d tree otherwise.
    other_objects : bool, default True
        Label what stands on the ground or a support but fits none of the classes as
        :data:`OBJECT_LABEL` instead of background, so that objects outside the label set are
        still segmented; the labelling's ``label_set`` then has that label last. On by default:
        on fresh synthetic scenes it changed no known class's figure (distractors, whose truth
        is background, become ``object``), and on mOSD it finds the boxes no class fits.
    random_state : int or None
        Seeds RANSAC.
    log : callable, optional
        Called with a line of progress per stage.

    Returns
    -------
    SceneLabeling

    Notes
    -----
    Combining the one-vs-rest classifiers: a region looked at by the classifiers of a set S
    (the furniture classes for a blob on the ground, the tabletop classes for a blob on a table)
    gets, for each class c of S, a weight equal to the odds ``p_c / (1 - p_c)`` and background
    the weight 1, normalised to sum to one; classes outside S get only the floor probability.
    This is the posterior of "at most one of the classes is present" when the classifiers are
    independent detectors. Regions no classifier looked at (ground, specks) are background.
    Within a region all points share the distribution, so the data term's mean over a voxel's
    points (eq. 2) is that distribution's log. Without RGB-D image detections ``p_im`` is uniform
    and ``alpha`` is taken as 1: with a uniform ``p_im`` its only effect would be to scale the
    voxel term down by a constant against the pairwise term.

    The paper's lambda = 50 does not carry over to our voxel grid: with the pairwise weight of
    eq. 3 (normal distances guarded at 0.05) it costs more to cut a small object from the table
    it stands on than all its voxels' evidence gains, and the MRF merges every tabletop object
    into its support. ``scenelabel demo`` therefore chooses lambda on validation scenes made with
    the training library (never its test scenes) and stores it in the model; its report
    (``report.json``, ``lambda_sweep_on_validation``) has the sweep. :data:`DEFAULT_LAMBDA` = 3,
    for models without one, lies in the flat part of the sweeps the demo has printed (lambda
    1.5-3), below where small objects start to merge into their tables.
    The floor's voxels are not MRF nodes
    (the paper removes the ground plane first).
    """
    cloud = as_point_cloud(cloud)
    timer = _StageTimer(log)
    if cloud.rgb is None and model.colour_attributes:
        model = model.without_colour()
        timer.say("  the cloud has no colour: its windows are coded and classified by their shape alone")
    if lam is None:
        lam = DEFAULT_LAMBDA if model.mrf_lambda is None else float(model.mrf_lambda)
    mode, up_hint = resolve_mode(cloud, mode, up_hint)
    voxel_size = _checked_voxel_size(cloud, mode, voxel_size)
    # Level first: estimated normals are then oriented in the levelled frame.
    scene = level_scene(
        cloud, mode, ground=ground, up_hint=up_hint, tolerance=ground_tolerance, rng=random_state, log=timer.say
    )
    timer.lap("level")
    normals, estimated = scene_normals(scene, cloud, method=normals_method, k=normals_k)
    timer.lap("normals")
    grid = voxelize_scene(scene, normals, voxel_size, tolerance=ground_tolerance)
    timer.lap("voxelize")
    found = segment_blobs(grid.voxels, min_voxels=min_blob_voxels, mask=grid.standing)
    if mode == "floor":
        found = cut_drawn_up(grid, scene.xyz, found, tolerance=ground_tolerance, min_blob_voxels=min_blob_voxels)
    timer.lap("segment")
    labels = with_object_label(model.label_set) if other_objects else model.label_set
    image = None
    if image_log_probabilities is None and use_images and model.detectors is not None:
        if frames is not None or (cloud.is_organized and cloud.rgb is not None):
            evidence = image_evidence(cloud, model.detectors, labels, frames)
            image_log_probabilities, image = evidence.log_probabilities, evidence.summary()
            timer.lap("image detectors")
    elif frames is not None and use_images and model.detectors is None:
        timer.say("  the model has no image detectors: the frames are not used (train them with `scenelabel train`)")
    if alpha is None:
        alpha = PAPER_ALPHA if model.mrf_alpha is None else float(model.mrf_alpha)
    # Without a sensor position the estimated normals' signs are arbitrary off the horizontal;
    # the MRF's convexity term needs them outward, so each blob turns its own (see orient_outward).
    outward = scene.viewpoint is None and estimated
    probs, results, contacts = classify_blobs(
        model,
        scene,
        grid,
        found,
        labels,
        mode,
        tolerance=ground_tolerance,
        min_blob_voxels=min_blob_voxels,
        turn_normals=outward,
    )
    timer.lap("classify")
    probs = _floored(probs)
    unary, voxel_image = voxel_data_term(
        probs, grid.voxels.point_voxel, scene.valid, image_log_probabilities, alpha=alpha
    )
    initial = np.argmin(unary, axis=1).astype(np.int32)
    # Section V.A.1: "The ground plane is removed": in floor mode the ground's voxels keep the
    # background and take no part in the MRF (in tabletop mode the support is the table and does).
    nodes = np.flatnonzero(grid.standing) if mode == "floor" else np.arange(len(grid.voxels))
    # The blobs turned their normals in place (grid.cloud holds them): average the turned ones.
    voxel_normals = (
        _mean_normals(grid.cloud.normals, grid.voxels.point_voxel, len(grid.voxels)) if outward else grid.normals
    )
    final, energy_initial, energy_final = initial, None, None
    if use_mrf:
        final, energy_initial, energy_final = _solve(
            grid.voxels.coords, voxel_normals, unary, nodes, initial, lam, epsilon
        )
        timer.lap("mrf")

    full_voxel = np.full(len(cloud), -1, dtype=np.int64)
    full_voxel[scene.valid] = grid.voxels.point_voxel
    contacts = contacts.reindexed(np.flatnonzero(scene.valid))
    return SceneLabeling(
        labels=_point_labels(final, full_voxel, labels.background, contacts),
        labels_unary=_point_labels(initial, full_voxel, labels.background, contacts),
        label_set=labels,
        point_voxel=full_voxel,
        voxel_probabilities=probs.astype(np.float32),
        voxel_labels_initial=initial,
        voxel_labels=final,
        voxel_coords=grid.voxels.coords,
        voxel_normals=voxel_normals,
        voxel_unary=unary.astype(np.float32),
        mrf_nodes=nodes,
        voxel_size=float(voxel_size),
        transform=scene.transform,
        energy_initial=energy_initial,
        energy_final=energy_final,
        blobs=results,
        timings=timer.finish(),
        mode=mode,
        image=None if image_log_probabilities is None else {"alpha": alpha, **(image or {"given": True})},
        voxel_image_unary=None if voxel_image is None else voxel_image.astype(np.float32),
        mrf_params=(lam, epsilon),
        contacts=contacts,
    )


class _StageTimer:
    """Seconds per pipeline stage since the previous one, each also reported to ``log``."""

    def __init__(self, log: Callable[[str], None] | None) -> None:
        self.say = log or (lambda message: None)
        self.timings: dict[str, float] = {}
        self.start = self.clock = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = now - self.clock
        self.clock = now
        self.say(f"  {stage}: {self.timings[stage]:.2f} s")

    def finish(self) -> dict[str, float]:
        """The stages' seconds and ``total``."""
        self.timings["total"] = time.perf_counter() - self.start
        return self.timings


def _checked_voxel_size(cloud: PointCloud, mode: str, voxel_size: float | None) -> float:
    """The scene grid's voxel edge (the mode's default when None), refusing clouds it cannot label."""
    if len(cloud) == 0:
        raise InvalidInputError("cannot label an empty cloud")
    valid = cloud.finite_mask()
    n_valid = int(valid.sum())
    if n_valid == 0:
        raise InvalidInputError(
            f"none of its {len(cloud)} points has finite x y z (a file without x y z fields, "
            "such as a PCD of an image's colours alone, reads as all NaN)"
        )
    if n_valid < 3:
        raise InvalidInputError(f"the cloud has {n_valid} finite points; at least 3 are needed")
    if voxel_size is None:
        voxel_size = 0.02 if mode == "floor" else 0.01
    if not voxel_size > 0:
        raise InvalidInputError(f"voxel_size must be positive metres, got {voxel_size}")
    _check_extent(cloud.xyz[valid].astype(np.float64), voxel_size)
    return voxel_size


@dataclass
class LevelledScene:
    """The finite points of a scene in the levelled frame: the ground (or support) at z = 0, up +z.

    Attributes
    ----------
    valid : ndarray, shape (N,), bool
        The input points with finite coordinates.
    xyz : ndarray, shape (M, 3), float64
        Those points, levelled.
    rgb : ndarray, shape (M, 3), uint8, or None
    transform : ndarray, shape (4, 4)
        Input frame -> levelled frame.
    viewpoint : ndarray, shape (3,), or None
        The sensor position in the levelled frame, when the input gives one.
    """

    valid: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray | None
    transform: np.ndarray
    viewpoint: np.ndarray | None


def level_scene(
    cloud: PointCloud,
    mode: str,
    *,
    ground: str | Plane | None = None,
    up_hint: Sequence[float] = _UP,
    tolerance: float = 0.02,
    rng: int | None = 0,
    log: Callable[[str], None] | None = None,
) -> LevelledScene:
    """The ``level`` stage of :func:`label_scene`: the finite points moved so that the ground
    (floor mode) or the support (tabletop mode) is z = 0 with up along +z.

    ``ground`` is as :func:`label_scene`'s; ``rng`` seeds RANSAC. In floor mode a scene whose
    horizontal planes all have much under them (seats and table tops of a room scanned without
    its floor: :func:`~scenelabel.geometry.planes.find_ground_plane`) is levelled at its lowest
    points instead, level with ``up_hint``, and ``log`` says so.
    """
    valid = cloud.finite_mask()
    xyz = cloud.xyz[valid].astype(np.float64)
    sensor = None
    if cloud.viewpoint is not None and np.isfinite(np.asarray(cloud.viewpoint, dtype=np.float64)[:3]).all():
        sensor = np.asarray(cloud.viewpoint, dtype=np.float64)[:3]
    transform = _levelling(xyz, mode, ground, up_hint, sensor, tolerance, rng, log or (lambda message: None))
    rotation, shift = transform[:3, :3], transform[:3, 3]
    return LevelledScene(
        valid=valid,
        xyz=xyz @ rotation.T + shift,
        rgb=None if cloud.rgb is None else cloud.rgb[valid],
        transform=transform,
        viewpoint=None if sensor is None else rotation @ sensor + shift,
    )


def scene_normals(
    scene: LevelledScene, cloud: PointCloud, *, method: str = "auto", k: int = SCENE_NORMALS_K
) -> tuple[np.ndarray, bool]:
    """The ``normals`` stage: unit normals of the levelled points, (M, 3) float32, and whether
    any were estimated.

    The cloud's own normals are turned into the levelled frame; rows without one (all, when it
    has none) are estimated (:func:`~scenelabel.geometry.normals.surface_normals`, oriented toward
    the sensor when the scene has one).
    """
    rotation = scene.transform[:3, :3]
    normals = None if cloud.normals is None else cloud.normals[scene.valid].astype(np.float64) @ rotation.T
    missing = np.ones(len(scene.xyz), dtype=bool) if normals is None else ~np.isfinite(normals).all(axis=1)
    if missing.any():
        organised = (
            dict(pixels=np.flatnonzero(scene.valid), image_shape=(cloud.height, cloud.width))
            if cloud.is_organized
            else {}
        )
        estimated = surface_normals(
            scene.xyz, method=method, k=k, viewpoint=scene.viewpoint, spacing=SCENE_NORMALS_SPACING, **organised
        )
        normals = estimated if normals is None else np.where(missing[:, None], estimated, normals)
    return np.nan_to_num(normals).astype(np.float32), bool(missing.any())


@dataclass
class SceneGrid:
    """The levelled scene on its voxel grid.

    Attributes
    ----------
    voxels : VoxelGrid
        Occupied voxels with mean ``normal`` and ``count``; ``point_voxel`` maps the levelled points.
    cloud : PointCloud
        The levelled points with colour and normals, which the classifier windows are cut from.
        Its normals are the array :func:`scene_normals` returned, not a copy: where the blobs turn
        their normals outward, windows cut afterwards see them turned.
    above : ndarray, shape (V,), float
        Share of each voxel's points higher than the ground tolerance.
    on_support : ndarray, shape (V,), float
        Share of each voxel's points within the tolerance of z = 0.
    """

    voxels: VoxelGrid
    cloud: PointCloud
    above: np.ndarray
    on_support: np.ndarray

    @cached_property
    def point_index(self) -> "_PointIndex":
        """The points of each voxel, built once for the stages that gather blobs' points."""
        return _PointIndex(self.voxels.point_voxel, len(self.voxels))

    @property
    def standing(self) -> np.ndarray:
        """Mask of the voxels that stand on the ground or support (mostly above it), shape (V,)."""
        return self.above >= 0.5

    @property
    def normals(self) -> np.ndarray:
        """Mean normal per voxel, shape (V, 3), float32."""
        return self.voxels.attributes["normal"]


def voxelize_scene(
    scene: LevelledScene, normals: np.ndarray, voxel_size: float, *, tolerance: float = 0.02
) -> SceneGrid:
    """The ``voxelize`` stage: the levelled points on a ``voxel_size`` grid, and which voxels lie above
    the ground (the ``segment`` stage then cuts those into blobs, :func:`~scenelabel.geometry.segment.blobs`)."""
    xyz = scene.xyz
    cloud = PointCloud(xyz.astype(np.float32), rgb=scene.rgb, normals=normals)
    grid = voxelize(cloud, voxel_size=voxel_size, attributes=("normal", "count"))
    point_voxel, n_vox = grid.point_voxel, len(grid)
    counts = np.bincount(point_voxel, minlength=n_vox).astype(np.float64)
    above = np.bincount(point_voxel, weights=(xyz[:, 2] > tolerance), minlength=n_vox) / counts
    on_support = np.bincount(point_voxel, weights=(np.abs(xyz[:, 2]) <= tolerance), minlength=n_vox) / counts
    return SceneGrid(grid, cloud, above, on_support)


def classify_blobs(
    model: SceneModel,
    scene: LevelledScene,
    grid: SceneGrid,
    found: Sequence[np.ndarray],
    labels: LabelSet,
    mode: str = "floor",
    *,
    tolerance: float = 0.02,
    min_blob_voxels: int = 15,
    turn_normals: bool = False,
) -> tuple[np.ndarray, list[BlobResult]]:
    """The ``classify`` stage: the classifiers' distribution over ``labels`` of every voxel, and the blobs they saw.

    Every blob of ``found`` gets the furniture classifiers (floor mode) or the tabletop ones
    (tabletop mode), standing on z = 0; a blob that comes out a table has the tabletop
    classifiers look at what stands on its top (see the module docstring). In tabletop mode the
    support's voxels are ``table``. Voxels of no blob are background.

    Parameters
    ----------
    found : sequence of ndarray
        The blobs, as rows of ``grid.voxels``'s occupied voxels.
    labels : LabelSet
        The model's label set; with :data:`OBJECT_LABEL` in it, what fits no class is labelled
        that instead of background.
    turn_normals : bool
        Turn each blob's normals outward first (normals estimated without a sensor position);
        they are turned in place in ``grid.cloud.normals``.

    Returns
    -------
    probs : ndarray, shape (V, L), float64
    blobs : list of BlobResult
    contacts : Contacts
        The feet of what stands on the ground (or the support) and on the table tops found, as
        indices of the levelled points (:func:`~scenelabel.scene.contacts.find_contacts`).
    """
    xyz, normals, n_vox = scene.xyz, grid.cloud.normals, len(grid.voxels)
    background = labels.background
    # What stands above the ground or the support and fits no class: background, or "object".
    rest = labels.id_of(OBJECT_LABEL) if OBJECT_LABEL in labels.names else background
    probs = _one_hot(n_vox, len(labels), background)
    group = "furniture" if mode == "floor" else "tabletop"
    index = grid.point_index
    results: list[BlobResult] = []
    sampler = BlobWindows(model, grid.cloud, model.classes_of(group))
    tabletop = model.classes_of("tabletop")
    objects: BlobWindows | None = None  # the tabletop classifiers' windows, made when a table is found
    tables = [c for c in SUPPORT_CLASSES if c in model.classes_of(group)] if mode == "floor" and tabletop else []
    centres = grid.voxels.centers()
    # Contacts reach across the support's top voxel layer from the tolerance's height.
    reach = tolerance + grid.voxels.voxel_size
    # Larger than this is no tabletop object, nor a few touching ones (see CLUSTER_SIZE).
    cluster = np.max([model.window_sizes[c] for c in tabletop], axis=0) * CLUSTER_SIZE if tabletop else None
    contacts = []
    furniture: list[int] = []  # results of the blobs on the ground, by position in ``results``
    tops: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, str]] = []  # the tables' tops and labels
    for voxels in found:
        points = index.points_of(voxels)
        if turn_normals:
            normals[points] = _turned_outward(xyz[points], normals[points], 0.0)
        placement = blob_placement(xyz[points, :2])
        p = sampler.probabilities(xyz[points], 0.0, placement=placement)
        slid = sampler.slide(xyz[points], centres[voxels, :2], 0.0, centred=p, placement=placement)
        top = table_top(xyz[points], normals[points]) if tables else None
        on_top = np.zeros(len(voxels), dtype=bool)
        parts: list[BlobResult] = []
        if top is not None:
            height, lo, hi = top
            on_top = above_top(centres[voxels], height + tolerance, lo, hi)
            bare = {}
            if on_top.any() and not on_top.all():
                # Table classifiers learned bare tables: look again with what stands on the top
                # taken away; the better response counts once something is seen standing there.
                below = index.points_of(voxels[~on_top])
                hidden = above_top(sampler.xyz, height + tolerance, lo, hi)
                bare = sampler.probabilities(xyz[below], 0.0, classes=tables, drop=hidden)
            seen_bare = {c: max(v, bare.get(c, 0.0)) for c, v in p.items()}
            if on_top.any() and max(seen_bare[c] for c in tables) >= 0.5:
                objects = objects or BlobWindows(model, grid.cloud, tabletop)
                parts = _top_parts(
                    objects, grid, index, centres, voxels[on_top], height, labels, rest, min_blob_voxels, turn_normals
                )
                surface = voxels[~on_top][np.abs(centres[voxels[~on_top], 2] - height) <= tolerance]
                around = [surrounded(part, centres, surface) for part, _ in parts]
                standing = [part for (part, _), inside in zip(parts, around) if inside]
                rising = [part for (part, _), inside in zip(parts, around) if not inside]
                # Only what has the top all around it stands on it: a chair's back rises from the
                # edge of its seat, and the seat and legs alone would read as a coffee table.
                if standing:
                    p = seen_bare
                seats = [c for c in p if c not in tables]
                sizes = model.window_sizes
                if has_back(rising, centres, surface) and max((p[c] for c in seats), default=0.0) >= 0.5:
                    # Whatever lies on it, a top with a back along its edge is a seat.
                    p, slid = favour(p, slid, seats)
                elif any(is_object(part, centres, sizes, reach) for part in standing if part.label in tabletop):
                    p, slid = favour(p, slid, tables)
        result, probs[voxels] = _assign(voxels, p, group, 0.0, labels, slid, rest)
        furniture.append(len(results))
        results.append(result)
        if result.label in tables and parts:
            for part, distribution in parts:
                # Larger than any tabletop object (a hutch, a shelf above the top): the table's own.
                if fits(part.voxels, part.support_height, centres, cluster, reach):
                    probs[part.voxels] = distribution
                    results.append(part)
            tops.append((height, lo, hi, probs[voxels[~on_top]].mean(axis=0), result.label))
            contacts.append(
                find_contacts(
                    xyz,
                    index.points_of(voxels[~on_top]),
                    index.points_of(voxels[on_top]),
                    height,
                    tolerance=tolerance,
                    reach=reach,
                )
            )
    for i in furniture:
        results[i] = leg_of_table(results[i], probs, centres, tops, grid.voxels.voxel_size, labels.names[rest])
    support = ~grid.standing
    if mode == "tabletop" and "table" in labels.names:
        support &= grid.on_support >= 0.5
        probs[support] = _one_hot(int(support.sum()), len(labels), labels.id_of("table"))
    ground = find_contacts(
        xyz,
        index.points_of(np.flatnonzero(support)),
        index.points_of(np.flatnonzero(grid.standing)),
        0.0,
        tolerance=tolerance,
        reach=reach,
    )
    return probs, results, Contacts.join([ground, *contacts])


def voxel_data_term(
    probs: np.ndarray,
    point_voxel: np.ndarray,
    valid: np.ndarray,
    image_log_probabilities: np.ndarray | None = None,
    *,
    alpha: float = PAPER_ALPHA,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The MRF's data term (eq. 2) per voxel, shape (V, L), float64, and its image part alone.

    ``probs`` is the voxels' distribution (floored, so that its log is finite); ``point_voxel``
    maps the valid points (``valid``, over the N input points) to voxels. Without image evidence
    the term is ``-ln probs`` (``p_im`` uniform, ``alpha`` taken as 1: see :func:`label_scene`'s
    Notes) and the image part None; with ``image_log_probabilities`` (N, L) each voxel averages
    the mixture over its points. As ``p_vox`` is the voxel's own, that mean splits into
    ``alpha`` times the voxel term plus ``1 - alpha`` times the image part, ``-mean ln p_im``,
    which is returned apart so that :meth:`SceneLabeling.with_image_weight` can re-weigh them.
    """
    voxel_image = None
    if image_log_probabilities is not None:
        log_p_im = np.asarray(image_log_probabilities, dtype=np.float64)
        if log_p_im.shape != (len(valid), probs.shape[1]):
            raise InvalidInputError(
                f"image_log_probabilities must have shape ({len(valid)}, {probs.shape[1]}), got {log_p_im.shape}"
            )
        voxel_image = data_term(point_voxel, len(probs), log_p_im[valid])
    return _unary(probs, voxel_image, alpha), voxel_image


def _unary(probs: np.ndarray, voxel_image: np.ndarray | None, alpha: float) -> np.ndarray:
    """Eq. 2 per voxel: ``-(alpha ln p_vox + (1 - alpha) mean ln p_im)``, or ``-ln p_vox`` without images."""
    voxel_term = data_term(np.arange(len(probs)), len(probs), np.log(probs))
    if voxel_image is None:
        return voxel_term
    if not 0 <= alpha <= 1:
        raise InvalidInputError(f"alpha must be in [0, 1], got {alpha}")
    return alpha * voxel_term + (1 - alpha) * voxel_image


def _solve(coords, normals, unary, nodes, initial, lam, epsilon):
    """MRF labels of all voxels (those outside ``nodes`` keep ``initial``) and the energies."""
    final = initial.copy()
    if len(nodes) == 0:
        return final, 0.0, 0.0
    result = label_voxels_mrf(coords[nodes], normals[nodes], unary[nodes].astype(np.float64), lam=lam, epsilon=epsilon)
    final[nodes] = np.asarray(result.labels, dtype=np.int32)
    return final, float(result.energy_initial), float(result.energy_final)


def _point_labels(voxel_labels: np.ndarray, point_voxel: np.ndarray, background: int, contacts: Contacts) -> np.ndarray:
    """Per-point labels, shape (N,), int32, from voxel labels (background where ``point_voxel`` is -1),
    with the ``contacts`` (indices over the N points) applied."""
    out = np.full(len(point_voxel), background, dtype=np.int32)
    valid = point_voxel >= 0
    out[valid] = voxel_labels[point_voxel[valid]]
    return contacts.apply(out, background)


def _check_extent(xyz: np.ndarray, voxel_size: float) -> None:
    """Refuse clouds no scene grid can hold: every point in one voxel, or a span of absurd size."""
    with np.errstate(over="ignore", invalid="ignore"):
        span = float(np.ptp(xyz, axis=0).max())
    if not span < MAX_VOXELS_PER_AXIS * voxel_size:
        raise InvalidInputError(
            f"the cloud spans {span:.3g} m, more than {MAX_VOXELS_PER_AXIS} voxels of {voxel_size} m; is it in metres?"
        )
    if span < voxel_size:
        raise InvalidInputError(f"all {len(xyz)} finite points lie within one {voxel_size} m voxel; nothing to label")


def cut_drawn_up(
    grid: SceneGrid, xyz: np.ndarray, found: Sequence[np.ndarray], *, tolerance: float, min_blob_voxels: int
) -> list[np.ndarray]:
    """The blobs of ``found`` with the furniture drawn up to a table cut from it, each in its blob's
    place; ``xyz`` are the levelled points.

    The blob's large horizontal surfaces higher than seats are tried from the highest down
    (:func:`~scenelabel.scene.tables.flat_levels`), and those of one height from the largest
    (:func:`~scenelabel.scene.tables.tops_at_level`); the first one a cut holds at is the
    table's top (:func:`~scenelabel.scene.tables.cut_at_top`).
    """
    out = []
    for voxels in found:
        cuts = (
            cut_at_top(grid.voxels, voxels, top, height, tolerance, min_blob_voxels)
            for height, top in _tops_above_seats(grid, xyz, voxels, min_blob_voxels)
        )
        out += next((pieces for pieces in cuts if len(pieces) > 1), [voxels])
    return out


def _tops_above_seats(
    grid: SceneGrid, xyz: np.ndarray, voxels: np.ndarray, min_columns: int
) -> Iterator[tuple[float, np.ndarray]]:
    """A blob's candidate table tops, in the order :func:`cut_drawn_up` tries them: each one's
    height and voxels."""
    points = grid.point_index.points_of(voxels)
    for level in flat_levels(xyz[points], grid.cloud.normals[points], above=SEAT_HEIGHT):
        height = float(np.median(xyz[points[level], 2]))
        for top in tops_at_level(grid.voxels, np.unique(grid.voxels.point_voxel[points[level]]), min_columns):
            yield height, top


def _levelling(
    xyz: np.ndarray,
    mode: str,
    ground: str | Plane | None,
    up_hint: Sequence[float],
    sensor: np.ndarray | None,
    tolerance: float,
    random_state: int | None,
    say: Callable[[str], None],
) -> np.ndarray:
    """The 4 x 4 transform that puts the ground (or the support) at z = 0 with up along +z."""
    up = np.asarray(up_hint, dtype=np.float64)
    if isinstance(ground, Plane):
        return level_transform(ground, up_hint=up)
    if ground == "min-z":
        return level_transform(_lowest_points_plane(xyz, np.array([0.0, 0.0, 1.0])))
    if ground not in (None, "auto"):
        raise InvalidInputError(f"ground must be 'auto', 'min-z' or a Plane, got {ground!r}")
    if mode == "floor":
        try:
            plane, _ = find_ground_plane(xyz, up_hint=up, distance_threshold=tolerance, random_state=random_state)
        except NoPlaneFoundError as exc:
            # A room scanned without its floor (or with too little of it): what stands lowest
            # stands on the ground, level with the up hint.
            plane = _lowest_points_plane(xyz, up)
            say(
                f"  no floor found ({exc}): the ground is taken at the lowest points, "
                f"level with up {plane.normal.round(3).tolist()}"
            )
        return level_transform(plane, up_hint=up)
    try:
        plane, _ = fit_plane_ransac(xyz, distance_threshold=tolerance / 2, random_state=random_state)
    except NoPlaneFoundError as exc:
        raise InvalidInputError(f"cannot level the scene: {exc}; give the ground as 'min-z' if it is level") from None
    # The sensor sees the support's upper side; without one, trust the up hint.
    facing = (sensor - plane.normal * -plane.offset) if sensor is not None else up
    if plane.normal @ facing < 0:
        plane = plane.flipped()
    return level_transform(plane, up_hint=plane.normal)


def _lowest_points_plane(xyz: np.ndarray, up: np.ndarray) -> Plane:
    """The plane perpendicular to ``up`` at the points' :data:`_LOWEST_PERCENTILE` height along it."""
    up = up / np.linalg.norm(up)
    return Plane(up, -float(np.percentile(xyz @ up, _LOWEST_PERCENTILE)))


class _PointIndex:
    """The points of each voxel, for gathering a blob's points without scanning the cloud."""

    def __init__(self, point_voxel: np.ndarray, n_voxels: int) -> None:
        self.order = np.argsort(point_voxel, kind="stable")
        self.starts = np.searchsorted(point_voxel[self.order], np.arange(n_voxels + 1))

    def points_of(self, voxels: np.ndarray) -> np.ndarray:
        """Indices of the points in the given voxels."""
        lo, hi = self.starts[voxels], self.starts[voxels + 1]
        if len(voxels) == 0:
            return np.zeros(0, dtype=np.int64)
        lengths = hi - lo
        offsets = np.repeat(lo - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
        return self.order[np.arange(lengths.sum()) + offsets]


def _assign(
    voxels: np.ndarray,
    p: dict[str, float],
    group: str,
    height: float,
    labels: LabelSet,
    slid: dict[str, np.ndarray] | None = None,
    rest: int | None = None,
) -> tuple[BlobResult, np.ndarray]:
    """A blob's label distribution, shape (L,) or per voxel (B, L), and its description.

    ``slid`` gives per-voxel responses of the classes whose windows slid over the blob; the
    blob's label is then its voxels' most common one, and its ``probabilities`` the best
    response of each class. ``rest`` is the label of "none of these classes" (background).
    """
    if not slid:
        dist = combine_probabilities(p, labels, rest)
        return BlobResult(voxels, group, p, labels.names[int(np.argmax(dist))], height), dist
    per_voxel = {name: slid.get(name, np.full(len(voxels), value)) for name, value in p.items()}
    dists = combine_probabilities_per_voxel(per_voxel, labels, len(voxels), rest)
    label = int(np.bincount(np.argmax(dists, axis=1), minlength=len(labels)).argmax())
    result = BlobResult(
        voxels, group, {name: float(np.max(v)) for name, v in per_voxel.items()}, labels.names[label], height
    )
    return result, dists


def _top_parts(
    objects: BlobWindows,
    grid: SceneGrid,
    index: _PointIndex,
    centres: np.ndarray,
    voxels: np.ndarray,
    height: float,
    labels: LabelSet,
    rest: int,
    min_blob_voxels: int,
    turn_normals: bool,
) -> list[tuple[BlobResult, np.ndarray]]:
    """The blobs of ``voxels`` (what stands on a top at ``height``) with the tabletop classifiers'
    distributions (:func:`_assign`); ``centres`` are the grid's voxel centres."""
    xyz, normals = grid.cloud.xyz, grid.cloud.normals
    mask = np.zeros(len(grid.voxels), dtype=bool)
    mask[voxels] = True
    pieces = []
    for blob in segment_blobs(grid.voxels, min_voxels=min_blob_voxels, mask=mask):
        points = index.points_of(blob)
        radius = piece_radius(xyz[points])
        pieces += split_blob(
            blob, grid.voxels.point_voxel[points], xyz[points], centres[blob], radius, min_voxels=min_blob_voxels
        )
    parts = []
    for part in pieces:
        points = index.points_of(part)
        if turn_normals:
            normals[points] = _turned_outward(xyz[points], normals[points], height)
        placement = blob_placement(xyz[points, :2])
        q = objects.probabilities(xyz[points], height, placement=placement)
        slid = objects.slide(xyz[points], centres[part, :2], height, centred=q, placement=placement)
        parts.append(_assign(part, q, "tabletop", height, labels, slid, rest))
    return parts


def combine_probabilities_per_voxel(
    p: dict[str, np.ndarray], labels: LabelSet, n: int, rest: int | None = None
) -> np.ndarray:
    """:func:`combine_probabilities` for ``n`` regions at once: ``p`` maps classes to (n,) arrays."""
    weights = np.zeros((n, len(labels)))
    weights[:, labels.background if rest is None else rest] = 1.0
    for name, values in p.items():
        values = np.clip(np.asarray(values, dtype=np.float64), 1e-9, 1 - 1e-9)
        weights[:, labels.id_of(name)] = values / (1 - values)
    return weights / weights.sum(axis=1, keepdims=True)


def combine_probabilities(p: dict[str, float], labels: LabelSet, rest: int | None = None) -> np.ndarray:
    """One distribution over ``labels`` from one-vs-rest class probabilities.

    Parameters
    ----------
    p : dict of str -> float
        ``p_vox(class | window)`` of the classifiers that looked at a region.
    labels : LabelSet
    rest : int, optional
        The label of "none of these classes"; default the background (``object`` when
        :func:`label_scene` labels other objects).

    Returns
    -------
    ndarray, shape (L,), float64
        ``odds(c) / (1 + sum odds)`` for the classes in ``p``, ``1 / (1 + sum odds)`` for the
        background, 0 elsewhere (see :func:`label_scene`'s Notes).
    """
    return combine_probabilities_per_voxel({name: np.array([value]) for name, value in p.items()}, labels, 1, rest)[0]


def with_object_label(labels: LabelSet) -> LabelSet:
    """``labels`` with :data:`OBJECT_LABEL` appended (unchanged when it has one)."""
    if OBJECT_LABEL in labels.names:
        return labels
    return LabelSet(
        labels.names + (OBJECT_LABEL,), np.vstack([labels.colors, _OBJECT_COLOR]).astype(np.uint8), labels.background
    )


def _turned_outward(xyz: np.ndarray, normals: np.ndarray, support_height: float) -> np.ndarray:
    """A blob's normals turned away from its bottom centre on the support (levelled frame)."""
    lo, hi = xyz[:, :2].min(axis=0), xyz[:, :2].max(axis=0)
    return orient_outward(xyz, normals, np.r_[(lo + hi) / 2, support_height])


def _mean_normals(normals: np.ndarray, point_voxel: np.ndarray, n_voxels: int) -> np.ndarray:
    """Renormalised mean normal per voxel, shape (V, 3), float32 (zero where they cancel)."""
    sums = np.stack([np.bincount(point_voxel, weights=normals[:, k], minlength=n_voxels) for k in range(3)], axis=1)
    norm = np.linalg.norm(sums, axis=1, keepdims=True)
    return np.divide(sums, norm, out=np.zeros_like(sums), where=norm > 0).astype(np.float32)


def _one_hot(n: int, n_labels: int, label: int) -> np.ndarray:
    out = np.zeros((n, n_labels))
    out[:, label] = 1.0
    return out


def _floored(probs: np.ndarray) -> np.ndarray:
    """Every label keeps at least ``PROBABILITY_FLOOR``; rows still sum to one."""
    probs = np.maximum(probs, PROBABILITY_FLOOR)
    return probs / probs.sum(axis=1, keepdims=True)
