"""Exact signed distance to a triangle mesh (libigl): ``MeshSDF``, pseudonormal and winding-number
signs, and the choice between them (``mesh_field``, ``bodies_overlap``).

Sign convention everywhere: **negative inside**, distances in the mesh's own units.

How ``MeshSDF`` is fast and still exact (measured in ``tools/bench/sampling.py``):

* the libigl AABB tree and the pseudonormals are built once per mesh, not once per call as
  ``igl.signed_distance`` does;
* queries run in Z-order (Morton) so consecutive points walk the same tree branches (1.5-2x);
* long triangles are bisected for the distance tree only (CSG meshes are full of long fan
  triangles whose big, overlapping boxes make every query visit many leaves; 1.3-2x on CSG). The
  pieces cover exactly the same point set, so distances are unchanged, and the sign is taken on
  the original triangle;
* large queries can be split over forked worker processes (libigl's Python calls hold the GIL,
  so threads do not help).

Measured and not adopted: truncating beyond the clamp delta. libigl's bounded query (NaN where
|d| > 0.1) is only ~1.4x faster than the unbounded one on a CSG solid, the points beyond still
need a sign, and the sign alone by fast winding number costs more than exact distance plus
pseudonormal. So every stored value is the exact signed distance.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.geometry.meshes import InspectedMesh, MeshReport, face_normals, inspect_arrays, squared_norms
from sdfnet.runtime import cpu_cores

SIGN_MODES = ("auto", "pseudonormal", "winding")
_BARY_EPS = 1e-12  # libigl's pseudonormal_test: a barycentric coordinate <= this is "on the edge"
# igl.barycentric_coordinates (Ericson's dot-product form) rounds by about eps / sin^2 of the
# angle at corner 0, which on a sliver exceeds _BARY_EPS: a closest point exactly on a sliver's
# edge read as interior, and its face normal gave a wrong sign 0.1 from the surface (0.77 and 1.3
# of that bound measured, on CSG slivers). This many times the bound also counts as on the edge.
_BARY_ROUNDING = 8
_PARALLEL_MIN = 100_000  # below this many points a process pool costs more than it saves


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
    sin2 = squared_norms(np.cross(e0, e1))
    scale = squared_norms(e0) * squared_norms(e1)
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
    return cpu_cores()


def _part_labels(m: InspectedMesh) -> np.ndarray:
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


def _parts_overlap(m: InspectedMesh, probes: int) -> bool:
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
    front = m.v[m.f[pick]].mean(axis=1) + eps * face_normals(m.cross)[pick]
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
    return _parts_overlap(inspect_arrays(mesh.vertices, mesh.faces, "mesh"), probes)


def inspected_field(m: InspectedMesh, sign: str, workers: int) -> MeshSDF:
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
    return inspected_field(inspect_arrays(mesh.vertices, mesh.faces, "mesh"), sign, workers)
