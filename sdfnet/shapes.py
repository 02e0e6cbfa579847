"""Shapes: the field protocol, analytic SDFs, and procedural CSG shape families (manifold3d).

Frame (the *dataset frame*, shared by every family): right-handed, **+y up**, the floor at
``y = FLOOR_Y``, shapes centred on the y axis, everything inside the cube ``[-1, 1]^3``.
Units are frame units (1 = half the cube's side). No per-shape normalisation is ever applied.
"""

from __future__ import annotations

import dataclasses
import itertools
import zlib
from typing import Callable, Protocol, Sequence

import numpy as np

from sdfnet.errors import SdfnetError

FLOOR_Y = -0.75
FRAME_BOUNDS = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
INSIDE_WINDING = 0.5
"""A point is inside a mesh when its generalized winding number exceeds this: the number is 1
inside and 0 outside a closed mesh, and 0.5, half-way, still splits open meshes sensibly."""
SHAPE_FIT = 0.92
"""Every shape lies within this half-extent of the frame centre, so samples have room around it."""
# Depth by which parts fused by a union overlap: parts that merely touch (a face on a face, a
# ring on a wall) make the boolean cut slivers far below float32 resolution.
_OVERLAP = 0.01
_LIP = 0.035  # height of a bottle's lip
# Edges shorter and faces thinner than this are boolean debris for manifold's simplify to
# collapse: the shortest edge a family draws on purpose, a segment of the thinnest pole's
# circle (r = 0.02, 48 segments), is 2.6e-3, so only segment counts past ~10^4 would be touched.
_DEBRIS = 1e-5
# The final mesh must have no vertices closer and no face thinner than this: 16 float32 steps at
# |x| < 1 (2^-24 each), so a consumer's float32 arithmetic cannot flatten or flip a face, and
# 100x trimesh's 1e-8 merge tolerance, so a default trimesh.load merges nothing.
_MIN_FEATURE = 2.0**-20


class Field(Protocol):
    """Anything that maps ``points : (n, 3) float`` to ``sdf : (n,) float`` (negative inside)."""

    def __call__(self, points: np.ndarray) -> np.ndarray: ...


# ---------------------------------------------------------------------------------------------
# Analytic fields (exact SDFs), used as ground truth in tests
# ---------------------------------------------------------------------------------------------

def yaw_matrix(yaw: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``yaw`` radians about +y (x toward -z): how objects turn on a floor."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def concatenate_meshes(parts) -> tuple[np.ndarray, np.ndarray]:
    """One ``(vertices (v, 3), faces (f, 3))`` of the meshes ``parts`` (anything with
    ``vertices`` and ``faces``), each face indexing its own part's vertices; empty for none."""
    parts = list(parts)
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return (np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.faces + off for p, off in zip(parts, offsets)]))


def sphere_sdf(radius: float = 0.5, center: Sequence[float] = (0, 0, 0)) -> Field:
    """Exact SDF of a sphere."""
    c = np.asarray(center, dtype=np.float64)
    return lambda p: np.linalg.norm(np.asarray(p) - c, axis=-1) - radius


def box_sdf(half_extents: Sequence[float] = (0.5, 0.3, 0.4), center: Sequence[float] = (0, 0, 0)) -> Field:
    """Exact SDF of an axis-aligned box with the given half extents."""
    h = np.asarray(half_extents, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)

    def f(p: np.ndarray) -> np.ndarray:
        q = np.abs(np.asarray(p) - c) - h
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    return f


def torus_sdf(major: float = 0.5, minor: float = 0.2) -> Field:
    """Exact SDF of a torus around the y axis."""
    def f(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p)
        ring = np.hypot(p[:, 0], p[:, 2]) - major
        return np.hypot(ring, p[:, 1]) - minor

    return f


