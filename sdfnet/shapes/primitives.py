"""The ``primitives`` family: random compositions of primitives, boolean cuts and thin bars.

Geometric variety with no category (after LRM-Zero's Zeroverse, Xie et al. 2024, and Point-MAE-Zero:
procedural primitives, boolean differences, thin structures and height fields, trained on, transfer
to real shapes). Each shape's layout comes from its ``layout`` parameter, so it stays a function of
(family, seed) like every family's.
"""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range

BASE_KINDS = ("box", "cylinder", "frustum", "terrain")
PART_KINDS = ("box", "cylinder", "frustum", "sphere")

TERRAIN_CELLS = 16
"""A terrain block's top is a height field sampled on a grid this fine per side (warped vertices
of a refined box): waves of 1-3 periods across the block resolve at 5 or more cells a period."""

TERRAIN_AMPLITUDE = 0.06
"""The height field's largest rise or fall (frame units): under a third of the thinnest block
(0.2), so its top never crosses its floor."""


def _primitives(p, seg):
    """A base standing on the floor, ``parts - 1`` more primitives each centred on a point of the
    solid so far (so the union stays connected), ``bars`` thin cylinders sticking out of it
    (0.15-0.4 long, from a point of its surface away from the base's middle), ``cuts`` boxes
    subtracted around points of its surface; trimmed at the floor."""
    rng = np.random.default_rng(int(p["layout"]))
    solid = _base(p["base"], p["width"], p["depth"], p["height"], rng, seg)
    for _ in range(p["parts"] - 1):
        kind = PART_KINDS[int(rng.integers(len(PART_KINDS)))]
        size = rng.uniform(0.15, 0.5, 3) * p["part_size"]
        solid = csg.union([solid, _part(kind, size, _surface_point(solid, rng), rng, seg)])
    for _ in range(p["bars"]):
        a = _surface_point(solid, rng)
        out = a - np.array([0.0, 0.0, 0.5 * p["height"]]) + rng.normal(0.0, 0.3, 3)
        out[2] = abs(out[2])  # outwards and upwards from the base's middle: it sticks out, never into the floor
        b = a + rng.uniform(0.15, 0.4) * out / max(np.linalg.norm(out), 1e-9)
        solid = csg.union([solid, _bar(a, b, p["bar_radius"], seg)])
    for _ in range(p["cuts"]):
        size = rng.uniform(0.1, 0.35, 3)
        cut = csg.box(size, (0.0, 0.0, 0.0)).rotate((0.0, 0.0, float(rng.uniform(0, 90))))
        solid = _largest_piece(solid - cut.translate(tuple(_surface_point(solid, rng))))
    return _fit_frame(solid.trim_by_plane((0.0, 0.0, 1.0), 0.0))


FIT_HALF_WIDTH, FIT_HEIGHT = 0.9, 1.6
"""A composition wider than 0.9 either side of the z axis or taller than 1.6 is scaled down
about the origin to fit (the family frame's ``frame.SHAPE_FIT`` of 0.92 with the floor at
-0.75): drawn parts and bars add up past it, and a redraw would cost a new composition."""


def _fit_frame(solid):
    """``solid`` scaled down uniformly, about the origin, to fit ``FIT_HALF_WIDTH`` and ``FIT_HEIGHT``."""
    box = np.asarray(solid.bounding_box())
    lo, hi = box[:3], box[3:]
    half = max(np.abs(lo[:2]).max(), np.abs(hi[:2]).max())
    s = min(1.0, FIT_HALF_WIDTH / half, FIT_HEIGHT / hi[2])
    return solid.scale((s, s, s)) if s < 1.0 else solid


def _largest_piece(solid):
    """The largest (by volume) connected piece of ``solid``: a cut through a bar or a thin part
    drops what it severs, rather than the whole draw."""
    pieces = solid.decompose()
    return solid if len(pieces) <= 1 else max(pieces, key=lambda m: m.volume())


def _base(kind, w, d, h, rng, seg):
    """The first primitive, standing on z = 0 and centred on the z axis."""
    if kind == "box":
        return csg.box((w, d, h), (0.0, 0.0, h / 2))
    if kind == "cylinder":
        return csg.cylinder(h, w / 2, 0.0, seg).scale((1.0, d / w, 1.0))
    if kind == "frustum":
        return csg.cylinder(h, w / 2, 0.0, seg, r_top=w / 2 * rng.uniform(0.2, 0.8)).scale((1.0, d / w, 1.0))
    return _terrain(w, d, h, rng)


