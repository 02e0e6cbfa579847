"""Sampling: mesh checks and cleaning, exact ground-truth signed distance (libigl), and
DeepSDF-style point/SDF samples concentrated near the surface.

Sign convention everywhere: **negative inside**, distances in the mesh's own units.

How ``MeshSDF`` is fast and still exact (measured in ``tools/bench_sampling.py``):

* the libigl AABB tree and the pseudonormals are built once per mesh, not once per call as
  ``igl.signed_distance`` does;
* queries run in Z-order (Morton) so consecutive points walk the same tree branches (1.5-2x);
* long triangles are bisected for the distance tree only (CSG meshes are full of long fan
  triangles whose big, overlapping boxes make every query visit many leaves; 1.3-2x on CSG). The
  pieces cover exactly the same point set, so distances are unchanged, and the sign is taken on
  the original triangle;
* large queries can be split over forked worker processes (libigl's Python calls hold the GIL,
  so threads do not help).

End to end (``sample_mesh``, ``tools/bench_sampling.py --end-to-end``), everything around the
distance queries runs on the arrays once: a clean mesh is checked with numpy (directed-edge
twins give watertightness, winding and the connected parts at once) and surface points are drawn
with trimesh's own arithmetic on the picked faces only, so samples are bit-identical to trimesh's
path and trimesh is imported only to repair a defective mesh.

Measured and not adopted: truncating beyond the clamp delta. libigl's bounded query (NaN where
|d| > 0.1) is only ~1.4x faster than the unbounded one on a CSG solid, the points beyond still
need a sign, and the sign alone by fast winding number costs more than exact distance plus
pseudonormal. So every stored value is the exact signed distance.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from sdfnet.config import SampleConfig
from sdfnet.errors import SdfnetError
from sdfnet.files import atomic_path, load_mesh

SIGN_MODES = ("auto", "pseudonormal", "winding")
_BARY_EPS = 1e-12  # libigl's pseudonormal_test: a barycentric coordinate <= this is "on the edge"
# igl.barycentric_coordinates (Ericson's dot-product form) rounds by about eps / sin^2 of the
# angle at corner 0, which on a sliver exceeds _BARY_EPS: a closest point exactly on a sliver's
# edge read as interior, and its face normal gave a wrong sign 0.1 from the surface (0.77 and 1.3
# of that bound measured, on CSG slivers). This many times the bound also counts as on the edge.
_BARY_ROUNDING = 8
_PARALLEL_MIN = 100_000  # below this many points a process pool costs more than it saves


@dataclasses.dataclass
class MeshReport:
    """What ``check_mesh`` found (before cleaning) and what cleaning changed."""
    vertices: int
    faces: int
    watertight: bool
    winding_consistent: bool
    degenerate_faces: int
    duplicate_faces: int
    unreferenced_vertices: int
    removed_faces: int = 0
    removed_vertices: int = 0
    inside_out: bool = False
    """Watertight with negative volume (every normal points inward): cleaning inverts it."""

    @property
    def clean(self) -> bool:
        return (self.watertight and self.winding_consistent and not self.degenerate_faces
                and not self.duplicate_faces and not self.unreferenced_vertices
                and not self.inside_out)


@dataclasses.dataclass
class Mesh:
    """A triangle mesh as plain arrays: all that sampling needs, without building a trimesh
    (whose import alone cost each pool worker 0.35-0.7 s here; see ``sample_dataset``)."""
    vertices: np.ndarray
    faces: np.ndarray


@dataclasses.dataclass
class _Inspected:
    """A mesh's arrays and what its checks computed, kept so sampling does not redo them."""
    v: np.ndarray
    f: np.ndarray
    report: MeshReport
    """What the checks found; after cleaning, those of the original mesh."""
    closed: bool
    """These arrays are watertight with consistent winding (trimesh's tests)."""
    cross: np.ndarray
    """trimesh's ``triangles_cross`` per face: areas, normals and volume all come from it."""
    twins: np.ndarray | None
    """For a closed, consistently wound mesh: the face across edge ``k`` of face ``i`` at ``3i + k``."""
    volume: float
    all_degenerate: bool
    """No face has an area: the mesh has no inside."""


