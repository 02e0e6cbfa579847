"""The objects in a depth capture of a scene: the floor removed, the rest split into objects,
each with the evidence its posed fit takes.

``observe_scene`` reads a capture in its own frame (``evidence.posed_pixels``: up and the floor
from the support plane) and keeps every object; ``observe_posed`` (``--pose auto`` of one
object) keeps the largest. Both find them so:

1. the points above the floor fall into the connected components of a radius graph
   (``evidence.object_clusters``) in which vertical gaps count less; a part joins a larger one
   near it, or with their footprints overlapping, or across a gap hidden from the camera
   (``_merge_parts``); what is left too small to be an object is dropped as strays;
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
from typing import Callable

import numpy as np

from sdfnet.sensing.capture import Camera
from sdfnet.config import CaptureConfig
from sdfnet.errors import SdfnetError
from sdfnet.sensing.evidence import (MIN_OBJECT_POINTS, OTHER_OBJECT_FRACTION, Observation, cluster_radius, object_clusters,
                             other_objects_warning, posed_pixels)

SCENE_OBJECT_POINTS = 100
"""An object of fewer points, once its parts have joined (``_merge_parts``), is dropped as stray
pixels: fewer than 100 pixels give a fit little to go on. Not measured."""

VERTICAL_SQUEEZE = 3.0
"""Objects are found as the components of a radius graph in which vertical gaps count a third:
a view breaks one object into parts stacked above one another (a chair's back over its seat, a
lamp's shade over its pole, legs under a top, cut where they are one pixel wide), while objects
stand side by side. What stands on a top joins the object under it here and is split off again
(``split_on_top``)."""

PART_GAP_NEAR = 2.5
PART_RULES = ((6.0, 0.25), (15.0, 0.6))
"""A view cuts parts off an object where it is one pixel wide or hidden (a leg below a table's
apron, a lamp's arm, a chair's foot ring under its seat): a component joins a larger one within
2.5 link radii of it (10 point spacings) whatever their footprints (xz boxes); within 6 radii
where a quarter of one's footprint lies inside the other's, within 15 where 60 % does. Objects
that stand closer than that are taken for one (the scene recipe keeps them 15 cm apart; at
640 x 480 from 3-4 m a radius is about 2 cm). Tuned on datasets/scenes.toml's 20 scenes."""

HIDDEN_GAP, HIDDEN_SAMPLES, HIDDEN_SHARE, HIDDEN_GROWTH = 1.0, 16, 0.8, 1.5
"""One object seen on both sides of a nearer one (a chair behind a cabinet: its back above it,
its legs beside it) comes apart in parts a long way apart: a part joins a larger one up to that
one's own size away when the straight gap between their nearest points is hidden from the camera
at 80 % of 16 points along it (``gap_hidden``), and joining it makes the larger one's footprint
at most 50 % longer (a chair seen behind a cabinet: its seat joined its back's 0.46 m-wide strip
at 1.3x). A gap the camera sees through is empty space. What this gets wrong: a small object
close behind a larger one, the gap between them hidden by a third, joins it."""

ON_TOP_PART_RULES = ((15.0, 0.6),)
"""On a top, pieces join only where one's footprint lies mostly inside the other's (a lamp's
shade over its pole): a mug beside a lamp on one table stays a mug."""

TOP_MIN_RISE = 0.3
"""A top lies at least 30 % of its object's height above the floor: a lamp's base, a round
platform a pole rises from, is a flat disc near the floor, not a top with objects on it."""

TOP_MIN_SHARE = 0.1
"""A top holds at least 10 % of its object's points within one noise band of one height."""

TOP_FLATNESS, TOP_FLATNESS_BANDS = 0.75, 3
"""A top is flat: of its object's points within 3 noise bands of its height, at least 75 % lie
within one. On the 40 scenes of datasets/scenes.toml's seeds 15 and 16 (640x480) every top that
held an object scored 0.84-0.97; a bottle's sloping shoulder, whose neck was split off as an object
standing on it, 0.66 (bottles 0.39-0.67, mug rims 0.49-0.63)."""

ON_TOP_INSIDE = 0.8
"""An object on a top has at least 80 % of its points inside the outline (convex hull, xz) of
the top's points."""

ON_TOP_MAX_EXTENT = 0.7
"""An object on a top spans at most 70 % of the top's width (the longer side of each's xz box): a
chair's back and arms span the seat."""

ON_TOP_BASE_GAP = 0.25
"""An object on a top stands on it: its lowest point seen lies within a quarter of its height
above the top (a chair's arm rail floats a hand's width over the seat)."""

ON_TOP_EDGE_CLEARANCE = 0.5
"""An object on a top has its centre (xz) at least half its own half-width inside the top's
outline (a mug wholly on the top has its centre a full radius in; its visible side's box shifts
that by at most half a radius toward the camera): a chair's back and arms stand on the seat's
edges (a held-out chair's arm rail: 0.38)."""


def _top_height(heights: np.ndarray, floor: float, band: float) -> tuple[float, np.ndarray] | None:
    """``(height, inlier mask)`` of the densest horizontal layer of ``heights (n,)`` (points of
    one object, up-turned frame) at least ``TOP_MIN_RISE`` of its height above ``floor``, within
    ``band``; None when it holds under ``TOP_MIN_SHARE`` of the points or is not flat
    (``TOP_FLATNESS``)."""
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
    off = np.abs(heights - h)
    if (off <= band).sum() < TOP_FLATNESS * (off <= TOP_FLATNESS_BANDS * band).sum():
        return None  # a sloping layer (a bottle's shoulder), not a flat top
    return h, off <= band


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
    comps = _components(points[rest], radius)
    low = np.bincount(comps, weights=(points[rest, 1] < h - band).astype(float)) > 0
    above = rest[~low[comps]]  # the parts wholly above the top: what stands on it, in pieces
    if len(above) < SCENE_OBJECT_POINTS:
        return whole
    # footprints alone join pieces here: objects side by side on one top may stand close
    labels = _merge_parts(points[above], _components(points[above], radius), radius, near=0.0,
                          rules=ON_TOP_PART_RULES)
    top_xz = points[layer][:, [0, 2]]
    top_width = float((top_xz.max(0) - top_xz.min(0)).max())
    found, taken = [], np.zeros(len(points), bool)
    for c in np.unique(labels[labels >= 0]):
        idx = above[labels == c]
        xz = points[idx][:, [0, 2]]
        half = float((xz.max(0) - xz.min(0)).max()) / 2
        inside, _ = _inside_hull(top_xz, xz)
        _, centre_depth = _inside_hull(top_xz, ((xz.max(0) + xz.min(0)) / 2)[None])
        rise = float(points[idx, 1].max()) - h
        if (inside.mean() >= ON_TOP_INSIDE and 2 * half <= ON_TOP_MAX_EXTENT * top_width
                and centre_depth[0] >= ON_TOP_EDGE_CLEARANCE * half
                and float(points[idx, 1].min()) - h <= ON_TOP_BASE_GAP * rise):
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


def _join_rule(gap: float, overlap: float, radius: float, near: float, rules: tuple) -> bool:
    """Whether two components ``gap`` apart whose footprints overlap by ``overlap`` (the larger
    share of either's xz box inside the other's) are parts of one object: within ``near`` radii,
    or within ``g`` radii at an overlap of at least ``o`` for some ``(g, o)`` of ``rules``."""
    return gap < near * radius or any(gap < g * radius and overlap >= o for g, o in rules)


def gap_hidden(depth: np.ndarray, cam: Camera, turn: np.ndarray, a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Whether the straight gap from ``a (3,)`` to ``b (3,)`` (up-turned frame) is hidden from the
    camera ``cam`` of ``depth (h, w)`` (``turn``: world -> up-turned): at ``HIDDEN_SHARE`` of
    ``HIDDEN_SAMPLES`` points along it, the pixel sees something no farther than the point
    (``margin`` of slack), or lies outside the image. A gap seen through (the floor or a miss
    behind it) is empty space between two objects."""
    t = np.linspace(0.0, 1.0, HIDDEN_SAMPLES + 2)[1:-1, None]
    world = (a + t * (b - a)) @ turn
    c = world @ cam.extrinsic[:3, :3].T + cam.extrinsic[:3, 3]
    z = np.maximum(c[:, 2], 1e-12)
    u = np.round(cam.fx * c[:, 0] / z + cam.cx).astype(int)
    v = np.round(cam.fy * c[:, 1] / z + cam.cy).astype(int)
    inside = (c[:, 2] > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    d = np.full(len(t), -np.inf)  # outside the image: unknown, as good as hidden
    d[inside] = depth[v[inside], u[inside]]
    seen_through = np.isnan(d) | (d > c[:, 2] + margin)
    return float(np.mean(~seen_through)) >= HIDDEN_SHARE


def _footprint_growth(big: tuple, part: tuple) -> float:
    """How much longer the longer side of box ``big``'s xz footprint (lo (3,), hi (3,)) gets
    with box ``part`` joined to it."""
    lo, hi = np.minimum(big[0], part[0]), np.maximum(big[1], part[1])
    return float((hi - lo)[[0, 2]].max()) / max(float((big[1] - big[0])[[0, 2]].max()), 1e-12)


def _merge_parts(points: np.ndarray, labels: np.ndarray, radius: float, near: float = PART_GAP_NEAR,
                 rules: tuple | None = None, hidden: Callable[[np.ndarray, np.ndarray], bool] | None = None
                 ) -> np.ndarray:
    """``(n,)`` object index of each point (-1: stray) from component ``labels (n,)``: the
    smallest part joins the nearest larger one it may (``_join_rule``: within ``near`` radii, or
    by ``rules``, default ``PART_RULES``; or, given ``hidden(a, b)``, a test that the gap between
    two points is hidden from the camera, within ``HIDDEN_GAP`` of the larger part's size with
    its gap hidden: one object seen on both sides of a nearer one), the parts' boxes grow with
    what joined them, until no part can join; an object left under ``SCENE_OBJECT_POINTS``
    points is stray."""
    from scipy.spatial import cKDTree

    rules = PART_RULES if rules is None else rules
    groups = [np.flatnonzero(labels == c) for c in range(int(labels.max()) + 1)] if len(labels) else []
    far = max([near] + [g for g, _ in rules]) * radius
    joined = True
    while joined and len(groups) > 1:
        joined = False
        groups.sort(key=len, reverse=True)
        boxes = [(points[g].min(0), points[g].max(0)) for g in groups]
        trees: dict[int, cKDTree] = {}
        for c in range(len(groups) - 1, 0, -1):
            best, best_gap = -1, np.inf
            for b in range(c):
                lo_b, hi_b = boxes[b]
                lo_c, hi_c = boxes[c]
                reach = max(far, HIDDEN_GAP * float((hi_b - lo_b).max())) if hidden else far
                if np.linalg.norm(np.maximum(0, np.maximum(lo_b - hi_c, lo_c - hi_b))) >= reach:
                    continue
                if b not in trees:
                    trees[b] = cKDTree(points[groups[b]])
                tree = trees[b]
                dist, nearest = tree.query(points[groups[c]], k=1, distance_upper_bound=reach)
                i = int(np.argmin(dist))
                gap = float(dist[i])
                if not np.isfinite(gap):
                    continue
                fc, fb = (lo_c[[0, 2]], hi_c[[0, 2]]), (lo_b[[0, 2]], hi_b[[0, 2]])
                overlap = max(_box_overlap(fc, fb), _box_overlap(fb, fc))
                joins = _join_rule(gap, overlap, radius, near, rules) or (
                    hidden is not None and _footprint_growth(boxes[b], boxes[c]) <= HIDDEN_GROWTH
                    and hidden(points[groups[c][i]], points[groups[b][nearest[i]]]))
                if joins and gap < best_gap:
                    best, best_gap = b, gap
            if best >= 0:
                groups[best] = np.concatenate([groups[best], groups.pop(c)])
                joined = True
                break
    owner = np.full(len(labels), -1)
    for k, g in enumerate(groups):
        if len(g) >= SCENE_OBJECT_POINTS:
            owner[g] = k
    return owner


def scene_objects(points: np.ndarray, floor: float, band: float,
                  hidden: Callable[[np.ndarray, np.ndarray], bool] | None = None) -> tuple[list[tuple[np.ndarray, float]], int]:
    """The objects among ``points (n, 3)`` (up-turned frame, the floor's points removed), each
    object followed by those on its top: ``([(mask (n,), base height), ...], stray points
    dropped)``. ``hidden(a,
    b)``: whether the gap between two points is hidden from the camera (``gap_hidden``; None:
    parts join by their gaps and footprints alone)."""
    if len(points) == 0:
        return [], 0
    radius = cluster_radius(points)
    mine = _merge_parts(points, _components(points, radius), radius, hidden=hidden)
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


def _objects_above_floor(px, cfg: CaptureConfig, name: str) -> tuple[list, np.ndarray, float, float, int, list[str]]:
    """``(objects, above, floor, band, strays, warnings)``: ``scene_objects`` over the points of
    ``px`` (``PosedPixels``) above its floor (``above``: their indices), largest first; a capture
    without a floor plane stands its objects on its lowest point (with a warning)."""
    warnings = list(px.notes)
    floor = px.floor
    if floor is None:
        floor = float(px.turned[:, 1].min())
        warnings.append(f"{name}: no floor plane found: objects stand on the lowest point seen")
    above = np.flatnonzero(~px.on_plane)
    band = px.plane["band"] if px.plane is not None else cfg.plane_threshold
    margin = 2 * band
    found, strays = scene_objects(px.turned[above], floor, band,
                                  lambda a, b: gap_hidden(px.depth, px.cam, px.turn, a, b, margin))
    return sorted(found, key=lambda f: -int(f[0].sum())), above, floor, band, strays, warnings


def observe_posed(depth: np.ndarray, camera: Camera, cfg: CaptureConfig = CaptureConfig(), up: np.ndarray | None = None,
                  name: str = "capture") -> Observation:
    """``evidence.observe`` for one object in a capture whose world is not the dataset frame
    (``--pose auto``, ``evidence.posed_pixels``): the largest object above the floor, found as a
    scene's are (its parts joined, what stands on it split off), a warning naming the others of
    at least ``OTHER_OBJECT_FRACTION`` of its size; empty rays clipped to a box around it. The
    returned ``Observation`` is in that frame, with ``up`` and ``floor`` set (None: no plane)."""
    px = posed_pixels(depth, camera, cfg, up, name)
    above = ~px.on_plane
    if above.sum() < MIN_OBJECT_POINTS:
        raise SdfnetError(f"{name}: only {int(above.sum())} pixels see something above the floor (need "
                          f"{MIN_OBJECT_POINTS}): no object in view")
    found, idx, floor, _, _, _ = _objects_above_floor(px, cfg, name)
    if not found or found[0][0].sum() < MIN_OBJECT_POINTS:
        n = int(found[0][0].sum()) if found else 0
        raise SdfnetError(f"{name}: the largest object in view has only {n} pixels (need "
                          f"{max(MIN_OBJECT_POINTS, SCENE_OBJECT_POINTS)}): too small or too far in this image to "
                          f"reconstruct")
    main, base = found[0]
    others = [int(m.sum()) for m, _ in found[1:] if m.sum() >= OTHER_OBJECT_FRACTION * main.sum()]
    is_object = np.zeros(len(px.world), bool)
    is_object[idx[main]] = True
    # on the floor: the plane's height, or None without one (the fit takes the lowest point)
    return px.observation(is_object, cfg, None if base == floor else base,
                          notes=other_objects_warning(int(main.sum()), others))


def observe_scene(depth: np.ndarray, camera: Camera, cfg: CaptureConfig = CaptureConfig(),
                  up: np.ndarray | None = None, name: str = "capture") -> SceneObservation:
    """Every object of a scene capture in a frame of its own (``evidence.posed_pixels``): the
    points above the floor split into objects (``scene_objects``), each with its own evidence
    (``PosedPixels.observation``), largest first. A capture whose floor cannot be found takes its
    lowest point as the floor (with a warning); one with nothing above the floor has no objects."""
    px = posed_pixels(depth, camera, cfg, up, name)
    found, above, floor, band, strays, warnings = _objects_above_floor(px, cfg, name)
    if strays >= MIN_OBJECT_POINTS:  # as many pixels in no object as the least an object needs: some may be missing
        h, w = depth.shape
        warnings.append(f"{name}: {strays} pixels above the floor are in no object (pieces under "
                        f"{SCENE_OBJECT_POINTS} pixels are dropped): objects too small or too far for a {w} x {h} "
                        f"capture may be missing; a finer capture, or one from nearer, finds them")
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