def _terrain(w, d, h, rng):
    """A block whose top is a height field: the sum of two waves of random direction, period and
    phase, ``TERRAIN_AMPLITUDE`` at most, over the block's flat top at height ``h``."""
    block = csg.box((w, d, h), (0.0, 0.0, h / 2)).refine(TERRAIN_CELLS)
    k = rng.uniform(1.0, 3.0, (2, 2)) * 2 * np.pi / np.array([w, d]) * rng.choice([-1.0, 1.0], (2, 2))
    phase = rng.uniform(0, 2 * np.pi, 2)

    def rise(v):  # vertices at the top move by the field; the rest by their share of the height
        x, y, z = v
        wave = 0.5 * TERRAIN_AMPLITUDE * (np.sin(k[0, 0] * x + k[0, 1] * y + phase[0])
                                          + np.sin(k[1, 0] * x + k[1, 1] * y + phase[1]))
        return (x, y, z + wave * z / h)

    return block.warp(rise)


def _part(kind, size, centre, rng, seg):
    """A primitive of ``size (3,)`` (extents) centred on ``centre (3,)``, turned about z."""
    sx, sy, sz = (float(s) for s in size)
    if kind == "box":
        part = csg.box((sx, sy, sz), (0.0, 0.0, 0.0))
    elif kind == "sphere":
        part = csg.manifold().Manifold.sphere(0.5, max(12, seg // 2)).scale((sx, sy, sz))
    else:
        top = -1.0 if kind == "cylinder" else 0.5 * sx * rng.uniform(0.2, 0.8)
        part = csg.cylinder(sz, sx / 2, -sz / 2, seg, r_top=top).scale((1.0, sy / sx, 1.0))
    return part.rotate((0.0, 0.0, float(rng.uniform(0, 180)))).translate(tuple(centre))


def _bar(a, b, r, seg):
    """A thin cylinder of radius ``r`` from ``a (3,)`` to ``b (3,)``, running ``csg.OVERLAP`` into
    the solid at both ends."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    u = axis / length
    tilt, turn = np.degrees(np.arccos(np.clip(u[2], -1, 1))), np.degrees(np.arctan2(u[1], u[0]))
    bar = csg.cylinder(length + 2 * csg.OVERLAP, r, -csg.OVERLAP, max(8, seg // 4))
    return bar.rotate((0.0, float(tilt), float(turn))).translate(tuple(a))


def _surface_point(solid, rng) -> np.ndarray:
    """A vertex of ``solid`` above the floor, drawn from ``rng``: where the next part attaches."""
    v = np.asarray(solid.to_mesh().vert_properties)[:, :3]
    above = v[:, 2] > 0.05
    v = v[above] if above.any() else v
    return v[int(rng.integers(len(v)))].astype(np.float64)


FAMILY = Family("primitives", "random primitives (box, cylinder, frustum, sphere, terrain) with cuts and thin bars", {
        "base": Choice(BASE_KINDS, "the primitive standing on the floor (terrain: a block with a height-field top)"),
        "width": Range(0.4, 1.0, "the base's width (x)"),
        "depth": Range(0.3, 0.9, "the base's depth"),
        "height": Range(0.2, 1.0, "the base's height"),
        "parts": Choice((1, 2, 3, 4, 5), "primitives in all, each more one centred on a point of the solid so far"),
        "part_size": Range(0.6, 1.4, "scale of the added primitives' extents (each drawn in [0.15, 0.5] times this)"),
        "bars": Choice((0, 1, 2, 3), "thin bars sticking out of the solid"),
        "bar_radius": Range(0.015, 0.04, "the bars' radius"),
        "cuts": Choice((0, 1, 2), "boxes cut out around points of the surface"),
        "layout": Range(0.0, 2.0**31, "seed of the parts' kinds, sizes, places and turns"),
    }, _primitives,
    height_m=Range(0.1, 1.2, "overall height (metres): a tabletop object to a piece of furniture; no category's"))
