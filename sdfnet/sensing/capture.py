"""Depth captures: depth images and their pinhole cameras, read and written the way Open3D and
OpenCV users already hold them, and what their pixels say about a scene.

Conventions (Open3D 0.20's ``open3d.io.write_pinhole_camera_parameters`` JSON, OpenCV's pinhole model):

- depth image ``(h, w)``: z-depth in the camera frame (not the ray length); a 16-bit PNG holds
  ``round(z * depth_scale)`` (Open3D's default scale 1000), a ``.npy`` holds z in units; 0 (and
  NaN in a ``.npy``) means no return;
- camera axes x right, y down, z forward; pixel ``(u, v)`` (column, row) at depth z is the point
  ``((u - cx) z / fx, (v - cy) z / fy, z)``, as ``open3d.geometry.PointCloud.create_from_depth_image``
  computes it, then mapped to the world by the inverse of the 4x4 world->camera extrinsic;
- camera file: Open3D's ``PinholeCameraParameters`` JSON (intrinsic + extrinsic, both matrices
  stored column-major) or the bare ``PinholeCameraIntrinsic`` object (no extrinsic: the pose of
  the world is unknown).

Arrays are float64; lengths are in the capture's units.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sdfnet.config import check_memory
from sdfnet.errors import SdfnetError
from sdfnet.io import atomic_path, read_json

DEPTH_SUFFIXES = (".png", ".npy")
"""Depth images sdfnet reads and writes: 16-bit PNG (Open3D, OpenCV, ROS) and float ``.npy``."""

MAX_IMAGE_SIDE = 16384
"""Largest image side accepted in a camera file (a 268-megapixel image); real depth sensors
stop near 1 k, renderers near 8 k: anything larger is a malformed file."""

BYTES_PER_CAPTURE_PIXEL = 300
"""Peak memory of a reconstruction per pixel of its depth capture: a 2560 x 1920 capture peaked
at 1.3 GB (about 270 bytes a pixel: float64 depth, back-projected points, rays and masks)."""

RIGID_TOLERANCE = 1e-4
"""An extrinsic's rotation block counts as a rotation when ``|R^T R - I|`` and ``|det R - 1|``
stay below this: float32 round-trips (Open3D keeps float64) leave ~1e-7; a scaled or sheared
matrix is off by far more. Not measured."""

PNG_MAX = 65535
"""The largest value a 16-bit PNG can hold."""


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera: image size in pixels, focal lengths and principal point in pixels, and
    the ``(4, 4)`` world->camera ``extrinsic`` (rigid), or None when the world pose is unknown."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    extrinsic: np.ndarray | None = None

    @property
    def intrinsic(self) -> np.ndarray:
        """The ``(3, 3)`` intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def centre(self) -> np.ndarray:
        """The camera's position ``(3,)`` in the world (needs the extrinsic)."""
        R, t = self.extrinsic[:3, :3], self.extrinsic[:3, 3]
        return -R.T @ t

    def pixel_rays(self) -> np.ndarray:
        """``(h, w, 3)`` camera-frame rays ``((u - cx) / fx, (v - cy) / fy, 1)`` through every
        pixel centre ``(u, v)``: times a depth z, the back-projected point."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)

    def back_project(self, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """World points ``(m, 3)`` of the pixels ``mask (h, w)`` of ``depth (h, w)`` (units)."""
        return self.to_world(self.pixel_rays()[mask] * depth[mask][:, None])

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame ``points (n, 3)`` in the world frame ``(n, 3)``."""
        R, t = self.extrinsic[:3, :3], self.extrinsic[:3, 3]
        return (points - t) @ R

    def directions_to_world(self, directions: np.ndarray) -> np.ndarray:
        """Camera-frame ``directions (n, 3)`` rotated into the world ``(n, 3)``."""
        return directions @ self.extrinsic[:3, :3]


UP_SWITCH_COS = 0.99
"""A camera's image up is world +y unless the view direction is within arccos(0.99) ~ 8.1
degrees of +-y, where its cross product with +y would be short and ill-conditioned; then it is
+z. Not measured."""


def look_at_rotation(eye, target) -> np.ndarray:
    """Rows of the ``(3, 3)`` world->camera rotation of a camera at ``eye (3,)`` looking at
    ``target (3,)``, OpenCV axes: right, down, forward (unit vectors), world +y up in the image."""
    fwd = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 1.0, 0.0]) if abs(fwd[1]) < UP_SWITCH_COS else np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(fwd, right), fwd])


def look_at(eye, target, width: int, height: int, fy: float) -> Camera:
    """A camera at ``eye (3,)`` looking at ``target (3,)`` (``look_at_rotation``), square pixels
    of focal length ``fy`` and the principal point at the image centre."""
    E = np.eye(4)
    E[:3, :3] = look_at_rotation(eye, target)
    E[:3, 3] = -E[:3, :3] @ np.asarray(eye, np.float64)
    return Camera(width, height, fy, fy, (width - 1) / 2, (height - 1) / 2, E)


