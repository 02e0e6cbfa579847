"""Virtual depth camera: ray-cast a mesh from one viewpoint and keep only what the camera sees."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sdfnet.sensing.capture import look_at_rotation
from sdfnet.config import SCAN_MAX_GRID, ScanConfig
from sdfnet.errors import SdfnetError
from sdfnet.io import read_json, write_cloud, write_json
from sdfnet.frame import INSIDE_WINDING

EYE_AT_CENTRE = 1e-9
"""An eye closer than this (mesh units) to the bounding-box centre has no look direction (the
centre is the target); it is refused as inside the shape. Not measured."""

FOV_MARGIN = 1.05
"""The half-angle is 5 % wider than the one the bounding sphere subtends, so its silhouette is
not cut at the image edge. Not measured."""

MAX_HALF_ANGLE = np.deg2rad(60)
"""Largest half field of view (radians), also used when the eye is inside the bounding sphere
(no angle contains it). Even the image corners' rays, at arctan(sqrt(2) tan 60) ~ 68 degrees,
then lie well inside the half-space in front of the camera that ``fit.constraints.check_viewpoint``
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
    ``eye (3,)`` at ``target (3,)`` (``capture.look_at_rotation`` with up for down)."""
    rot = look_at_rotation(eye, target)
    return np.stack([rot[0], -rot[1], rot[2]])


def scan_mesh(mesh, viewpoint, cfg: ScanConfig = ScanConfig()) -> np.ndarray:
    """Points of trimesh ``mesh`` seen from ``viewpoint (3,)``: ``(n, 3) float64`` in the mesh's
    frame and units, ``n = min(cfg.points, hits)``.

    The field of view just contains the mesh's bounding sphere (``FOV_MARGIN``, at most
    ``MAX_HALF_ANGLE``); the pixel grid is refined until at least ``cfg.points`` rays hit (or its
    side reaches ``MAX_GRID``), then ``cfg.points`` hits are kept at random.
    """
    eye = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    _check_eye(mesh, eye)
    lo, hi = mesh.bounds
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    dist = np.linalg.norm(eye - centre)
    half_angle = _sphere_half_angle(radius, dist)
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


FLOOR_HALF_SIZE = 3.0
"""With ``ScanConfig.floor`` the floor is a square of this half-size (units) around the mesh's
centre: a room three frame cubes wide, so its far corners stay within a 16-bit PNG's depth range
(65.5 units at scale 1000) from any viewpoint near the object. Not measured."""


def _sphere_half_angle(radius: float, dist: float) -> float:
    """Half field of view (radians) that just contains a bounding sphere of ``radius`` seen from
    ``dist`` away (``FOV_MARGIN``, at most ``MAX_HALF_ANGLE``, which an eye inside it gets)."""
    return min(np.arcsin(radius / dist) * FOV_MARGIN, MAX_HALF_ANGLE) if dist > radius else MAX_HALF_ANGLE


def _auto_fy(mesh, eye: np.ndarray, height: int, fov_deg: float) -> float:
    """Focal length (pixels) of a ``height``-pixel image: ``fov_deg`` vertical, or (0) just
    containing the mesh's bounding sphere as ``scan_mesh`` does."""
    lo, hi = mesh.bounds
    half = np.deg2rad(fov_deg) / 2 if fov_deg > 0 else \
        _sphere_half_angle(np.linalg.norm(hi - lo) / 2, np.linalg.norm(eye - (lo + hi) / 2))
    return (height / 2) / np.tan(half)


def scan_depth(mesh, viewpoint, cfg: ScanConfig = ScanConfig()):
    """A depth capture of trimesh ``mesh`` from ``viewpoint (3,)``: ``(depth (h, w) float64,
    camera)`` with NaN where a pixel's ray meets nothing, ``camera`` a ``capture.Camera`` whose
    extrinsic maps the mesh's frame to the camera's (OpenCV axes), looking at the bounding-box
    centre. Pixel (u, v)'s ray passes through (u, v) itself, so back-projecting its depth gives
    the hit point exactly. ``cfg.floor`` adds the floor the mesh stands on; ``cfg.noise`` is the
    std of Gaussian noise on each pixel's depth."""
    from sdfnet.sensing.capture import look_at

    eye = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    _check_eye(mesh, eye)
    lo, hi = mesh.bounds
    cam = look_at(eye, (lo + hi) / 2, cfg.width, cfg.height, _auto_fy(mesh, eye, cfg.height, cfg.fov))
    rays = cam.pixel_rays().reshape(-1, 3)
    dirs = cam.directions_to_world(rays / np.linalg.norm(rays, axis=1, keepdims=True))
    loc, ray_idx, _ = mesh.ray.intersects_location(np.broadcast_to(eye, dirs.shape), dirs, multiple_hits=False)
    depth = np.full(len(dirs), np.inf)
    depth[ray_idx] = (loc - eye) @ cam.extrinsic[2, :3]  # z-depth: along the camera's forward axis
    if cfg.floor:
        depth = np.minimum(depth, _floor_depth(eye, dirs, rays, lo, hi))
    depth = np.where(np.isfinite(depth), depth, np.nan)
    if np.isnan(depth).all():
        raise SdfnetError(f"camera at {eye.tolist()} sees nothing of the mesh")
    if cfg.noise > 0:
        depth = depth + np.random.default_rng(cfg.seed).normal(scale=cfg.noise, size=depth.shape)
        depth = np.where(depth > 0, depth, np.nan)
    return depth.reshape(cfg.height, cfg.width), cam


