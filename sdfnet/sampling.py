"""Sampling: mesh checks and cleaning, exact ground-truth signed distance (libigl), and
DeepSDF-style point/SDF samples concentrated near the surface.

Sign convention everywhere: **negative inside**, distances in the mesh's own units.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sdfnet.config import SampleConfig
from sdfnet.errors import SdfnetError
from sdfnet.files import atomic_path, load_mesh

SIGN_MODES = ("auto", "pseudonormal", "winding")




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

    @property
    def clean(self) -> bool:
        return (self.watertight and self.winding_consistent and not self.degenerate_faces
                and not self.duplicate_faces and not self.unreferenced_vertices)


def check_and_clean(mesh, name: str = "mesh"):
    """Report defects of a ``trimesh.Trimesh`` and return ``(cleaned_mesh, report)``.

    Cleaning merges duplicate vertices, drops degenerate and duplicate faces and unreferenced
    vertices, and makes orientation consistent where the mesh is watertight. A mesh with no
    non-degenerate face has no inside: that is a user error.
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
    if report.clean:
        return raw, report
    m = trimesh.Trimesh(v, f, process=True)  # merges duplicate vertices
    keep = m.nondegenerate_faces(height=1e-12 * scale)
    m.update_faces(keep)
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if m.is_watertight and not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
    if m.is_watertight and m.volume < 0:
        m.invert()
    report.removed_faces = len(f) - len(m.faces)
    report.removed_vertices = len(v) - len(m.vertices)
    return m, report


class MeshSDF:
    """A field: exact signed distance to a triangle mesh via libigl, negative inside.

    ``sign='pseudonormal'`` uses the angle-weighted pseudonormal (exact on clean watertight
    meshes); ``'winding'`` takes the magnitude from an AABB tree and the sign from the fast
    generalized winding number (w > 0.5 inside), which is robust on open meshes and soups.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, sign: str = "pseudonormal",
                 batch: int = 1 << 17):
        import igl

        if sign not in ("pseudonormal", "winding"):
            raise SdfnetError(f"unknown sign mode '{sign}' (use pseudonormal or winding)")
        self.v = np.ascontiguousarray(vertices, dtype=np.float64)
        self.f = np.ascontiguousarray(faces, dtype=np.int64)
        self.sign = sign
        self.batch = batch
        if sign == "winding":
            self._tree = igl.AABB()
            self._tree.init(self.v, self.f)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        import igl

        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(p))
        for s in range(0, len(p), self.batch):
            q = p[s:s + self.batch]
            if self.sign == "pseudonormal":
                out[s:s + len(q)] = igl.signed_distance(
                    q, self.v, self.f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
            else:
                d2 = self._tree.squared_distance(self.v, self.f, q)[0]
                w = igl.fast_winding_number(self.v, self.f, q)
                out[s:s + len(q)] = np.where(w > 0.5, -1.0, 1.0) * np.sqrt(np.maximum(d2, 0.0))
        if not np.isfinite(out).all():
            raise FloatingPointError("libigl returned non-finite signed distances")
        return out


def mesh_field(mesh, sign: str = "auto", report: MeshReport | None = None) -> MeshSDF:
    """The SDF field of a (cleaned) trimesh, choosing the sign mode for ``sign='auto'``."""
    if sign not in SIGN_MODES:
        raise SdfnetError(f"unknown sign mode '{sign}' (use one of {', '.join(SIGN_MODES)})")
    if sign == "auto":
        sign = "pseudonormal" if mesh.is_watertight and mesh.is_winding_consistent else "winding"
    return MeshSDF(mesh.vertices, mesh.faces, sign)


def cube_bounds(mesh, padding: float) -> np.ndarray:
    """The mesh's bounding cube, grown by ``padding`` of its side: (2, 3) [min, max]."""
    lo, hi = mesh.bounds
    c, half = (lo + hi) / 2, (hi - lo).max() / 2 * (1 + padding)
    return np.stack([c - half, c + half])


def sample_mesh(mesh, cfg: SampleConfig = SampleConfig(), seed: int = 0,
                bounds: np.ndarray | None = None, name: str = "mesh") -> dict[str, np.ndarray]:
    """Draw DeepSDF-style samples from a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, in its own frame and units.
    bounds : (2, 3) float, the sampling box; default: the mesh's bounding cube grown by
        ``cfg.padding``. Gaussian scales are in units of half the box side, so a dataset that
        passes its frame box gets the same absolute scales for every shape.

    Returns
    -------
    dict with ``points (n, 3) float32``, ``sdf (n,) float32`` (negative inside),
    ``surface_points (m, 3) float32`` and ``surface_normals (m, 3) float32``.
    """
    import trimesh

    mesh, report = check_and_clean(mesh, name)
    field = mesh_field(mesh, cfg.sign)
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
    pts = np.concatenate([near, uniform])
    sdf = field(pts)
    return {
        "points": pts.astype(np.float32),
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
