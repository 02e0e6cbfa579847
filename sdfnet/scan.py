"""Virtual depth camera: ray-cast a mesh from one viewpoint and keep only what the camera sees."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sdfnet.config import SCAN_MAX_GRID, ScanConfig
from sdfnet.errors import SdfnetError
from sdfnet.files import read_json, write_cloud, write_json
from sdfnet.shapes import INSIDE_WINDING

UP_SWITCH_COS = 0.99
"""The camera's up is world +y unless the view direction is within arccos(0.99) ~ 8.1 degrees of
+-y, where its cross product with +y would be short and ill-conditioned; then it is +z. Not
measured."""

EYE_AT_CENTRE = 1e-9
"""An eye closer than this (mesh units) to the bounding-box centre has no look direction (the
centre is the target); it is refused as inside the shape. Not measured."""

FOV_MARGIN = 1.05
"""The half-angle is 5 % wider than the one the bounding sphere subtends, so its silhouette is
not cut at the image edge. Not measured."""

MAX_HALF_ANGLE = np.deg2rad(60)
"""Largest half field of view (radians), also used when the eye is inside the bounding sphere
(no angle contains it). Even the image corners' rays, at arctan(sqrt(2) tan 60) ~ 68 degrees,
then lie well inside the half-space in front of the camera that ``infer.check_viewpoint``
expects of a depth view. Not measured."""

MIN_GRID = 32
"""Smallest pixel grid side (32^2 rays), however few points are asked for. Not measured."""

RAYS_PER_POINT = 3
"""The first pixel grid has at least this many pixels per point asked for, since only some
rays hit: the bounding sphere's disc fills under pi/4 of the image (unless ``MAX_HALF_ANGLE``
clips it), the shape less. Enough pixels at once saves a refinement pass. Not measured."""

MAX_GRID = SCAN_MAX_GRID  # see config.SCAN_MAX_GRID


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rows of a ``(3, 3)`` rotation: camera right, up, forward (unit vectors), looking from
    ``eye (3,)`` at ``target (3,)``."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 1.0, 0.0]) if abs(fwd[1]) < UP_SWITCH_COS else np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(right, fwd), fwd])


def scan_mesh(mesh, viewpoint, cfg: ScanConfig = ScanConfig()) -> np.ndarray:
    """Points of trimesh ``mesh`` seen from ``viewpoint (3,)``: ``(n, 3) float64`` in the mesh's
    frame and units, ``n = min(cfg.points, hits)``.

    The field of view just contains the mesh's bounding sphere (``FOV_MARGIN``, at most
    ``MAX_HALF_ANGLE``); the pixel grid is refined until at least ``cfg.points`` rays hit (or its
    side reaches ``MAX_GRID``), then ``cfg.points`` hits are kept at random.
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
    if dist < EYE_AT_CENTRE or w[0] > INSIDE_WINDING:
        raise SdfnetError(f"viewpoint {eye.tolist()} is inside the shape; place the camera outside it")
    half_angle = min(np.arcsin(radius / dist) * FOV_MARGIN, MAX_HALF_ANGLE) if dist > radius else MAX_HALF_ANGLE
    rot = _look_at(eye, centre)
    rng = np.random.default_rng(cfg.seed)
    res = max(MIN_GRID, int(np.ceil(np.sqrt(cfg.points * RAYS_PER_POINT))))
    while True:
        u = np.tan(half_angle) * np.linspace(-1, 1, res)
        uu, vv = np.meshgrid(u, u)
        dirs = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], 1) @ rot
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(eye, dirs.shape)
        loc, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
        if len(loc) >= cfg.points or res >= MAX_GRID:
            break
        res *= 2  # each refinement doubles the grid side (4x the rays)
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
    """Scan a mesh file into a point cloud file (``.ply``, ``.xyz``, ``.txt`` or ``.npy``), writing
    the viewpoint, mesh path, config and point count beside it (``sidecar_path``). Returns the
    points ``(n, 3) float64``."""
    from sdfnet.files import WRITE_CLOUD_SUFFIXES, check_outputs, check_suffix, load_mesh

    check_outputs([out, sidecar_path(out)], [mesh_path])
    check_suffix(out, WRITE_CLOUD_SUFFIXES, "point-cloud")
    mesh = load_mesh(mesh_path)
    pts = scan_mesh(mesh, viewpoint, cfg)
    write_cloud(out, pts)
    write_json(sidecar_path(out), {"viewpoint": [float(x) for x in np.asarray(viewpoint).ravel()],
                                   "mesh": str(mesh_path), "config": dataclasses.asdict(cfg),
                                   "points": len(pts)})
    return pts


def read_viewpoint(cloud_path: str | Path) -> np.ndarray | None:
    """The viewpoint ``(3,) float64`` recorded beside a cloud by ``scan_file``, or None if there
    is none."""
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
