"""The ``chair`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _chair(p, seg):
    """Seat, legs (or a pedestal) with optional stretchers, a back and optional arms."""
    w, d, hs, t = p["seat_width"] / 2, p["seat_depth"] / 2, p["seat_height"], p["seat_thickness"]
    r, prof = p["leg_radius"], p["leg_profile"]
    z_top = hs - t / 2  # legs end half-way into the seat
    parts = [csg.box((2 * w, 2 * d, t), (0, 0, hs - t / 2))]
    if p["legs"] == "pedestal":
        parts += csg.pedestal(prof, 2.2 * r, 0.85 * min(w, d), z_top, seg)
    else:
        spread = z_top * np.tan(np.deg2rad(p["splay"]))
        legs = csg.leg_layout(4, w - 1.5 * r, d - 1.5 * r, spread)
        parts += [csg.leg(prof, x, y, z_top, r, seg, (fx, fy)) for x, y, fx, fy in legs]
        parts += csg.stretchers(p["stretchers"], legs, prof, r, z_top, p["stretcher_height"], seg)
    parts += _chair_back(p, w, d, hs, t)
    if p["arms"]:
        parts += _chair_arms(w, d, hs)
    return csg.union(parts)


def _chair_back(p, w, d, hs, t):
    """A solid board, or two posts joined by a top rail over 3-5 vertical slats or 2-3 rails in
    all, along the seat's back edge from the seat's mid-thickness up. The posts stand 0.02 above
    the top rail, and rails and slats are thinner than the posts, so no faces are shared."""
    bt, bh = p["back_thickness"], p["back_height"]
    y, z0, z1 = -d + bt / 2, hs - t / 2, hs + bh + t / 2
    if p["back"] == "solid":
        return [csg.box((2 * w, bt, z1 - z0), (0, y, (z0 + z1) / 2))]
    pw = max(1.2 * bt, 2.2 * p["leg_radius"])
    xp, rail = w - pw / 2, 0.07
    zr = z1 - 0.02 - rail / 2
    parts = [csg.box((pw, bt, z1 - z0), (sx * xp, y, (z0 + z1) / 2)) for sx in (-1, 1)]
    parts.append(csg.box((2 * xp, 0.7 * bt, rail), (0, y, zr)))
    if p["back"] == "slats":
        n = p["slats"]
        inner = 2 * (w - pw)
        sw = inner / (2 * n + 1)  # slats and the gaps between them equally wide
        lo, hi = hs - csg.OVERLAP, zr - rail / 2 + csg.OVERLAP
        parts += [csg.box((sw, 0.5 * bt, hi - lo), (-inner / 2 + (2 * i + 1.5) * sw, y, (lo + hi) / 2))
                  for i in range(n)]
    else:
        step = (zr - hs) / p["rails"]
        parts += [csg.box((2 * xp, 0.7 * bt, 0.8 * rail), (0, y, zr - i * step)) for i in range(1, p["rails"])]
    return parts


def _chair_arms(w, d, hs):
    """Arm rests 0.22 above the seat, 5 mm in from its sides, each on a support standing
    ``csg.OVERLAP`` deep in the seat and running back into the chair's back."""
    ah, out = 0.22, []
    for sx in (-1, 1):
        x = sx * (w - 0.035)
        out.append(csg.box((0.06, 1.7 * d, 0.05), (x, -0.075 * d, hs + ah)))
        out.append(csg.box((0.05, 0.05, ah + csg.OVERLAP), (x, 0.6 * d, hs + (ah - csg.OVERLAP) / 2)))
    return out


FAMILY = Family("chair", "seat, solid/slatted/railed back, four (splayed) legs or a pedestal, optional arms", {
        "seat_width": Range(0.7, 1.1, "seat width"), "seat_depth": Range(0.6, 1.0, "seat depth"),
        "seat_height": Range(0.5, 0.75, "seat top above the floor"),
        "seat_thickness": Range(0.05, 0.12, "seat board thickness"),
        "back_height": Range(0.4, 0.75, "back height above the seat"),
        "back_thickness": Range(0.05, 0.1, "back board (and post) thickness"),
        "leg_radius": Range(0.03, 0.08, "leg radius (half-width of square legs) at the top (to 0.08: block legs)"),
        "legs": Choice((4, "pedestal"), "four legs, or a central column on a foot disc"),
        "arms": Choice((False, True), "arm rests on front supports"),
        "leg_profile": csg.LEG_PROFILE,
        "splay": Range(0.0, 8.0, "legs' angle from the vertical, outward along the diagonals (degrees)"),
        "back": Choice(("solid", "slats", "rails"), "back: a board, or two posts and a top rail over "
                       "vertical slats or horizontal rails"),
        "slats": Choice((3, 4, 5), "vertical slats (back = slats)"),
        "rails": Choice((2, 3), "horizontal rails, the top one included (back = rails)"),
        "stretchers": csg.STRETCHERS,
        "stretcher_height": Range(0.1, 0.25, "stretchers' height above the floor"),
    }, _chair,
    height_m=Range(0.75, 1.05, "overall height (metres): dining and office chairs, seat at 0.42-0.48 m (Neufert, Architects' Data)"))
