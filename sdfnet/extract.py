"""Extraction: the zero level set of any field as a triangle mesh (scikit-image marching cubes),
from a dense grid or a sparse coarse-to-fine one that spends queries only near the surface."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from sdfnet.config import ExtractConfig
from sdfnet.errors import SdfnetError
from sdfnet.shapes import Field




@dataclasses.dataclass
class ExtractResult:
    """``vertices (v, 3) float64`` in world units, ``faces (f, 3) int64``, and cost figures."""
    vertices: np.ndarray
    faces: np.ndarray
    queries: int
    seconds: float
    dense_queries: int


def grid_axes(bounds: np.ndarray, resolution: int) -> list[np.ndarray]:
    """The three axis coordinate vectors; index 0 maps to ``bounds[0]``, index R-1 to ``bounds[1]``."""
    b = np.asarray(bounds, dtype=np.float64)
    return [np.linspace(b[0, a], b[1, a], resolution) for a in range(3)]


def _query(field: Field, axes, idx: np.ndarray, batch: int) -> np.ndarray:
    """Field values at integer grid indices ``idx (k, 3)``."""
    out = np.empty(len(idx))
    for s in range(0, len(idx), batch):
        i = idx[s:s + batch]
        pts = np.stack([axes[0][i[:, 0]], axes[1][i[:, 1]], axes[2][i[:, 2]]], axis=1)
        v = np.asarray(field(pts), dtype=np.float64).reshape(-1)
        if v.shape != (len(i),):
            raise SdfnetError(f"field returned shape {v.shape} for {len(i)} points; expected ({len(i)},)")
        out[s:s + len(i)] = v
    if not np.isfinite(out).all():
        raise SdfnetError("field returned NaN or Inf values on the extraction grid")
    return out


def dense_volume(field: Field, bounds: np.ndarray, resolution: int, batch: int = 1 << 16) -> tuple[np.ndarray, int]:
    """Field values on the full ``R^3`` grid: ``(R, R, R)`` float32 indexed [x, y, z]."""
    axes = grid_axes(bounds, resolution)
    R = resolution
    idx = np.stack(np.meshgrid(np.arange(R), np.arange(R), np.arange(R), indexing="ij"), -1).reshape(-1, 3)
    return _query(field, axes, idx, batch).astype(np.float32).reshape(R, R, R), R ** 3


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def sparse_volume(field: Field, bounds: np.ndarray, resolution: int, coarse_stride: int = 8,
                  safety: float = 1.5, batch: int = 1 << 16) -> tuple[np.ndarray, int]:
    """The same grid as ``dense_volume``, evaluated only where the surface can be.

    Blocks of stride s (from ``coarse_stride`` down to single cells) are kept when their corner
    values change sign or every corner has ``|sdf| <= safety * diag_s``; kept blocks split in 8.
    Points never evaluated lie in pruned blocks and get that block's sign, so marching cubes sees
    the same crossings, with the same values, as on the dense grid. Returns (volume, queries).
    """
    R = resolution
    if coarse_stride < 1 or coarse_stride & (coarse_stride - 1):
        raise SdfnetError(f"coarse_stride must be a power of two, got {coarse_stride}")
    axes = grid_axes(bounds, R)
    h = np.array([(a[-1] - a[0]) / (R - 1) for a in axes])
    vals = np.zeros((R, R, R), dtype=np.float32)
    known = np.zeros((R, R, R), dtype=bool)
    fill = np.ones((R, R, R), dtype=np.int8)
    queries = 0
    s = coarse_stride
    nb = -(-(R - 1) // s)
    g = np.arange(nb) * s
    blocks = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    while True:
        corners = np.minimum(blocks[:, None, :] + _CORNERS * s, R - 1)  # (k, 8, 3)
        flat = np.ravel_multi_index(corners.reshape(-1, 3).T, (R, R, R))
        need = np.unique(flat[~known.ravel()[flat]])
        if len(need):
            ijk = np.stack(np.unravel_index(need, (R, R, R)), 1)
            vals.ravel()[need] = _query(field, axes, ijk, batch)
            known.ravel()[need] = True
            queries += len(need)
        cv = vals.ravel()[flat].reshape(-1, 8)
        diag = s * np.linalg.norm(h)
        keep = (cv.min(1) <= 0) & (cv.max(1) >= 0) | (np.abs(cv).max(1) <= safety * diag)
        pruned = blocks[~keep]
        if len(pruned):
            # pruned blocks hold one sign throughout: paint it where nothing was evaluated
            nbs = -(-(R - 1) // s)
            sign = np.zeros((nbs, nbs, nbs), dtype=np.int8)
            b = pruned // s
            sign[b[:, 0], b[:, 1], b[:, 2]] = np.where(cv[~keep, 0] > 0, 1, -1)
            bi = np.minimum(np.arange(R) // s, nbs - 1)
            up = sign[np.ix_(bi, bi, bi)]
            fill = np.where(up != 0, up, fill)
        blocks = blocks[keep]
        if s == 1 or len(blocks) == 0:
            break
        s //= 2
        blocks = (blocks[:, None, :] + _CORNERS * s).reshape(-1, 3)
        blocks = blocks[(blocks < R - 1).all(1)]
    big = np.float32(safety * coarse_stride * np.linalg.norm(h))
    return np.where(known, vals, fill * big), queries


def marching_cubes(volume: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a grid volume as ``(vertices, faces)`` in world units, outward-facing."""
    from skimage import measure

    if volume.min() > 0:
        raise SdfnetError("no surface found: the field is positive (outside) everywhere on the grid")
    if volume.max() < 0:
        raise SdfnetError("no surface found: the field is negative (inside) everywhere on the grid")
    R = volume.shape[0]
    b = np.asarray(bounds, dtype=np.float64)
    h = (b[1] - b[0]) / (R - 1)
    v, f, _, _ = measure.marching_cubes(volume, level=0.0, spacing=tuple(h))
    return v + b[0], f.astype(np.int64)


def drop_small_components(vertices: np.ndarray, faces: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Remove connected components holding fewer than ``fraction`` of the faces."""
    import trimesh

    parts = trimesh.Trimesh(vertices, faces, process=False).split(only_watertight=False)
    if len(parts) <= 1:
        return vertices, faces
    keep = [p for p in parts if len(p.faces) >= fraction * len(faces)] or [max(parts, key=lambda p: len(p.faces))]
    m = trimesh.util.concatenate(keep)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def extract_mesh(field: Field, bounds: np.ndarray, cfg: ExtractConfig = ExtractConfig()) -> ExtractResult:
    """Mesh the zero level set of ``field`` inside ``bounds (2, 3)`` on a ``cfg.resolution^3`` grid."""
    if cfg.resolution < 4:
        raise SdfnetError(f"resolution must be at least 4, got {cfg.resolution}")
    t0 = time.perf_counter()
    if cfg.method == "dense":
        vol, q = dense_volume(field, bounds, cfg.resolution, cfg.query_batch)
    elif cfg.method == "sparse":
        vol, q = sparse_volume(field, bounds, cfg.resolution, cfg.coarse_stride, cfg.safety, cfg.query_batch)
    else:
        raise SdfnetError(f"unknown extraction method '{cfg.method}' (use dense or sparse)")
    v, f = marching_cubes(vol, bounds)
    if cfg.min_component > 0 and len(f):
        v, f = drop_small_components(v, f, cfg.min_component)
    return ExtractResult(v, f, q, time.perf_counter() - t0, cfg.resolution ** 3)
