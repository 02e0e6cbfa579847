"""The ``mug`` family."""

from __future__ import annotations

import numpy as np

from sdfnet.shapes import csg
from sdfnet.shapes.spec import Choice, Family, Range


def _mug(p, seg):
    """A mug, a cup (shorter, wider, flared, thin-walled, small handle) or a bowl."""
    if p["kind"] == "bowl":
        return _bowl(p, seg)
    r, h, wall, bottom, taper = p["radius"], p["height"], p["wall"], p["bottom"], p["taper"]
    rr, size = p["handle_thickness"], p["handle_size"]
    if p["kind"] == "cup":
        r, h, taper = 1.3 * r, 0.55 * h, 1.05 + abs(taper - 1.0)
        wall, bottom, rr = 0.015 + 0.25 * (wall - 0.015), 0.6 * bottom, 0.6 * rr
    slope = r * (taper - 1.0) / h

    def r_at(z):  # the body's outer radius at height z
        return r + slope * z

    body = csg.cylinder(h, r, 0.0, seg, r_top=r_at(h))
    # the cavity follows the outer wall's slope (a constant horizontal wall) and clears the rim
    cavity = csg.cylinder(h + 0.05 - bottom, r_at(bottom) - wall, bottom, seg, r_top=r_at(h + 0.05) - wall)
    parts = [body]
    if p["handle"]:
        zc = p["handle_height"] * h
        big = max(min(size * h, min(zc, h - zc) - rr - 0.02), 1.5 * rr)  # loop radius (centre line)
        parts.append(_handle(p["handle_shape"], r_at, zc, big, rr, wall, seg))
    return csg.union(parts) - cavity


def _handle(shape, r_at, zc, big, rr, wall, seg):
    """A handle loop in the xz plane centred at height ``zc`` (centre-line radius ``big``, tube
    radius or half-thickness ``rr``): a torus half sunk in the wall ('ring'), or an extruded
    D-shaped or square loop whose horizontal arms run into the cavity (which then trims them)."""
    m = csg.manifold()
    if shape == "ring":
        ring = m.Manifold.revolve(m.CrossSection.circle(rr, 24).translate((big, 0)), seg)
        return ring.rotate((90, 0, 0)).translate((0.95 * r_at(zc), 0, zc))
    C = m.CrossSection
    xc = r_at(zc)
    x_in = min(r_at(zc - big), r_at(zc + big)) - wall - 0.02

    def rect(x0, x1, z0, z1):
        return C.square((x1 - x0, z1 - z0)).translate((x0, z0))

    if shape == "d":  # straight arms out of the wall, then a half circle
        bow = C.circle(big + rr, seg).translate((xc, zc)) ^ rect(xc, xc + 1.0, zc - 1.0, zc + 1.0)
        outer = rect(x_in, xc, zc - big - rr, zc + big + rr) + bow
        inner = rect(x_in - 1.0, xc, zc - big + rr, zc + big - rr) + C.circle(big - rr, seg).translate((xc, zc))
    else:
        outer = rect(x_in, xc + big + rr, zc - big - rr, zc + big + rr)
        inner = rect(x_in - 1.0, xc + big - rr, zc - big + rr, zc + big - rr)
    loop = m.Manifold.extrude(outer - inner, 2 * rr).translate((0, 0, -rr))
    return loop.rotate((90, 0, 0))  # extrusion axis -> y, the section's y -> z


def _bowl(p, seg):
    """A wide, shallow bowl on a foot ring, as one revolved 2D profile: a half ellipse, its cavity
    the profile's inward offset by the wall (so the wall is even, bottom included), and the foot
    ring a band under it with the cavity cut out, so the ring and the wall have no 3D seam. The
    section is built whole (across the axis) so the offset does not pull the cavity off the axis."""
    m = csg.manifold()
    C = m.CrossSection
    big, wall = 1.85 * p["radius"], p["wall"]
    depth = big * (0.5 + 0.8 * (p["height"] - 0.5))  # half to nine tenths of the rim radius
    zb = 0.025  # the bowl's lowest point, lifted off the floor by the foot ring
    phi = np.linspace(-np.pi / 2, np.pi / 2, max(8, seg // 2) + 1)
    rim = depth + 2 * wall  # the profile extends past the rim so the cavity clears it
    outer = [(big * np.sin(a), depth - (depth - zb) * np.cos(a)) for a in phi] + [(big, rim), (-big, rim)]
    body = C([np.array(outer)])
    cavity = body.offset(-wall, m.JoinType.Round, 2.0, seg)
    rf, fw = 0.5 * big, max(1.5 * wall, 0.03)
    band = C.square((fw, depth)).translate((rf - fw, 0)) + C.square((fw, depth)).translate((-rf, 0))
    # keep x >= 0 and z <= rim: revolving a section that crosses the axis duplicates its vertices there
    clip = C.square((big + 1, depth + 1)).translate((0, -1))
    return m.Manifold.revolve(((body + band) - cavity) ^ clip, seg)


FAMILY = Family("mug", "mug, cup or footed bowl; ring, D or square handle", {
        "radius": Range(0.25, 0.45, "outer radius at the foot (cup: x1.3, bowl rim: x1.85)"),
        "height": Range(0.5, 1.0, "height (cup: x0.55; bowl: depth 0.5-0.9 x its rim radius)"),
        "wall": Range(0.015, 0.07, "wall thickness (cup: mapped to 0.015-0.029)"),
        "bottom": Range(0.04, 0.1, "floor thickness (cup: x0.6)"),
        "taper": Range(0.85, 1.15, "rim radius / foot radius (cup: always flaring, 1.05-1.2)"),
        "handle_thickness": Range(0.03, 0.06, "handle tube radius / half-thickness (cup: x0.6)"),
        "handle": Choice((True, False), "a handle (not on bowls)", weights=(0.9, 0.1)),
        "kind": Choice(("mug", "cup", "bowl"), "mug; cup: shorter, wider, thin wall, small handle; "
                       "bowl: wide, shallow, revolved profile on a foot ring", weights=(0.5, 0.25, 0.25)),
        "handle_shape": Choice(("ring", "d", "square"), "handle loop: a torus, a D, or a square"),
        "handle_size": Range(0.22, 0.32, "handle loop radius as a fraction of the height"),
        "handle_height": Range(0.42, 0.58, "handle centre height as a fraction of the height"),
    }, _mug,
    height_m=Range(0.08, 0.12, "overall height (metres): common 250-400 ml mugs and cups, 8-12 cm tall (retail catalogues)"))
