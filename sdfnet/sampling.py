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


def check_and_clean(mesh, name: str = "mesh"):
    """Report defects of a ``trimesh.Trimesh`` and return ``(cleaned_mesh, report)``.

    Cleaning merges duplicate vertices (within 1e-10 of the mesh size), drops degenerate and
    duplicate faces and unreferenced vertices, makes face orientation consistent, and turns an
    inside-out watertight mesh (negative volume) right side out. A mesh with no non-degenerate
    face has no inside: that is a user error.
    """
    import trimesh

    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0 or len(v) == 0:
        raise SdfnetError(f"{name}: mesh is empty")
    if not np.isfinite(v).all():
        raise SdfnetError(f"{name}: mesh has NaN or Inf vertex coordinates")
    raw = trimesh.Trimesh(v, f, process=False)
    area = raw.area_faces
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    degenerate = area <= (1e-12 * scale) ** 2
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    duplicate = len(f) - len(first)
    unreferenced = len(v) - len(np.unique(f))
    report = MeshReport(len(v), len(f), bool(raw.is_watertight), bool(raw.is_winding_consistent),
                        int(degenerate.sum()), int(duplicate), int(unreferenced))
    if degenerate.all():
        raise SdfnetError(f"{name}: all {len(f)} faces are degenerate (zero area); the mesh has no inside")
    if report.watertight and report.winding_consistent:
        report.inside_out = bool(raw.volume < 0)
    if report.clean:
        return raw, report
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
    report.removed_faces = len(f) - len(m.faces)
    report.removed_vertices = len(v) - len(m.vertices)
    return m, report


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
        t = v[todo]
        edge = np.stack([np.linalg.norm(t[:, 1] - t[:, 2], axis=1),   # opposite corner 0
                         np.linalg.norm(t[:, 2] - t[:, 0], axis=1),   # opposite corner 1
                         np.linalg.norm(t[:, 0] - t[:, 1], axis=1)], axis=1)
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


def pseudonormal_sign(points: np.ndarray, closest: np.ndarray, face: np.ndarray,
                      vertices: np.ndarray, faces: np.ndarray, normals) -> np.ndarray:
    """Sign ``(n,) ±1.0`` of ``points (n, 3)`` from their closest points ``(n, 3)`` on ``face (n,)``.

    The pseudonormal of the feature (face interior, edge or vertex) the closest point lies on
    gives the sign exactly on a watertight, consistently oriented, non-self-intersecting mesh
    (Bærentzen & Aanæs 2005). The feature test copies libigl's ``pseudonormal_test``, so
    results are identical to ``igl.signed_distance(..., PSEUDONORMAL)``.
    """
    import igl

    fn, vn, en, emap = normals
    tri = faces[face]
    bary = igl.barycentric_coordinates(closest, vertices[tri[:, 0]], vertices[tri[:, 1]],
                                       vertices[tri[:, 2]])
    on = bary <= _BARY_EPS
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
            median_edge = float(np.median(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2)))
            v2, f2, self._parent = split_long_triangles(self.v, self.f, split * median_edge)
        else:
            v2, f2, self._parent = self.v, self.f, np.arange(len(self.f))
        self._tv = np.ascontiguousarray(v2)
        self._tf = np.ascontiguousarray(f2)
        self._tree = igl.AABB()
        self._tree.init(self._tv, self._tf)
        if sign == "pseudonormal":
            self._normals = pseudonormals(self.v, self.f)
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
                sg = pseudonormal_sign(p, closest, self._parent[piece], self.v, self.f, self._normals)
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


def bodies_overlap(mesh, probes: int = 4096) -> bool:
    """Whether a watertight mesh's connected parts overlap or nest with the same orientation.

    Where they do, the region counted twice breaks pseudonormal signs (a point inside part A
    but closest to part B's surface gets B's outside sign). Probe: just in front of sampled face
    centroids the total winding number must be 0 for a valid solid; it is 1 in front of a face
    that lies inside another part. A single part returns False without probing.
    """
    import igl
    import trimesh

    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    if labels.max(initial=0) == 0:
        return False
    rng = np.random.default_rng(0)
    # every part gets probes: up to probes / parts faces each
    per = max(8, probes // (labels.max() + 1))
    pick = np.concatenate([rng.permutation(np.nonzero(labels == k)[0])[:per] for k in range(labels.max() + 1)])
    eps = 1e-6 * float(np.linalg.norm(mesh.extents))
    front = mesh.triangles_center[pick] + eps * mesh.face_normals[pick]
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    # exact winding numbers while cheap (O(faces) a probe), the fast approximation beyond
    w = igl.winding_number(v, f, front) if len(f) * len(front) <= 2e7 else igl.fast_winding_number(v, f, front)
    return bool(np.any(np.abs(w) > 0.5))


def mesh_field(mesh, sign: str = "auto", report: MeshReport | None = None, workers: int = 1) -> MeshSDF:
    """The SDF field of a (cleaned) trimesh, choosing the sign mode for ``sign='auto'``:
    pseudonormal on a watertight, consistently and outward oriented mesh whose parts do not
    overlap, else the generalized winding number. (``report`` is accepted for callers that have
    one; the choice is made on the mesh itself.)"""
    if sign not in SIGN_MODES:
        raise SdfnetError(f"unknown sign mode '{sign}' (use one of {', '.join(SIGN_MODES)})")
    if sign == "auto":
        solid = mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        sign = "pseudonormal" if solid and not bodies_overlap(mesh) else "winding"
    return MeshSDF(mesh.vertices, mesh.faces, sign, workers=workers)


def cube_bounds(mesh, padding: float) -> np.ndarray:
    """The mesh's bounding cube, grown by ``padding`` of its side: (2, 3) [min, max]."""
    lo, hi = mesh.bounds
    c, half = (lo + hi) / 2, (hi - lo).max() / 2 * (1 + padding)
    return np.stack([c - half, c + half])


def sample_mesh(mesh, cfg: SampleConfig = SampleConfig(), seed: int = 0,
                bounds: np.ndarray | None = None, name: str = "mesh",
                workers: int = 1) -> dict[str, np.ndarray]:
    """Draw DeepSDF-style samples from a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, in its own frame and units.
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
    import trimesh

    mesh, report = check_and_clean(mesh, name)
    field = mesh_field(mesh, cfg.sign, report, workers)
    bounds = cube_bounds(mesh, cfg.padding) if bounds is None else np.asarray(bounds, float)
    half = float((bounds[1] - bounds[0]).max() / 2)
    rng = np.random.default_rng(seed)
    n_near = int(round(cfg.points * cfg.near_fraction))
    n_uniform = cfg.points - n_near
    surf, fidx = trimesh.sample.sample_surface(mesh, n_near + cfg.surface_points, seed=rng)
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
        "surface_normals": mesh.face_normals[fidx[n_near:]].astype(np.float32),
        "report": report,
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
