"""Multi-view ray-cast capture of virtual scenes with a Kinect-like camera.

HMP3D section IV: "raycasting is used to generate a 3D point cloud of the object aggregated
from a randomly selected number of viewpoints between three to eight. Gaussian noise is added
to simulate sensor noise in real data." :func:`capture` casts one ray per pixel (or per
``stride``-th pixel) from each viewpoint through Embree, colours each hit from the mesh face,
orients its normal toward the camera and fuses the views into one labelled
:class:`~scenelabel.types.PointCloud`; optionally it keeps the posed RGB-D frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from scenelabel.errors import InvalidInputError
from scenelabel.synth.scenes import VirtualScene
from scenelabel.types import CameraIntrinsics, LabelSet, PointCloud, RGBDFrame

# Viewpoints (section IV; Kinect-like): metres from the scene focus, camera heights above the floor.
DISTANCES = {"tabletop": (1.0, 3.0), "furniture": (2.5, 5.0)}
HEIGHTS = (1.0, 1.8)
DEPTH_RANGE = (0.3, 8.0)  # metres; hits nearer or farther are dropped like a Kinect's invalid pixels
_LOOK_JITTER = 0.05  # metres of random offset of the look-at point
_CLEARANCE = 0.3  # cameras keep this far (metres) from every object footprint

NOISE_KINDS = ("gaussian", "kinect")
"""Sensor noise of a capture: isotropic Gaussian, or the Kinect's (depth-dependent along the ray,
with its disparity levels and missing and flying pixels)."""
NOISE_SIGMA_RANGE = (0.001, 0.004)
"""Metres: the range from which the Gaussian noise's sigma of a capture is drawn."""


def draw_noise(rng: np.random.Generator) -> dict:
    """A capture's sensor noise drawn at random: a kind of :data:`NOISE_KINDS` and a sigma of
    :data:`NOISE_SIGMA_RANGE`, as :func:`capture` keyword arguments."""
    kind = str(rng.choice(NOISE_KINDS))
    sigma = float(rng.uniform(*NOISE_SIGMA_RANGE))
    return {"noise_sigma": sigma, "depth_noise": kind == "kinect", "sensor_artifacts": kind == "kinect"}


# Kinect sensor artifacts (``capture(sensor_artifacts=True)``).
DISPARITY_STEP = 0.0028
"""Inverse-depth step (1 / metre) of the Kinect's disparity levels: 2.8 mm at 1 m, 7 cm at 5 m
(Khoshelham and Elberink, Sensors 2012)."""
GRAZING_DROP = (75.0, 90.0)
"""Angles (degrees) between surface normal and ray over which a return's chance of being lost
rises from 0 to 1."""
EDGE_JUMP = 0.03
"""Depth jump between neighbouring pixels, per metre of the nearer depth, that makes a depth edge."""
EDGE_SLOPE = 85.0
"""Angle (degrees) between normal and ray up to which a continuous surface makes no depth edge:
on a coarse (strided) grid its step between neighbours may exceed :data:`EDGE_JUMP`."""
SHADOW_DROP = 0.5
"""Chance that a pixel on the far side of a depth edge, in the projector's shadow, has no return."""
FLYING_SHARE = 0.3
"""Chance that a pixel on the near side of a depth edge returns a mix of the two depths."""


@dataclass
class Capture:
    """The fused point cloud of a multi-view capture.

    Parameters
    ----------
    cloud : PointCloud
        World coordinates (metres, float32), ``rgb`` from the mesh faces, ``normals`` of the
        hit faces turned toward the camera that saw them, and fields ``label`` (class id,
        int32) and ``instance`` (instance id, 0 for the background, int32).
    frames : list of RGBDFrame
        One per view when asked for (``return_frames=True``), else empty.
    view_origins : ndarray, shape (V, 3)
        Camera centres.
    poses : ndarray, shape (V, 4, 4)
        Camera-to-world transforms (camera looks along +z, x right, y down).
    """

    cloud: PointCloud
    frames: list[RGBDFrame] = field(default_factory=list)
    view_origins: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))


# --------------------------------------------------------------------------- ray casters