_TRIMESH_TOL_ZERO = 1e-13  # trimesh.util.TOL_ZERO: a cross product this short gives no normal


def _face_cross(t: np.ndarray) -> np.ndarray:
    # The very operations of trimesh.triangles.cross on triangles ``t (f, 3, 3)``, so areas (the
    # surface-sampling weights) and normals are bit-identical to trimesh's: samples do not change.
    vec = t[:, 1:, :] - t[:, :2, :]
    return np.cross(vec[:, 0], vec[:, 1])


def _face_area(cross: np.ndarray) -> np.ndarray:
    return np.sqrt((cross ** 2).sum(axis=1)) / 2.0  # as trimesh.triangles.area


def _squared_norms(x: np.ndarray) -> np.ndarray:
    # trimesh.util.unitize takes np.dot(x * x, [1, 1, 1]): products with 1.0 are exact and
    # OpenBLAS sums left to right, so these columns give its values bit for bit (tested) without
    # a BLAS call, whose idle threads then spin for a while on the core another worker needs
    # (measured: 12.8 against 9.7 µs of CPU a point with one worker, libigl single-threaded).
    sq = x * x
    return sq[:, 0] + sq[:, 1] + sq[:, 2]


def _face_normals(cross: np.ndarray) -> np.ndarray:
    """trimesh's ``face_normals`` (zero where a face has none), computed as trimesh.util.unitize does."""
    norm = np.sqrt(_squared_norms(cross))
    valid = norm > _TRIMESH_TOL_ZERO
    norm[valid] **= -1
    unit = cross * norm.reshape((-1, 1))
    unit[~valid] = 0.0
    return unit


def _edge_twins(f: np.ndarray, n_vertices: int) -> np.ndarray | None:
    """The face across each directed edge where every directed edge occurs once and its reverse
    once (then trimesh's ``is_watertight`` and ``is_winding_consistent`` both hold); else None.
    Faces repeating a vertex are left to trimesh, whose edge grouping treats them its own way."""
    if not ((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])).all():
        return None
    a, b = f.ravel(), f[:, [1, 2, 0]].ravel()  # edge k of face i, at 3i + k
    key, rev = a * n_vertices + b, b * n_vertices + a
    by_key, by_rev = np.argsort(key), np.argsort(rev)
    sk = key[by_key]
    # unique directed edges whose reverses are exactly the same set: sorted, the lists agree
    if (sk[1:] == sk[:-1]).any() or not np.array_equal(sk, rev[by_rev]):
        return None
    twins = np.empty(len(key), dtype=np.int64)
    twins[by_rev] = by_key // 3  # edge by_rev[j] is the reverse of edge by_key[j]
    return twins


def _duplicate_faces(f: np.ndarray, n_vertices: int) -> int:
    """Faces on the same three vertices as an earlier face, whatever their orientation."""
    s = np.sort(f, axis=1)
    # three 21-bit indices fit one int64 key: a 1-D sort, 1.1 ms against a lexsort's 3.2 ms
    # on the 20.9 k-face CSG solid
    if n_vertices < 2 ** 21:
        k = np.sort((s[:, 0] << 42) | (s[:, 1] << 21) | s[:, 2])
        return int((k[1:] == k[:-1]).sum())
    s = s[np.lexsort((s[:, 2], s[:, 1], s[:, 0]))]
    return int((s[1:] == s[:-1]).all(axis=1).sum())


