"""What a depth capture says about the object in it: the points on the object, the support plane
it stands on, and every stretch of camera ray that a pixel proves empty.

A pixel whose ray hit the object gives a surface point (and, in front of it, the free space that
``fit.constraints`` samples as the cloud path does). A pixel that saw nothing (depth 0) or something beyond
the object (the floor, a wall) proves its whole ray empty across the frame cube up to that depth:
the evidence DeepSDF's completion recipe leaves out and depth-rendering methods (NodeSLAM,
DSP-SLAM) use. Pixels at depth discontinuities mix foreground and background ("flying pixels")
and are used for neither.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from sdfnet.sensing.capture import Camera, up_rotation
from sdfnet.config import CaptureConfig
from sdfnet.errors import SdfnetError
from sdfnet.frame import FLOOR_Y, FRAME_BOUNDS

PLANE_SUBSET = 20_000
"""RANSAC scores plane hypotheses on at most this many points (a seeded subset); the final plane
is refitted to all of them. 200 trials x 20 k residuals ~ 40 ms. Not measured further."""

PLANE_TRIALS = 200
"""RANSAC hypotheses per plane: with 30 % of the points on the floor, 3-point samples all on it
come up with probability 0.027, so 200 trials miss it with probability (1 - 0.027)^200 < 0.5 %."""

PLANE_MAX_TILT_DEG = 15.0
"""A support plane's normal lies within this angle of world up: a floor or table seen through a
slightly wrong extrinsic still counts, a wall (90 degrees) never. Not measured."""

PLANE_MIN_POINTS, PLANE_MIN_FRACTION = 50, 0.05
"""A plane needs this many inliers and this fraction of the seen points to count as a support
(fewer is a patch of the object, e.g. a seat). Not measured."""

BELOW_FRACTION_MAX = 0.02
"""A support has at most this fraction of the other seen points below it (beyond 3 inlier
thresholds); a table top has its legs and the floor below it. Noise strays stay far under 2 %.
Not measured."""

PLANE_ROUNDS = 3
"""Horizontal planes tried from the top down (floor under a table top under a shelf board)."""

MIN_OBJECT_POINTS = 20
"""Fewer object pixels than this cannot support normals (k = 10 neighbours would span the whole
object) and leave the shape to the prior alone: refused."""

BACKGROUND_MARGIN_BANDS = 2
"""An empty stretch in front of a background hit stops this many noise bands (the support
plane's, else ``CaptureConfig.plane_threshold``) short of it, so depth noise never puts an
"empty" sample under the floor."""


@dataclasses.dataclass
class EmptyRays:
    """Camera rays known empty between ``near (m,)`` and ``far (m,)`` (distances along the unit
    ``directions (m, 3)`` from ``origin (3,)``), world frame."""
    origin: np.ndarray
    directions: np.ndarray
    near: np.ndarray
    far: np.ndarray


@dataclasses.dataclass
class Observation:
    """A capture read for reconstruction: object ``points (n, 3)`` (world), the camera position
    ``viewpoint (3,)``, the ``empty`` rays (None with ``misses = "ignore"`` and no background),
    the support ``plane`` (a dict, or None) and per-kind pixel ``counts``; ``warnings``; for a
    capture in its own frame (``segment.observe_posed``) its ``up (3,)`` and the ``floor`` height along
    it (None: no plane found)."""
    points: np.ndarray
    viewpoint: np.ndarray
    empty: EmptyRays | None
    plane: dict | None
    counts: dict
    warnings: list[str]
    up: np.ndarray | None = None
    floor: float | None = None


def flying_pixels(depth: np.ndarray, jump: float) -> np.ndarray:
    """``(h, w) bool``: pixels whose depth lies more than ``jump`` x their depth both in front of
    their farthest and behind their nearest 8-neighbour (a no-return neighbour counts as
    infinitely far): the mixed foreground/background depths sensors return at silhouettes. The
    object's and the background's own edge pixels agree with one side and are kept."""
    z = np.where(np.isnan(depth), np.inf, depth)
    pad = np.pad(z, 1, mode="edge")
    h, w = z.shape
    nbrs = np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
                     for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx])
    gap = jump * z
    with np.errstate(invalid="ignore"):
        return np.isfinite(z) & (z - nbrs.min(0) > gap) & (nbrs.max(0) - z > gap)


class _Plane:
    """A plane through ``centre (3,)`` with unit ``normal (3,)``: the model skimage's RANSAC fits."""

    def __init__(self, centre: np.ndarray, normal: np.ndarray):
        self.centre, self.normal = centre, normal

    @classmethod
    def from_estimate(cls, points: np.ndarray) -> "_Plane":
        centre = points.mean(0)
        normal = np.linalg.svd(points - centre, full_matrices=False)[2][-1]  # least-squares normal
        return cls(centre, normal)

    def __bool__(self) -> bool:
        return bool(np.isfinite(self.normal).all())

    def residuals(self, points: np.ndarray) -> np.ndarray:
        return np.abs((points - self.centre) @ self.normal)


def _horizontal_plane(points: np.ndarray, up: np.ndarray, threshold: float, seed: int,
                      max_tilt_deg: float = PLANE_MAX_TILT_DEG) -> _Plane | None:
    """The RANSAC plane (normal toward up, refitted to its inliers) among ``points (n, 3)``
    whose normal is within ``max_tilt_deg`` of ``up``, or None."""
    from skimage.measure import ransac

    if len(points) < PLANE_MIN_POINTS:
        return None
    rng = np.random.default_rng(seed)
    sub = points if len(points) <= PLANE_SUBSET else points[rng.choice(len(points), PLANE_SUBSET, replace=False)]
    cos_max = np.cos(np.deg2rad(max_tilt_deg))
    with warnings.catch_warnings():  # "Estimated model is not valid": no plane near up, which None says
        warnings.simplefilter("ignore", UserWarning)
        model, _ = ransac(sub, _Plane, min_samples=3, residual_threshold=threshold, max_trials=PLANE_TRIALS,
                          is_model_valid=lambda m, *_: abs(m.normal @ up) >= cos_max, rng=rng)
    if model is None or abs(model.normal @ up) < cos_max:
        return None
    inliers = model.residuals(points) < threshold
    if inliers.sum() >= 3:
        model = _Plane.from_estimate(points[inliers])
    if model.normal @ up < 0:
        model.normal = -model.normal
    return model


NOISE_SIGMAS = 3
"""The support plane's inliers lie within 3 sigma of it, sigma its points' depth noise (robust
estimate), but never closer than ``CaptureConfig.plane_threshold``: a noisy floor (sigma = 1 %
of an object's size is 1.5 cm here) is removed whole instead of leaving a layer of "object"."""


BAND_MAX_THRESHOLDS = 5
"""The band never exceeds 5 plane thresholds (5 cm at the default): structure beside a plane
(legs meeting it) must not pass for noise. Not measured."""


FLOOR_LAYER_BANDS = 2
"""Everything below twice the inlier band above the support plane is floor, not object: objects
stand on it, and a depth noise tail (a noisy floor's points 3-6 sigma up) must not become a slab
of "surface" at floor level; the object loses at most 2 bands (2-5 cm) of its feet. Not
measured."""


def noise_band(height: np.ndarray, threshold: float) -> float:
    """Inlier half-width of a plane: ``max(threshold, NOISE_SIGMAS x sigma)``, sigma = 1.4826 x
    the median |height| (Gaussian MAD) of the points within 4 half-widths, re-estimated twice as
    the band widens, at most ``BAND_MAX_THRESHOLDS`` thresholds. ``height (n,)``: signed
    distances of the points to the plane."""
    band = threshold
    for _ in range(2):
        near = np.abs(height[np.abs(height) < 4 * band])
        if len(near) == 0:
            break
        band = max(threshold, NOISE_SIGMAS * 1.4826 * float(np.median(near)))
    return min(band, BAND_MAX_THRESHOLDS * threshold)


def support_plane(points: np.ndarray, up: np.ndarray, threshold: float, seed: int = 0,
                  max_tilt_deg: float = PLANE_MAX_TILT_DEG):
    """The plane the scene stands on among ``points (n, 3)``: the highest horizontal RANSAC
    plane (normal within ``max_tilt_deg`` of ``up (3,)``) with enough inliers and almost
    nothing below it, tried from the top down (a table top has its legs below it). Returns
    ``(plane dict, floor-layer mask (n,))``: the points under ``FLOOR_LAYER_BANDS`` noise bands
    above the plane, including the few strays below it; or ``(None, all-False mask)``."""
    candidates = np.ones(len(points), bool)
    for _ in range(PLANE_ROUNDS):
        model = _horizontal_plane(points[candidates], up, threshold, seed, max_tilt_deg)
        if model is None:
            break
        height = (points - model.centre) @ model.normal
        band = noise_band(height[candidates], threshold)
        inliers = candidates & (np.abs(height) < band)
        below = (height < -2 * band) & ~inliers  # beyond 6 sigma of the plane's noise
        if inliers.sum() < max(PLANE_MIN_POINTS, PLANE_MIN_FRACTION * len(points)):
            break
        if below.sum() <= BELOW_FRACTION_MAX * max(1, (~inliers).sum()):
            tilt = float(np.degrees(np.arccos(np.clip(model.normal @ up, -1, 1))))
            return {"normal": model.normal.tolist(), "offset": float(model.normal @ model.centre),
                    "inliers": int(inliers.sum()), "band": float(band), "tilt_deg": tilt,
                    "height": float(model.centre @ up)}, height < FLOOR_LAYER_BANDS * band
        candidates = below  # the support lies under everything: look below this plane
    return None, np.zeros(len(points), bool)


def cube_segments(origin: np.ndarray, directions: np.ndarray, bounds: np.ndarray = FRAME_BOUNDS):
    """``(near (m,), far (m,))``: where rays ``origin (3,) + t directions (m, 3)`` (t >= 0) cross
    the box ``bounds (2, 3)`` (slab method); ``near > far`` where a ray misses it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions
        t0, t1 = (bounds[0] - origin) * inv, (bounds[1] - origin) * inv
    lo, hi = np.nan_to_num(np.minimum(t0, t1), nan=-np.inf), np.nan_to_num(np.maximum(t0, t1), nan=np.inf)
    return np.maximum(lo.max(1), 0.0), hi.min(1)


def observe(depth: np.ndarray, camera: Camera, cfg: CaptureConfig = CaptureConfig(), name: str = "capture") -> Observation:
    """Read a depth capture ``depth (h, w)`` (units, NaN = no return) seen by ``camera`` (with an
    extrinsic into the dataset frame) into an ``Observation``: flying pixels dropped, the support
    plane found and removed (when it lies near the dataset floor), object points = the other hits
    inside the frame cube, empty rays from the misses (``cfg.misses == "free"``) and from hits
    beyond the object (support plane, outside the cube)."""
    fly, hit = _usable_pixels(depth, camera, cfg, name)
    if camera.extrinsic is None:
        raise SdfnetError(f"{name}: the camera file has no extrinsic, so the object's pose in the model's frame "
                          f"is unknown: reconstruct it with --pose auto (segment.observe_posed)")
    notes: list[str] = []
    world = camera.back_project(depth, hit)
    up = np.array([0.0, 1.0, 0.0])
    plane, on_plane = support_plane(world, up, cfg.plane_threshold, cfg.seed)
    if plane is not None and abs(plane["height"] - FLOOR_Y) > cfg.floor_tolerance:
        notes.append(f"the support plane lies at y = {plane['height']:.3f}, not on the dataset floor y = {FLOOR_Y} "
                        f"(tolerance {cfg.floor_tolerance:g}): is the extrinsic or --depth-scale wrong? Its "
                        f"points are kept as object points")
        plane["removed"], on_plane = False, np.zeros(len(world), bool)
    elif plane is not None:
        plane["removed"] = True
    lo, hi = FRAME_BOUNDS
    inside = ((world >= lo) & (world <= hi)).all(1)
    is_object = inside & ~on_plane
    counts = {"pixels": int(depth.size), "no_return": int(np.isnan(depth).sum()), "flying": int(fly.sum()),
              "plane": int(on_plane.sum()), "outside_frame": int((~inside & ~on_plane).sum()),
              "object": int(is_object.sum())}
    if counts["object"] == 0:
        what = "only the support plane" if plane is not None and plane["removed"] else "nothing"
        raise SdfnetError(f"{name}: the capture shows {what} inside the dataset frame cube {FRAME_BOUNDS.tolist()}, "
                          f"where the object should stand: no object in view, or a wrong --depth-scale or extrinsic")
    if counts["object"] < MIN_OBJECT_POINTS:
        raise SdfnetError(f"{name}: only {counts['object']} pixels see an object inside the dataset frame cube (need "
                          f"{MIN_OBJECT_POINTS}): too small or too far in this image to reconstruct")
    margin = BACKGROUND_MARGIN_BANDS * (plane["band"] if plane is not None else cfg.plane_threshold)
    empty = _empty_rays(depth, hit, is_object, camera, margin, cfg.misses == "free")
    return Observation(world[is_object], camera.centre(), empty, plane, counts, notes)


def _usable_pixels(depth: np.ndarray, camera: Camera, cfg: CaptureConfig, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(flying (h, w), hit (h, w))`` masks of ``depth``: its flying pixels and the returns that
    are evidence; one-line error when the image and its camera file disagree in size."""
    if depth.shape != (camera.height, camera.width):
        raise SdfnetError(f"{name}: the image is {depth.shape[1]}x{depth.shape[0]} pixels but its camera file "
                          f"describes {camera.width}x{camera.height}")
    fly = flying_pixels(depth, cfg.flying_jump)
    return fly, np.isfinite(depth) & ~fly


def _empty_rays(depth, hit, is_object, camera: Camera, margin: float, misses_free: bool,
                bounds: np.ndarray = FRAME_BOUNDS, turn: np.ndarray | None = None) -> EmptyRays | None:
    """The rays of misses (when ``misses_free``) and of background hits (``hit`` pixels that are
    not ``is_object``), each clipped to the box ``bounds (2, 3)`` (of the world turned by ``turn
    (3, 3)``, default none) and, for hits, to ``margin`` before them."""
    eye = camera.centre()
    background = np.zeros(depth.shape, bool)
    background[hit] = ~is_object
    miss = np.isnan(depth) if misses_free else np.zeros(depth.shape, bool)
    use = background | miss
    if not use.any():
        return None
    cam_dirs = camera.pixel_rays()[use]
    length = np.linalg.norm(cam_dirs, axis=1)  # ray length per unit of z-depth
    dirs = camera.directions_to_world(cam_dirs / length[:, None])
    turn = np.eye(3) if turn is None else turn
    near, far = cube_segments(turn @ eye, dirs @ turn.T, bounds)  # a turn keeps distances along rays
    hit_dist = np.where(background[use], np.nan_to_num(depth[use]) * length, np.inf)
    far = np.minimum(far, hit_dist - margin)
    keep = far > near
    return EmptyRays(eye, dirs[keep], near[keep], far[keep]) if keep.any() else None


# ---------------------------------------------------------------------------- in the capture's own frame

CAMERA_UP_TILT_DEG = 45.0
"""With an intrinsic-only camera file the floor is sought among planes within 45 degrees of the
image's up (-y in OpenCV axes): a camera held upright and looking down at most 45 degrees (the
bench's view looks down 32). A wall in front of such a camera is at least 45 degrees off; a
steeper view needs ``--up``."""

DEPTH_UNITS_MAX = 100.0
"""A capture whose median depth exceeds this many units is taken for millimetres read as metres
(an object 100 m away would be a few pixels wide): refused with the flag that fixes it."""

DEPTH_UNITS_MIN = 0.05
"""... and one whose median depth is under this many units for depths read 1000x too small (a
PNG's --depth-scale too large): no depth camera ranges nearer than about 0.1 m (RealSense D400:
0.1-0.3 m; Kinect v2: 0.5 m)."""

CLUSTER_SPACINGS = 4.0
"""Object points within 4 median neighbour spacings of each other belong to one object: on a
surface a depth image's neighbours lie about one spacing apart (2-3 on a slanted or noisy one);
objects standing apart on a floor are tens of spacings apart once the floor is gone. Not measured."""

OTHER_OBJECT_FRACTION = 0.2
"""A second cluster with at least 20 % of the largest one's points (and ``MIN_OBJECT_POINTS``)
is reported as another object in view; smaller ones are stray pixels. Not measured."""

BOX_MARGIN_SIZES = 1.0
"""Empty rays are clipped to the object's visible box grown by its own size (the larger of its
height above the floor and its footprint's longest side) on every side but the floor: one view sees the near half of an object, so its hidden
half lies within about one visible size behind it. The frame cube plays this part for captures
in the dataset frame."""


def cluster_radius(points: np.ndarray) -> float:
    """The radius graph's link length for ``points (n, 3)``: ``CLUSTER_SPACINGS`` median
    neighbour spacings."""
    from scipy.spatial import cKDTree

    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1])) if len(points) > 1 else 0.0
    return CLUSTER_SPACINGS * max(spacing, 1e-12)


