"""The ``stool`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _stool(p, seg):
    """A seat on 3-4 (splayed) legs; a foot rest as a torus through the legs or as ring bars."""
    h, t, s = p["height"], p["seat_thickness"], p["seat_size"] / 2
    r, prof, n = p["leg_radius"], p["leg_profile"], p["legs"]
    z_top = h - t / 2
    if p["seat"] == "round":
        seat = csg.cylinder(t, s, h - t, seg)
        half = (s - 2 * r) / (np.sqrt(2.0) if n == 4 else 1.0)  # leg axes on the circle s - 2r
    else:
        seat = csg.box((2 * s, 2 * s, t), (0, 0, h - t / 2))
        half = s - 1.5 * r
    spread = z_top * np.tan(np.deg2rad(p["splay"]))
    legs = csg.leg_layout(n, half, half, spread)
    parts = [seat] + [csg.leg(prof, x, y, z_top, r, seg, (fx, fy)) for x, y, fx, fy in legs]
    zf = p["footring_height"] * z_top
    if p["footring"] == "ring":  # a torus through the legs' axes, thinner than the legs there
        m = csg.manifold()
        big = float(np.hypot(*csg.leg_at(legs[0], zf, z_top)))
        tube = m.CrossSection.circle(0.7 * csg.leg_radius_at(prof, r, zf, z_top), max(12, seg // 2)).translate((big, 0))
        parts.append(m.Manifold.revolve(tube, seg).translate((0, 0, zf)))
    elif p["footring"] == "bars":
        parts += csg.stretchers("ring", legs, prof, r, z_top, zf, seg)
    return csg.union(parts)


FAMILY = Family("stool", "round or square seat on 3 or 4 (splayed) legs, optional foot ring", {
        "seat": Choice(("round", "square"), "seat shape"), "seat_size": Range(0.55, 0.85, "seat diameter or side"),
        "seat_thickness": Range(0.05, 0.1, "seat thickness"), "height": Range(0.6, 1.5, "seat top above the floor"),
        "legs": Choice((3, 4), "number of legs"), "leg_profile": csg.LEG_PROFILE,
        "leg_radius": Range(0.025, 0.05, "leg radius (half-width) at the top"),
        "splay": Range(0.0, 10.0, "legs' angle from the vertical, outward (degrees)"),
        "footring": Choice(("none", "ring", "bars"), "a foot rest: none, a torus through the legs, or bars"),
        "footring_height": Range(0.25, 0.45, "foot rest height as a fraction of the legs' length"),
    }, _stool,
    height_m=Range(0.45, 0.80, "overall height (metres): low stools 0.45 m, counter 0.65 m, bar stools 0.75-0.80 m (Neufert)"))