def _inspect(vertices, faces, name: str) -> _Inspected:
    """Measure a mesh's defects (``check_and_clean``'s report, nothing changed) with numpy;
    trimesh only for the edge tests of meshes that are not closed."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if len(f) == 0 or len(v) == 0:
        raise SdfnetError(f"{name}: mesh is empty")
    if f.ndim != 2 or f.shape[1] != 3 or v.ndim != 2 or v.shape[1] != 3:
        raise SdfnetError(f"{name}: need vertices (v, 3) and triangles (f, 3), got {v.shape} and {f.shape}")
    if not np.isfinite(v).all():
        raise SdfnetError(f"{name}: mesh has NaN or Inf vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise SdfnetError(f"{name}: faces index vertices that do not exist (mesh has {len(v)})")
    t = v[f]
    cross = _face_cross(t)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    degenerate = _face_area(cross) <= (1e-12 * scale) ** 2
    duplicate = _duplicate_faces(f, len(v))
    unreferenced = int(np.count_nonzero(np.bincount(f.ravel(), minlength=len(v)) == 0))
    twins = _edge_twins(f, len(v))
    if twins is not None:
        watertight = consistent = True
    else:
        import trimesh

        watertight, consistent = trimesh.graph.is_watertight(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2))
    # trimesh's volume formula (divergence theorem on x): only its sign is used
    x = t[:, :, 0]
    volume = float((cross[:, 0] * (x[:, 0] + x[:, 1] + x[:, 2])).sum()) / 6.0  # no BLAS: see _squared_norms
    report = MeshReport(len(v), len(f), bool(watertight), bool(consistent), int(degenerate.sum()),
                        duplicate, unreferenced)
    report.inside_out = bool(watertight and consistent and volume < 0)
    return _Inspected(v, f, report, bool(watertight and consistent), cross, twins, volume, bool(degenerate.all()))


def _repair(v: np.ndarray, f: np.ndarray):
    """The cleaned trimesh of a mesh with defects (see ``check_and_clean``)."""
    import trimesh

    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    m = trimesh.Trimesh(v, f, process=False)
    # trimesh's default merge rounds to 8 decimals in absolute units, which would weld a
    # millimetre-scale mesh's distinct vertices; merge within 1e-10 of the mesh size instead.
    m.merge_vertices(digits_vertex=int(np.floor(-np.log10(1e-10 * scale))))
    keep = m.nondegenerate_faces(height=1e-12 * scale)
    m.update_faces(keep)
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)  # also on open meshes: the winding sign needs it too
    if m.is_watertight and m.volume < 0:
        m.invert()
    return m


def _clean(vertices, faces, name: str) -> _Inspected:
    """``check_and_clean`` on arrays: the clean mesh as it is (no trimesh), else the repaired one,
    re-inspected, carrying the report of the original."""
    got = _inspect(vertices, faces, name)
    report = got.report
    if got.all_degenerate:
        raise SdfnetError(f"{name}: all {report.faces} faces are degenerate (zero area); the mesh has no inside")
    if report.clean:
        return got
    m = _repair(got.v, got.f)
    fixed = _inspect(m.vertices, m.faces, name)
    report.removed_faces = report.faces - len(fixed.f)
    report.removed_vertices = report.vertices - len(fixed.v)
    fixed.report = report
    return fixed


def check_and_clean(mesh, name: str = "mesh"):
    """Report defects of a ``trimesh.Trimesh`` and return ``(cleaned_mesh, report)``.

    Cleaning merges duplicate vertices (within 1e-10 of the mesh size), drops degenerate and
    duplicate faces and unreferenced vertices, makes face orientation consistent, and turns an
    inside-out watertight mesh (negative volume) right side out. A mesh with no non-degenerate
    face has no inside: that is a user error.
    """
    import trimesh

    got = _clean(mesh.vertices, mesh.faces, name)
    return trimesh.Trimesh(got.v, got.f, process=False), got.report


# ---------------------------------------------------------------------------------------------
# Exact signed distance
# ---------------------------------------------------------------------------------------------

def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Insert two zero bits between each of the low 10 bits of ``x`` (uint64) for Morton codes."""
    x = x & np.uint64(0x3FF)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation ``(n,) int64`` sorting ``points (n, 3)`` along a Z-order curve.

    The curve runs over a 1024^3 grid on the points' bounding cube. Why: nearby queries descend
    the same tree branches, so running them consecutively keeps the tree in cache.
    """
    lo = points.min(axis=0)
    side = max(float((points.max(axis=0) - lo).max()), 1e-300)
    q = np.clip((points - lo) * (1023.0 / side), 0, 1023).astype(np.uint64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable")


def _edge_lengths(t: np.ndarray) -> np.ndarray:
    """Lengths ``(n, 3)`` of the edges of triangles ``t (n, 3, 3)`` opposite corners 0, 1, 2.

    The arithmetic of ``np.linalg.norm(d, axis=1)`` (squares summed left to right, then sqrt), so
    splits and the median edge are unchanged, on columns instead of through numpy's reduction
    over an axis of three (1.8 ms against 3.0 ms on the 20.9 k-face CSG solid)."""
    out = np.empty(t.shape[:2])
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        d = t[:, i] - t[:, j]
        out[:, k] = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return out


def split_long_triangles(vertices: np.ndarray, faces: np.ndarray, max_edge: float,
                         max_faces: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bisect triangles at the midpoint of their longest edge until no edge exceeds ``max_edge``.

    Returns ``(vertices (v', 3) float64, faces (f', 3) int64, parent (f',) int64)``, where
    ``parent`` is the input face each piece lies in. The pieces tile their parent exactly (up to
    rounding of the midpoints, ~1e-16 of the size), so the unsigned distance to the result equals
    the distance to the input. Neighbours are not split along (T-junctions): the result is only
    fit for unsigned distance, never for pseudonormals. Splitting stops early rather than grow
    past ``max_faces`` (default 16x the input + 10 000).
    """
    v = np.asarray(vertices, dtype=np.float64)
    todo = np.asarray(faces, dtype=np.int64)
    budget = 16 * len(todo) + 10_000 if max_faces is None else max_faces
    parent = np.arange(len(todo))
    done_f, done_parent, n_done = [], [], 0
    while len(todo):
        edge = _edge_lengths(v[todo])
        big = edge.max(axis=1) > max_edge
        if n_done + len(todo) + big.sum() > budget:
            big[:] = False
        done_f.append(todo[~big])
        done_parent.append(parent[~big])
        n_done += int((~big).sum())
        if not big.any():
            break
        todo, parent, k = todo[big], parent[big], edge[big].argmax(axis=1)
        r = np.arange(len(todo))
        a, b, c = todo[r, k], todo[r, (k + 1) % 3], todo[r, (k + 2) % 3]  # (b, c) is the longest edge
        mid = np.arange(len(v), len(v) + len(todo))
        v = np.concatenate([v, (v[b] + v[c]) / 2])
        # (a, b, mid) and (a, mid, c) keep the orientation of (a, b, c)
        todo = np.concatenate([np.stack([a, b, mid], axis=1), np.stack([a, mid, c], axis=1)])
        parent = np.concatenate([parent, parent])
    return v, np.concatenate(done_f), np.concatenate(done_parent)


