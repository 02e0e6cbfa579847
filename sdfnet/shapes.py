"""Shapes: the field protocol, analytic SDFs, and procedural CSG shape families (manifold3d).

Frame (the *dataset frame*, shared by every family): right-handed, **+y up**, the floor at
``y = FLOOR_Y``, shapes centred on the y axis, everything inside the cube ``[-1, 1]^3``.
Units are frame units (1 = half the cube's side). No per-shape normalisation is ever applied.
"""

from __future__ import annotations

import dataclasses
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
    """A discrete structural parameter drawn uniformly from ``options``."""
    options: tuple
    doc: str = ""

    def draw(self, rng: np.random.Generator):
        return self.options[int(rng.integers(len(self.options)))]

    def describe(self) -> str:
        return "{" + ", ".join(str(o) for o in self.options) + "}"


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


def _legs(kind, half_w, half_d, z_top, r, seg, inset):
    """Leg set under a top whose underside is at ``z_top``."""
    if kind == "pedestal":
        return [_cyl(z_top, r * 2.2, 0.0, seg),
                _cyl(0.04, min(half_w, half_d) * 0.85, 0.0, seg)]
    if kind == 3:
        rad = min(half_w, half_d) - inset
        return [_cyl(z_top, r, 0.0, seg, x=rad * np.cos(a), y=rad * np.sin(a))
                for a in np.deg2rad([90, 210, 330])]
    xs, ys = half_w - inset, half_d - inset
    return [_cyl(z_top, r, 0.0, seg, x=sx * xs, y=sy * ys) for sx in (-1, 1) for sy in (-1, 1)]


def _chair(p, seg):
    w, d, hs, t = p["seat_width"] / 2, p["seat_depth"] / 2, p["seat_height"], p["seat_thickness"]
    parts = [_box((2 * w, 2 * d, t), (0, 0, hs - t / 2))]
    parts += _legs(p["legs"], w, d, hs - t / 2, p["leg_radius"], seg, p["leg_radius"] * 1.5)
    bt = p["back_thickness"]
    parts.append(_box((2 * w, bt, p["back_height"] + t), (0, -d + bt / 2, hs + p["back_height"] / 2)))
    if p["arms"]:
        ah = 0.22
        for sx in (-1, 1):
            parts.append(_box((0.06, 2 * d * 0.85, 0.05), (sx * (w - 0.03), -0.075 * d, hs + ah)))
            parts.append(_box((0.05, 0.05, ah), (sx * (w - 0.03), d * 0.6, hs + ah / 2)))
    return _union(parts)


def _table(p, seg):
    w, d, h, t = p["top_width"] / 2, p["top_depth"] / 2, p["height"], p["top_thickness"]
    if p["top"] == "round":
        r = min(w, d)
        top = _cyl(t, r, h - t, seg)
        w = d = r / np.sqrt(2) + 0.02 if p["legs"] == 4 else r
    else:
        top = _box((2 * w, 2 * d, t), (0, 0, h - t / 2))
    parts = [top] + _legs(p["legs"], w, d, h - t / 2, p["leg_radius"], seg, p["leg_radius"] * 2)
    return _union(parts)


def _mug(p, seg):
    m = _m()
    r, h, wall = p["radius"], p["height"], p["wall"]
    body = _cyl(h, r, 0.0, seg, r_top=r * p["taper"])
    cavity = _cyl(h, r - wall, p["bottom"], seg, r_top=r * p["taper"] - wall)
    parts = [body]
    if p["handle"]:
        R, rr = h * 0.28, p["handle_thickness"]
        ring = m.Manifold.revolve(m.CrossSection.circle(rr, 24).translate((R, 0)), seg)
        parts.append(ring.rotate((90, 0, 0)).translate((r * 0.95, 0, h * 0.5)))
    return _union(parts) - cavity


def _lamp(p, seg):
    hb, rb = 0.05, p["base_radius"]
    base = _cyl(hb, rb, 0.0, seg) if p["base"] == "round" else _box((2 * rb, 2 * rb, hb), (0, 0, hb / 2))
    ph = p["pole_height"]
    sh, r0, r1 = p["shade_height"], p["shade_bottom"], p["shade_top"]
    z0 = hb + ph - sh * 0.6
    pole = _cyl(z0 + sh - 0.01 - (hb - 0.01), p["pole_radius"], hb - 0.01, seg)  # reaches the shade's cap
    outer = _cyl(sh, r0, z0, seg, r_top=r1)
    inner = _cyl(sh - 0.03, r0 - 0.025, z0 - 0.001, seg, r_top=max(r1 - 0.025, 0.02))
    shade = outer - inner
    return _union([base, pole, shade, _cyl(0.05, p["pole_radius"] * 1.5, z0 + sh - 0.05, seg)])


