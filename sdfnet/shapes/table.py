"""The ``table`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _table(p, seg):
    """A rect or round top over a base (``_table_base``) inset by the overhang."""
    w, d, h, t = p["top_width"] / 2, p["top_depth"] / 2, p["height"], p["top_thickness"]
    if p["top"] == "round":
        rt = min(w, d)
        top = csg.cylinder(t, rt, h - t, seg)
        # frames with corners fit the square inscribed in the top; three legs its circle
        w = d = rt / np.sqrt(2.0) if p["base"] in ("legs4", "trestle", "slab") else rt
    else:
        top = csg.box((2 * w, 2 * d, t), (0, 0, h - t / 2))
        w -= p["leg_inset"]  # rect tops often overhang their ends more than their sides
    oh = p["overhang"]
    return csg.union([top] + _table_base(p, w - oh, d - oh, h - t, seg))


def _table_base(p, hw, hd, z_under, seg):
    """Everything under the top, within the ``hw x hd`` half-extents the overhang leaves: four
    or three legs (with optional aprons and stretchers), a pedestal, trestles or two slabs."""
    base, r, prof = p["base"], p["leg_radius"], p["leg_profile"]
    z_top = z_under + p["top_thickness"] / 2  # legs and panels end half-way into the top
    if base == "pedestal":
        return csg.pedestal(prof, 2.2 * r, 0.85 * min(hw, hd), z_top, seg)
    if base == "trestle":
        return _trestles(hw, hd, z_under, z_top, r)
    if base == "slab":
        return [csg.box((2 * r, 2 * hd, z_top), (sx * (hw - r), 0, z_top / 2)) for sx in (-1, 1)]
    legs = csg.leg_layout(4 if base == "legs4" else 3, hw - r, hd - r)
    parts = [csg.leg(prof, x, y, z_top, r, seg) for x, y, _, _ in legs]
    if p["aprons"]:
        parts += csg.aprons(legs, z_under, p["apron_depth"], 0.7 * r)
    # low (coffee) tables: the stretchers stay in the legs' lower 40 %, clear of aprons and top
    z_bars = min(p["stretcher_height"], 0.4 * z_under)
    return parts + csg.stretchers(p["stretchers"], legs, prof, r, z_top, z_bars, seg)


def _trestles(hw, hd, z_under, z_top, r):
    """Two end frames, each a post (2r x 4r) on a foot bar with a cleat under the top (the three
    of different widths, so no faces are shared), and a long stretcher between the posts."""
    x = hw - 1.6 * r  # the foot's outer face on the frame's edge
    parts = []
    for sx in (-1, 1):
        parts += [csg.box((2 * r, 4 * r, z_top - 0.04), (sx * x, 0, (z_top + 0.04) / 2)),
                  csg.box((3.2 * r, 2 * hd, 0.06), (sx * x, 0, 0.03)),
                  csg.box((2.6 * r, 2 * hd - 0.04, 0.05), (sx * x, 0, z_under + csg.OVERLAP - 0.025))]
    parts.append(csg.box((2 * x, 1.6 * r, 0.08), (0, 0, 0.35 * z_top)))
    return parts


FAMILY = Family("table", "rect or round top on 4 or 3 legs (aprons, stretchers), a pedestal, trestles or slabs", {
        "top_width": Range(1.0, 1.7, "top width (a round top's diameter is the smaller of width and depth)"),
        "top_depth": Range(0.7, 1.2, "top depth"),
        "height": Range(0.4, 1.0, "top surface above the floor (from 0.4: coffee tables)"),
        "top_thickness": Range(0.04, 0.1, "top thickness"),
        "leg_radius": Range(0.03, 0.1, "leg radius (half-width; slab and post half-thickness; to 0.1: block legs)"),
        "top": Choice(("rect", "round"), "top shape"),
        "base": Choice(("legs4", "legs3", "pedestal", "trestle", "slab"), "support: four or three legs, a "
                       "column on a disc, two end frames with a long stretcher, or two solid side panels"),
        "leg_profile": csg.LEG_PROFILE,
        "aprons": Choice((False, True), "boards under the top's edge between the legs"),
        "apron_depth": Range(0.08, 0.12, "apron board depth (aprons = True)"),
        "stretchers": csg.STRETCHERS,
        "stretcher_height": Range(0.08, 0.25, "stretchers' height above the floor"),
        "overhang": Range(0.02, 0.12, "how far the top reaches past the legs' (frame's) outer faces"),
        "leg_inset": Range(0.0, 0.15, "extra inset of the legs (frame) from a rect top's ends"),
    }, _table,
    height_m=Range(0.40, 0.76, "overall height (metres): coffee tables 0.40-0.46 m to desks and dining tables 0.72-0.76 m (Neufert; EN 527-1)"))
