"""The dataset frame and the field protocol.

Frame (shared by every family and every stage): right-handed, **+y up**, the floor at
``y = FLOOR_Y``, shapes centred on the y axis, everything inside the cube ``[-1, 1]^3``.
Units are frame units (1 = half the cube's side). No per-shape normalisation is ever applied.

A *field* is any callable mapping ``points : (n, 3) float`` to ``sdf : (n,) float`` (negative
inside): analytic shapes, meshes and a decoder bound to a latent code all are fields.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

FLOOR_Y = -0.75
FRAME_BOUNDS = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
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
