"""The dataset frame and the field protocol.

The canonical frame (shared by every family and every stage): right-handed, **+y up**, the floor
at ``y = FLOOR_Y``, each shape's bounding box centred on the y axis, everything inside the cube
``[-1, 1]^3``, and each shape scaled to ``CANONICAL_HEIGHT`` (``canonical_scale``): the decoder
learns proportions, never size. A shape's real size is data (``metres_per_unit`` in its
dataset's manifest), and a reconstruction recovers it as the scale of a similarity pose.

A *field* is any callable mapping ``points : (n, 3) float`` to ``sdf : (n,) float`` (negative
inside): analytic shapes, meshes and a decoder bound to a latent code all are fields.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

FLOOR_Y = -0.75
FRAME_BOUNDS = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
SHAPE_FIT = 0.92
"""Every shape lies within this half-extent of the frame centre, so samples have room around it."""
CANONICAL_HEIGHT = 1.0
"""Each shape's height in the canonical frame, where its footprint fits (``canonical_scale``).
Height, not the bounding box's diagonal or sphere: a camera above the floor sees an object's top
and the floor it stands on, so one view shows its height, while depth hides the rest of its
extent (``tools/experiments/normalisation.py`` measures the three on single views). 1.0: the
generated families' median height in the frame they are built in (0.34-1.57), so thin parts keep
the size in samples and grid cells they were tuned at."""
INSIDE_WINDING = 0.5
"""A point is inside a mesh when its generalized winding number exceeds this: the number is 1
inside and 0 outside a closed mesh, and 0.5, half-way, still splits open meshes sensibly."""


class Field(Protocol):
    """Anything that maps ``points : (n, 3) float`` to ``sdf : (n,) float`` (negative inside)."""

    def __call__(self, points: np.ndarray) -> np.ndarray: ...


def yaw_matrix(yaw: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``yaw`` radians about +y (x toward -z): how objects turn on a floor."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def canonical_scale(bounds: np.ndarray) -> float:
    """The factor that takes a shape with +y-up bounds ``bounds (2, 3)`` to the canonical frame:
    ``CANONICAL_HEIGHT`` tall, unless its footprint (centred) would then pass ``SHAPE_FIT``, in
    which case the largest factor at which it fits (a coffee table twice as wide as it is tall)."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    ext = hi - lo
    fit = SHAPE_FIT * (1 - 2.0**-20)  # a hair inside, so rounding to float32 cannot carry it past SHAPE_FIT
    limits = [fit * 2 / ext[k] for k in (0, 2) if ext[k] > 0]
    if ext[1] > 0:
        limits.append(CANONICAL_HEIGHT / ext[1])
    if not limits:
        raise ValueError("a shape with no extent has no canonical scale")
    return float(min(limits))


def canonical_transform(bounds: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """``(4, 4)`` affine (row-major, on column vectors) into the canonical frame for a shape whose
    bounds once turned by ``rotation (3, 3)`` (default none) +y up are ``bounds (2, 3)``: turn,
    scale by ``canonical_scale``, centre the box in x/z on 0, floor at ``FLOOR_Y``."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    scale = canonical_scale(bounds)
    t = -scale * (lo + hi) / 2
    t[1] = FLOOR_Y - scale * lo[1]
    m = np.eye(4)
    m[:3, :3] = scale * (np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64))
    m[:3, 3] = t
    return m


def metric_transform(metres_per_unit: float) -> np.ndarray:
    """``(4, 4)`` canonical frame -> metres, standing on the floor ``y = 0``: how a shape of
    ``metres_per_unit`` (its manifest entry's) stands in a room."""
    m = np.eye(4) * float(metres_per_unit)
    m[3, 3] = 1.0
    m[1, 3] = -FLOOR_Y * float(metres_per_unit)
    return m