def up_rotation(up: np.ndarray) -> np.ndarray:
    """``(3, 3)`` proper rotation taking the direction ``up (3,)`` to +y (the shortest turn;
    a half turn about x when ``up`` points down). One-line error for a zero or non-finite vector."""
    u = np.asarray(up, dtype=np.float64).reshape(3)
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n == 0:
        raise SdfnetError(f"up direction must be a finite non-zero vector, got {u.tolist()}")
    u = u / n
    y = np.array([0.0, 1.0, 0.0])
    v, c = np.cross(u, y), float(u @ y)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


# ---------------------------------------------------------------------------- camera files

def _numbers(value, count: int, what: str, where: Path) -> np.ndarray:
    ok = isinstance(value, list) and len(value) == count and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    arr = np.asarray(value, dtype=np.float64) if ok else None
    if arr is None or not np.isfinite(arr).all():
        raise SdfnetError(f"{where}: '{what}' must be a list of {count} finite numbers")
    return arr


def _intrinsic(obj, where: Path) -> tuple[int, int, np.ndarray]:
    if not isinstance(obj, dict) or not {"width", "height", "intrinsic_matrix"} <= obj.keys():
        raise SdfnetError(f"{where}: not an Open3D camera file (expected 'width', 'height' and "
                          f"'intrinsic_matrix', or a PinholeCameraParameters object holding them)")
    w, h = obj["width"], obj["height"]
    for name, v in (("width", w), ("height", h)):
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= MAX_IMAGE_SIDE:
            raise SdfnetError(f"{where}: '{name}' must be an integer in [1, {MAX_IMAGE_SIDE}], got {v!r}")
    K = _numbers(obj["intrinsic_matrix"], 9, "intrinsic_matrix", where).reshape(3, 3).T  # column-major
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise SdfnetError(f"{where}: intrinsic_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with "
                          f"fx, fy > 0 (stored column-major), got {K.tolist()}")
    return w, h, K


def check_rigid(E: np.ndarray, where: str) -> np.ndarray:
    """``E (4, 4)`` if it is a rigid transform (rotation + translation, last row 0 0 0 1), else a
    one-line error: a scaled or sheared extrinsic would distort every point."""
    R = E[:3, :3]
    if not np.allclose(E[3], [0, 0, 0, 1], atol=RIGID_TOLERANCE) \
            or np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOLERANCE or abs(np.linalg.det(R) - 1) > RIGID_TOLERANCE:
        raise SdfnetError(f"{where}: the extrinsic is not a rigid transform (its 3x3 block is not a rotation "
                          f"or its last row is not 0 0 0 1): {np.round(E, 6).tolist()}")
    return E


def read_camera(path: str | Path) -> Camera:
    """A camera from an Open3D JSON file: ``PinholeCameraParameters`` (intrinsic + world->camera
    extrinsic) or a bare ``PinholeCameraIntrinsic`` (extrinsic None). One-line errors for a
    missing or malformed file."""
    return camera_from_json(read_json(path), path)


def camera_from_json(data, path: str | Path) -> Camera:
    """``read_camera`` of the camera file ``path`` already read into ``data``."""
    extrinsic = None
    if isinstance(data, dict) and "intrinsic" in data:
        if "extrinsic" in data:
            extrinsic = check_rigid(_numbers(data["extrinsic"], 16, "extrinsic", path).reshape(4, 4).T, str(path))
        data = data["intrinsic"]
    w, h, K = _intrinsic(data, path)
    return Camera(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), extrinsic)


DEFAULT_DEPTH_SCALE = 1000.0
"""PNG depth values per unit when neither the flag nor the camera file says: Open3D's default."""


def recorded_depth_scale(data) -> float | None:
    """The depth scale a camera file written by ``sdfnet scan`` records (its ``"sdfnet"`` key),
    from the file's JSON ``data``, or None: another program's file, or none recorded."""
    ours = data.get("sdfnet") if isinstance(data, dict) else None
    rec = ours.get("depth_scale") if isinstance(ours, dict) else None
    ok = isinstance(rec, (int, float)) and not isinstance(rec, bool) and np.isfinite(rec) and 0 < rec <= 1e6
    return float(rec) if ok else None


def camera_json(cam: Camera) -> dict:
    """The camera as Open3D writes it: ``PinholeCameraParameters`` when it has an extrinsic, the
    bare intrinsic object otherwise (matrices column-major)."""
    intrinsic = {"width": cam.width, "height": cam.height,
                 "intrinsic_matrix": cam.intrinsic.T.ravel().tolist()}
    if cam.extrinsic is None:
        return intrinsic
    return {"class_name": "PinholeCameraParameters", "extrinsic": cam.extrinsic.T.ravel().tolist(),
            "intrinsic": intrinsic, "version_major": 1, "version_minor": 0}


