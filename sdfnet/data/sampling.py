"""Sampling: DeepSDF-style point/SDF samples concentrated near the surface, drawn from a mesh
cleaned by ``meshes`` with the exact signed distance of ``distance``.

Sign convention everywhere: **negative inside**, distances in the mesh's own units.

End to end (``sample_mesh``, ``tools/bench/sampling.py --end-to-end``), everything around the
distance queries runs on the arrays once: a clean mesh is checked with numpy (directed-edge
twins give watertightness, winding and the connected parts at once) and surface points are drawn
with trimesh's own arithmetic on the picked faces only, so samples are bit-identical to trimesh's
path and trimesh is imported only to repair a defective mesh.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sdfnet.config import SampleConfig
from sdfnet.geometry.distance import inspected_field
from sdfnet.errors import SdfnetError
from sdfnet.io import atomic_path, load_mesh
from sdfnet.geometry.meshes import clean_arrays, face_areas, face_normals, InspectedMesh


def _cube(lo: np.ndarray, hi: np.ndarray, padding: float) -> np.ndarray:
    c, half = (lo + hi) / 2, (hi - lo).max() / 2 * (1 + padding)
    return np.stack([c - half, c + half])


def cube_bounds(mesh, padding: float) -> np.ndarray:
    """The mesh's bounding cube, grown by ``padding`` of its side: (2, 3) [min, max]."""
    lo, hi = mesh.bounds
    return _cube(lo, hi, padding)


def _surface_samples(m: InspectedMesh, count: int, rng: np.random.Generator):
    """``count`` area-uniform surface points and their faces: ``trimesh.sample.sample_surface``'s
    draws and arithmetic exactly (same points for the same generator state), done on the picked
    faces only instead of all of them (14 ms against 23 ms for 56 k points on the 20.9 k-face
    CSG solid)."""
    weight_cum = np.cumsum(face_areas(m.cross))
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
    m = clean_arrays(mesh.vertices, mesh.faces, name)
    field = inspected_field(m, cfg.sign, workers)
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
        "surface_normals": face_normals(m.cross)[fidx[n_near:]].astype(np.float32),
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
