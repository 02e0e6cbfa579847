"""The ``cabinet`` family."""

from __future__ import annotations

import itertools

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _cabinet(p, seg):
    """A solid carcass (its inside is never seen) on the floor, a kick box or feet, under its own
    or an overhanging top, with overlay fronts on its face."""
    w, d, h, t = p["width"] / 2, p["depth"] / 2, p["height"], p["top_thickness"]
    zb = 0.0 if p["plinth"] == "none" else p["plinth_height"]
    over = p["top"] == "overhang"
    zc = h - t + csg.OVERLAP if over else h  # the carcass's top
    parts = [csg.box((2 * w, 2 * d - csg.FRONT, zc - zb), (0, -csg.FRONT / 2, (zb + zc) / 2))]
    if over:
        parts.append(csg.box((2 * w + 0.04, 2 * d + 0.03, t), (0, 0.005, h - t / 2)))
    if p["plinth"] == "recessed":  # a kick box 0.04 in from the carcass's sides, back and front
        parts.append(csg.box((2 * w - 0.08, 2 * d - csg.FRONT - 0.08, zb + csg.OVERLAP), (0, -csg.FRONT / 2, (zb + csg.OVERLAP) / 2)))
    elif p["plinth"] == "legs":  # short tapered feet
        parts += [csg.cylinder(zb + csg.OVERLAP, 0.022, 0.0, seg, r_top=0.032, x=sx * (w - 0.06), y=sy * (d - csg.FRONT - 0.06))
                  for sx in (-1, 1) for sy in (-1, 1)]
    parts += _cabinet_fronts(p, w, d, zb, h - t if over else h, seg)
    return csg.union(parts)


def _cabinet_fronts(p, w, d, z0, z1, seg):
    """Overlay fronts over the carcass's whole face (``csg.FRONT`` thick, ``csg.OVERLAP`` into it,
    ``csg.GAP`` apart): doors side by side, stacked drawers, or a drawer row over doors; each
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
        parts.append(csg.box((xb - xa - csg.GAP, csg.FRONT + csg.OVERLAP, zc - za - csg.GAP),
                          ((xa + xb) / 2, d - (csg.FRONT + csg.OVERLAP) / 2, (za + zc) / 2)))
        if p["handles"] == "none":
            continue
        if kind == "door":  # by the edge the door opens at: the inner one of a pair
            x, z = (xa + 0.07 if (leaves == 2 and i == 1) else xb - 0.07), za + 0.6 * (zc - za)
            size = (0.02, min(0.12, 0.4 * (zc - za)))
        else:
            x, z = (xa + xb) / 2, (za + zc) / 2
            size = (min(0.12, 0.4 * (xb - xa)), 0.02)
        if p["handles"] == "knob":
            parts.append(csg.knob(x, d, z, seg))
        else:
            parts.append(csg.box((size[0], 0.025 + csg.OVERLAP, size[1]), (x, d + (0.025 - csg.OVERLAP) / 2, z)))
    return parts


FAMILY = Family("cabinet", "closed box on a plinth, legs or the floor; door/drawer fronts with handles", {
        "width": Range(0.8, 1.6, "width"), "depth": Range(0.4, 0.8, "depth"), "height": Range(0.6, 1.6, "height"),
        "top_thickness": Range(0.03, 0.06, "overhanging top's thickness"),
        "top": Choice(("flush", "overhang"), "top: the carcass's own, or a board overhanging it"),
        "plinth": Choice(("none", "recessed", "legs"), "standing on the floor, a recessed kick box, or four feet"),
        "plinth_height": Range(0.05, 0.15, "plinth or feet height"),
        "fronts": Choice(("doors", "drawers", "mixed"), "doors, stacked drawers, or a drawer row over doors"),
        "door_leaves": Choice((1, 2), "doors side by side (and drawers per row when mixed)"),
        "drawers": Choice((2, 3, 4), "stacked drawers (fronts = drawers)"),
        "handles": Choice(("knob", "bar", "none"), "handle on each front"),
    }, _cabinet,
    height_m=Range(0.60, 1.20, "overall height (metres): sideboards and filing cabinets; kitchen base units 0.72-0.90 m (Neufert)"))
