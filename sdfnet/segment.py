"""The objects in a depth capture of a scene: the floor removed, the rest split into objects,
each with the evidence its posed fit takes.

``observe_scene`` reads a capture as ``evidence.observe_posed`` does (up and the floor from the
support plane) and then, instead of keeping the largest object, keeps every one:

1. the points above the floor fall into the connected components of a radius graph
   (``evidence.object_clusters``); components too small to be objects join a neighbour whose box
   holds them, or are dropped as strays;
2. an object standing on another's top is split off it (``split_on_top``). The floor and a table
   top are told apart by what lies below them: the floor is the lowest plane with almost nothing
   under it (``evidence.support_plane``), a top has its own legs or body below, so it stays part
   of its object; what stands on the top is a component of its own once the top's points are
   set aside, lies wholly above it, inside its outline, and is much smaller than it (a chair's
   back stands on its seat too, but along an edge and as wide as the seat).

Occlusion needs no special case: an object's free space comes from every pixel that is not its
own, each ray empty up to whatever it hit (``PosedPixels.observation``), so the pixels of a nearer
object clear space only in front of it, and the floor and the misses clear it for all.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sdfnet.capture import Camera
from sdfnet.config import CaptureConfig
from sdfnet.evidence import (MIN_OBJECT_POINTS, NEAR_FRAGMENT_GROW, Observation, cluster_radius, object_clusters,
                             posed_pixels)

SCENE_OBJECT_POINTS = 100
"""A component with fewer points is not an object of its own: it joins the object whose box
(grown by ``NEAR_FRAGMENT_GROW``) holds it (a leg cut off by occlusion), or is dropped as stray
pixels. An object that shows fewer than 100 pixels gives its fit little to go on. Not measured."""

VERTICAL_SQUEEZE = 3.0
"""Objects are found as the components of a radius graph in which vertical gaps count a third:
a view breaks one object into parts stacked above one another (a chair's back over its seat, a
lamp's shade over its pole, legs under a top, cut where they are one pixel wide), while objects
stand side by side. What stands on a top joins the object under it here and is split off again
(``split_on_top``)."""

PART_GAP_NEAR, PART_GAP_FAR, PART_OVERLAP = 2.5, 10.0, 0.6
"""A view cuts parts off an object where it is one pixel wide or hidden (a leg below a table's
apron, a lamp's arm): a component joins a larger one within 2.5 link radii of it (10 point
spacings), or within 10 where at least 60 % of one's footprint (xz box) lies inside the other's. Objects
that stand closer than that are taken for one (the scene recipe keeps them 15 cm apart)."""

TOP_MIN_RISE = 0.3
"""A top lies at least 30 % of its object's height above the floor: a lamp's base, a round
platform a pole rises from, is a flat disc near the floor, not a top with objects on it."""

TOP_MIN_SHARE = 0.1
"""A top holds at least 10 % of its object's points within one noise band of one height."""

ON_TOP_INSIDE = 0.8
"""An object on a top has at least 80 % of its points inside the outline (convex hull, xz) of
the top's points."""

ON_TOP_MAX_EXTENT = 0.7
"""An object on a top spans at most 70 % of the top's width (the longer side of each's xz box): a
chair's back and arms span the seat."""

ON_TOP_EDGE_CLEARANCE = 0.25
"""An object on a top has its centre (xz) at least a quarter of its own half-width inside the
top's outline: a chair's back stands on the seat's rear edge."""


def _top_height(heights: np.ndarray, floor: float, band: float) -> tuple[float, np.ndarray] | None:
    """``(height, inlier mask)`` of the densest horizontal layer of ``heights (n,)`` (points of
    one object, up-turned frame) at least ``TOP_MIN_RISE`` of its height above ``floor``, within
    ``band``; None when it holds under ``TOP_MIN_SHARE`` of the points."""
    rise = floor + TOP_MIN_RISE * (heights.max() - floor)
    cand = np.sort(heights[heights > rise])
    if len(cand) < MIN_OBJECT_POINTS:
        return None
    counts = np.searchsorted(cand, cand + band, "right") - np.searchsorted(cand, cand - band, "left")
    if counts.max() < TOP_MIN_SHARE * len(heights):
        return None
    centre = float(cand[int(np.argmax(counts))])
    layer = np.abs(heights - centre) <= band
    h = float(np.median(heights[layer]))
    return h, np.abs(heights - h) <= band


def _inside_hull(hull_pts: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(inside (m,), signed distance to the hull's boundary (m,))`` of xz ``pts`` against the
    convex hull of xz ``hull_pts`` (positive inside)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(hull_pts)
    except (QhullError, ValueError):  # a degenerate (collinear) top
        return np.zeros(len(pts), bool), np.full(len(pts), -np.inf)
    eq = hull.equations  # a . x + b <= 0 inside, |a| = 1
    dist = -(pts @ eq[:, :2].T + eq[:, 2]).max(1)
    return dist >= 0, dist


def split_on_top(points: np.ndarray, floor: float, band: float, radius: float) -> list[tuple[np.ndarray, float]]:
    """One object's ``points (n, 3)`` (up-turned frame) split into the object and whatever stands
    on its top (the module's rules): ``[(mask (n,), base height), ...]``, the object itself first
    (standing on ``floor``), then each object on its top (standing at the top's height). ``band``:
    the noise half-width of a plane; ``radius``: the radius graph's link length."""
    whole = [(np.ones(len(points), bool), floor)]
    top = _top_height(points[:, 1], floor, band)
    if top is None:
        return whole
    h, layer = top
    rest = np.flatnonzero(~layer)
    if len(rest) < SCENE_OBJECT_POINTS:
        return whole
    # footprints alone join parts here: objects side by side on one top may stand close
    labels = _merge_parts(points[rest], _components(points[rest], radius), radius, near=0.0)
    top_xz = points[layer][:, [0, 2]]
    top_width = float((top_xz.max(0) - top_xz.min(0)).max())
    found, taken = [], np.zeros(len(points), bool)
    for c in np.unique(labels[labels >= 0]):
        idx = rest[labels == c]
        if len(idx) < SCENE_OBJECT_POINTS or points[idx, 1].min() < h - band:
            continue
        xz = points[idx][:, [0, 2]]
        half = float((xz.max(0) - xz.min(0)).max()) / 2
        inside, _ = _inside_hull(top_xz, xz)
        _, centre_depth = _inside_hull(top_xz, ((xz.max(0) + xz.min(0)) / 2)[None])
        if (inside.mean() >= ON_TOP_INSIDE and 2 * half <= ON_TOP_MAX_EXTENT * top_width
                and centre_depth[0] >= ON_TOP_EDGE_CLEARANCE * half):
            mask = np.zeros(len(points), bool)
            mask[idx] = True
            found.append((mask, h))
            taken |= mask
    if not found:
        return whole
    return [(~taken, floor)] + found


def _components(points: np.ndarray, radius: float) -> np.ndarray:
    """Component labels (largest first) of the radius graph over ``points (n, 3)`` (up-turned)
    with vertical gaps squeezed by ``VERTICAL_SQUEEZE``."""
    return object_clusters(points * np.array([1.0, 1.0 / VERTICAL_SQUEEZE, 1.0]), radius)


def _box_overlap(a: tuple, b: tuple) -> float:
    """Share of xz box ``a`` (lo (2,), hi (2,)) that box ``b`` covers."""
    lo, hi = np.maximum(a[0], b[0]), np.minimum(a[1], b[1])
    area = float(np.prod(np.maximum(a[1] - a[0], 1e-12)))
    return float(np.prod(np.maximum(hi - lo, 0.0))) / area


def _merge_parts(points: np.ndarray, labels: np.ndarray, radius: float, near: float = PART_GAP_NEAR) -> np.ndarray:
    """``(n,)`` object index of each point (-1: stray) from component ``labels (n,)`` (0 the
    largest), smallest first: a component joins the larger one nearest to it when the gap
    between them is under ``near`` radii, or under ``PART_GAP_FAR`` radii with either's xz
    box ``PART_OVERLAP`` inside the other's; a remaining component under ``SCENE_OBJECT_POINTS`` is
    stray."""
    from scipy.spatial import cKDTree

    sizes = np.bincount(labels)
    parts = [points[labels == c] for c in range(len(sizes))]
    boxes = [(p.min(0), p.max(0)) for p in parts]
    trees: dict[int, cKDTree] = {}
    owner = np.arange(len(sizes))
    far = PART_GAP_FAR * radius
    for c in range(len(sizes) - 1, 0, -1):  # smallest first; labels are ranked by size
        best, best_gap = -1, np.inf
        for b in range(c):
            box_gap = np.linalg.norm(np.maximum(0, np.maximum(boxes[b][0] - boxes[c][1], boxes[c][0] - boxes[b][1])))
            if box_gap >= far:
                continue
            tree = trees.get(b) or trees.setdefault(b, cKDTree(parts[b]))
            gap = float(tree.query(parts[c], k=1, distance_upper_bound=far)[0].min())
            fc, fb = (boxes[c][0][[0, 2]], boxes[c][1][[0, 2]]), (boxes[b][0][[0, 2]], boxes[b][1][[0, 2]])
            inside = max(_box_overlap(fc, fb), _box_overlap(fb, fc)) >= PART_OVERLAP
            if (gap < near * radius or (inside and gap < far)) and gap < best_gap:
                best, best_gap = b, gap
        if best >= 0:
            owner[c] = best
    for c in range(len(sizes)):  # follow chains of parts to their root
        while owner[owner[c]] != owner[c]:
            owner[c] = owner[owner[c]]
    total = np.bincount(owner, weights=sizes, minlength=len(sizes))
    owner[total[owner] < SCENE_OBJECT_POINTS] = -1
    return owner[labels]


def scene_objects(points: np.ndarray, floor: float, band: float) -> tuple[list[tuple[np.ndarray, float]], int]:
    """The objects among ``points (n, 3)`` (up-turned frame, the floor's points removed), largest
    component first: ``([(mask (n,), base height), ...], stray points dropped)``."""
    if len(points) == 0:
        return [], 0
    radius = cluster_radius(points)
    mine = _merge_parts(points, _components(points, radius), radius)
    roots = [r for r in np.unique(mine[mine >= 0])]
    roots.sort(key=lambda r: -int((mine == r).sum()))
    objects = []
    for r in roots:
        idx = np.flatnonzero(mine == r)
        for mask, base in split_on_top(points[idx], floor, band, radius):
            full = np.zeros(len(points), bool)
            full[idx[mask]] = True
            objects.append((full, base))
    return objects, int((mine < 0).sum())


@dataclasses.dataclass
class SceneObservation:
    """A scene capture read for reconstruction: one ``Observation`` per object (each in the
    capture's frame, its ``floor`` the height it stands at: the floor, or the top it stands on),
    the support ``plane``, pixel ``counts`` (``strays``: object-like pixels in no object) and
    ``warnings``."""
    objects: list[Observation]
    plane: dict | None
    up: np.ndarray
    floor: float
    counts: dict
    warnings: list[str]


def observe_scene(depth: np.ndarray, camera: Camera, cfg: CaptureConfig = CaptureConfig(),
                  up: np.ndarray | None = None, name: str = "capture") -> SceneObservation:
    """Every object of a scene capture in a frame of its own (``evidence.posed_pixels``): the
    points above the floor split into objects (``scene_objects``), each with its own evidence
    (``PosedPixels.observation``), largest first. A capture whose floor cannot be found takes its
    lowest point as the floor (with a warning); one with nothing above the floor has no objects."""
    px = posed_pixels(depth, camera, cfg, up, name)
    warnings = list(px.notes)
    floor = px.floor
    if floor is None:
        floor = float(px.turned[:, 1].min())
        warnings.append(f"{name}: no floor plane found: objects stand on the lowest point seen")
    above = np.flatnonzero(~px.on_plane)
    band = px.plane["band"] if px.plane is not None else cfg.plane_threshold
    found, strays = scene_objects(px.turned[above], floor, band)
    objects = []
    for mask, base in found:
        is_object = np.zeros(len(px.world), bool)
        is_object[above[mask]] = True
        objects.append(px.observation(is_object, cfg, base))
    for o in objects:
        o.warnings = []  # the capture's notes are the scene's, said once
    counts = {**px.counts(np.zeros(len(px.world), bool)), "objects": len(objects), "strays": strays}
    counts.pop("object")
    counts.pop("other_objects")
    return SceneObservation(objects, px.plane, px.up, floor, counts, warnings)