def _bottle(p, seg):
    """One revolved profile (shoulder, neck and lip included) so no two solids meet along a seam.

    Unioning a separate neck cylinder with the shoulder put the shoulder's top ring exactly on
    the neck's wall; the boolean then cut slivers whose vertices lie ~1e-9 apart and coincide
    after float32 rounding (zero-area faces, a mesh that falls apart once vertices are merged).
    """
    m = _m()
    r, hb, rn, hn = p["radius"], p["body_height"], p["neck_radius"], p["neck_height"]
    hs = p["shoulder"]
    top = hb + hs + hn
    neck = [(rn, hb + hs)]
    if p["lip"]:
        neck += [(rn, top - _LIP), (rn * 1.25, top - _LIP), (rn * 1.25, top)]
    else:
        neck += [(rn, top)]
    if p["body"] == "square":
        half = r * 0.85
        body = _box((2 * half, 2 * half, hb), (0, 0, hb / 2))
        # The shoulder starts inside the box, its ring shrunk by the overlap so it clears the
        # box's sides: at the full half-width it touched them and the union cut slivers there.
        prof = [(0, hb - _OVERLAP), (half - _OVERLAP, hb - _OVERLAP)] + neck + [(0, top)]
        return _union([body, m.Manifold.revolve(m.CrossSection([prof]), seg)])
    prof = [(0, 0), (r, 0), (r, hb)] + neck + [(0, top)]
    return m.Manifold.revolve(m.CrossSection([prof]), seg)


def _shelf(p, seg):
    w, d, h, t = p["width"] / 2, p["depth"] / 2, p["height"], p["board"]
    parts = [_box((t, 2 * d, h), (sx * (w - t / 2), 0, h / 2)) for sx in (-1, 1)]
    n = p["shelves"]
    for z in np.linspace(t / 2 + 0.04, h - t / 2, n):
        parts.append(_box((2 * w, 2 * d, t), (0, 0, z)))
    if p["back"]:
        parts.append(_box((2 * w, t * 0.6, h), (0, -d + t * 0.3, h / 2)))
    return _union(parts)


FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("chair", "seat, back, four legs or a pedestal, optional arms", {
        "seat_width": Range(0.7, 1.1), "seat_depth": Range(0.6, 1.0),
        "seat_height": Range(0.5, 0.75), "seat_thickness": Range(0.05, 0.12),
        "back_height": Range(0.4, 0.75), "back_thickness": Range(0.05, 0.1),
        "leg_radius": Range(0.03, 0.06), "legs": Choice((4, "pedestal")), "arms": Choice((False, True)),
    }, _chair),
    Family("table", "rectangular or round top on four legs, three legs or a pedestal", {
        "top_width": Range(1.0, 1.7), "top_depth": Range(0.7, 1.2), "height": Range(0.6, 1.0),
        "top_thickness": Range(0.04, 0.1), "leg_radius": Range(0.03, 0.07),
        "top": Choice(("rect", "round")), "legs": Choice((4, 3, "pedestal")),
    }, _table),
    Family("mug", "hollow (optionally tapered) cup with or without a ring handle", {
        "radius": Range(0.25, 0.45), "height": Range(0.5, 1.0), "wall": Range(0.03, 0.07),
        "bottom": Range(0.04, 0.1), "taper": Range(0.85, 1.15), "handle_thickness": Range(0.03, 0.06),
        "handle": Choice((True, False)),
    }, _mug),
    Family("lamp", "round or square base, pole, hollow conical shade", {
        "base_radius": Range(0.2, 0.4), "pole_radius": Range(0.02, 0.05), "pole_height": Range(0.7, 1.1),
        "shade_height": Range(0.25, 0.45), "shade_bottom": Range(0.25, 0.45), "shade_top": Range(0.1, 0.25),
        "base": Choice(("round", "square")),
    }, _lamp),
    Family("bottle", "round or square body, shoulder, neck, optional lip", {
        "radius": Range(0.2, 0.4), "body_height": Range(0.5, 0.9), "shoulder": Range(0.1, 0.3),
        "neck_radius": Range(0.06, 0.12), "neck_height": Range(0.1, 0.3),
        "body": Choice(("round", "square")), "lip": Choice((True, False)),
    }, _bottle),
    Family("shelf", "two side panels, 2-5 boards, optional back panel", {
        "width": Range(0.8, 1.6), "depth": Range(0.3, 0.6), "height": Range(0.8, 1.6),
        "board": Range(0.03, 0.07), "shelves": Choice((2, 3, 4, 5)), "back": Choice((True, False)),
    }, _shelf),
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


def make_shape(family_name: str, seed: int, segments: int = 48, max_draws: int = 50) -> Shape:
    """Draw parameters from ``seed`` and build one watertight, connected solid in the dataset frame.

    Invalid draws (empty, disconnected, too large for the frame, or whose rounded mesh is not
    clean, see ``_mesh_defect``) are rejected and redrawn from the same generator, so the result
    depends only on (family, seed, segments).
    """
    fam = family(family_name)
    rng = np.random.default_rng(seed)
    for draw in range(1, max_draws + 1):
        params = {k: spec.draw(rng) for k, spec in fam.params.items()}
        solid = fam.build(params, segments).rotate((-90.0, 0.0, 0.0))  # z up -> y up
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