def _floor_depth(eye, dirs, rays, lo, hi) -> np.ndarray:
    """z-depth ``(n,)`` at which unit ``dirs (n, 3)`` (camera-frame ``rays (n, 3)``, z = 1) meet
    the floor square under the mesh (y = its lowest y, ``FLOOR_HALF_SIZE``), inf elsewhere."""
    floor_y, centre = lo[1], (lo + hi) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (floor_y - eye[1]) / dirs[:, 1]
    t = np.where(t > 0, t, np.inf)
    p = eye + dirs * np.where(np.isfinite(t), t, 0)[:, None]
    on = np.isfinite(t) & (np.abs(p[:, [0, 2]] - centre[[0, 2]]) <= FLOOR_HALF_SIZE).all(1)
    return np.where(on, t / np.linalg.norm(rays, axis=1), np.inf)  # ray length -> z-depth


def _check_eye(mesh, eye: np.ndarray) -> None:
    import igl

    if not np.isfinite(eye).all():
        raise SdfnetError(f"viewpoint {eye.tolist()} is not finite")
    lo, hi = mesh.bounds
    w = igl.fast_winding_number(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), eye[None])
    if np.linalg.norm(eye - (lo + hi) / 2) < EYE_AT_CENTRE or w[0] > INSIDE_WINDING:
        raise SdfnetError(f"viewpoint {eye.tolist()} is inside the shape; place the camera outside it")


def sidecar_path(cloud_path: str | Path) -> Path:
    """Where a scan's metadata (viewpoint, noise, seed) is kept: ``CLOUD.json`` beside the cloud;
    for a depth capture, its Open3D camera file ``CAP.json``."""
    return Path(cloud_path).with_suffix(".json")


def sidecar_owner(side: str | Path) -> str | None:
    """The file name whose side-car ``side`` is, as sdfnet recorded it (``sidecar_of``), or None:
    not a side-car sdfnet wrote (a scene's truth, a user's JSON, another program's camera file).
    Side-cars written before ``sidecar_of`` existed count as their sibling output's."""
    from sdfnet.io import WRITE_CLOUD_SUFFIXES

    side = Path(side)
    try:
        doc = read_json(side)
    except SdfnetError:
        return None
    if not isinstance(doc, dict):
        return None
    ours = doc.get("sdfnet") if isinstance(doc.get("sdfnet"), dict) else doc  # captures keep it under "sdfnet"
    if isinstance(ours.get("sidecar_of"), str):
        return ours["sidecar_of"]
    if ours is doc and {"viewpoint", "mesh", "points"} <= doc.keys():  # an older cloud's
        return next((side.with_suffix(s).name for s in WRITE_CLOUD_SUFFIXES if side.with_suffix(s).is_file()), None)
    if ours is not doc and "pixels_hit" in ours:  # an older capture's
        return side.with_suffix(".png").name
    return None


def check_sidecar(out: str | Path) -> None:
    """Refuse (one line) when ``out``'s side-car (``sidecar_path``) exists and is not the one
    sdfnet wrote for ``out`` itself: a scan never replaces a file it did not write (a scene's
    ``scene.json``, the camera file of a capture with the same stem, a user's JSON)."""
    out = Path(out)
    side = sidecar_path(out)
    if not side.exists():
        return
    owner = sidecar_owner(side) if side.is_file() else None
    if owner != out.name:
        what = f"the side-car of {owner}" if owner else "not a side-car sdfnet wrote"
        raise SdfnetError(f"{side}: exists and is {what}; {out.name}'s side-car would replace it: "
                          f"choose another --out name")


def scan_file(mesh_path: str | Path, viewpoint, out: str | Path, cfg: ScanConfig = ScanConfig()) -> np.ndarray:
    """Scan a mesh file into a point cloud file (``.ply``, ``.xyz``, ``.txt`` or ``.npy``), writing
    the viewpoint, mesh path, config and point count beside it (``sidecar_path``), or, for a
    ``.png`` output, into a 16-bit depth capture and its Open3D camera file ``CAP.json`` (world =
    the mesh's frame; the scan's provenance under the key ``"sdfnet"``). Returns the points seen
    ``(n, 3) float64``."""
    from sdfnet.io import WRITE_CLOUD_SUFFIXES, check_outputs, check_suffix, load_mesh, versions

    check_outputs([out, sidecar_path(out)], [mesh_path])
    check_suffix(out, WRITE_CLOUD_SUFFIXES + (".png",), "point-cloud or depth-image")
    check_sidecar(out)
    mesh = load_mesh(mesh_path)
    meta = {"viewpoint": [float(x) for x in np.asarray(viewpoint, dtype=np.float64).ravel()],
            "mesh": str(mesh_path), "config": dataclasses.asdict(cfg), "versions": versions(),
            "sidecar_of": Path(out).name}
    # The side-car is part of the output and written last: a refusal while writing the scan
    # (a depth past 16 bits) leaves an old side-car as it was, never beside another image.
    if Path(out).suffix.lower() != ".png":
        pts = scan_mesh(mesh, viewpoint, cfg)
        write_cloud(out, pts)
        write_json(sidecar_path(out), {**meta, "points": len(pts)})
        return pts
    from sdfnet.sensing.capture import camera_json, write_depth

    depth, cam = scan_depth(mesh, viewpoint, cfg)
    hit = np.isfinite(depth)
    pts = cam.back_project(depth, hit)
    write_depth(out, depth, cfg.depth_scale)
    write_json(sidecar_path(out), {**camera_json(cam), "sdfnet": {**meta, "depth_scale": cfg.depth_scale,
                                                                  "pixels_hit": int(hit.sum())}})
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
