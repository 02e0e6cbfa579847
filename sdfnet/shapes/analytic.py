"""Analytic signed-distance fields (exact, closed form): the ground truth of the geometry tests."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sdfnet.frame import Field


def sphere_sdf(radius: float = 0.5, center: Sequence[float] = (0, 0, 0)) -> Field:
    """Exact SDF of a sphere."""
    c = np.asarray(center, dtype=np.float64)
    return lambda p: np.linalg.norm(np.asarray(p) - c, axis=-1) - radius


def box_sdf(half_extents: Sequence[float] = (0.5, 0.3, 0.4), center: Sequence[float] = (0, 0, 0)) -> Field:
    """Exact SDF of an axis-aligned box with the given half extents."""
    h = np.asarray(half_extents, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)

    def f(p: np.ndarray) -> np.ndarray:
        q = np.abs(np.asarray(p) - c) - h
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    return f


def torus_sdf(major: float = 0.5, minor: float = 0.2) -> Field:
    """Exact SDF of a torus around the y axis."""
    def f(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p)
        ring = np.hypot(p[:, 0], p[:, 2]) - major
        return np.hypot(ring, p[:, 1]) - minor

    return f
