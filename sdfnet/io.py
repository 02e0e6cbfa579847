"""File helpers shared by all stages: atomic writes, provenance, checked mesh and cloud loading."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from sdfnet.errors import SdfnetError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb")
CLOUD_SUFFIXES = (".ply", ".xyz", ".npy", ".npz", ".txt")
WRITE_CLOUD_SUFFIXES = (".ply", ".xyz", ".txt", ".npy")


def check_suffix(path: str | os.PathLike, suffixes: tuple[str, ...], kind: str) -> None:
    """Refuse (one line) a file name whose extension is none of ``suffixes``."""
    suffix = Path(path).suffix
    if suffix.lower() not in suffixes:
        raise SdfnetError(f"{path}: unsupported {kind} format '{suffix}' (use one of {', '.join(suffixes)})")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    Readers never see a half-written file and a failed write leaves nothing behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes 0600 files; give the result the mode any other tool's file would get
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def current_umask() -> int:
    """The process umask (reading it means setting it; it is put straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def resolved(path: str | os.PathLike) -> Path:
    """``path`` made absolute through links and ``..`` (existing or not); a one-line error for a
    loop of symbolic links, which ``Path.resolve`` reports as a ``RuntimeError``."""
    try:
        return Path(path).resolve()
    except (RuntimeError, OSError):
        raise SdfnetError(f"{path}: a loop of symbolic links; give a path that leads to a file or folder") from None


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file (through links and ``..``), existing or not."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return resolved(a) == resolved(b)


def check_outputs(outputs, inputs) -> None:
    """Refuse (one line) when any output path would overwrite an input (``None`` entries are
    skipped): writing a result over the file it was computed from destroys the input; or when
    an output could not be written at all (``check_writable``)."""
    for out in filter(None, outputs):
        for inp in filter(None, inputs):
            if same_file(out, inp):
                raise SdfnetError(f"{out}: output would overwrite the input {inp}; choose another output path")
    for out in filter(None, outputs):
        check_writable(out)


def check_writable(path: str | os.PathLike) -> None:
    """Refuse (one line) before any work when ``path`` could not be written: its folder is a
    file, or cannot be created, or is read-only. Probes with a real temporary file, since a
    read-only mount still passes ``os.access`` for root. Creates no folder that was not there."""
    path = Path(path)
    parent = path.parent
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise SdfnetError(f"{path}: cannot write here: {parent} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".sdfnet-probe-", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise SdfnetError(f"{path}: cannot write here: {parent}: {e.strerror or e}") from None


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=json_default) + "\n")


def json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file, with a one-line error if it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SdfnetError(f"{path}: not valid JSON ({e})") from None