# ---------------------------------------------------------------------------- depth images

def read_depth(path: str | Path, depth_scale: float = 1000.0) -> np.ndarray:
    """Depth ``(h, w) float64`` in units, NaN where there is no return, from a 16-bit PNG
    (value / ``depth_scale``; 0 = no return) or a ``.npy`` (units; 0 or NaN = no return).
    One-line errors for 8-bit or colour PNGs, non-2-D arrays, Inf or negative depths, and images
    without a single return."""
    path = Path(path)
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file")
    if path.suffix.lower() == ".png":
        raw = _read_png16(path)
        depth = raw / depth_scale
    elif path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, mmap_mode="r", allow_pickle=False)  # the header now, the pixels once checked
        except (ValueError, OSError) as e:
            raise SdfnetError(f"{path}: not a readable .npy array ({e})") from None
        if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number) or np.iscomplexobj(raw):
            raise SdfnetError(f"{path}: a depth .npy must be a 2-D real array, got {raw.dtype} {raw.shape}")
        check_capture_size(path, raw.shape[1], raw.shape[0])
        depth = np.array(raw, dtype=np.float64)
        bad = np.isinf(depth) | (depth < 0)
        if bad.any():
            raise SdfnetError(f"{path}: {int(bad.sum())} pixels hold Inf or a negative depth (use 0 or NaN "
                              f"for no return)")
    else:
        raise SdfnetError(f"{path}: a depth image must be {' or '.join(DEPTH_SUFFIXES)}")
    depth = np.where(depth > 0, depth, np.nan)
    if np.isnan(depth).all():
        raise SdfnetError(f"{path}: no pixel has a depth reading (the image is all zero): nothing was seen")
    return depth


def check_capture_size(path: Path, width: int, height: int) -> None:
    """Refuse (one line) a depth image larger than any sensor's, or one whose reconstruction
    would not fit in memory, before a pixel of it is read."""
    if max(width, height) > MAX_IMAGE_SIDE:
        raise SdfnetError(f"{path}: a {width} x {height} image; a depth image's sides are at most {MAX_IMAGE_SIDE}")
    check_memory(f"{path}: reconstructing a {width} x {height} depth capture", width * height * BYTES_PER_CAPTURE_PIXEL)


def _read_png16(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:  # reads the header only: sizes are checked before any pixel
            if im.format != "PNG":
                raise SdfnetError(f"{path}: a {im.format or 'non-PNG'} image named .png; a depth image is a "
                                  f"single-channel 16-bit PNG")
            check_capture_size(path, *im.size)
            mode = im.mode
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                kind = {"L": "an 8-bit grayscale", "P": "a palette", "1": "a 1-bit"}.get(mode, f"a colour ({mode})")
                raise SdfnetError(f"{path}: {kind} PNG; a depth image is a single-channel 16-bit PNG")
            raw = np.asarray(im).astype(np.float64)
    except (UnidentifiedImageError, OSError) as e:
        raise SdfnetError(f"{path}: not a readable PNG ({e})") from None
    except Image.DecompressionBombError as e:  # a header claiming more pixels than PIL will decode
        raise SdfnetError(f"{path}: more pixels than any depth sensor's ({e})") from None
    if raw.ndim != 2 or raw.min() < 0 or raw.max() > PNG_MAX:
        raise SdfnetError(f"{path}: a depth PNG holds 16-bit values in one channel")
    return raw


def write_depth(path: str | Path, depth: np.ndarray, depth_scale: float = 1000.0) -> None:
    """Write ``depth (h, w)`` (units, NaN = no return) as a 16-bit PNG (``round(z * depth_scale)``,
    0 = no return) or a float32 ``.npy`` (units, 0 = no return), atomically."""
    path = Path(path)
    depth = np.asarray(depth, dtype=np.float64)
    hit = np.isfinite(depth) & (depth > 0)
    if path.suffix.lower() == ".png":
        from PIL import Image

        raw = np.where(hit, np.round(np.where(hit, depth, 0) * depth_scale), 0)
        if raw.max() > PNG_MAX:
            raise SdfnetError(f"{path}: depth {depth[hit].max():g} x depth scale {depth_scale:g} does not fit "
                              f"a 16-bit PNG (max {PNG_MAX}); lower --depth-scale")
        raw = np.where(hit, np.maximum(raw, 1), 0)  # a return never becomes "no return"
        with atomic_path(path) as tmp:
            Image.fromarray(raw.astype(np.uint16)).save(tmp, format="PNG")
    elif path.suffix.lower() == ".npy":
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.save(f, np.where(hit, depth, 0).astype(np.float32))
    else:
        raise SdfnetError(f"{path}: a depth image must be {' or '.join(DEPTH_SUFFIXES)}")