def _embree_caster(mesh: trimesh.Trimesh) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=np.asarray(mesh.vertices, np.float32), indices=np.asarray(mesh.faces, np.int32))

    def cast(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hit = scene.run(
            np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(directions, np.float32), output=1
        )
        return hit["primID"], hit["tfar"]

    return cast


def _trimesh_caster(mesh: trimesh.Trimesh) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    intersector = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def cast(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tri = np.full(len(origins), -1, np.int64)
        t = np.full(len(origins), np.inf)
        if len(origins):
            locations, rays, faces = intersector.intersects_location(origins, directions, multiple_hits=False)
            locations = np.asarray(locations, np.float64).reshape(-1, 3)  # (0,) when nothing is hit
            d = directions[rays]
            tri[rays] = faces
            t[rays] = np.einsum("ij,ij->i", locations - origins[rays], d) / np.einsum("ij,ij->i", d, d)
        return tri, t

    return cast


RAY_CASTERS: dict[str, Callable[[trimesh.Trimesh], Callable]] = {
    "embree": _embree_caster,
    "trimesh": _trimesh_caster,
}
"""Ray-caster factories: ``factory(mesh)`` returns ``cast(origins, directions) -> (face, t)``."""


def embree_available() -> bool:
    """Whether the Embree ray caster (the ``embreex`` package) can be imported."""
    try:
        import embreex.rtcore_scene  # noqa: F401
    except ImportError:
        return False
    return True


def make_caster(mesh: trimesh.Trimesh, caster: str | None = None) -> Callable:
    """A ray caster over ``mesh``: ``cast(origins (N, 3), directions (N, 3)) -> (face (N,), t (N,))``.

    ``face`` is the index of the first face hit (-1 for a miss), ``t`` the hit distance in
    units of the direction's length. ``caster=None`` picks Embree, or warns and uses trimesh's
    pure-numpy intersector (tens of thousands of times slower) when ``embreex`` is missing.

    Notes
    -----
    The Embree path calls embreex directly with float32 arrays: trimesh's own Embree wrapper
    (``mesh.ray.intersects_first``) re-normalises, rescales and converts every batch to
    float64 and measured about 2 times slower here (benchmarks/capture.py).
    """
    if caster is None:
        caster = "embree"
        if not embree_available():
            warnings.warn(
                "embreex is not installed: ray casting falls back to trimesh's slow intersector (pip install embreex)",
                stacklevel=2,
            )
            caster = "trimesh"
    factory = RAY_CASTERS.get(caster)
    if factory is None:
        raise InvalidInputError(f"unknown ray caster {caster!r}; casters: {', '.join(RAY_CASTERS)}")
    return factory(mesh)


# --------------------------------------------------------------------------- cameras


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose, shape (4, 4), of a camera at ``eye`` looking at ``target`` with +z up.

    The camera looks along its +z, x right, y down (the RGB-D convention of :class:`RGBDFrame`).
    """
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm == 0:
        raise InvalidInputError("a camera cannot look at its own position")
    forward /= norm
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:  # looking straight down or up
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.c_[right, down, forward]
    pose[:3, 3] = eye
    return pose


def pixel_rays(intrinsics: CameraIntrinsics, stride: int = 1) -> tuple[np.ndarray, CameraIntrinsics]:
    """Camera-frame ray directions with unit z, shape (h * w, 3), of every ``stride``-th pixel.

    Returns the directions (row-major) and the intrinsics of the strided image.
    """
    if int(stride) != stride or stride < 1:
        raise InvalidInputError(f"stride must be a positive integer, got {stride}")
    us = np.arange(0, intrinsics.width, stride, dtype=np.float64)
    vs = np.arange(0, intrinsics.height, stride, dtype=np.float64)
    u, v = np.meshgrid(us, vs)
    dirs = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    strided = CameraIntrinsics(
        len(us), len(vs), intrinsics.fx / stride, intrinsics.fy / stride, intrinsics.cx / stride, intrinsics.cy / stride
    )
    return dirs.reshape(-1, 3), strided


def _free(eye: np.ndarray, scene: VirtualScene) -> bool:
    for obj in scene.objects:
        lo, hi = obj.footprint().min(axis=0) - _CLEARANCE, obj.footprint().max(axis=0) + _CLEARANCE
        if (eye[:2] > lo).all() and (eye[:2] < hi).all():
            return False
    return True


def viewpoints(
    scene: VirtualScene,
    n_views: int,
    rng: np.random.Generator,
    *,
    trajectory: str = "random",
    target: np.ndarray | None = None,
    distance: tuple[float, float] | None = None,
) -> np.ndarray:
    """Camera-to-world poses, shape (n_views, 4, 4), looking at the scene (or ``target``).

    ``"random"`` draws each camera's distance (metres, from ``distance`` or
    :data:`DISTANCES` of the scene kind), height (:data:`HEIGHTS`) and bearing independently;
    ``"circle"`` puts them evenly around one circle at one height, like a hand-held sweep
    around the table. Cameras keep 30 cm from every object footprint.
    """
    if trajectory not in ("random", "circle"):
        raise InvalidInputError(f"trajectory must be 'random' or 'circle', got {trajectory!r}")
    target = scene.focus if target is None else np.asarray(target, np.float64)
    lo, hi = DISTANCES.get(scene.kind, DISTANCES["furniture"]) if distance is None else distance
    start = rng.uniform(0, 2 * np.pi)
    radius0, height0 = rng.uniform(lo, hi), rng.uniform(*HEIGHTS)
    poses = []
    for k in range(n_views):
        for _ in range(50):
            if trajectory == "circle":
                bearing = start + 2 * np.pi * k / n_views + rng.normal(0, 0.05)
                dist, height = radius0 + rng.normal(0, 0.03), height0 + rng.normal(0, 0.03)
            else:
                bearing, dist, height = rng.uniform(0, 2 * np.pi), rng.uniform(lo, hi), rng.uniform(*HEIGHTS)
            rise = height - target[2]
            horizontal = np.sqrt(max(dist**2 - rise**2, (0.3 * dist) ** 2))
            eye = target + np.array([horizontal * np.cos(bearing), horizontal * np.sin(bearing), 0.0])
            eye[2] = height
            if _free(eye, scene):
                break
        poses.append(look_at(eye, target + rng.normal(0, _LOOK_JITTER, 3)))
    return np.array(poses)


def kinect_axial_sigma(depth: np.ndarray) -> np.ndarray:
    """Kinect depth noise, metres, at ``depth`` metres: ``0.0012 + 0.0019 (z - 0.4)^2``.

    The axial model of Nguyen, Izadi and Lovell (3DIMPVT 2012).
    """
    return 0.0012 + 0.0019 * (np.asarray(depth) - 0.4) ** 2


def quantise_disparity(depth: np.ndarray) -> np.ndarray:
    """``depth`` (metres, > 0) rounded to the nearest Kinect disparity level, same dtype.

    ``z_q = 1 / (round(1 / (z c)) c)`` with ``c`` = :data:`DISPARITY_STEP`: the sensor measures
    disparity, which is proportional to inverse depth, in fixed steps.
    """
    depth = np.asarray(depth)
    levels = np.round(1 / (depth * DISPARITY_STEP))
    return (1 / (levels * DISPARITY_STEP)).astype(depth.dtype, copy=False)


def _neighbour_depths(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest and smallest return among each pixel's four neighbours (0 and inf where none)."""
    far = np.pad(image, 1)  # no return is 0, never the largest
    near = np.pad(np.where(image > 0, image, np.float32(np.inf)), 1, constant_values=np.inf)
    out = []
    for padded, pick in ((far, np.maximum), (near, np.minimum)):
        extreme = pick(padded[:-2, 1:-1], padded[2:, 1:-1])
        pick(extreme, padded[1:-1, :-2], out=extreme)
        pick(extreme, padded[1:-1, 2:], out=extreme)
        out.append(extreme)
    return out[0], out[1]


def _sensor_artifacts(
    pixels: np.ndarray,
    depth: np.ndarray,
    measured: np.ndarray,
    cos_incidence: np.ndarray,
    intrinsics: CameraIntrinsics,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """The Kinect artifacts of one view, in its (row-major, possibly strided) pixel grid.

    ``pixels`` are the image indices of the hits, ``depth`` their true camera depths,
    ``measured`` the depths before the artifacts (noisy with ``depth_noise``) and
    ``cos_incidence`` the cosine between normal and ray. Returns the indices of the hits that
    keep a return and the depths of those: flying pixels mixed, all quantised.
    """
    image = np.zeros((intrinsics.height, intrinsics.width), np.float32)
    image.ravel()[pixels] = depth  # edges come from the geometry, not from the noise
    far, near = (extreme.ravel()[pixels] for extreme in _neighbour_depths(image))
    # A surface at angle a to the rays steps by about z tan(a) / f between neighbours: slanted
    # floors are left to the grazing dropouts, not taken for edges, whatever the stride.
    jump = max(EDGE_JUMP, np.tan(np.radians(EDGE_SLOPE)) / min(intrinsics.fx, intrinsics.fy))
    drop = np.zeros(len(pixels), bool)
    lo, hi = GRAZING_DROP
    grazing = np.flatnonzero(cos_incidence < np.cos(np.radians(lo)))
    angle = np.degrees(np.arccos(cos_incidence[grazing]))
    drop[grazing] = rng.random(len(grazing)) < (angle - lo) / (hi - lo)
    shadow = np.flatnonzero(depth > (1 + jump) * near)
    drop[shadow] |= rng.random(len(shadow)) < SHADOW_DROP
    flying = np.flatnonzero((far > (1 + jump) * depth) & ~drop)
    flying = flying[rng.random(len(flying)) < FLYING_SHARE]
    measured = measured.copy()
    # The farthest neighbour's jump added to the pixel's own noisy depth: the mix is along its ray.
    measured[flying] += rng.random(len(flying), dtype=np.float32) * (far[flying] - depth[flying])
    kept = np.flatnonzero(~drop)
    return kept, quantise_disparity(measured.take(kept))


# --------------------------------------------------------------------------- capture


def capture(
    scene: VirtualScene,
    *,
    n_views: int | None = None,
    trajectory: str = "random",
    intrinsics: CameraIntrinsics | None = None,
    noise_sigma: float = 0.002,
    depth_noise: bool = False,
    sensor_artifacts: bool = False,
    stride: int = 1,
    random_state: int | np.random.Generator | None = None,
    return_frames: bool = False,
    target: np.ndarray | None = None,
    distance: tuple[float, float] | None = None,
    caster: str | None = None,
    region: np.ndarray | None = None,
) -> Capture:
    """Ray-cast a scene from several viewpoints and fuse the views into one labelled cloud.

    Parameters
    ----------
    scene : VirtualScene
    n_views : int, optional
        Number of viewpoints; random in [3, 8] (section IV) when not given.
    trajectory : {"random", "circle"}
        Independent random viewpoints, or a circle around the scene (see :func:`viewpoints`).
    intrinsics : CameraIntrinsics, optional
        Default :meth:`CameraIntrinsics.kinect` (640 x 480, fx = fy = 525).
    noise_sigma : float, default 0.002
        Standard deviation (metres) of the isotropic Gaussian noise added to every point.
    depth_noise : bool, default False
        Instead of isotropic noise, perturb each hit along its ray with the Kinect's
        depth-dependent sigma (:func:`kinect_axial_sigma`).
    sensor_artifacts : bool, default False
        Model the Kinect's other depth artifacts in each view's (strided) image, after the
        noise; meant with ``depth_noise=True``. See Notes. Off, the capture and its random
        draws are those of a capture without it.
    stride : int, default 1
        Cast every ``stride``-th pixel of each row and column (the frames then have the
        strided size and intrinsics).
    random_state : int or Generator, optional
    return_frames : bool, default False
        Also return the RGB-D frames (depth in metres, 0 where nothing was hit or the return
        was dropped), with the ``label`` and ``instance`` of every pixel in their ``fields``
        (0 there too): pixel for pixel, a frame holds the points its view added to the cloud.
    target : ndarray, shape (3,), optional
        Point the cameras look at; default the scene's focus.
    distance : (float, float), optional
        Range of camera distances (metres); default :data:`DISTANCES` of the scene kind.
    caster : {"embree", "trimesh"}, optional
        See :func:`make_caster`.
    region : ndarray, shape (2, 3), optional
        World box (min and max corners) of interest: each view casts only the pixels inside
        the box's projected bounding rectangle, which saves most rays when the box is small
        in the image. Points outside the box may remain; frames are 0 outside the rectangle.

    Returns
    -------
    Capture

    Notes
    -----
    Colours are the flat face colours (no lighting), and normals the exact face normals, not
    estimates from the noisy points; training windows and benchmarks replace or drop them, as
    a real scan has none.

    With ``sensor_artifacts``, each view's hits, on the pixel grid of its frame, go through:

    1. *Grazing dropouts*: a hit whose face normal is more than 75 degrees from the ray loses
       its return with a chance rising linearly to 1 at 90 degrees (:data:`GRAZING_DROP`).
    2. *Depth edges*: two 4-neighbours whose true depths differ by more than 3 cm per metre of
       the nearer (:data:`EDGE_JUMP`), and by more than a surface at 85 degrees to the rays
       steps between them (:data:`EDGE_SLOPE`; it matters on coarse, strided grids). A pixel
       on the far side of an edge, in the projector's shadow, loses its return with chance
       :data:`SHADOW_DROP`.
    3. *Flying pixels*: a pixel on the near side of an edge that kept its return gets, with
       chance :data:`FLYING_SHARE`, a depth between its own and its farthest neighbour's
       (uniform mix, the pixel's noise kept), placed along its own ray. It keeps the label,
       instance, colour and normal of the nearer surface, the one its ray hit: the mixed
       return is that surface's, pulled back by the background in the pixel's footprint, and
       the point floats off the object's silhouette, where a labeller should still call it
       the object.
    4. *Disparity quantisation*: every depth is rounded to the Kinect's disparity levels
       (:func:`quantise_disparity`) and the point placed along its ray at it. The isotropic
       noise of ``depth_noise=False`` is added after, so those depths are off the levels.

    The dropped hits leave no point and no pixel. The extra random draws come after each
    view's noise draw, so a one-view capture has the same noise with and without artifacts.
    """
    rng = np.random.default_rng(random_state)
    if n_views is None:
        n_views = int(rng.integers(3, 9))
    if n_views < 1:
        raise InvalidInputError(f"n_views must be at least 1, got {n_views}")
    if noise_sigma < 0:
        raise InvalidInputError(f"noise_sigma must be >= 0, got {noise_sigma}")
    intrinsics = CameraIntrinsics.kinect() if intrinsics is None else intrinsics
    mesh = scene.mesh()
    cast = make_caster(mesh, caster)
    directions, frame_intrinsics = pixel_rays(intrinsics, stride)
    face_colors = np.asarray(mesh.visual.face_colors)[:, :3]
    face_normals = np.asarray(mesh.face_normals, np.float32)
    labels = mesh.face_attributes["label"]
    instances = mesh.face_attributes["instance"]
    poses = viewpoints(scene, n_views, rng, trajectory=trajectory, target=target, distance=distance)
    parts, frames = [], []
    # float32 throughout: positions in a room need no more, and it halves the memory traffic.
    directions = directions.astype(np.float32)
    ray_lengths = np.linalg.norm(directions, axis=1)  # for sensor_artifacts' incidence angles; one per pixel
    for pose in poses:
        world_dirs = np.einsum("ij,kj->ik", directions, pose[:3, :3].astype(np.float32))  # no BLAS threads for 3 x 3
        origin, forward = pose[:3, 3].astype(np.float32), pose[:3, 2].astype(np.float32)
        rays_cast = _rays_in_region(region, pose, frame_intrinsics)
        tri, depth = cast(np.broadcast_to(origin, (len(rays_cast), 3)), world_dirs[rays_cast])
        valid = (tri >= 0) & (depth >= DEPTH_RANGE[0]) & (depth <= DEPTH_RANGE[1])
        pixels = rays_cast[valid]
        tri, depth = tri[valid], depth[valid]
        depth, rays = depth.astype(np.float32), world_dirs[pixels]
        measured, scatter = depth, None
        if depth_noise:
            measured = depth + rng.standard_normal(len(depth), dtype=np.float32) * kinect_axial_sigma(depth)
        else:
            scatter = rng.standard_normal((len(depth), 3), dtype=np.float32) * np.float32(noise_sigma)
        normals = face_normals[tri]
        facing = np.einsum("ij,ij->i", normals, rays)
        if sensor_artifacts:
            cos_incidence = np.abs(facing) / ray_lengths[pixels]
            kept, measured = _sensor_artifacts(pixels, depth, measured, cos_incidence, frame_intrinsics, rng)
            # take() with indices: several times faster than a boolean mask on (N, 3) arrays.
            pixels, tri, rays, normals, facing = (a.take(kept, 0) for a in (pixels, tri, rays, normals, facing))
            scatter = None if scatter is None else scatter.take(kept, 0)
        xyz = origin + rays * measured[:, None]
        if scatter is not None:
            xyz += scatter
        normals[facing > 0] *= -1
        parts.append(
            PointCloud(
                xyz, rgb=face_colors[tri], normals=normals, fields={"label": labels[tri], "instance": instances[tri]}
            )
        )
        if return_frames:
            z = np.zeros(len(directions), np.float32)
            z[pixels] = (xyz - origin) @ forward
            color = np.zeros((len(directions), 3), np.uint8)
            color[pixels] = face_colors[tri]
            shape = (frame_intrinsics.height, frame_intrinsics.width)
            pixel_fields = {}
            for name, values in (("label", labels), ("instance", instances)):
                image = np.zeros(len(directions), np.int32)
                image[pixels] = values[tri]
                pixel_fields[name] = image.reshape(shape)
            frames.append(
                RGBDFrame(z.reshape(shape), frame_intrinsics, color.reshape(shape + (3,)), pose, pixel_fields)
            )
    return Capture(PointCloud.concatenate(parts), frames, poses[:, :3, 3].copy(), poses)


def without_floor(cloud: PointCloud) -> PointCloud:
    """The points of a captured cloud that hit placed objects (``instance`` > 0): the scene's floor,
    its one background surface, left out, as in a scan cropped above its floor."""
    return cloud.select(cloud.fields["instance"] > 0)


def _rays_in_region(region: np.ndarray | None, pose: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Indices of the (row-major) pixels inside the projected bounding rectangle of ``region``."""
    w, h = intrinsics.width, intrinsics.height
    if region is None:
        return np.arange(w * h)
    lo, hi = np.asarray(region, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cam = (corners - pose[:3, 3]) @ pose[:3, :3]
    if (cam[:, 2] <= 0.05).any():  # the box reaches behind the camera: cast everything
        return np.arange(w * h)
    u = intrinsics.fx * cam[:, 0] / cam[:, 2] + intrinsics.cx
    v = intrinsics.fy * cam[:, 1] / cam[:, 2] + intrinsics.cy
    u0, u1 = np.clip([np.floor(u.min()), np.ceil(u.max()) + 1], 0, w).astype(int)
    v0, v1 = np.clip([np.floor(v.min()), np.ceil(v.max()) + 1], 0, h).astype(int)
    rows, cols = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
    return (rows * w + cols).ravel()


def write_capture(result: Capture, out_dir, labels: LabelSet) -> Path:
    """Write a capture to a folder: ``cloud.ply`` and, with frames, the RGB-D sequence.

    Layout: ``cloud.ply`` (binary PLY with ``label`` and ``instance`` fields and class colours)
    and, when the capture kept its frames, ``color/NNNNNN.png`` (8-bit RGB),
    ``depth/NNNNNN.png`` (16-bit, millimetres), ``intrinsics.json`` and ``trajectory.log``
    (camera-to-world poses), in the formats :mod:`scenelabel.io.rgbd` reads. The folder
    appears complete or not at all.

    Returns
    -------
    Path
        The folder.
    """
    from scenelabel.io.atomic import atomic_path
    from scenelabel.io.ply import write_ply

    out_dir = Path(out_dir)
    with atomic_path(out_dir, directory=True) as tmp:
        write_ply(tmp / "cloud.ply", result.cloud, labels=labels)
        if result.frames:
            from scenelabel.io.rgbd import write_color, write_depth, write_intrinsics, write_trajectory

            for k, frame in enumerate(result.frames):
                write_color(tmp / "color" / f"{k:06d}.png", frame.color)
                write_depth(tmp / "depth" / f"{k:06d}.png", frame.depth)
            write_intrinsics(tmp / "intrinsics.json", result.frames[0].intrinsics)
            write_trajectory(tmp / "trajectory.log", [frame.pose for frame in result.frames])
    return out_dir