# ---------------------------------------------------------------------------------------------
# Procedural families
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Range:
    """A continuous parameter drawn uniformly from [lo, hi] (frame units unless stated)."""
    lo: float
    hi: float
    doc: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))

    def describe(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"


@dataclasses.dataclass(frozen=True)
class Choice:
    """A discrete structural parameter drawn from ``options``: uniformly, or with the
    probabilities ``weights`` (one per option, summing to 1) where real objects are lopsided
    (nearly every real mug has a handle)."""
    options: tuple
    doc: str = ""
    weights: tuple | None = None

    def __post_init__(self):
        if self.weights is not None and (len(self.weights) != len(self.options)
                                         or min(self.weights) < 0 or abs(sum(self.weights) - 1.0) > 1e-9):
            raise ValueError(f"Choice weights {self.weights} must be one non-negative number per option, summing to 1")

    def draw(self, rng: np.random.Generator):
        if self.weights is None:  # one integer draw, as before weights existed: same shapes
            return self.options[int(rng.integers(len(self.options)))]
        return self.options[int(np.searchsorted(np.cumsum(self.weights), rng.random(), side="right"))]

    def describe(self) -> str:
        if self.weights is None:
            return "{" + ", ".join(str(o) for o in self.options) + "}"
        return "{" + ", ".join(f"{o} ({w:.0%})" for o, w in zip(self.options, self.weights)) + "}"


@dataclasses.dataclass(frozen=True)
class Family:
    """A parametric shape family: ``build(params, segments)`` returns a manifold3d solid, z up,
    standing on z = 0 and centred on the z axis (converted to the dataset frame by ``make_shape``)."""
    name: str
    doc: str
    params: dict
    build: Callable


def _m():
    try:
        import manifold3d
    except ImportError as e:  # pragma: no cover - a hard dependency, but say what to do
        raise SdfnetError("manifold3d is required for shape generation: pip install manifold3d") from e
    return manifold3d


def _box(size, center):
    M = _m().Manifold
    return M.cube(tuple(size), center=True).translate(tuple(center))


def _cyl(h, r, z0=0.0, seg=48, r_top=None, x=0.0, y=0.0):
    M = _m().Manifold
    return M.cylinder(h, r, -1.0 if r_top is None else r_top, seg).translate((x, y, z0))


def _union(parts):
    m = _m()
    return m.Manifold.batch_boolean(list(parts), m.OpType.Add)


# Structural constants shared by the families (frame units, ~0.5 m each for furniture).
_TAPER = 0.6  # a tapered leg's radius at the floor, as a fraction of its radius at the top
_GAP = 0.01  # the reveal between neighbouring door or drawer fronts, and around them
_FRONT = 0.02  # thickness of a door or drawer front


def _zbar(p0, p1, z, width, height):
    """A horizontal bar of ``width x height`` section from (x, y) ``p0`` to ``p1``, its axis at
    height ``z``: aprons and stretchers between legs in any layout. Angles that are multiples of
    90 degrees are snapped so axis-aligned bars stay exactly axis-aligned (no 1e-16 tilts)."""
    (x0, y0), (x1, y1) = p0, p1
    length = float(np.hypot(x1 - x0, y1 - y0))
    angle = float(np.degrees(np.arctan2(y1 - y0, x1 - x0))) % 180.0
    if abs(angle - 90.0 * round(angle / 90.0)) < 1e-9:
        angle = 90.0 * round(angle / 90.0)
    bar = _m().Manifold.cube((length, width, height), center=True).rotate((0.0, 0.0, angle))
    return bar.translate(((x0 + x1) / 2, (y0 + y1) / 2, z))


def _knob(x, y, z, seg, r=0.016, length=0.025):
    """A round knob on a front whose face is the plane at ``y``, ``_OVERLAP`` deep in it."""
    return _cyl(length + _OVERLAP, r, 0.0, seg).rotate((-90.0, 0.0, 0.0)).translate((x, y - _OVERLAP, z))


def _leg(profile, x, y, z_top, r, seg, foot=(0.0, 0.0)):
    """A leg from the floor up to ``z_top``, its top centred on (x, y): a box of side 2r, a
    cylinder of radius r, or a frustum ``_TAPER`` times as thin at the floor.

    A splayed leg's foot is displaced by ``foot``. The leg is sheared rather than rotated, so
    its top stays level inside the seat and its foot flat on the floor with no clipping boolean
    (at <= 10 degrees its section differs from a rotated leg's by cos 10 = 1.5 %)."""
    M = _m().Manifold
    if profile == "square":
        leg = M.cube((2 * r, 2 * r, z_top), center=True).translate((0.0, 0.0, z_top / 2))
    else:
        leg = M.cylinder(z_top, r * (_TAPER if profile == "tapered" else 1.0), r, seg)
    fx, fy = foot
    return leg.transform(np.array([[1.0, 0.0, -fx / z_top, x + fx],
                                   [0.0, 1.0, -fy / z_top, y + fy],
                                   [0.0, 0.0, 1.0, 0.0]]))


def _leg_layout(n, half_w, half_d, spread=0.0):
    """Leg axes ``(x, y, foot_dx, foot_dy)`` at the top, in cyclic order so neighbours in the list
    are the ones aprons and ring stretchers join: four at the corners of a ``half_w x half_d``
    rectangle, or three at 120 degrees on the circle inscribed in it. Each foot moves ``spread``
    outward from the centre (along the diagonals with four legs)."""
    if n == 4:
        s = spread / np.sqrt(2.0)
        return [(sx * half_w, sy * half_d, sx * s, sy * s) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    rho = min(half_w, half_d)
    return [(rho * np.cos(a), rho * np.sin(a), spread * np.cos(a), spread * np.sin(a))
            for a in np.deg2rad([90.0, 210.0, 330.0])]


def _leg_at(leg, z, z_top):
    """Where a (possibly splayed) leg's axis crosses height ``z``."""
    x, y, fx, fy = leg
    k = 1.0 - z / z_top
    return (x + fx * k, y + fy * k)


def _leg_r(profile, r, z, z_top):
    """A leg's radius (half-width) at height ``z``."""
    return r * (_TAPER + (1.0 - _TAPER) * z / z_top) if profile == "tapered" else r


def _stretchers(kind, legs, profile, r, z_top, z, seg):
    """Bars between legs at height ``z``, of square section as wide as the leg's radius there,
    each ending on the legs' axes (inside them).

    'ring' joins neighbours, alternate bars one and a half bar-widths higher so no two bars meet
    face on face inside a leg (as real staggered stretchers do); 'H' joins the legs side by side
    and their midpoints with a thinner bar whose faces all lie inside the side bars' (with three
    legs: spokes to a taller central hub, for the same reason)."""
    if kind == "none":
        return []
    b = _leg_r(profile, r, z, z_top)
    n = len(legs)
    if kind == "ring":
        out = []
        for i in range(n):
            zi = z + (i % 2 if n == 4 else i) * 1.5 * b
            out.append(_zbar(_leg_at(legs[i], zi, z_top), _leg_at(legs[(i + 1) % n], zi, z_top), zi, b, b))
        return out
    if n == 4:
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = (_leg_at(leg, z, z_top) for leg in legs)
        mid_r, mid_l = ((x1 + x2) / 2, (y1 + y2) / 2), ((x0 + x3) / 2, (y0 + y3) / 2)
        return [_zbar((x1, y1), (x2, y2), z, b, b), _zbar((x3, y3), (x0, y0), z, b, b),
                _zbar(mid_l, mid_r, z, 0.7 * b, 0.7 * b)]
    hub = _cyl(1.6 * b, 1.2 * b, z - 0.8 * b, seg)
    return [hub] + [_zbar(_leg_at(leg, z, z_top), (0.0, 0.0), z, b, b) for leg in legs]


def _aprons(legs, z_under, depth, thick):
    """Boards between neighbouring leg tops under a top whose underside is at ``z_under``, from
    ``depth`` below it to ``_OVERLAP`` into it, centred on the legs' axes so their faces stay
    clear of the legs' (a square leg is wider than ``thick``)."""
    zc = z_under + (_OVERLAP - depth) / 2
    n = len(legs)
    return [_zbar(legs[i][:2], legs[(i + 1) % n][:2], zc, thick, depth + _OVERLAP) for i in range(n)]


def _pedestal(profile, rc, rf, z_top, seg):
    """A central column of radius ``rc`` (a box when square; flared, ``1/_TAPER`` wider at the
    floor, when tapered) standing ``_OVERLAP`` deep in a foot disc of radius ``rf``."""
    hf = 0.04
    z0, hc = hf - _OVERLAP, z_top - hf + _OVERLAP
    if profile == "square":
        column = _box((2 * rc, 2 * rc, hc), (0.0, 0.0, z0 + hc / 2))
    else:
        column = _cyl(hc, rc, z0, seg, r_top=rc * (_TAPER if profile == "tapered" else 1.0))
    return [column, _cyl(hf, rf, 0.0, seg)]


def _chair(p, seg):
    """Seat, legs (or a pedestal) with optional stretchers, a back and optional arms."""
    w, d, hs, t = p["seat_width"] / 2, p["seat_depth"] / 2, p["seat_height"], p["seat_thickness"]
    r, prof = p["leg_radius"], p["leg_profile"]
    z_top = hs - t / 2  # legs end half-way into the seat
    parts = [_box((2 * w, 2 * d, t), (0, 0, hs - t / 2))]
    if p["legs"] == "pedestal":
        parts += _pedestal(prof, 2.2 * r, 0.85 * min(w, d), z_top, seg)
    else:
        spread = z_top * np.tan(np.deg2rad(p["splay"]))
        legs = _leg_layout(4, w - 1.5 * r, d - 1.5 * r, spread)
        parts += [_leg(prof, x, y, z_top, r, seg, (fx, fy)) for x, y, fx, fy in legs]
        parts += _stretchers(p["stretchers"], legs, prof, r, z_top, p["stretcher_height"], seg)
    parts += _chair_back(p, w, d, hs, t)
    if p["arms"]:
        parts += _chair_arms(w, d, hs)
    return _union(parts)


def _chair_back(p, w, d, hs, t):
    """A solid board, or two posts joined by a top rail over 3-5 vertical slats or 2-3 rails in
    all, along the seat's back edge from the seat's mid-thickness up. The posts stand 0.02 above
    the top rail, and rails and slats are thinner than the posts, so no faces are shared."""
    bt, bh = p["back_thickness"], p["back_height"]
    y, z0, z1 = -d + bt / 2, hs - t / 2, hs + bh + t / 2
    if p["back"] == "solid":
        return [_box((2 * w, bt, z1 - z0), (0, y, (z0 + z1) / 2))]
    pw = max(1.2 * bt, 2.2 * p["leg_radius"])
    xp, rail = w - pw / 2, 0.07
    zr = z1 - 0.02 - rail / 2
    parts = [_box((pw, bt, z1 - z0), (sx * xp, y, (z0 + z1) / 2)) for sx in (-1, 1)]
    parts.append(_box((2 * xp, 0.7 * bt, rail), (0, y, zr)))
    if p["back"] == "slats":
        n = p["slats"]
        inner = 2 * (w - pw)
        sw = inner / (2 * n + 1)  # slats and the gaps between them equally wide
        lo, hi = hs - _OVERLAP, zr - rail / 2 + _OVERLAP
        parts += [_box((sw, 0.5 * bt, hi - lo), (-inner / 2 + (2 * i + 1.5) * sw, y, (lo + hi) / 2))
                  for i in range(n)]
    else:
        step = (zr - hs) / p["rails"]
        parts += [_box((2 * xp, 0.7 * bt, 0.8 * rail), (0, y, zr - i * step)) for i in range(1, p["rails"])]
    return parts


def _chair_arms(w, d, hs):
    """Arm rests 0.22 above the seat, 5 mm in from its sides, each on a support standing
    ``_OVERLAP`` deep in the seat and running back into the chair's back."""
    ah, out = 0.22, []
    for sx in (-1, 1):
        x = sx * (w - 0.035)
        out.append(_box((0.06, 1.7 * d, 0.05), (x, -0.075 * d, hs + ah)))
        out.append(_box((0.05, 0.05, ah + _OVERLAP), (x, 0.6 * d, hs + (ah - _OVERLAP) / 2)))
    return out


def _table(p, seg):
    """A rect or round top over a base (``_table_base``) inset by the overhang."""
    w, d, h, t = p["top_width"] / 2, p["top_depth"] / 2, p["height"], p["top_thickness"]
    if p["top"] == "round":
        rt = min(w, d)
        top = _cyl(t, rt, h - t, seg)
        # frames with corners fit the square inscribed in the top; three legs its circle
        w = d = rt / np.sqrt(2.0) if p["base"] in ("legs4", "trestle", "slab") else rt
    else:
        top = _box((2 * w, 2 * d, t), (0, 0, h - t / 2))
        w -= p["leg_inset"]  # rect tops often overhang their ends more than their sides
    oh = p["overhang"]
    return _union([top] + _table_base(p, w - oh, d - oh, h - t, seg))


def _table_base(p, hw, hd, z_under, seg):
    """Everything under the top, within the ``hw x hd`` half-extents the overhang leaves: four
    or three legs (with optional aprons and stretchers), a pedestal, trestles or two slabs."""
    base, r, prof = p["base"], p["leg_radius"], p["leg_profile"]
    z_top = z_under + p["top_thickness"] / 2  # legs and panels end half-way into the top
    if base == "pedestal":
        return _pedestal(prof, 2.2 * r, 0.85 * min(hw, hd), z_top, seg)
    if base == "trestle":
        return _trestles(hw, hd, z_under, z_top, r)
    if base == "slab":
        return [_box((2 * r, 2 * hd, z_top), (sx * (hw - r), 0, z_top / 2)) for sx in (-1, 1)]
    legs = _leg_layout(4 if base == "legs4" else 3, hw - r, hd - r)
    parts = [_leg(prof, x, y, z_top, r, seg) for x, y, _, _ in legs]
    if p["aprons"]:
        parts += _aprons(legs, z_under, p["apron_depth"], 0.7 * r)
    # low (coffee) tables: the stretchers stay in the legs' lower 40 %, clear of aprons and top
    z_bars = min(p["stretcher_height"], 0.4 * z_under)
    return parts + _stretchers(p["stretchers"], legs, prof, r, z_top, z_bars, seg)


def _trestles(hw, hd, z_under, z_top, r):
    """Two end frames, each a post (2r x 4r) on a foot bar with a cleat under the top (the three
    of different widths, so no faces are shared), and a long stretcher between the posts."""
    x = hw - 1.6 * r  # the foot's outer face on the frame's edge
    parts = []
    for sx in (-1, 1):
        parts += [_box((2 * r, 4 * r, z_top - 0.04), (sx * x, 0, (z_top + 0.04) / 2)),
                  _box((3.2 * r, 2 * hd, 0.06), (sx * x, 0, 0.03)),
                  _box((2.6 * r, 2 * hd - 0.04, 0.05), (sx * x, 0, z_under + _OVERLAP - 0.025))]
    parts.append(_box((2 * x, 1.6 * r, 0.08), (0, 0, 0.35 * z_top)))
    return parts


def _mug(p, seg):
    """A mug, a cup (shorter, wider, flared, thin-walled, small handle) or a bowl."""
    if p["kind"] == "bowl":
        return _bowl(p, seg)
    r, h, wall, bottom, taper = p["radius"], p["height"], p["wall"], p["bottom"], p["taper"]
    rr, size = p["handle_thickness"], p["handle_size"]
    if p["kind"] == "cup":
        r, h, taper = 1.3 * r, 0.55 * h, 1.05 + abs(taper - 1.0)
        wall, bottom, rr = 0.015 + 0.25 * (wall - 0.015), 0.6 * bottom, 0.6 * rr
    slope = r * (taper - 1.0) / h

    def r_at(z):  # the body's outer radius at height z
        return r + slope * z

    body = _cyl(h, r, 0.0, seg, r_top=r_at(h))
    # the cavity follows the outer wall's slope (a constant horizontal wall) and clears the rim
    cavity = _cyl(h + 0.05 - bottom, r_at(bottom) - wall, bottom, seg, r_top=r_at(h + 0.05) - wall)
    parts = [body]
    if p["handle"]:
        zc = p["handle_height"] * h
        big = max(min(size * h, min(zc, h - zc) - rr - 0.02), 1.5 * rr)  # loop radius (centre line)
        parts.append(_handle(p["handle_shape"], r_at, zc, big, rr, wall, seg))
    return _union(parts) - cavity


def _handle(shape, r_at, zc, big, rr, wall, seg):
    """A handle loop in the xz plane centred at height ``zc`` (centre-line radius ``big``, tube
    radius or half-thickness ``rr``): a torus half sunk in the wall ('ring'), or an extruded
    D-shaped or square loop whose horizontal arms run into the cavity (which then trims them)."""
    m = _m()
    if shape == "ring":
        ring = m.Manifold.revolve(m.CrossSection.circle(rr, 24).translate((big, 0)), seg)
        return ring.rotate((90, 0, 0)).translate((0.95 * r_at(zc), 0, zc))
    C = m.CrossSection
    xc = r_at(zc)
    x_in = min(r_at(zc - big), r_at(zc + big)) - wall - 0.02

    def rect(x0, x1, z0, z1):
        return C.square((x1 - x0, z1 - z0)).translate((x0, z0))

    if shape == "d":  # straight arms out of the wall, then a half circle
        bow = C.circle(big + rr, seg).translate((xc, zc)) ^ rect(xc, xc + 1.0, zc - 1.0, zc + 1.0)
        outer = rect(x_in, xc, zc - big - rr, zc + big + rr) + bow
        inner = rect(x_in - 1.0, xc, zc - big + rr, zc + big - rr) + C.circle(big - rr, seg).translate((xc, zc))
    else:
        outer = rect(x_in, xc + big + rr, zc - big - rr, zc + big + rr)
        inner = rect(x_in - 1.0, xc + big - rr, zc - big + rr, zc + big - rr)
    loop = m.Manifold.extrude(outer - inner, 2 * rr).translate((0, 0, -rr))
    return loop.rotate((90, 0, 0))  # extrusion axis -> y, the section's y -> z


def _bowl(p, seg):
    """A wide, shallow bowl on a foot ring, as one revolved 2D profile: a half ellipse, its cavity
    the profile's inward offset by the wall (so the wall is even, bottom included), and the foot
    ring a band under it with the cavity cut out, so the ring and the wall have no 3D seam. The
    section is built whole (across the axis) so the offset does not pull the cavity off the axis."""
    m = _m()
    C = m.CrossSection
    big, wall = 1.85 * p["radius"], p["wall"]
    depth = big * (0.5 + 0.8 * (p["height"] - 0.5))  # half to nine tenths of the rim radius
    zb = 0.025  # the bowl's lowest point, lifted off the floor by the foot ring
    phi = np.linspace(-np.pi / 2, np.pi / 2, max(8, seg // 2) + 1)
    rim = depth + 2 * wall  # the profile extends past the rim so the cavity clears it
    outer = [(big * np.sin(a), depth - (depth - zb) * np.cos(a)) for a in phi] + [(big, rim), (-big, rim)]
    body = C([np.array(outer)])
    cavity = body.offset(-wall, m.JoinType.Round, 2.0, seg)
    rf, fw = 0.5 * big, max(1.5 * wall, 0.03)
    band = C.square((fw, depth)).translate((rf - fw, 0)) + C.square((fw, depth)).translate((-rf, 0))
    # keep x >= 0 and z <= rim: revolving a section that crosses the axis duplicates its vertices there
    clip = C.square((big + 1, depth + 1)).translate((0, -1))
    return m.Manifold.revolve(((body + band) - cavity) ^ clip, seg)


def _lamp(p, seg):
    """Base, pole (an offset arm moves the shade off the base's axis, which stays on z) and shade."""
    base, hb = _lamp_base(p, seg)
    ph, sh, pr = p["pole_height"], p["shade_height"], p["pole_radius"]
    z0 = hb + ph - sh * 0.6  # the shade's lower rim
    top = z0 + sh - 0.015  # the pole ends inside the shade's top
    x = p["offset"] if p["arm"] == "offset" else 0.0
    parts = [base, _lamp_shade(p, x, z0, seg)] + _lamp_pole(pr, hb, top, x, hb + 0.45 * ph, seg)
    if p["shade"] != "dome":  # a bulb socket under the flat cap; a dome's cap is curved
        parts.append(_cyl(0.065, pr * 1.5, top - 0.07, seg, x=x))
    return _union(parts)


def _lamp_base(p, seg):
    """The base and its height: a round or square plate, or a weighted disc (a low frustum)."""
    rb = p["base_radius"]
    if p["base"] == "round":
        return _cyl(0.05, rb, 0.0, seg), 0.05
    if p["base"] == "square":
        return _box((2 * rb, 2 * rb, 0.05), (0, 0, 0.025)), 0.05
    return _cyl(0.09, rb, 0.0, seg, r_top=0.75 * rb), 0.09


def _lamp_pole(pr, hb, top, x, z_elbow, seg):
    """The pole from ``_OVERLAP`` inside the base up to ``top``. An offset arm rises to an elbow
    at ``z_elbow``, runs ``x`` sideways and rises again; its joints are spheres (1.5 pr) that the
    poles and the thinner (0.75 pr) horizontal run end in, so no two cylinders meet tangentially."""
    z_lo = hb - _OVERLAP
    if x == 0.0:
        return [_cyl(top - z_lo, pr, z_lo, seg)]
    M = _m().Manifold
    joints = [M.sphere(1.5 * pr, max(12, seg // 2)).translate((xi, 0.0, z_elbow)) for xi in (0.0, x)]
    run = M.cylinder(x, 0.75 * pr, 0.75 * pr, seg).rotate((0, 90, 0)).translate((0, 0, z_elbow))
    return joints + [run, _cyl(z_elbow - z_lo, pr, z_lo, seg), _cyl(top - z_elbow, pr, z_elbow, seg, x=x)]


def _lamp_shade(p, x, z0, seg):
    """A hollow shade open at the bottom, its lower rim at ``z0``: a cone or a cylinder (drum)
    with a 0.03 cap, or a dome (a revolved half-ellipse shell 0.03 thick)."""
    m = _m()
    sh, r0, r1 = p["shade_height"], p["shade_bottom"], p["shade_top"]
    if p["shade"] == "dome":
        th = 0.03
        a = np.linspace(0.0, np.pi / 2, max(6, seg // 4) + 1)
        pts = [(r0 * np.cos(t), sh * np.sin(t)) for t in a]
        pts += [((r0 - th) * np.cos(t), (sh - th) * np.sin(t)) for t in a[::-1]]
        return m.Manifold.revolve(m.CrossSection([np.array(pts)]), seg).translate((x, 0, z0))
    if p["shade"] == "cylinder":
        r0 = r1 = 0.5 * (r0 + r1) + 0.04
    outer = _cyl(sh, r0, z0, seg, r_top=r1, x=x)
    inner = _cyl(sh - 0.03, r0 - 0.025, z0 - 0.001, seg, r_top=max(r1 - 0.025, 0.02), x=x)
    return outer - inner


def _shoulder(kind, r0, z0, rn, z1, n):
    """Profile points from the body's top edge (r0, z0) towards the neck's foot (rn, z1), that
    point excluded: a cone, a rounded (quarter-ellipse) dome or an ogee (S-curve)."""
    if kind == "conical":
        return [(r0, z0)]
    t = np.linspace(0.0, 1.0, n + 1)[:-1]
    if kind == "rounded":
        xs, zs = rn + (r0 - rn) * np.cos(t * np.pi / 2), z0 + (z1 - z0) * np.sin(t * np.pi / 2)
    else:
        xs, zs = rn + (r0 - rn) * (1 + np.cos(np.pi * t)) / 2, z0 + (z1 - z0) * t
    return list(zip(xs.tolist(), zs.tolist()))


def _bottle(p, seg):
    """One revolved profile (shoulder, neck and lip included) so no two solids meet along a seam.

    Unioning a separate neck cylinder with the shoulder put the shoulder's top ring exactly on
    the neck's wall; the boolean then cut slivers whose vertices lie ~1e-9 apart and coincide
    after float32 rounding (zero-area faces, a mesh that falls apart once vertices are merged).
    Square and flask bodies are the same round solid warped (vertices moved, so still one
    seamless solid): fully over the body, easing to none at the neck. A cap is a wider cylinder.
    """
    m = _m()
    r, hb, rn, hn = p["radius"], p["body_height"], p["neck_radius"], p["neck_height"]
    hs, body = p["shoulder"], p["body"]
    top = hb + hs + hn
    if body == "square":
        r *= 0.85  # the square's half-side
    neck = [(rn, hb + hs)]
    if p["lip"]:
        neck += [(rn, top - _LIP), (rn * 1.25, top - _LIP), (rn * 1.25, top)]
    else:
        neck += [(rn, top)]
    shoulder = _shoulder(p["shoulder_shape"], r, hb, rn, hb + hs, max(4, seg // 6))
    bottle = m.Manifold.revolve(m.CrossSection([[(0, 0), (r, 0)] + shoulder + neck + [(0, top)]]), seg)
    if body != "round":
        bottle = bottle.warp_batch(_bottle_warp(body, p["flask_ratio"], hb, hs))
    if p["cap"]:
        cover = _LIP + 0.015 if p["lip"] else 0.03
        rc = (rn * 1.25 if p["lip"] else rn) + 0.015
        bottle = _union([bottle, _cyl(cover + p["cap_height"], rc, top - cover, seg)])
    return bottle


def _bottle_warp(body, ratio, hb, hs):
    """The vertex map making a round bottle a flask (y scaled by ``ratio``) or square (radii
    stretched onto a rounded square, the superellipse |x|^6 + |y|^6 = r^6), fully up to the
    shoulder's foot ``hb`` and easing linearly to none at the neck's foot ``hb + hs``."""
    def warp(v):
        v = np.array(v, dtype=np.float64)
        ease = 1.0 - np.clip((v[:, 2] - hb) / hs, 0.0, 1.0)
        if body == "flask":
            v[:, 1] *= 1.0 + (ratio - 1.0) * ease
        else:
            th = np.arctan2(v[:, 1], v[:, 0])
            s = (np.abs(np.cos(th)) ** 6 + np.abs(np.sin(th)) ** 6) ** (-1.0 / 6.0)
            v[:, :2] *= (1.0 + (s - 1.0) * ease)[:, None]
        return v

    return warp


def _shelf(p, seg):
    """Sides or posts, boards, a back, cubby dividers, a plinth and an optionally closed lowest bay."""
    w, d, h, t = p["width"] / 2, p["depth"] / 2, p["height"], p["board"]
    posts, over, closed = p["frame"] == "posts", p["top"] == "overhang", p["bottom"] != "open"
    side = max(1.3 * t, 0.05) if posts else t  # a post's side, or a panel's thickness
    zs = np.linspace(t / 2 + p["plinth_height"], h - t / 2, p["shelves"])
    h_side = h - t / 2 if over else h  # under an overhanging top the sides end inside it
    if posts:
        parts = [_box((side, side, h_side), (sx * (w - side / 2), sy * (d - side / 2), h_side / 2))
                 for sx in (-1, 1) for sy in (-1, 1)]
    else:
        parts = [_box((side, 2 * d, h_side), (sx * (w - side / 2), 0, h_side / 2)) for sx in (-1, 1)]
    parts += [_box((2 * w, 2 * d, t), (0, 0, z)) for z in zs[:-1]]
    if over:
        parts.append(_box((2 * w + 0.06, 2 * d + 0.03, t), (0, 0, h - t / 2)))
    else:
        parts.append(_box((2 * w, 2 * d, t), (0, 0, zs[-1])))
    if p["back"] == "solid":
        parts.append(_box((2 * w, t * 0.6, h_side), (0, -d + t * 0.3, h_side / 2)))
    elif p["back"] == "frame":  # an open back with a rail under the top
        parts.append(_box((2 * w - side, 0.6 * t, 0.08), (0, -d + 0.005 + 0.3 * t, h - t + _OVERLAP - 0.04)))
    if p["plinth"]:  # a kick board set 0.03 back, under the lowest board
        parts.append(_box((2 * w - side, 0.6 * t, zs[0]), (0, d - 0.03 - 0.3 * t, zs[0] / 2)))
    bays = list(itertools.pairwise(zs))
    parts += _shelf_bins(p["bins"], bays[1:] if closed else bays, w, d, t)
    if closed:
        parts += _shelf_front(p, w, d, t, side, bays[0], seg)
    return _union(parts)


def _shelf_bins(k, bays, w, d, t):
    """``k`` evenly spaced vertical dividers in each bay (cubbies), from board centre to board
    centre and set 0.01 in from the front and back edges so their faces clear the boards'."""
    xs = [-w + 2 * w * (j + 1) / (k + 1) for j in range(k)]
    return [_box((t, 2 * d - 0.02, z1 - z0), (x, 0, (z0 + z1) / 2)) for z0, z1 in bays for x in xs]


def _shelf_front(p, w, d, t, side, bay, seg):
    """The lowest bay closed: a block filling it behind one or two doors or 2-3 drawer fronts,
    inset in the opening with a ``_GAP`` reveal all round and 5 mm behind the boards' edges,
    each with a knob."""
    z0, z1 = bay
    face = d - 0.005
    y0, y1 = -d + 0.01, face - _FRONT  # the block, clear of the back's and the boards' faces
    parts = [_box((2 * w - side, y1 - y0, z1 - z0), (0, (y0 + y1) / 2, (z0 + z1) / 2))]
    wi, zb, zt = w - side, z0 + t / 2, z1 - t / 2  # the opening
    if p["bottom"] == "doors":
        xs = np.linspace(-wi, wi, p["door_leaves"] + 1)
        cells = [(xa, xb, zb, zt) for xa, xb in itertools.pairwise(xs)]
        knobs = [(xb - 0.05 if i == 0 else xa + 0.05, (zb + zt) / 2) for i, (xa, xb, _, _) in enumerate(cells)]
    else:
        zz = np.linspace(zb, zt, p["drawers"] + 1)
        cells = [(-wi, wi, za, zc) for za, zc in itertools.pairwise(zz)]
        knobs = [(0.0, (za + zc) / 2) for _, _, za, zc in cells]
    parts += [_box((xb - xa - _GAP, _FRONT + _OVERLAP, zc - za - _GAP),
                   ((xa + xb) / 2, face - (_FRONT + _OVERLAP) / 2, (za + zc) / 2)) for xa, xb, za, zc in cells]
    return parts + [_knob(x, face, z, seg) for x, z in knobs]


def _stool(p, seg):
    """A seat on 3-4 (splayed) legs; a foot rest as a torus through the legs or as ring bars."""
    h, t, s = p["height"], p["seat_thickness"], p["seat_size"] / 2
    r, prof, n = p["leg_radius"], p["leg_profile"], p["legs"]
    z_top = h - t / 2
    if p["seat"] == "round":
        seat = _cyl(t, s, h - t, seg)
        half = (s - 2 * r) / (np.sqrt(2.0) if n == 4 else 1.0)  # leg axes on the circle s - 2r
    else:
        seat = _box((2 * s, 2 * s, t), (0, 0, h - t / 2))
        half = s - 1.5 * r
    spread = z_top * np.tan(np.deg2rad(p["splay"]))
    legs = _leg_layout(n, half, half, spread)
    parts = [seat] + [_leg(prof, x, y, z_top, r, seg, (fx, fy)) for x, y, fx, fy in legs]
    zf = p["footring_height"] * z_top
    if p["footring"] == "ring":  # a torus through the legs' axes, thinner than the legs there
        m = _m()
        big = float(np.hypot(*_leg_at(legs[0], zf, z_top)))
        tube = m.CrossSection.circle(0.7 * _leg_r(prof, r, zf, z_top), max(12, seg // 2)).translate((big, 0))
        parts.append(m.Manifold.revolve(tube, seg).translate((0, 0, zf)))
    elif p["footring"] == "bars":
        parts += _stretchers("ring", legs, prof, r, z_top, zf, seg)
    return _union(parts)


def _cabinet(p, seg):
    """A solid carcass (its inside is never seen) on the floor, a kick box or feet, under its own
    or an overhanging top, with overlay fronts on its face."""
    w, d, h, t = p["width"] / 2, p["depth"] / 2, p["height"], p["top_thickness"]
    zb = 0.0 if p["plinth"] == "none" else p["plinth_height"]
    over = p["top"] == "overhang"
    zc = h - t + _OVERLAP if over else h  # the carcass's top
    parts = [_box((2 * w, 2 * d - _FRONT, zc - zb), (0, -_FRONT / 2, (zb + zc) / 2))]
    if over:
        parts.append(_box((2 * w + 0.04, 2 * d + 0.03, t), (0, 0.005, h - t / 2)))
    if p["plinth"] == "recessed":  # a kick box 0.04 in from the carcass's sides, back and front
        parts.append(_box((2 * w - 0.08, 2 * d - _FRONT - 0.08, zb + _OVERLAP), (0, -_FRONT / 2, (zb + _OVERLAP) / 2)))
    elif p["plinth"] == "legs":  # short tapered feet
        parts += [_cyl(zb + _OVERLAP, 0.022, 0.0, seg, r_top=0.032, x=sx * (w - 0.06), y=sy * (d - _FRONT - 0.06))
                  for sx in (-1, 1) for sy in (-1, 1)]
    parts += _cabinet_fronts(p, w, d, zb, h - t if over else h, seg)
    return _union(parts)


def _cabinet_fronts(p, w, d, z0, z1, seg):
    """Overlay fronts over the carcass's whole face (``_FRONT`` thick, ``_OVERLAP`` into it,
    ``_GAP`` apart): doors side by side, stacked drawers, or a drawer row over doors; each
    with a knob, a bar pull (vertical on doors) or no handle."""
    leaves = p["door_leaves"]
    xs = np.linspace(-w, w, leaves + 1)

    def doors(za, zc):
        return [(xa, xb, za, zc, "door", i) for i, (xa, xb) in enumerate(itertools.pairwise(xs))]

    if p["fronts"] == "doors":
        cells = doors(z0, z1)
    elif p["fronts"] == "drawers":
        zz = np.linspace(z0, z1, p["drawers"] + 1)
        cells = [(-w, w, za, zc, "drawer", 0) for za, zc in itertools.pairwise(zz)]
    else:
        zm = z1 - min(0.2, 0.3 * (z1 - z0))
        cells = doors(z0, zm) + [(xa, xb, zm, z1, "drawer", 0) for xa, xb in itertools.pairwise(xs)]
    parts = []
    for xa, xb, za, zc, kind, i in cells:
        parts.append(_box((xb - xa - _GAP, _FRONT + _OVERLAP, zc - za - _GAP),
                          ((xa + xb) / 2, d - (_FRONT + _OVERLAP) / 2, (za + zc) / 2)))
        if p["handles"] == "none":
            continue
        if kind == "door":  # by the edge the door opens at: the inner one of a pair
            x, z = (xa + 0.07 if (leaves == 2 and i == 1) else xb - 0.07), za + 0.6 * (zc - za)
            size = (0.02, min(0.12, 0.4 * (zc - za)))
        else:
            x, z = (xa + xb) / 2, (za + zc) / 2
            size = (min(0.12, 0.4 * (xb - xa)), 0.02)
        if p["handles"] == "knob":
            parts.append(_knob(x, d, z, seg))
        else:
            parts.append(_box((size[0], 0.025 + _OVERLAP, size[1]), (x, d + (0.025 - _OVERLAP) / 2, z)))
    return parts


_PROFILE = Choice(("square", "round", "tapered"), "leg section: a box, a cylinder, or a frustum thinner at the floor")
_STRETCH = Choice(("none", "H", "ring"), "bars between the legs near the floor: none, an H (3 legs: spokes to a hub), "
                  "or a ring joining neighbours at staggered heights")

FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("chair", "seat, solid/slatted/railed back, four (splayed) legs or a pedestal, optional arms", {
        "seat_width": Range(0.7, 1.1, "seat width"), "seat_depth": Range(0.6, 1.0, "seat depth"),
        "seat_height": Range(0.5, 0.75, "seat top above the floor"),
        "seat_thickness": Range(0.05, 0.12, "seat board thickness"),
        "back_height": Range(0.4, 0.75, "back height above the seat"),
        "back_thickness": Range(0.05, 0.1, "back board (and post) thickness"),
        "leg_radius": Range(0.03, 0.08, "leg radius (half-width of square legs) at the top (to 0.08: block legs)"),
        "legs": Choice((4, "pedestal"), "four legs, or a central column on a foot disc"),
        "arms": Choice((False, True), "arm rests on front supports"),
        "leg_profile": _PROFILE,
        "splay": Range(0.0, 8.0, "legs' angle from the vertical, outward along the diagonals (degrees)"),
        "back": Choice(("solid", "slats", "rails"), "back: a board, or two posts and a top rail over "
                       "vertical slats or horizontal rails"),
        "slats": Choice((3, 4, 5), "vertical slats (back = slats)"),
        "rails": Choice((2, 3), "horizontal rails, the top one included (back = rails)"),
        "stretchers": _STRETCH,
        "stretcher_height": Range(0.1, 0.25, "stretchers' height above the floor"),
    }, _chair),
    Family("table", "rect or round top on 4 or 3 legs (aprons, stretchers), a pedestal, trestles or slabs", {
        "top_width": Range(1.0, 1.7, "top width (a round top's diameter is the smaller of width and depth)"),
        "top_depth": Range(0.7, 1.2, "top depth"),
        "height": Range(0.4, 1.0, "top surface above the floor (from 0.4: coffee tables)"),
        "top_thickness": Range(0.04, 0.1, "top thickness"),
        "leg_radius": Range(0.03, 0.1, "leg radius (half-width; slab and post half-thickness; to 0.1: block legs)"),
        "top": Choice(("rect", "round"), "top shape"),
        "base": Choice(("legs4", "legs3", "pedestal", "trestle", "slab"), "support: four or three legs, a "
                       "column on a disc, two end frames with a long stretcher, or two solid side panels"),
        "leg_profile": _PROFILE,
        "aprons": Choice((False, True), "boards under the top's edge between the legs"),
        "apron_depth": Range(0.08, 0.12, "apron board depth (aprons = True)"),
        "stretchers": _STRETCH,
        "stretcher_height": Range(0.08, 0.25, "stretchers' height above the floor"),
        "overhang": Range(0.02, 0.12, "how far the top reaches past the legs' (frame's) outer faces"),
        "leg_inset": Range(0.0, 0.15, "extra inset of the legs (frame) from a rect top's ends"),
    }, _table),
    Family("mug", "mug, cup or footed bowl; ring, D or square handle", {
        "radius": Range(0.25, 0.45, "outer radius at the foot (cup: x1.3, bowl rim: x1.85)"),
        "height": Range(0.5, 1.0, "height (cup: x0.55; bowl: depth 0.5-0.9 x its rim radius)"),
        "wall": Range(0.015, 0.07, "wall thickness (cup: mapped to 0.015-0.029)"),
        "bottom": Range(0.04, 0.1, "floor thickness (cup: x0.6)"),
        "taper": Range(0.85, 1.15, "rim radius / foot radius (cup: always flaring, 1.05-1.2)"),
        "handle_thickness": Range(0.03, 0.06, "handle tube radius / half-thickness (cup: x0.6)"),
        "handle": Choice((True, False), "a handle (not on bowls)", weights=(0.9, 0.1)),
        "kind": Choice(("mug", "cup", "bowl"), "mug; cup: shorter, wider, thin wall, small handle; "
                       "bowl: wide, shallow, revolved profile on a foot ring", weights=(0.5, 0.25, 0.25)),
        "handle_shape": Choice(("ring", "d", "square"), "handle loop: a torus, a D, or a square"),
        "handle_size": Range(0.22, 0.32, "handle loop radius as a fraction of the height"),
        "handle_height": Range(0.42, 0.58, "handle centre height as a fraction of the height"),
    }, _mug),
    Family("lamp", "base, straight or elbowed pole, hollow cone/drum/dome shade", {
        "base_radius": Range(0.2, 0.4, "base radius (square: half-side)"),
        "pole_radius": Range(0.02, 0.05, "pole radius"),
        "pole_height": Range(0.7, 1.1, "pole height above the base"),
        "shade_height": Range(0.25, 0.45, "shade height"), "shade_bottom": Range(0.25, 0.45, "shade's lower radius"),
        "shade_top": Range(0.1, 0.25, "cone shade's upper radius (drum: the mean of the two + 0.04)"),
        "base": Choice(("round", "square", "weighted"), "a round or square plate, or a heavy low frustum"),
        "shade": Choice(("cone", "cylinder", "dome"), "shade shape"),
        "arm": Choice(("straight", "offset"), "a straight pole, or one with an elbow moving the shade sideways"),
        "offset": Range(0.15, 0.35, "sideways run of an offset arm"),
    }, _lamp),
    Family("bottle", "round, square or flask body, conical/rounded/ogee shoulder, neck, optional lip and cap", {
        "radius": Range(0.2, 0.4, "body radius (square: its half-side is 0.85 x this)"),
        "body_height": Range(0.5, 0.9, "body height"), "shoulder": Range(0.1, 0.3, "shoulder height"),
        "neck_radius": Range(0.06, 0.12, "neck radius"), "neck_height": Range(0.1, 0.3, "neck height"),
        "body": Choice(("round", "square", "flask"), "body section: a circle, a rounded square, or an ellipse"),
        "lip": Choice((True, False), "a lip ring at the mouth"),
        "shoulder_shape": Choice(("conical", "rounded", "ogee"), "shoulder profile: straight, a quarter "
                                 "ellipse, or an S-curve"),
        "flask_ratio": Range(0.45, 0.7, "flask's depth / width"),
        "cap": Choice((False, True), "a screw cap over the mouth"),
        "cap_height": Range(0.05, 0.12, "cap height above the mouth"),
    }, _bottle),
    Family("shelf", "side panels or corner posts, 2-5 boards, back, cubby dividers, closed lowest bay", {
        "width": Range(0.8, 1.6, "width"), "depth": Range(0.3, 0.6, "depth"), "height": Range(0.8, 1.6, "height"),
        "board": Range(0.03, 0.07, "board thickness"),
        "shelves": Choice((2, 3, 4, 5), "boards, top and bottom included"),
        "back": Choice(("solid", "none", "frame"), "back: a panel, none, or just a rail under the top"),
        "frame": Choice(("panels", "posts"), "two side panels, or four corner posts"),
        "bins": Choice((0, 1, 2, 3), "vertical dividers per bay (cubbies)"),
        "bottom": Choice(("open", "doors", "drawers"), "the lowest bay: open, or closed by doors or drawers"),
        "door_leaves": Choice((1, 2), "doors on the lowest bay (bottom = doors)"),
        "drawers": Choice((2, 3), "drawer fronts in the lowest bay (bottom = drawers)"),
        "plinth": Choice((False, True), "a kick board under the lowest board"),
        "plinth_height": Range(0.03, 0.12, "lowest board's lift off the floor"),
        "top": Choice(("flush", "overhang"), "top board flush with the sides, or overhanging them"),
    }, _shelf),
    Family("stool", "round or square seat on 3 or 4 (splayed) legs, optional foot ring", {
        "seat": Choice(("round", "square"), "seat shape"), "seat_size": Range(0.55, 0.85, "seat diameter or side"),
        "seat_thickness": Range(0.05, 0.1, "seat thickness"), "height": Range(0.6, 1.5, "seat top above the floor"),
        "legs": Choice((3, 4), "number of legs"), "leg_profile": _PROFILE,
        "leg_radius": Range(0.025, 0.05, "leg radius (half-width) at the top"),
        "splay": Range(0.0, 10.0, "legs' angle from the vertical, outward (degrees)"),
        "footring": Choice(("none", "ring", "bars"), "a foot rest: none, a torus through the legs, or bars"),
        "footring_height": Range(0.25, 0.45, "foot rest height as a fraction of the legs' length"),
    }, _stool),
    Family("cabinet", "closed box on a plinth, legs or the floor; door/drawer fronts with handles", {
        "width": Range(0.8, 1.6, "width"), "depth": Range(0.4, 0.8, "depth"), "height": Range(0.6, 1.6, "height"),
        "top_thickness": Range(0.03, 0.06, "overhanging top's thickness"),
        "top": Choice(("flush", "overhang"), "top: the carcass's own, or a board overhanging it"),
        "plinth": Choice(("none", "recessed", "legs"), "standing on the floor, a recessed kick box, or four feet"),
        "plinth_height": Range(0.05, 0.15, "plinth or feet height"),
        "fronts": Choice(("doors", "drawers", "mixed"), "doors, stacked drawers, or a drawer row over doors"),
        "door_leaves": Choice((1, 2), "doors side by side (and drawers per row when mixed)"),
        "drawers": Choice((2, 3, 4), "stacked drawers (fronts = drawers)"),
        "handles": Choice(("knob", "bar", "none"), "handle on each front"),
    }, _cabinet),
]}


def family(name: str) -> Family:
    """Look up a family by name, with a one-line error listing the known ones."""
    if name not in FAMILIES:
        raise SdfnetError(f"unknown family '{name}' (known: {', '.join(FAMILIES)})")
    return FAMILIES[name]


def shape_seed(dataset_seed: int, family_name: str, index: int) -> int:
    """The per-shape seed: a stable function of (dataset seed, family, index)."""
    return (int(dataset_seed) * 1_000_003 + zlib.crc32(family_name.encode()) + int(index)) % 2**31


@dataclasses.dataclass
class Shape:
    """A generated shape in the dataset frame: ``vertices : (v, 3) float64``, ``faces : (f, 3) int64``."""
    family: str
    params: dict
    seed: int
    draws: int
    vertices: np.ndarray
    faces: np.ndarray


def _mesh_defect(v: np.ndarray, f: np.ndarray) -> str | None:
    """Why the final (float32-rounded) mesh is unfit for consumers, or None if it is clean.

    Clean means: no two vertices within ``_MIN_FEATURE`` (so no loader's vertex merge can fuse
    them), no face thinner than ``_MIN_FEATURE`` over its longest edge (so none is, or rounds
    to, a zero-area sliver), every edge shared by exactly two faces in opposite directions, and
    a positive enclosed volume.
    """
    from scipy.spatial import cKDTree

    gap = cKDTree(v).query(v, k=2)[0][:, 1].min()
    if gap < _MIN_FEATURE:
        return f"two vertices {gap:.1e} apart"
    tri = v[f]
    doubled_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
    height = (doubled_area / longest).min()
    if height < _MIN_FEATURE:
        return f"a face {height:.1e} thin"
    edges = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    directed = np.unique(edges, axis=0)
    reverse = np.unique(edges[:, ::-1], axis=0)
    if len(directed) != len(edges) or not np.array_equal(directed, reverse):
        return "not a closed, consistently oriented surface"
    if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() <= 0:
        return "non-positive volume"
    return None


def make_shape(family_name: str, seed: int, segments: int = 48, max_draws: int = 50,
               stretch: float = 0.0) -> Shape:
    """Draw parameters from ``seed`` and build one watertight, connected solid in the dataset frame.

    Invalid draws (empty, disconnected, too large for the frame, or whose rounded mesh is not
    clean, see ``_mesh_defect``) are rejected and redrawn from the same generator, so the result
    depends only on (family, seed, segments, stretch).

    ``stretch > 0`` scales each draw by ``exp(U(-stretch, stretch))`` per dataset axis (x, y, z),
    drawn after the parameters, before the checks, and recorded as ``params["stretch"]``. With
    ``stretch = 0`` nothing more is drawn, so the shapes are exactly the unstretched ones.
    """
    if not stretch >= 0.0:
        raise SdfnetError(f"stretch must be >= 0, got {stretch}")
    fam = family(family_name)
    rng = np.random.default_rng(seed)
    for draw in range(1, max_draws + 1):
        params = {k: spec.draw(rng) for k, spec in fam.params.items()}
        solid = fam.build(params, segments).rotate((-90.0, 0.0, 0.0))  # z up -> y up
        if stretch > 0.0:
            factors = [float(np.exp(rng.uniform(-stretch, stretch))) for _ in range(3)]
            solid = solid.scale(tuple(factors))
            params["stretch"] = factors
        if hasattr(solid, "simplify"):  # manifold3d >= 3.0
            # Booleans keep seams between faces of different input solids (a collinear triangle
            # where a shelf's board, panel and back meet) and leave slivers where curved parts
            # cross; as_original() drops the seams so simplify can collapse them.
            solid = solid.as_original().simplify(_DEBRIS)
        if solid.is_empty() or solid.status().name != "NoError" or len(solid.decompose()) != 1:
            continue
        # Float64 out of manifold when it can, so vertices are rounded to float32 once, at the end.
        mesh = solid.to_mesh64() if hasattr(solid, "to_mesh64") else solid.to_mesh()
        v = np.array(mesh.vert_properties[:, :3], dtype=np.float64)
        f = np.asarray(mesh.tri_verts, dtype=np.int64)
        v[:, 1] += FLOOR_Y - v[:, 1].min()
        if np.abs(v).max() > SHAPE_FIT:
            continue
        # Round through float32 so the file and the in-memory shape are identical; check after
        # rounding, since that is what every consumer reads.
        v = v.astype(np.float32).astype(np.float64)
        if _mesh_defect(v, f) is not None:
            continue
        return Shape(family_name, params, int(seed), draw, v, f)
    raise SdfnetError(f"family '{family_name}': no valid shape in {max_draws} draws from seed {seed}")
