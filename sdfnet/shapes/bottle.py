"""The ``bottle`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range

_LIP = 0.035  # height of a bottle's lip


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
    m = csg.manifold()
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
        bottle = csg.union([bottle, csg.cylinder(cover + p["cap_height"], rc, top - cover, seg)])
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


FAMILY = Family("bottle", "round, square or flask body, conical/rounded/ogee shoulder, neck, optional lip and cap", {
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
    }, _bottle,
    height_m=Range(0.18, 0.33, "overall height (metres): 0.33-1.5 l drink bottles and 0.75 l wine bottles, 18-33 cm (retail catalogues)"))