def pseudonormals(vertices: np.ndarray, faces: np.ndarray):
    """Angle-weighted pseudonormals as libigl's ``signed_distance`` builds them.

    Returns ``(face_normals (f, 3), vertex_normals (v, 3), edge_normals (e, 3), emap (3f,))``
    where ``emap[x * f + i]`` is the edge of face ``i`` opposite its corner ``x``.
    """
    import igl

    fn = igl.per_face_normals(vertices, faces)
    vn = igl.per_vertex_normals(vertices, faces, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE, fn)
    en, _, emap = igl.per_edge_normals(vertices, faces, igl.PER_EDGE_NORMALS_WEIGHTING_TYPE_UNIFORM)
    return fn, vn, en, np.asarray(emap).reshape(-1)


def feature_tolerance(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per face ``(f,)``: the barycentric coordinate at or below which a closest point is on an
    edge: libigl's ``_BARY_EPS``, or ``_BARY_ROUNDING`` times the rounding of
    ``igl.barycentric_coordinates`` on that face where that is more (slivers).

    The band is as near the edge as those coordinates can tell at all. In it, for a point much
    farther from the surface than the band is wide, the edge's (or vertex's) pseudonormal gives
    the same sign as the face's would for a truly interior closest point: only wrong signs change."""
    t = vertices[faces]
    e0, e1 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    sin2 = _squared_norms(np.cross(e0, e1))
    scale = _squared_norms(e0) * _squared_norms(e1)
    tol = np.full(len(faces), _BARY_EPS)
    ok = sin2 > 0  # a degenerate face keeps libigl's test
    tol[ok] = np.maximum(_BARY_EPS, _BARY_ROUNDING * np.finfo(float).eps * scale[ok] / sin2[ok])
    return tol


