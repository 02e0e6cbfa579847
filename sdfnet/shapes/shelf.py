"""The ``shelf`` family."""

from __future__ import annotations

import itertools

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _shelf(p, seg):
    """Sides or posts, boards, a back, cubby dividers, a plinth and an optionally closed lowest bay."""
    w, d, h, t = p["width"] / 2, p["depth"] / 2, p["height"], p["board"]
    posts, over, closed = p["frame"] == "posts", p["top"] == "overhang", p["bottom"] != "open"
    side = max(1.3 * t, 0.05) if posts else t  # a post's side, or a panel's thickness
    zs = np.linspace(t / 2 + p["plinth_height"], h - t / 2, p["shelves"])
    h_side = h - t / 2 if over else h  # under an overhanging top the sides end inside it
    if posts:
        parts = [csg.box((side, side, h_side), (sx * (w - side / 2), sy * (d - side / 2), h_side / 2))
                 for sx in (-1, 1) for sy in (-1, 1)]
    else:
        parts = [csg.box((side, 2 * d, h_side), (sx * (w - side / 2), 0, h_side / 2)) for sx in (-1, 1)]
    parts += [csg.box((2 * w, 2 * d, t), (0, 0, z)) for z in zs[:-1]]
    if over:
        parts.append(csg.box((2 * w + 0.06, 2 * d + 0.03, t), (0, 0, h - t / 2)))
    else:
        parts.append(csg.box((2 * w, 2 * d, t), (0, 0, zs[-1])))
    if p["back"] == "solid":
        parts.append(csg.box((2 * w, t * 0.6, h_side), (0, -d + t * 0.3, h_side / 2)))
    elif p["back"] == "frame":  # an open back with a rail under the top
        parts.append(csg.box((2 * w - side, 0.6 * t, 0.08), (0, -d + 0.005 + 0.3 * t, h - t + csg.OVERLAP - 0.04)))
    if p["plinth"]:  # a kick board set 0.03 back, under the lowest board
        parts.append(csg.box((2 * w - side, 0.6 * t, zs[0]), (0, d - 0.03 - 0.3 * t, zs[0] / 2)))
    bays = list(itertools.pairwise(zs))
    parts += _shelf_bins(p["bins"], bays[1:] if closed else bays, w, d, t)
    if closed:
        parts += _shelf_front(p, w, d, t, side, bays[0], seg)
    return csg.union(parts)


def _shelf_bins(k, bays, w, d, t):
    """``k`` evenly spaced vertical dividers in each bay (cubbies), from board centre to board
    centre and set 0.01 in from the front and back edges so their faces clear the boards'."""
    xs = [-w + 2 * w * (j + 1) / (k + 1) for j in range(k)]
    return [csg.box((t, 2 * d - 0.02, z1 - z0), (x, 0, (z0 + z1) / 2)) for z0, z1 in bays for x in xs]


def _shelf_front(p, w, d, t, side, bay, seg):
    """The lowest bay closed: a block filling it behind one or two doors or 2-3 drawer fronts,
    inset in the opening with a ``csg.GAP`` reveal all round and 5 mm behind the boards' edges,
    each with a knob."""
    z0, z1 = bay
    face = d - 0.005
    y0, y1 = -d + 0.01, face - csg.FRONT  # the block, clear of the back's and the boards' faces
    parts = [csg.box((2 * w - side, y1 - y0, z1 - z0), (0, (y0 + y1) / 2, (z0 + z1) / 2))]
    wi, zb, zt = w - side, z0 + t / 2, z1 - t / 2  # the opening
    if p["bottom"] == "doors":
        xs = np.linspace(-wi, wi, p["door_leaves"] + 1)
        cells = [(xa, xb, zb, zt) for xa, xb in itertools.pairwise(xs)]
        knobs = [(xb - 0.05 if i == 0 else xa + 0.05, (zb + zt) / 2) for i, (xa, xb, _, _) in enumerate(cells)]
    else:
        zz = np.linspace(zb, zt, p["drawers"] + 1)
        cells = [(-wi, wi, za, zc) for za, zc in itertools.pairwise(zz)]
        knobs = [(0.0, (za + zc) / 2) for _, _, za, zc in cells]
    parts += [csg.box((xb - xa - csg.GAP, csg.FRONT + csg.OVERLAP, zc - za - csg.GAP),
                   ((xa + xb) / 2, face - (csg.FRONT + csg.OVERLAP) / 2, (za + zc) / 2)) for xa, xb, za, zc in cells]
    return parts + [csg.knob(x, face, z, seg) for x, z in knobs]


FAMILY = Family("shelf", "side panels or corner posts, 2-5 boards, back, cubby dividers, closed lowest bay", {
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
    }, _shelf,
    height_m=Range(0.75, 2.00, "overall height (metres): bookcases: IKEA Kallax 0.77-1.47 m, Billy 1.06-2.02 m"))