def versions() -> dict[str, str]:
    """Versions of Python, sdfnet and the field's libraries that are importable (for provenance)."""
    from importlib import metadata

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("sdfnet", "numpy", "torch", "trimesh", "libigl", "scikit-image", "manifold3d",
                 "pymeshlab", "pyvista"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def load_mesh(path: str | os.PathLike):
    """Load a triangle mesh file (PLY/OBJ/STL/OFF) as a ``trimesh.Trimesh``.

    Raises SdfnetError (one line naming the file) if it is missing, unreadable, not a mesh,
    has no faces, or holds non-finite vertices.
    """
    import trimesh

    path = Path(path)
    if path.is_dir():
        raise SdfnetError(f"{path}: a folder, not a mesh file")
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file")
    check_suffix(path, MESH_SUFFIXES, "mesh")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise SdfnetError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SdfnetError(f"{path}: no triangles in file")
    if not np.isfinite(mesh.vertices).all():
        raise SdfnetError(f"{path}: mesh has NaN or Inf vertex coordinates")
    return mesh


def load_cloud(path: str | os.PathLike, column_normals: bool = False,
               notes: list[str] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Load a point cloud: ``points : (n, 3) float64`` and optional ``normals : (n, 3)``.

    Accepts PLY (vertices; faces ignored; normals from ``nx ny nz`` properties), XYZ/TXT
    (whitespace columns x y z ...), NPY ((n, k >= 3)) and NPZ (``points`` [+ ``normals``]).
    Normals are read only from files that say they are normals: PLY properties, the NPZ key,
    or, with ``column_normals``, columns 4-6 of a text or NPY file (otherwise extra columns,
    often RGB colours, are ignored and a note says so in ``notes``). Empty or non-finite clouds
    are user errors.
    """
    path = Path(path)
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file")
    suffix = path.suffix.lower()
    normals = None
    try:
        if suffix == ".ply":
            import trimesh

            geom = trimesh.load(path, process=False)
            pts = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))), dtype=np.float64)
            vn = getattr(geom, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
            if vn is not None and vn.dtype.names and {"nx", "ny", "nz"} <= set(vn.dtype.names):
                normals = np.stack([vn["nx"], vn["ny"], vn["nz"]], axis=1).astype(np.float64)
        elif suffix in (".xyz", ".txt"):
            arr = np.loadtxt(path, ndmin=2) if path.stat().st_size else np.zeros((0, 3))
            pts, normals = _columns(path, arr, column_normals, notes)
        elif suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
            arr = arr.reshape(-1, arr.shape[-1]) if arr.ndim >= 1 and arr.size else np.zeros((0, 3))
            pts, normals = _columns(path, arr, column_normals, notes)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                pts = z["points"]
                normals = z["normals"] if "normals" in z else None
        else:
            raise SdfnetError(f"{path}: unsupported point-cloud format '{path.suffix}' "
                              f"(use one of {', '.join(CLOUD_SUFFIXES)})")
    except SdfnetError:
        raise
    except Exception as e:
        raise SdfnetError(f"{path}: cannot read point cloud ({type(e).__name__}: {e})") from None
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise SdfnetError(f"{path}: expected points of shape (n, 3), got {pts.shape}")
    if len(pts) == 0:
        raise SdfnetError(f"{path}: point cloud is empty")
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts).all(axis=1)).sum())
        raise SdfnetError(f"{path}: point cloud has {bad} point(s) with NaN or Inf coordinates")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape or not np.isfinite(normals).all():
            raise SdfnetError(f"{path}: normals must be finite and one per point, got shape {normals.shape}")
        length = np.linalg.norm(normals, axis=1)
        if (length < 1e-6).any():
            raise SdfnetError(f"{path}: {(length < 1e-6).sum()} normal(s) have zero length")
        normals = normals / length[:, None]
    return pts, normals


def _columns(path: Path, arr: np.ndarray, column_normals: bool, notes: list[str] | None):
    """Points and (if asked for) normals from the columns of a text/NPY cloud."""
    if arr.shape[1] < 3:
        raise SdfnetError(f"{path}: expected at least 3 columns (x y z), got {arr.shape[1]}")
    if column_normals:
        if arr.shape[1] < 6:
            raise SdfnetError(f"{path}: normals asked for in columns 4-6, but the file has {arr.shape[1]} columns")
        return arr[:, :3], arr[:, 3:6]
    if arr.shape[1] > 3 and notes is not None:
        notes.append(f"{path}: ignored columns 4-{arr.shape[1]} (colours?); if columns 4-6 are "
                     f"normals, pass --column-normals")
    return arr[:, :3], None


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh atomically; the format follows the extension."""
    import trimesh

    path = Path(path)
    check_suffix(path, MESH_SUFFIXES, "mesh")
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type=path.suffix.lower().lstrip("."))


def write_cloud(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Write a point cloud (PLY, XYZ or NPY by extension) atomically."""
    path = Path(path)
    check_suffix(path, WRITE_CLOUD_SUFFIXES, "point-cloud")
    suffix = path.suffix.lower()
    data = points if normals is None else np.hstack([points, normals])
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            import trimesh

            if normals is None:
                ply = trimesh.exchange.ply.export_ply(trimesh.PointCloud(points), encoding="binary")
            else:  # a face-less Trimesh: export_ply writes nx ny nz only for a Trimesh's normals
                pc = trimesh.Trimesh(points, np.zeros((0, 3), np.int64), vertex_normals=normals, process=False)
                ply = trimesh.exchange.ply.export_ply(pc, encoding="binary", vertex_normal=True)
            tmp.write_bytes(ply)
        elif suffix in (".xyz", ".txt"):
            np.savetxt(tmp, data, fmt="%.7g")
        else:  # .npy
            with open(tmp, "wb") as f:
                np.save(f, data.astype(np.float32))


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB chunks (never the whole file at once)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
