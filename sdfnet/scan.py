"""Virtual depth camera: ray-cast a mesh from one viewpoint and keep only what the camera sees."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sdfnet.config import ScanConfig
from sdfnet.errors import SdfnetError
from sdfnet.files import read_json, write_cloud, write_json




def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rows: camera right, up, forward (unit vectors)."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 1.0, 0.0]) if abs(fwd[1]) < 0.99 else np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(right, fwd), fwd])


def scan_mesh(mesh, viewpoint, cfg: ScanConfig = ScanConfig()) -> np.ndarray:
    """Points of ``mesh`` seen from ``viewpoint``: ``(n, 3) float64`` in the mesh's frame.

    The field of view just contains the mesh's bounding sphere; the pixel grid is refined until
    at least ``cfg.points`` rays hit, then ``cfg.points`` hits are kept at random.
    """
    import igl

    eye = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if not np.isfinite(eye).all():
        raise SdfnetError(f"viewpoint {viewpoint} is not finite")
    lo, hi = mesh.bounds
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    dist = np.linalg.norm(eye - centre)
    w = igl.fast_winding_number(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                                eye[None])
    if dist < 1e-9 or w[0] > 0.5:
        raise SdfnetError(f"viewpoint {eye.tolist()} is inside the shape; place the camera outside it")
    half_angle = np.arcsin(min(radius / dist, 0.99)) * 1.05 if dist > radius else np.deg2rad(60)
    half_angle = min(half_angle, np.deg2rad(60))
    rot = _look_at(eye, centre)
    rng = np.random.default_rng(cfg.seed)
    res = max(32, int(np.ceil(np.sqrt(cfg.points * 3))))
    while True:
        u = np.tan(half_angle) * np.linspace(-1, 1, res)
        uu, vv = np.meshgrid(u, u)
        dirs = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], 1) @ rot
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(eye, dirs.shape)
        loc, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
        if len(loc) >= cfg.points or res >= 2048:
            break
        res *= 2
    if len(loc) == 0:
        raise SdfnetError(f"camera at {eye.tolist()} sees nothing of the mesh")
    keep = rng.choice(len(loc), size=min(cfg.points, len(loc)), replace=False)
    pts, d = loc[keep], dirs[ray_idx[keep]]
    if cfg.noise > 0:
        pts = pts + d * rng.normal(scale=cfg.noise, size=(len(pts), 1))
    return pts


def sidecar_path(cloud_path: str | Path) -> Path:
    """Where a scan's metadata (viewpoint, noise, seed) is kept: ``CLOUD.json`` beside the cloud."""
    return Path(cloud_path).with_suffix(".json")


def scan_file(mesh_path: str | Path, viewpoint, out: str | Path, cfg: ScanConfig = ScanConfig()) -> np.ndarray:
    """Scan a mesh file into a point cloud file, writing the viewpoint beside it."""
    from sdfnet.files import check_outputs, load_mesh

    check_outputs([out, sidecar_path(out)], [mesh_path])
    if Path(out).suffix.lower() not in (".ply", ".xyz", ".txt", ".npy"):
        raise SdfnetError(f"{out}: unsupported point-cloud format '{Path(out).suffix}' (use .ply, .xyz, .txt or .npy)")
    mesh = load_mesh(mesh_path)
    pts = scan_mesh(mesh, viewpoint, cfg)
    write_cloud(out, pts)
    write_json(sidecar_path(out), {"viewpoint": [float(x) for x in np.asarray(viewpoint).ravel()],
                                   "mesh": str(mesh_path), "config": dataclasses.asdict(cfg),
                                   "points": len(pts)})
    return pts


def read_viewpoint(cloud_path: str | Path) -> np.ndarray | None:
    """The viewpoint recorded beside a cloud by ``scan_file``, or None if there is none."""
    side = sidecar_path(cloud_path)
    if not side.is_file():
        return None
    meta = read_json(side)
    vp = meta.get("viewpoint") if isinstance(meta, dict) else None
    if vp is None:
        return None
    ok = isinstance(vp, list) and len(vp) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in vp)
    if not ok or not np.isfinite(np.asarray(vp, dtype=np.float64)).all():
        raise SdfnetError(f"{side}: 'viewpoint' must be a list of 3 finite numbers, got {vp!r}")
    return np.asarray(vp, dtype=np.float64)