def object_clusters(points: np.ndarray, radius: float | None = None) -> np.ndarray:
    """``(n,)`` int labels of ``points (n, 3)`` by size: 0 for the largest connected component of
    the radius graph (links up to ``radius``, default ``cluster_radius``), 1 for the next, ..."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, np.int64)
    tree = cKDTree(points)
    pairs = tree.query_pairs(cluster_radius(points) if radius is None else radius, output_type="ndarray")
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    order = np.argsort(-np.bincount(labels), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels]


FLOOR_SPREAD_MIN = 1.0
"""A floor seen around an object spans at least as much as the object does (the 2nd-98th
percentile extent of its points along the plane, against the other points'): a patch of the
object that happens to be flat with everything on one side of it (any convex object's side, for
the wide tilt an intrinsic-only camera allows) does not. Not measured."""


def _wider_than_the_rest(points: np.ndarray, on_plane: np.ndarray, normal: np.ndarray) -> bool:
    """Whether the plane's points ``points[on_plane]`` spread along the plane (normal ``(3,)``)
    at least ``FLOOR_SPREAD_MIN`` times as far as the other points."""
    if on_plane.all() or not on_plane.any():
        return bool(on_plane.any())
    flat = points @ up_rotation(normal).T[:, [0, 2]]

    def extent(p):
        lo, hi = np.percentile(p, [2, 98], axis=0)
        return float(np.linalg.norm(hi - lo))

    return extent(flat[on_plane]) >= FLOOR_SPREAD_MIN * extent(flat[~on_plane])


NEAR_FRAGMENT_GROW = 0.1
"""Clusters too small to be objects are kept as part of the object when they lie inside its box
grown by 10 % of its size (a thin leg that a sparse cloud breaks off its seat), dropped
elsewhere (strays). Not measured."""


def object_mask(points: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """``(mask (n,), other_sizes)``: the points of ``points (n, 3)`` that belong to the largest
    object (its cluster, ``object_clusters``, and the small fragments inside its grown box) and the
    point counts of the other clusters large enough to be objects (``OTHER_OBJECT_FRACTION``)."""
    labels = object_clusters(points)
    sizes = np.bincount(labels)
    big = sizes >= max(MIN_OBJECT_POINTS, OTHER_OBJECT_FRACTION * sizes[0])
    big[0] = True
    main = points[labels == 0]
    lo, hi = main.min(0), main.max(0)
    grow = NEAR_FRAGMENT_GROW * (hi - lo).max()
    inside = ((points >= lo - grow) & (points <= hi + grow)).all(1)
    mask = (labels == 0) | (~big[labels] & inside)
    return mask, [int(c) for c in sizes[1:][big[1:]]]


def other_objects_warning(main: int, others: list[int]) -> list[str]:
    """The warning that only the largest of several objects in view is reconstructed (or none)."""
    if not others:
        return []
    return [f"{len(others) + 1} objects in view ({main} and {', '.join(map(str, others))} points): only the largest "
            f"is reconstructed; the others count as empty space in front of them"]


def _find_up(world: np.ndarray, camera_has_extrinsic: bool, up: np.ndarray | None, cfg: CaptureConfig,
             name: str) -> tuple[np.ndarray, dict | None, np.ndarray]:
    """``(up (3,), plane | None, floor-layer mask)``: the support plane's normal when a plane
    is found near the up guess (``up`` given, else the extrinsic world's +y, else the image's
    up within ``CAMERA_UP_TILT_DEG``), else the guess itself; one-line error when there is no
    plane and nothing to guess from."""
    if up is not None:
        guess, tilt = np.asarray(up, np.float64) / np.linalg.norm(up), PLANE_MAX_TILT_DEG
    elif camera_has_extrinsic:
        guess, tilt = np.array([0.0, 1.0, 0.0]), PLANE_MAX_TILT_DEG
    else:
        guess, tilt = np.array([0.0, -1.0, 0.0]), CAMERA_UP_TILT_DEG
    plane, on_plane = support_plane(world, guess, cfg.plane_threshold, cfg.seed, tilt)
    if plane is not None and not _wider_than_the_rest(world, on_plane, np.asarray(plane["normal"])):
        plane, on_plane = None, np.zeros(len(world), bool)
    if plane is not None:
        plane["removed"] = True
        return np.asarray(plane["normal"]), plane, on_plane
    if up is None and not camera_has_extrinsic:
        raise SdfnetError(f"{name}: no floor found within {CAMERA_UP_TILT_DEG:g} degrees of the image's up, and the "
                          f"camera file has no extrinsic: pass --up X,Y,Z (the floor's normal in the camera's frame, "
                          f"x right, y down, z forward: 0,-1,0 for a level camera) or a camera file with an extrinsic")
    return guess, None, on_plane


@dataclasses.dataclass
class PosedPixels:
    """A capture in a frame of its own, read up to its objects: the usable ``hit (h, w)`` pixels'
    points ``world (n, 3)`` (the extrinsic's world, or the camera's frame as ``cam``'s) and the
    same ``turned`` so that up is +y (``turn (3, 3)``); ``up (3,)``, the support ``plane`` (or
    None) and its layer ``on_plane (n,)``, the ``floor`` height (None: no plane), the
    ``flying`` mask, and ``notes``."""
    depth: np.ndarray
    cam: Camera
    hit: np.ndarray
    flying: np.ndarray
    world: np.ndarray
    turned: np.ndarray
    turn: np.ndarray
    up: np.ndarray
    plane: dict | None
    on_plane: np.ndarray
    floor: float | None
    notes: list[str]

    def counts(self, is_object: np.ndarray) -> dict:
        """Pixels per kind for the object pixels ``is_object (n,)`` (of the hit pixels)."""
        return {"pixels": int(self.depth.size), "no_return": int(np.isnan(self.depth).sum()),
                "flying": int(self.flying.sum()), "plane": int(self.on_plane.sum()),
                "other_objects": int((~self.on_plane & ~is_object).sum()), "object": int(is_object.sum())}

    def observation(self, is_object: np.ndarray, cfg: CaptureConfig, base: float | None = None,
                    notes: list[str] = ()) -> Observation:
        """The ``Observation`` of the object whose points are ``is_object (n,)``, standing at
        height ``base`` (default: the floor): every other pixel's ray is empty up to what it hit
        (the floor, a nearer or farther object), clipped to a box around the object
        (``BOX_MARGIN_SIZES``)."""
        base = self.floor if base is None else base
        box = _object_box(self.turned[is_object], base)
        margin = BACKGROUND_MARGIN_BANDS * (self.plane["band"] if self.plane is not None else cfg.plane_threshold)
        empty = _empty_rays(self.depth, self.hit, is_object, self.cam, margin, cfg.misses == "free", box, self.turn)
        return Observation(self.world[is_object], self.cam.centre(), empty, self.plane, self.counts(is_object),
                           self.notes + list(notes), self.up, base)


def posed_pixels(depth: np.ndarray, camera: Camera, cfg: CaptureConfig = CaptureConfig(), up: np.ndarray | None = None,
                 name: str = "capture") -> PosedPixels:
    """A capture whose world is not the dataset frame (``--pose auto``), read up to its objects:
    an extrinsic's world (+y up unless ``up (3,)`` says otherwise), or, without one, the camera's
    own frame; up and the floor height along it come from the support plane (``_find_up``).
    One-line errors for a capture with nothing in view, in millimetres, read 1000x too small, or
    with no floor and no way to guess up."""
    fly, hit = _usable_pixels(depth, camera, cfg, name)
    has_extrinsic = camera.extrinsic is not None
    cam = camera if has_extrinsic else dataclasses.replace(camera, extrinsic=np.eye(4))
    notes = [] if has_extrinsic else ["the camera file has no extrinsic: reconstructing in the camera's frame "
                                      "with the pose estimated (--pose auto)"]
    if not hit.any():
        raise SdfnetError(f"{name}: no pixel has a depth: nothing in view")
    median_depth = float(np.median(depth[hit]))
    if median_depth > DEPTH_UNITS_MAX:
        fix = ("a .npy holds depth in units (metres): divide its values by 1000 (--depth-scale applies to PNGs only)"
               if str(name).lower().endswith(".npy") else "give the PNG's --depth-scale (values per unit: 1000 for "
               "millimetres)")
        raise SdfnetError(f"{name}: the median depth is {median_depth:g} units, too far for an object in view: are the "
                          f"depths millimetres? {fix}")
    if median_depth < DEPTH_UNITS_MIN:
        raise SdfnetError(f"{name}: the median depth is {median_depth:g} units, nearer than any depth camera ranges: "
                          f"are the depths read 1000x too small? --depth-scale is depth values per metre (1000 for "
                          f"millimetres, 1 for metres)")
    world = cam.back_project(depth, hit)
    up_dir, plane, on_plane = _find_up(world, has_extrinsic, up, cfg, name)
    if up is not None and plane is None:
        notes += _floor_far_from_up(world, has_extrinsic, up_dir, cfg, name)
    turn = up_rotation(up_dir)
    floor = plane["offset"] if plane is not None else None
    return PosedPixels(depth, cam, hit, fly, world, world @ turn.T, turn, up_dir, plane, on_plane, floor, notes)


def _floor_far_from_up(world: np.ndarray, has_extrinsic: bool, up: np.ndarray, cfg: CaptureConfig,
                       name: str) -> list[str]:
    """A warning when no floor lies near the ``up`` the user gave but the one the capture would
    find without it (near the extrinsic's world +y, or the image's up) does: ``--up`` is likely
    wrong (a quarter turn off). A warning, not a refusal: a room's wall may be what is far."""
    guess = np.array([0.0, 1.0, 0.0]) if has_extrinsic else np.array([0.0, -1.0, 0.0])
    tilt = PLANE_MAX_TILT_DEG if has_extrinsic else CAMERA_UP_TILT_DEG
    plane, mask = support_plane(world, guess, cfg.plane_threshold, cfg.seed, tilt)
    if plane is None or not _wider_than_the_rest(world, mask, np.asarray(plane["normal"])):
        return []
    normal = np.asarray(plane["normal"], np.float64)
    angle = float(np.degrees(np.arccos(np.clip(abs(normal @ up) / np.linalg.norm(up), 0.0, 1.0))))
    if angle <= PLANE_MAX_TILT_DEG:
        return []
    return [f"{name}: no floor within {PLANE_MAX_TILT_DEG:g} degrees of --up {np.round(up, 3).tolist()}, but a "
            f"floor-like plane of {int(mask.sum())} pixels lies {angle:.0f} degrees from it (normal "
            f"{np.round(normal, 3).tolist()}): is --up the floor's normal? Without --up, that plane is the floor"]


def _object_box(points: np.ndarray, floor: float | None) -> np.ndarray:
    """``(2, 3)`` box (up-turned frame) around the visible object ``points (n, 3)``, grown by
    ``BOX_MARGIN_SIZES`` of its size, from the floor (or its lowest point) up."""
    lo, hi = points.min(0), points.max(0)
    base = lo[1] if floor is None else floor
    size = float(max(hi[1] - base, (hi - lo)[[0, 2]].max()))
    grow = BOX_MARGIN_SIZES * size
    return np.array([[lo[0] - grow, base, lo[2] - grow], [hi[0] + grow, hi[1] + grow, hi[2] + grow]])