def pseudonormal_sign(points: np.ndarray, closest: np.ndarray, face: np.ndarray,
                      vertices: np.ndarray, faces: np.ndarray, normals,
                      tolerance: np.ndarray | None = None) -> np.ndarray:
    """Sign ``(n,) ±1.0`` of ``points (n, 3)`` from their closest points ``(n, 3)`` on ``face (n,)``.

    The pseudonormal of the feature (face interior, edge or vertex) the closest point lies on
    gives the sign exactly on a watertight, consistently oriented, non-self-intersecting mesh
    (Bærentzen & Aanæs 2005). The feature test copies libigl's ``pseudonormal_test``, so
    results are identical to ``igl.signed_distance(..., PSEUDONORMAL)``; ``tolerance`` (from
    ``feature_tolerance``) widens "on the feature" on slivers, where libigl's own test can fail.
    """
    import igl

    fn, vn, en, emap = normals
    tri = faces[face]
    bary = igl.barycentric_coordinates(closest, vertices[tri[:, 0]], vertices[tri[:, 1]],
                                       vertices[tri[:, 2]])
    on = bary <= (_BARY_EPS if tolerance is None else tolerance[face, None])
    kind = on.sum(axis=1)  # 0: interior, 1: on an edge, 2: at a vertex
    n = fn[face]
    e = kind == 1
    if e.any():
        n[e] = en[emap[np.argmax(on[e], axis=1) * len(faces) + face[e]]]
    c = kind >= 2
    if c.any():
        n[c] = vn[tri[c, np.argmax(~on[c], axis=1)]]
    return np.where(np.einsum("ij,ij->i", points - closest, n) >= 0, 1.0, -1.0)


_FORKED: "MeshSDF | None" = None  # in a forked worker: the field it serves


def _set_forked(field: "MeshSDF") -> None:
    # Runs in the worker. Under fork, initargs are inherited, not pickled: the libigl trees
    # (which cannot be pickled) arrive for free.
    global _FORKED
    _FORKED = field


def _forked_eval(points: np.ndarray) -> np.ndarray:
    return _FORKED._eval(points)


