"""Mesh checks and cleaning: ``check_and_clean`` and the arrays-only ``Mesh``.

A clean mesh is checked with numpy alone (directed-edge twins give watertightness, winding and
the connected parts at once); trimesh is imported only for the edge tests of a mesh that is not
closed and to repair a defective one. Areas and normals are computed with trimesh's own
arithmetic, so they are bit-identical to trimesh's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sdfnet.errors import SdfnetError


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
class InspectedMesh:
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


def face_areas(cross: np.ndarray) -> np.ndarray:
    return np.sqrt((cross ** 2).sum(axis=1)) / 2.0  # as trimesh.triangles.area


def squared_norms(x: np.ndarray) -> np.ndarray:
    # trimesh.util.unitize takes np.dot(x * x, [1, 1, 1]): products with 1.0 are exact and
    # OpenBLAS sums left to right, so these columns give its values bit for bit (tested) without
    # a BLAS call, whose idle threads then spin for a while on the core another worker needs
    # (measured: 12.8 against 9.7 µs of CPU a point with one worker, libigl single-threaded).
    sq = x * x
    return sq[:, 0] + sq[:, 1] + sq[:, 2]


def face_normals(cross: np.ndarray) -> np.ndarray:
    """trimesh's ``face_normals`` (zero where a face has none), computed as trimesh.util.unitize does."""
    norm = np.sqrt(squared_norms(cross))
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


def inspect_arrays(vertices, faces, name: str) -> InspectedMesh:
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
    degenerate = face_areas(cross) <= (1e-12 * scale) ** 2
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
    volume = float((cross[:, 0] * (x[:, 0] + x[:, 1] + x[:, 2])).sum()) / 6.0  # no BLAS: see squared_norms
    report = MeshReport(len(v), len(f), bool(watertight), bool(consistent), int(degenerate.sum()),
                        duplicate, unreferenced)
    report.inside_out = bool(watertight and consistent and volume < 0)
    return InspectedMesh(v, f, report, bool(watertight and consistent), cross, twins, volume, bool(degenerate.all()))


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


def clean_arrays(vertices, faces, name: str) -> InspectedMesh:
    """``check_and_clean`` on arrays: the clean mesh as it is (no trimesh), else the repaired one,
    re-inspected, carrying the report of the original."""
    got = inspect_arrays(vertices, faces, name)
    report = got.report
    if got.all_degenerate:
        raise SdfnetError(f"{name}: all {report.faces} faces are degenerate (zero area); the mesh has no inside")
    if report.clean:
        return got
    m = _repair(got.v, got.f)
    fixed = inspect_arrays(m.vertices, m.faces, name)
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

    got = clean_arrays(mesh.vertices, mesh.faces, name)
    return trimesh.Trimesh(got.v, got.f, process=False), got.report


def concatenate_meshes(parts) -> tuple[np.ndarray, np.ndarray]:
    """One ``(vertices (v, 3), faces (f, 3))`` of the meshes ``parts`` (anything with
    ``vertices`` and ``faces``), each face indexing its own part's vertices; empty for none."""
    parts = list(parts)
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return (np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.faces + off for p, off in zip(parts, offsets)]))
