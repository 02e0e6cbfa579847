"""The ``lamp`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _lamp(p, seg):
    """Base, pole (an offset arm moves the shade off the base's axis, which stays on z) and shade."""
    base, hb = _lamp_base(p, seg)
    ph, sh, pr = p["pole_height"], p["shade_height"], p["pole_radius"]
    z0 = hb + ph - sh * 0.6  # the shade's lower rim
    top = z0 + sh - 0.015  # the pole ends inside the shade's top
    x = p["offset"] if p["arm"] == "offset" else 0.0
    parts = [base, _lamp_shade(p, x, z0, seg)] + _lamp_pole(pr, hb, top, x, hb + 0.45 * ph, seg)
    if p["shade"] != "dome":  # a bulb socket under the flat cap; a dome's cap is curved
        parts.append(csg.cylinder(0.065, pr * 1.5, top - 0.07, seg, x=x))
    return csg.union(parts)


def _lamp_base(p, seg):
    """The base and its height: a round or square plate, or a weighted disc (a low frustum)."""
    rb = p["base_radius"]
    if p["base"] == "round":
        return csg.cylinder(0.05, rb, 0.0, seg), 0.05
    if p["base"] == "square":
        return csg.box((2 * rb, 2 * rb, 0.05), (0, 0, 0.025)), 0.05
    return csg.cylinder(0.09, rb, 0.0, seg, r_top=0.75 * rb), 0.09


def _lamp_pole(pr, hb, top, x, z_elbow, seg):
    """The pole from ``csg.OVERLAP`` inside the base up to ``top``. An offset arm rises to an elbow
    at ``z_elbow``, runs ``x`` sideways and rises again; its joints are spheres (1.5 pr) that the
    poles and the thinner (0.75 pr) horizontal run end in, so no two cylinders meet tangentially."""
    z_lo = hb - csg.OVERLAP
    if x == 0.0:
        return [csg.cylinder(top - z_lo, pr, z_lo, seg)]
    M = csg.manifold().Manifold
    joints = [M.sphere(1.5 * pr, max(12, seg // 2)).translate((xi, 0.0, z_elbow)) for xi in (0.0, x)]
    run = M.cylinder(x, 0.75 * pr, 0.75 * pr, seg).rotate((0, 90, 0)).translate((0, 0, z_elbow))
    return joints + [run, csg.cylinder(z_elbow - z_lo, pr, z_lo, seg), csg.cylinder(top - z_elbow, pr, z_elbow, seg, x=x)]


def _lamp_shade(p, x, z0, seg):
    """A hollow shade open at the bottom, its lower rim at ``z0``: a cone or a cylinder (drum)
    with a 0.03 cap, or a dome (a revolved half-ellipse shell 0.03 thick)."""
    m = csg.manifold()
    sh, r0, r1 = p["shade_height"], p["shade_bottom"], p["shade_top"]
    if p["shade"] == "dome":
        th = 0.03
        a = np.linspace(0.0, np.pi / 2, max(6, seg // 4) + 1)
        pts = [(r0 * np.cos(t), sh * np.sin(t)) for t in a]
        pts += [((r0 - th) * np.cos(t), (sh - th) * np.sin(t)) for t in a[::-1]]
        return m.Manifold.revolve(m.CrossSection([np.array(pts)]), seg).translate((x, 0, z0))
    if p["shade"] == "cylinder":
        r0 = r1 = 0.5 * (r0 + r1) + 0.04
    outer = csg.cylinder(sh, r0, z0, seg, r_top=r1, x=x)
    inner = csg.cylinder(sh - 0.03, r0 - 0.025, z0 - 0.001, seg, r_top=max(r1 - 0.025, 0.02), x=x)
    return outer - inner


FAMILY = Family("lamp", "base, straight or elbowed pole, hollow cone/drum/dome shade", {
        "base_radius": Range(0.2, 0.4, "base radius (square: half-side)"),
        "pole_radius": Range(0.02, 0.05, "pole radius"),
        "pole_height": Range(0.7, 1.1, "pole height above the base"),
        "shade_height": Range(0.25, 0.45, "shade height"), "shade_bottom": Range(0.25, 0.45, "shade's lower radius"),
        "shade_top": Range(0.1, 0.25, "cone shade's upper radius (drum: the mean of the two + 0.04)"),
        "base": Choice(("round", "square", "weighted"), "a round or square plate, or a heavy low frustum"),
        "shade": Choice(("cone", "cylinder", "dome"), "shade shape"),
        "arm": Choice(("straight", "offset"), "a straight pole, or one with an elbow moving the shade sideways"),
        "offset": Range(0.15, 0.35, "sideways run of an offset arm"),
    }, _lamp,
    height_m=Range(0.35, 1.80, "overall height (metres): desk lamps 0.35-0.60 m to floor lamps 1.5-1.8 m (retail catalogues)"))