class MeshSDF:
    """A field: exact signed distance to a triangle mesh via libigl, negative inside.

    Parameters
    ----------
    vertices : (v, 3) float, faces : (f, 3) int — the mesh, in its own units.
    sign : ``'pseudonormal'`` uses the angle-weighted pseudonormal (exact on clean watertight,
        non-self-intersecting meshes); ``'winding'`` takes the sign from the fast generalized
        winding number (|w| > 0.5 inside), robust on open meshes, soups and overlapping parts.
        Either way the magnitude is the exact distance from an AABB tree (never libigl's
        ``(1 - 2w)·d``, which is wrong where w is fractional).
    batch : points per libigl call (bounds the temporary memory).
    split : triangles with an edge longer than ``split`` x the median edge length are bisected
        for the distance tree only (see ``split_long_triangles``; 8 measured best on CSG
        solids, 1.3-2x faster; meshes of even triangles are left alone); ``None`` or 0 keeps the
        mesh as it is.
    workers : processes for calls of at least 100 000 points (forked where the platform can
        fork, else serial; 1 = in this process). Values are identical either way.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, sign: str = "pseudonormal",
                 batch: int = 1 << 17, split: float | None = 8.0, workers: int = 1):
        import igl

        if sign not in ("pseudonormal", "winding"):
            raise SdfnetError(f"unknown sign mode '{sign}' (use pseudonormal or winding)")
        self.v = np.ascontiguousarray(vertices, dtype=np.float64)
        self.f = np.ascontiguousarray(faces, dtype=np.int64)
        if self.v.ndim != 2 or self.v.shape[1] != 3 or self.f.ndim != 2 or self.f.shape[1] != 3 or not len(self.f):
            raise SdfnetError("MeshSDF needs vertices (v, 3) and at least one face (f, 3)")
        self.sign = sign
        self.batch = int(batch)
        self.workers = max(1, int(workers))
        if split:
            t = self.v[self.f]
            median_edge = float(np.median(_edge_lengths(t)))
            v2, f2, self._parent = split_long_triangles(self.v, self.f, split * median_edge)
        else:
            v2, f2, self._parent = self.v, self.f, np.arange(len(self.f))
        self._tv = np.ascontiguousarray(v2)
        self._tf = np.ascontiguousarray(f2)
        self._tree = igl.AABB()
        self._tree.init(self._tv, self._tf)
        if sign == "pseudonormal":
            self._normals = pseudonormals(self.v, self.f)
            self._tolerance = feature_tolerance(self.v, self.f)
        else:
            self._fwn = igl.FastWindingNumberBVH()
            self._fwn.init(self.v, self.f)

    def _eval(self, q: np.ndarray) -> np.ndarray:
        """Signed distance ``(m,)`` of contiguous float64 points ``q (m, 3)``, in batches."""
        out = np.empty(len(q))
        for s in range(0, len(q), self.batch):
            p = q[s:s + self.batch]
            d2, piece, closest = self._tree.squared_distance(self._tv, self._tf, p)
            d = np.sqrt(np.maximum(d2, 0.0))
            if self.sign == "pseudonormal":
                sg = pseudonormal_sign(p, closest, self._parent[piece], self.v, self.f, self._normals,
                                       self._tolerance)
            else:
                sg = np.where(np.abs(self._fwn.winding_number(p)) > 0.5, -1.0, 1.0)
            out[s:s + len(p)] = sg * d
        return out

    def _eval_parallel(self, q: np.ndarray, workers: int) -> np.ndarray | None:
        """``_eval`` over contiguous Z-order chunks (each stays coherent) in forked workers;
        ``None`` where processes cannot be made (sandbox, daemonic parent): run serially then."""
        try:
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                                     initializer=_set_forked, initargs=(self,)) as pool:
                return np.concatenate(list(pool.map(_forked_eval, np.array_split(q, workers))))
        except (OSError, AssertionError, BrokenProcessPool):
            return None

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distances ``(n,) float64`` of ``points (n, 3)`` (mesh units, negative inside)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(p):
            return np.empty(0)
        if not np.isfinite(p).all():
            raise ValueError("MeshSDF: query points must be finite")
        # A tree of a few hundred faces stays in cache anyway: sorting would cost more than it saves.
        order = morton_order(p) if len(self._tf) > 1000 else np.arange(len(p))
        q = np.ascontiguousarray(p[order])
        workers = self.workers if len(p) >= _PARALLEL_MIN and "fork" in multiprocessing.get_all_start_methods() else 1
        sd = self._eval_parallel(q, workers) if workers > 1 else None
        if sd is None:
            sd = self._eval(q)
        out = np.empty(len(p))
        out[order] = sd
        if not np.isfinite(out).all():
            raise FloatingPointError("libigl returned non-finite signed distances")
        return out


def auto_workers(n_points: int) -> int:
    """Processes worth using for ``n_points`` queries here: all usable cores for big calls from a
    main process; 1 inside a worker process (``sample_dataset`` already runs one per core)."""
    if n_points < _PARALLEL_MIN or multiprocessing.parent_process() is not None:
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS
        return os.cpu_count() or 1


def _part_labels(m: _Inspected) -> np.ndarray:
    """The connected part (through shared edges) of each face, numbered as trimesh numbers them."""
    if m.twins is None:
        import trimesh

        adjacency = trimesh.Trimesh(m.v, m.f, process=False).face_adjacency
        return trimesh.graph.connected_component_labels(adjacency, node_count=len(m.f))
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    # On a closed mesh this is the graph of trimesh's face_adjacency, so the labels are the same.
    n = len(m.f)
    graph = coo_matrix((np.ones(3 * n, dtype=bool), (np.repeat(np.arange(n), 3), m.twins)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _parts_overlap(m: _Inspected, probes: int) -> bool:
    import igl

    labels = _part_labels(m)
    if labels.max(initial=0) == 0:
        return False
    rng = np.random.default_rng(0)
    # every part gets probes: up to probes / parts faces each
    per = max(8, probes // (labels.max() + 1))
    pick = np.concatenate([rng.permutation(np.nonzero(labels == k)[0])[:per] for k in range(labels.max() + 1)])
    extents = np.ptp(m.v[np.unique(m.f)], axis=0)  # trimesh's: of the referenced vertices
    eps = 1e-6 * float(np.linalg.norm(extents))
    front = m.v[m.f[pick]].mean(axis=1) + eps * _face_normals(m.cross)[pick]
    # exact winding numbers while cheap (O(faces) a probe), the fast approximation beyond
    w = (igl.winding_number(m.v, m.f, front) if len(m.f) * len(front) <= 2e7
         else igl.fast_winding_number(m.v, m.f, front))
    return bool(np.any(np.abs(w) > 0.5))


def bodies_overlap(mesh, probes: int = 4096) -> bool:
    """Whether a watertight mesh's connected parts overlap or nest with the same orientation.

    Where they do, the region counted twice breaks pseudonormal signs (a point inside part A
    but closest to part B's surface gets B's outside sign). Probe: just in front of sampled face
    centroids the total winding number must be 0 for a valid solid; it is 1 in front of a face
    that lies inside another part. A single part returns False without probing.
    """
    return _parts_overlap(_inspect(mesh.vertices, mesh.faces, "mesh"), probes)


def _field(m: _Inspected, sign: str, workers: int) -> MeshSDF:
    if sign not in SIGN_MODES:
        raise SdfnetError(f"unknown sign mode '{sign}' (use one of {', '.join(SIGN_MODES)})")
    if sign == "auto":
        solid = m.closed and m.volume > 0
        sign = "pseudonormal" if solid and not _parts_overlap(m, 4096) else "winding"
    return MeshSDF(m.v, m.f, sign, workers=workers)


def mesh_field(mesh, sign: str = "auto", report: MeshReport | None = None, workers: int = 1) -> MeshSDF:
    """The SDF field of a (cleaned) mesh (a trimesh or a ``Mesh``), choosing the sign mode for
    ``sign='auto'``: pseudonormal on a watertight, consistently and outward oriented mesh whose
    parts do not overlap, else the generalized winding number. (``report`` is accepted for
    callers that have one; the choice is made on the mesh itself.)"""
    if sign not in SIGN_MODES:
        raise SdfnetError(f"unknown sign mode '{sign}' (use one of {', '.join(SIGN_MODES)})")
    if sign != "auto":
        return MeshSDF(mesh.vertices, mesh.faces, sign, workers=workers)
    return _field(_inspect(mesh.vertices, mesh.faces, "mesh"), sign, workers)


def _cube(lo: np.ndarray, hi: np.ndarray, padding: float) -> np.ndarray:
    c, half = (lo + hi) / 2, (hi - lo).max() / 2 * (1 + padding)
    return np.stack([c - half, c + half])


def cube_bounds(mesh, padding: float) -> np.ndarray:
    """The mesh's bounding cube, grown by ``padding`` of its side: (2, 3) [min, max]."""
    lo, hi = mesh.bounds
    return _cube(lo, hi, padding)


