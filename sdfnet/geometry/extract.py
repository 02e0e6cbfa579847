"""Extraction: the zero level set of any field as a triangle mesh (scikit-image marching cubes),
from a dense grid or a sparse coarse-to-fine one that spends queries only near the surface."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from sdfnet.config import RESOLUTION_MIN as MIN_RESOLUTION
from sdfnet.config import ExtractConfig
from sdfnet.errors import SdfnetError
from sdfnet.frame import Field

REFINE_CHUNK = 1 << 15
"""Kept 2-blocks handled per pass at the finest sparse level: bounds the ``(chunk, 27, 8)``
temporaries (the largest, the corner values, is float32: 2^15 x 216 x 4 B = 28 MB). The size
was not measured for speed."""


@dataclasses.dataclass
class ExtractResult:
    """``vertices (v, 3) float64`` in world units, ``faces (f, 3) int64``, and cost figures: field
    ``queries`` made, wall ``seconds``, and ``dense_queries`` (R^3, what a dense grid makes)."""
    vertices: np.ndarray
    faces: np.ndarray
    queries: int
    seconds: float
    dense_queries: int


def grid_axes(bounds: np.ndarray, resolution: int) -> list[np.ndarray]:
    """The three axis coordinate vectors ``(R,) float64`` of the grid over ``bounds (2, 3)`` (min,
    max corner); index 0 maps to ``bounds[0]``, index R-1 to ``bounds[1]``."""
    b = np.asarray(bounds, dtype=np.float64)
    return [np.linspace(b[0, a], b[1, a], resolution) for a in range(3)]


def _query(field: Field, axes, idx: np.ndarray, batch: int) -> np.ndarray:
    """Field values ``(k,) float64`` at integer grid indices ``idx (k, 3)`` on ``axes``, queried
    ``batch`` points at a time; a wrong shape or a non-finite value is a one-line error."""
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


def dense_volume(field: Field, bounds: np.ndarray, resolution: int,
                 batch: int = ExtractConfig.query_batch) -> tuple[np.ndarray, int]:
    """Field values on the full ``R^3`` grid over ``bounds (2, 3)``. Returns ``(volume (R, R, R)
    float32`` indexed [x, y, z], ``queries = R^3)``."""
    axes = grid_axes(bounds, resolution)
    R = resolution
    idx = np.stack(np.meshgrid(np.arange(R), np.arange(R), np.arange(R), indexing="ij"), -1).reshape(-1, 3)
    return _query(field, axes, idx, batch).astype(np.float32).reshape(R, R, R), R ** 3


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
_OFFSETS_2 = np.array([[i, j, k] for i in (0, 1, 2) for j in (0, 1, 2) for k in (0, 1, 2)])  # (27, 3)


def _nearest_corners_2() -> np.ndarray:
    """For each of the 27 grid points of a 2-block, the indices (into _CORNERS) of the block
    corners nearest it: 1, 2, 4 or 8 of them (a coordinate of 1 has two), padded by repeats."""
    out = np.zeros((27, 8), dtype=np.int64)
    for n, o in enumerate(_OFFSETS_2):
        per_axis = [(0, 1) if c == 1 else (c // 2,) for c in o]
        near = [a * 4 + b * 2 + c for a in per_axis[0] for b in per_axis[1] for c in per_axis[2]]
        out[n] = (near * 8)[:8]
    return out


_NEAREST_2 = _nearest_corners_2()


class _SparseGrid:
    """Values known so far on an ``R^3`` grid, and the sign of every point proven without a query."""

    def __init__(self, field: Field, bounds: np.ndarray, R: int, batch: int):
        self.field, self.axes, self.R, self.batch = field, grid_axes(bounds, R), R, batch
        self.h = np.array([(a[-1] - a[0]) / (R - 1) for a in self.axes])
        self.vals = np.zeros(R ** 3, dtype=np.float32)
        self.known = np.zeros(R ** 3, dtype=bool)
        self.sign = np.ones(R ** 3, dtype=np.int8)
        self.queries = 0

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        """Flat indices of grid points ``ijk (..., 3)``, clipped to the grid."""
        c = np.minimum(ijk, self.R - 1)
        return (c[..., 0] * self.R + c[..., 1]) * self.R + c[..., 2]

    def evaluate(self, flat: np.ndarray) -> None:
        """Query the field at the not yet known points among flat indices ``flat (k,)``."""
        need = np.unique(flat[~self.known[flat]])
        if len(need):
            ijk = np.stack(np.unravel_index(need, (self.R,) * 3), 1)
            self.vals[need] = _query(self.field, self.axes, ijk, self.batch)
            self.known[need] = True
            self.queries += len(need)

    def paint(self, pruned: list[tuple[np.ndarray, int, np.ndarray]]) -> None:
        """Give every unevaluated point of each pruned ``(blocks (k, 3), stride s, signs (k,))``
        its block's sign (coarse to fine: a finer block's sign wins where blocks overlap at the
        border)."""
        painted = np.zeros((self.R,) * 3, dtype=np.int8)
        for blocks, s, signs in pruned:
            if not len(blocks):
                continue
            nbs = -(-(self.R - 1) // s)
            up = np.zeros((nbs,) * 3, dtype=np.int8)
            b = blocks // s
            up[b[:, 0], b[:, 1], b[:, 2]] = signs
            reps = np.full(nbs, s)
            reps[-1] = self.R - s * (nbs - 1)  # the grid's last point belongs to the last block
            for axis in range(3):
                up = np.repeat(up, reps, axis=axis)
            painted = np.where(up != 0, up, painted)
        painted = painted.ravel()
        self.sign = np.where((painted != 0) & ~self.known, painted, self.sign)


def sparse_volume(field: Field, bounds: np.ndarray, resolution: int, coarse_stride: int = ExtractConfig.coarse_stride,
                  safety: float = ExtractConfig.safety,
                  batch: int = ExtractConfig.query_batch) -> tuple[np.ndarray, int]:
    """The same grid as ``dense_volume``, evaluated only where the surface can be.

    With ``L = safety`` a bound on the field's gradient norm, a block of stride s whose corner
    values do not change sign is pruned when some corner has ``|sdf| > L * diag_s``: no zero
    fits in it. Kept blocks split in 8; a child is pruned before any query when the one corner
    it shares with its parent already proves it empty. Inside the kept 2-blocks a grid point p
    is skipped when a corner q of its block proves its sign (``|sdf(q)| > L * |p - q|``), and
    finally every cell with a sign change gets all 8 corners evaluated. So marching cubes sees
    the same crossing cells with the same corner values as on the dense grid; points never
    evaluated carry their proven sign. Returns ``(volume (R, R, R) float32, queries)``.
    """
    R = resolution
    if coarse_stride < 2 or coarse_stride & (coarse_stride - 1):
        raise SdfnetError(f"coarse_stride must be a power of two >= 2, got {coarse_stride}")
    g = _SparseGrid(field, bounds, R, batch)
    s = coarse_stride
    starts = np.arange(-(-(R - 1) // s)) * s
    blocks = np.stack(np.meshgrid(starts, starts, starts, indexing="ij"), -1).reshape(-1, 3)
    pruned = []
    while True:
        bound = safety * s * np.linalg.norm(g.h)
        if s < coarse_stride:  # the corner shared with the parent is known: prune on it first
            shared = g.vals[g.flat(np.where(blocks % (2 * s) == 0, blocks, blocks + s))]
            empty = np.abs(shared) > bound
            pruned.append((blocks[empty], s, np.where(shared[empty] > 0, 1, -1)))
            blocks = blocks[~empty]
        corners = g.flat(blocks[:, None, :] + _CORNERS * s)  # (k, 8)
        g.evaluate(corners.ravel())
        cv = g.vals[corners]
        keep = ((cv.min(1) <= 0) & (cv.max(1) >= 0)) | (np.abs(cv).max(1) <= bound)
        pruned.append((blocks[~keep], s, np.where(cv[~keep, 0] > 0, 1, -1)))
        blocks, cv = blocks[keep], cv[keep]
        if s == 2 or len(blocks) == 0:
            break
        s //= 2
        blocks = (blocks[:, None, :] + _CORNERS * s).reshape(-1, 3)
        blocks = blocks[(blocks < R - 1).all(1)]
    g.paint(pruned)
    if len(blocks):
        _refine_points(g, blocks, cv, safety)
    # never-evaluated points: their proven sign at the coarsest pruning bound (any non-zero
    # magnitude would do: no cell marching cubes triangulates has such a corner)
    vol = np.where(g.known, g.vals, g.sign * np.float32(safety * coarse_stride * np.linalg.norm(g.h)))
    return vol.reshape(R, R, R), g.queries


def _refine_points(g: _SparseGrid, blocks: np.ndarray, cv: np.ndarray, safety: float,
                   chunk: int = REFINE_CHUNK) -> None:
    """The finest level inside the kept 2-blocks ``(k, 3)`` with corner values ``cv (k, 8)``."""
    R = g.R
    # a block corner q proves the sign of grid point p when |sdf(q)| > L * |p - q|; only points
    # whose sign no corner proves are evaluated here
    bound = (safety * np.linalg.norm((_OFFSETS_2[:, None, :] - 2 * _CORNERS[_NEAREST_2]) * g.h, axis=-1)
             ).astype(np.float32)  # (27, 8)
    base = g.flat(blocks)  # a point's flat index is its block's plus its offset's (both inside)
    offset = (_OFFSETS_2[:, 0] * R + _OFFSETS_2[:, 1]) * R + _OFFSETS_2[:, 2]
    fits = [(blocks[:, a, None] + np.arange(3)) <= R - 1 for a in range(3)]  # (k, 3) each: inside per axis
    proven = np.zeros(R ** 3, dtype=bool)
    open_pts = []
    for c in range(0, len(blocks), chunk):  # bounds the (chunk, 27, 8) temporaries
        sl = slice(c, c + chunk)
        inside = fits[0][sl][:, _OFFSETS_2[:, 0]] & fits[1][sl][:, _OFFSETS_2[:, 1]] & fits[2][sl][:, _OFFSETS_2[:, 2]]
        flat = base[sl, None] + offset
        qv = cv[sl][:, _NEAREST_2]  # (k, 27, 8): each point's nearest block corners
        positive = (qv > bound).any(-1)
        ruled = (positive | (qv < -bound).any(-1)) & inside  # a Lipschitz field cannot prove both signs
        hit = flat[ruled]
        fresh = ~g.known[hit]
        g.sign[hit[fresh]] = np.where(positive[ruled][fresh], 1, -1).astype(np.int8)
        proven[hit] = True
        open_pts.append(flat[inside & ~ruled])
    need = np.unique(np.concatenate(open_pts))
    g.evaluate(need[~proven[need]])  # proven by any block's corner suffices
    # every point's sign is now known or proven, so every cell with a sign change is found; it
    # gets all 8 corners evaluated: marching cubes (ambiguity tests included) then reads exactly
    # the dense grid's values in every cell it triangulates
    cells = (blocks[:, None, :] + _CORNERS).reshape(-1, 3)
    cells = cells[(cells < R - 1).all(1)]
    corner = g.flat(cells)[:, None] + (_CORNERS[:, 0] * R + _CORNERS[:, 1]) * R + _CORNERS[:, 2]  # (c, 8)
    sgn = np.where(g.known[corner], np.sign(g.vals[corner]), g.sign[corner])
    crossed = (sgn.min(1) <= 0) & (sgn.max(1) >= 0)
    g.evaluate(corner[crossed].ravel())


def marching_cubes(volume: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a grid ``volume (R, R, R)`` over ``bounds (2, 3)`` as ``(vertices (v, 3)
    float64`` in world units, ``faces (f, 3) int64)``, outward-facing."""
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
    """Remove connected components holding fewer than ``fraction`` of the faces (the largest one
    stays if none is that big). Returns ``(vertices (v', 3) float64, faces (f', 3) int64)``."""
    import trimesh

    parts = trimesh.Trimesh(vertices, faces, process=False).split(only_watertight=False)
    if len(parts) <= 1:
        return vertices, faces
    keep = [p for p in parts if len(p.faces) >= fraction * len(faces)] or [max(parts, key=lambda p: len(p.faces))]
    m = trimesh.util.concatenate(keep)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def extract_mesh(field: Field, bounds: np.ndarray, cfg: ExtractConfig = ExtractConfig()) -> ExtractResult:
    """Mesh the zero level set of ``field`` inside ``bounds (2, 3)`` on a ``cfg.resolution^3`` grid."""
    if cfg.resolution < MIN_RESOLUTION:
        raise SdfnetError(f"resolution must be at least {MIN_RESOLUTION}, got {cfg.resolution}")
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
