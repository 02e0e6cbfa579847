"""CSG building blocks shared by the families (manifold3d solids, z up, metres-free frame units):
boxes, cylinders, legs and their layouts, stretchers, aprons, pedestals, knobs."""

from __future__ import annotations

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.shapes.spec import Choice

# Depth by which parts fused by a union overlap: parts that merely touch (a face on a face, a
# ring on a wall) make the boolean cut slivers far below float32 resolution.
OVERLAP = 0.01


def manifold():
    try:
        import manifold3d
    except ImportError as e:  # pragma: no cover - a hard dependency, but say what to do
        raise SdfnetError("manifold3d is required for shape generation: pip install manifold3d") from e
    return manifold3d


def box(size, center):
    M = manifold().Manifold
    return M.cube(tuple(size), center=True).translate(tuple(center))


def cylinder(h, r, z0=0.0, seg=48, r_top=None, x=0.0, y=0.0):
    M = manifold().Manifold
    return M.cylinder(h, r, -1.0 if r_top is None else r_top, seg).translate((x, y, z0))


def union(parts):
    m = manifold()
    return m.Manifold.batch_boolean(list(parts), m.OpType.Add)


# Structural constants shared by the families (frame units, ~0.5 m each for furniture).
TAPER = 0.6  # a tapered leg's radius at the floor, as a fraction of its radius at the top


GAP = 0.01  # the reveal between neighbouring door or drawer fronts, and around them
FRONT = 0.02  # thickness of a door or drawer front


def zbar(p0, p1, z, width, height):
    """A horizontal bar of ``width x height`` section from (x, y) ``p0`` to ``p1``, its axis at
    height ``z``: aprons and stretchers between legs in any layout. Angles that are multiples of
    90 degrees are snapped so axis-aligned bars stay exactly axis-aligned (no 1e-16 tilts)."""
    (x0, y0), (x1, y1) = p0, p1
    length = float(np.hypot(x1 - x0, y1 - y0))
    angle = float(np.degrees(np.arctan2(y1 - y0, x1 - x0))) % 180.0
    if abs(angle - 90.0 * round(angle / 90.0)) < 1e-9:
        angle = 90.0 * round(angle / 90.0)
    bar = manifold().Manifold.cube((length, width, height), center=True).rotate((0.0, 0.0, angle))
    return bar.translate(((x0 + x1) / 2, (y0 + y1) / 2, z))


def knob(x, y, z, seg, r=0.016, length=0.025):
    """A round knob on a front whose face is the plane at ``y``, ``OVERLAP`` deep in it."""
    return cylinder(length + OVERLAP, r, 0.0, seg).rotate((-90.0, 0.0, 0.0)).translate((x, y - OVERLAP, z))


def leg(profile, x, y, z_top, r, seg, foot=(0.0, 0.0)):
    """A leg from the floor up to ``z_top``, its top centred on (x, y): a box of side 2r, a
    cylinder of radius r, or a frustum ``TAPER`` times as thin at the floor.

    A splayed leg's foot is displaced by ``foot``. The leg is sheared rather than rotated, so
    its top stays level inside the seat and its foot flat on the floor with no clipping boolean
    (at <= 10 degrees its section differs from a rotated leg's by cos 10 = 1.5 %)."""
    M = manifold().Manifold
    if profile == "square":
        leg = M.cube((2 * r, 2 * r, z_top), center=True).translate((0.0, 0.0, z_top / 2))
    else:
        leg = M.cylinder(z_top, r * (TAPER if profile == "tapered" else 1.0), r, seg)
    fx, fy = foot
    return leg.transform(np.array([[1.0, 0.0, -fx / z_top, x + fx],
                                   [0.0, 1.0, -fy / z_top, y + fy],
                                   [0.0, 0.0, 1.0, 0.0]]))


def leg_layout(n, half_w, half_d, spread=0.0):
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


def leg_at(leg, z, z_top):
    """Where a (possibly splayed) leg's axis crosses height ``z``."""
    x, y, fx, fy = leg
    k = 1.0 - z / z_top
    return (x + fx * k, y + fy * k)


def leg_radius_at(profile, r, z, z_top):
    """A leg's radius (half-width) at height ``z``."""
    return r * (TAPER + (1.0 - TAPER) * z / z_top) if profile == "tapered" else r


def stretchers(kind, legs, profile, r, z_top, z, seg):
    """Bars between legs at height ``z``, of square section as wide as the leg's radius there,
    each ending on the legs' axes (inside them).

    'ring' joins neighbours, alternate bars one and a half bar-widths higher so no two bars meet
    face on face inside a leg (as real staggered stretchers do); 'H' joins the legs side by side
    and their midpoints with a thinner bar whose faces all lie inside the side bars' (with three
    legs: spokes to a taller central hub, for the same reason)."""
    if kind == "none":
        return []
    b = leg_radius_at(profile, r, z, z_top)
    n = len(legs)
    if kind == "ring":
        out = []
        for i in range(n):
            zi = z + (i % 2 if n == 4 else i) * 1.5 * b
            out.append(zbar(leg_at(legs[i], zi, z_top), leg_at(legs[(i + 1) % n], zi, z_top), zi, b, b))
        return out
    if n == 4:
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = (leg_at(leg, z, z_top) for leg in legs)
        mid_r, mid_l = ((x1 + x2) / 2, (y1 + y2) / 2), ((x0 + x3) / 2, (y0 + y3) / 2)
        return [zbar((x1, y1), (x2, y2), z, b, b), zbar((x3, y3), (x0, y0), z, b, b),
                zbar(mid_l, mid_r, z, 0.7 * b, 0.7 * b)]
    hub = cylinder(1.6 * b, 1.2 * b, z - 0.8 * b, seg)
    return [hub] + [zbar(leg_at(leg, z, z_top), (0.0, 0.0), z, b, b) for leg in legs]


def aprons(legs, z_under, depth, thick):
    """Boards between neighbouring leg tops under a top whose underside is at ``z_under``, from
    ``depth`` below it to ``OVERLAP`` into it, centred on the legs' axes so their faces stay
    clear of the legs' (a square leg is wider than ``thick``)."""
    zc = z_under + (OVERLAP - depth) / 2
    n = len(legs)
    return [zbar(legs[i][:2], legs[(i + 1) % n][:2], zc, thick, depth + OVERLAP) for i in range(n)]


def pedestal(profile, rc, rf, z_top, seg):
    """A central column of radius ``rc`` (a box when square; flared, ``1/TAPER`` wider at the
    floor, when tapered) standing ``OVERLAP`` deep in a foot disc of radius ``rf``."""
    hf = 0.04
    z0, hc = hf - OVERLAP, z_top - hf + OVERLAP
    if profile == "square":
        column = box((2 * rc, 2 * rc, hc), (0.0, 0.0, z0 + hc / 2))
    else:
        column = cylinder(hc, rc, z0, seg, r_top=rc * (TAPER if profile == "tapered" else 1.0))
    return [column, cylinder(hf, rf, 0.0, seg)]


LEG_PROFILE = Choice(("square", "round", "tapered"), "leg section: a box, a cylinder, or a frustum thinner at the floor")
STRETCHERS = Choice(("none", "H", "ring"), "bars between the legs near the floor: none, an H (3 legs: spokes to a hub), "
                  "or a ring joining neighbours at staggered heights")