def _surface_samples(m: _Inspected, count: int, rng: np.random.Generator):
    """``count`` area-uniform surface points and their faces: ``trimesh.sample.sample_surface``'s
    draws and arithmetic exactly (same points for the same generator state), done on the picked
    faces only instead of all of them (14 ms against 23 ms for 56 k points on the 20.9 k-face
    CSG solid)."""
    weight_cum = np.cumsum(_face_area(m.cross))
    face = np.searchsorted(weight_cum, rng.random(count) * weight_cum[-1])
    tri = m.f[face]
    origin = m.v[tri[:, 0]]
    u, w = rng.random((count, 2, 1)).transpose(1, 0, 2)
    # two uniform lengths pick a point in the parallelogram; fold the far half onto the triangle
    fold = (u + w).reshape(-1) > 1.0
    u[fold] -= 1.0
    w[fold] -= 1.0
    # a sum over an axis of two is one addition: these are trimesh's values bit for bit
    return ((m.v[tri[:, 1]] - origin) * np.abs(u) + (m.v[tri[:, 2]] - origin) * np.abs(w)) + origin, face


def sample_mesh(mesh, cfg: SampleConfig = SampleConfig(), seed: int = 0,
                bounds: np.ndarray | None = None, name: str = "mesh",
                workers: int = 1) -> dict[str, np.ndarray]:
    """Draw DeepSDF-style samples from a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh or ``Mesh`` (anything with ``vertices`` and ``faces``), in its own
        frame and units.
    bounds : (2, 3) float, the sampling box; default: the mesh's bounding cube grown by
        ``cfg.padding``. Gaussian scales are in units of half the box side, so a dataset that
        passes its frame box gets the same absolute scales for every shape.
    workers : processes for the distance queries (``auto_workers(n)`` picks all cores for big
        calls; one is the default: end to end it measured 312 k against 231 k points/s with two).

    Returns
    -------
    dict with ``points (n, 3) float32``, ``sdf (n,) float32`` (negative inside),
    ``surface_points (m, 3) float32`` and ``surface_normals (m, 3) float32``. Every sdf is
    the exact signed distance of the stored (float32) point, rounded to float32.
    """
    m = _clean(mesh.vertices, mesh.faces, name)
    field = _field(m, cfg.sign, workers)
    bounds = _cube(m.v.min(axis=0), m.v.max(axis=0), cfg.padding) if bounds is None else np.asarray(bounds, float)
    half = float((bounds[1] - bounds[0]).max() / 2)
    rng = np.random.default_rng(seed)
    n_near = int(round(cfg.points * cfg.near_fraction))
    n_uniform = cfg.points - n_near
    surf, fidx = _surface_samples(m, n_near + cfg.surface_points, rng)
    near = surf[:n_near]
    sig = np.where(np.arange(n_near) % 2 == 0, cfg.sigma_coarse, cfg.sigma_fine)[:, None] * half
    near = near + rng.normal(size=near.shape) * sig
    uniform = rng.uniform(bounds[0], bounds[1], size=(n_uniform, 3))
    # Evaluate at the float32 points we store, so stored pairs are exact pairs.
    pts = np.concatenate([near, uniform]).astype(np.float32)
    sdf = field(pts.astype(np.float64))
    return {
        "points": pts,
        "sdf": sdf.astype(np.float32),
        "surface_points": surf[n_near:].astype(np.float32),
        "surface_normals": _face_normals(m.cross)[fidx[n_near:]].astype(np.float32),
        "report": m.report,
        "sign": field.sign,
    }


def save_samples(path: str | Path, samples: dict) -> None:
    """Write a samples dict to ``.npz`` atomically (arrays only)."""
    arrays = {k: v for k, v in samples.items() if isinstance(v, np.ndarray)}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def sample_file(mesh_path: str | Path, out: str | Path, cfg: SampleConfig = SampleConfig(),
                seed: int = 0) -> dict:
    """Sample one mesh file (PLY/OBJ/STL/OFF) into ``out`` (.npz); returns the samples dict."""
    out = Path(out)
    if out.suffix != ".npz":
        raise SdfnetError(f"{out}: output must be a .npz file")
    mesh = load_mesh(mesh_path)
    samples = sample_mesh(mesh, cfg, seed, name=str(mesh_path))
    save_samples(out, samples)
    return samples
