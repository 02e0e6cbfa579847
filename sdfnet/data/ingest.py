"""Import a folder of meshes (OBJ/PLY/STL/OFF/GLB, recursively) as a dataset like ``generate``'s.

``import_meshes(DIR, D, cfg)`` writes ``D/meshes/<id>.ply`` and ``D/dataset.json`` with every
key ``sample_dataset``, ``load_samples`` and ``train`` read, so ``sdfnet sample D`` and
``sdfnet train D`` work unchanged. Each mesh is

* loaded with trimesh (a GLB scene's meshes concatenated, scene transforms applied), checked and
  cleaned by ``meshes.check_and_clean``, and tested for self-intersections (pymeshlab);
  unusable files are skipped and listed with their reason, never fatal on their own;
* rotated to +y up (``cfg.up``), scaled (``cfg.scale``: per shape or one scale for the set) and
  placed in the dataset frame: floor (min y) at ``FLOOR_Y`` = -0.75, centred in x and z, inside
  ``[-FIT, FIT]^3`` = [-0.92, 0.92]^3, the generated families' box. The entry records the scale
  and the 4x4 row-major transform (source -> dataset frame) so predictions can be mapped back
  (``to_source``);
* marked ``sign_mode = "winding"`` when open or self-intersecting: ``sample_dataset`` then takes
  its sign from the generalized winding number (pseudonormal signs are wrong there).

Lengths in the manifest are in dataset-frame units unless named ``source``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import zlib
from pathlib import Path, PurePosixPath
from typing import Callable

import numpy as np

from sdfnet.config import BYTES_PER_MESH_FILE_BYTE, ImportConfig, check_memory
from sdfnet.data.dataset import (FORMAT, MANIFEST, MESH_HASH, SAMPLED_FIELDS, SIGN_MODE, SIZE, check_replace,
                                 disown_samples, frame_record, remove_orphans, sha256_hex, split_names)
from sdfnet.errors import SdfnetError
from sdfnet.io import MESH_SUFFIXES, check_outputs, file_sha256, resolved, versions, write_json, write_mesh
from sdfnet.geometry.meshes import check_and_clean
from sdfnet.frame import FLOOR_Y, SHAPE_FIT, canonical_scale
from sdfnet.shapes import shape_seed

FIT = SHAPE_FIT
"""Half-extent every imported shape must fit in: the generated families' bound (0.92), so
samples have room around it inside the frame cube."""
ROOM = np.array([2 * FIT, FIT - FLOOR_Y, 2 * FIT])
"""Room (3,) in x, y, z for a shape centred in x/z with its floor at FLOOR_Y: 1.84, 1.67, 1.84."""
UP_ROTATIONS = {"y": np.eye(3), "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])}
"""Rotation (3x3, on column vectors) taking each source up axis to +y; for z a -90 degree turn
about x (+z -> +y, +y -> -z): a proper rotation, so the faces keep their orientation."""
SCALE_CHOICE = ("default shape, measured: 6 pymeshlab sample meshes spanning 25x in size, imported both "
                "ways, one small model each (600 epochs), one 3000-point view per shape, 150 fit iterations, "
                "64^3: median Chamfer-L1 0.0065 (shape) vs 0.040 (set) of each shape's longest edge, F@1% "
                "0.87 vs 0.15 (0.87 vs 0.23 at 128^3); the largest mesh, scaled alike both ways, scored alike. "
                "Under set the small meshes shrink below the sampler's Gaussian scales and a few grid cells. "
                "DeepSDF also normalises each shape.")
"""Why the default scale mode is ``shape`` (recorded in dataset.json as ``scale_mode_reason``)."""
REASONS = ("too_large", "unreadable", "no_faces", "non_finite", "too_many_faces", "degenerate", "invalid", "flat")
"""Why a mesh file can be rejected (``import.rejected[].reason`` in dataset.json)."""


class Rejected(Exception):
    """A mesh file that cannot be imported: ``reason`` (one of REASONS) and a one-line message."""

    def __init__(self, reason: str, message: str):
        super().__init__(" ".join(message.split()))  # a reader's multi-line message made one line
        self.reason = reason


@dataclasses.dataclass
class Loaded:
    """One source mesh, cleaned: arrays in its own units and what was found on the way."""
    vertices: np.ndarray
    """(v, 3) float64, source frame and units."""
    faces: np.ndarray
    """(f, 3) int64."""
    info: dict
    """Per-mesh report for the manifest: source, hashes, check, cleaned, open, self-intersection."""


def find_meshes(src: Path) -> tuple[list[PurePosixPath], int]:
    """Mesh files under ``src`` (relative paths, sorted; hidden files and folders skipped, links to
    folders not followed) and the number of other files ignored."""
    found, ignored = [], 0
    for root, dirs, files in os.walk(src):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        for name in files:
            if name.startswith("."):
                continue
            if Path(name).suffix.lower() in MESH_SUFFIXES:
                found.append(PurePosixPath(Path(root, name).relative_to(src).as_posix()))
            else:
                ignored += 1
    return sorted(found, key=str), ignored


def _clean_name(text: str) -> str:
    """A family name safe in ids and file names: lower case letters, digits, ``-`` and ``_``."""
    return re.sub(r"[^a-z0-9_-]+", "-", text.lower()).strip("-_") or "mesh"


def _stem_prefix(stem: str) -> str:
    """A file stem's leading letters, lower-cased (``chair_012`` -> ``chair``), else "mesh"."""
    m = re.match(r"[A-Za-z]+", stem)
    return m[0].lower() if m else "mesh"


def family_of(rel: PurePosixPath, mode: str) -> str:
    """The family of a mesh at ``rel`` (relative to DIR): its top-level folder (``folder``; files
    directly in DIR: the stem's leading letters, else "mesh"), or the stem's leading letters."""
    if mode == "folder" and len(rel.parts) > 1:
        return _clean_name(rel.parts[0])
    return _stem_prefix(rel.stem)


def self_intersecting_faces(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Faces ``(f, 3)`` of the mesh that cross another face of it (pymeshlab's test)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, np.float64),
                               face_matrix=np.asarray(faces, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


def _check_room(path: Path, size: int) -> None:
    """``Rejected`` for a file of ``size`` bytes that this machine's free memory could not read."""
    try:
        check_memory(f"reading {path.name} ({size / 2**20:.0f} MiB)", size * BYTES_PER_MESH_FILE_BYTE)
    except SdfnetError as e:
        raise Rejected("too_large", str(e)) from None


def _read(path: Path, cfg: ImportConfig):
    """``(trimesh, SHA-256 of the file)`` of a mesh file (a scene's meshes concatenated), or
    ``Rejected``: too large (checked before reading), unreadable, no faces, non-finite, too many faces."""
    import trimesh

    try:
        size = path.stat().st_size
        if size > cfg.max_file_mib * 2**20:
            raise Rejected("too_large", f"{size / 2**20:.0f} MiB file, over --max-file-mib {cfg.max_file_mib}")
        _check_room(path, size)
        sha = file_sha256(path)
        mesh = trimesh.load(path, force="mesh", process=False)
    except Rejected:
        raise
    except Exception as e:  # trimesh raises many types for corrupt files; OSError for unreadable ones
        raise Rejected("unreadable", f"cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise Rejected("no_faces", "no triangles in file")
    if not np.isfinite(mesh.vertices).all():
        raise Rejected("non_finite", "NaN or Inf vertex coordinates")
    if len(mesh.faces) > cfg.max_faces:
        raise Rejected("too_many_faces", f"{len(mesh.faces)} faces, over --max-faces {cfg.max_faces}")
    return mesh, sha


def _cleaned_what(r) -> list[str]:
    """What cleaning changed, in words, from a ``MeshReport``."""
    done = []
    merged = max(r.removed_vertices - r.unreferenced_vertices, 0)  # degenerate faces can unreference more
    why = [f"{n} {what}" for n, what in ((merged, "duplicates merged"), (r.unreferenced_vertices, "unreferenced")) if n]
    if r.removed_vertices:
        done.append(f"removed {r.removed_vertices} vertices ({', '.join(why)})")
    if r.removed_faces:
        done.append(f"removed {r.removed_faces} faces ({r.degenerate_faces} degenerate, "
                    f"{r.duplicate_faces} duplicate)")
    if not r.winding_consistent:
        done.append("made the face winding consistent")
    if r.inside_out:
        done.append("turned inside out (it had negative volume)")
    return done


FLAT_TOLERANCE = 1e-6
"""A mesh whose thinnest principal extent is at most this fraction of its widest is a plane (a
triangle, a quad): float32 coordinates of unit size are rounded to ~6e-8, so nothing modelled
with a thickness is that thin, and a plane has no inside (every sdf >= 0)."""


def load_source(path: Path, rel: PurePosixPath, cfg: ImportConfig, test_intersections: bool = True) -> Loaded:
    """Read, check and clean one mesh file; ``Rejected`` when it is unusable."""
    mesh, sha = _read(path, cfg)
    try:
        clean, report = check_and_clean(mesh, str(rel))
    except SdfnetError as e:
        msg = str(e).removeprefix(f"{rel}: ")
        raise Rejected("degenerate" if "degenerate" in msg else "invalid", msg) from None
    v, f = np.asarray(clean.vertices, np.float64), np.asarray(clean.faces, np.int64)
    spread = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)  # the extents along the principal axes
    if spread[-1] <= FLAT_TOLERANCE * spread[0]:
        raise Rejected("flat", "every vertex lies in one plane: no inside to learn a signed distance from")
    closed = bool(clean.is_watertight and clean.is_winding_consistent)
    crossing = self_intersecting_faces(v, f) if test_intersections else None
    info = {"source": str(rel), "source_sha256": sha,
            "source_bounds": [v.min(axis=0).tolist(), v.max(axis=0).tolist()],
            "check": dataclasses.asdict(report), "cleaned": _cleaned_what(report),
            "open": not closed, "self_intersecting_faces": crossing}
    return Loaded(v, f, info)


def fit_scale(bounds: np.ndarray) -> float:
    """The scale that takes a box ``bounds (2, 3)`` (already +y up) to the canonical frame
    (``frame.canonical_scale``: its height, or its footprint where that would not fit)."""
    return canonical_scale(bounds)


def fill_scale(bounds: np.ndarray) -> float:
    """The largest scale at which a box ``bounds (2, 3)`` (already +y up) fits ``ROOM``: how
    ``scale = set`` sizes the set (by its largest mesh, relative sizes kept)."""
    ext = bounds[1] - bounds[0]
    return float(min(ROOM[k] / ext[k] for k in range(3) if ext[k] > 0))


UNIT_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "unknown": None}
"""Metres per source unit of each ``--units`` choice (unknown: no real size is recorded)."""


def metres_per_unit(scale: float, units: str) -> float | None:
    """A shape's real size (metres per canonical unit) when its source, in ``units``, was scaled
    by ``scale`` into the canonical frame; None for unknown units."""
    factor = UNIT_METRES[units]
    return None if factor is None else factor / scale


def frame_transform(bounds: np.ndarray, scale: float, up: str) -> np.ndarray:
    """``(4, 4)`` source -> dataset frame for a mesh whose rotated (+y up) bounds are ``bounds
    (2, 3)``: rotate, scale by ``scale``, centre x/z on 0, floor at ``FLOOR_Y``. Row-major, on
    column vectors ``[x, y, z, 1]``."""
    lo, hi = bounds
    t = -scale * (lo + hi) / 2
    t[1] = FLOOR_Y - scale * lo[1]
    m = np.eye(4)
    m[:3, :3] = scale * UP_ROTATIONS[up]
    m[:3, 3] = t
    return m


def apply_transform(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points (n, 3)`` through the ``(4, 4)`` affine ``m``: ``(n, 3) float64``."""
    return np.asarray(points, np.float64) @ m[:3, :3].T + m[:3, 3]


def to_source(points: np.ndarray, entry: dict) -> np.ndarray:
    """Dataset-frame ``points (n, 3)`` (e.g. a reconstruction's vertices) back in the source mesh's
    frame and units, through the inverse of the entry's ``transform``."""
    return apply_transform(np.linalg.inv(np.asarray(entry["transform"], np.float64)), points)


def rotated_bounds(v: np.ndarray, up: str) -> np.ndarray:
    """Bounds ``(2, 3)`` [min, max] of vertices ``v (n, 3)`` once turned +y up."""
    r = v @ UP_ROTATIONS[up].T
    return np.stack([r.min(axis=0), r.max(axis=0)])


def _entry(loaded: Loaded, family: str, index: int, scale: float, cfg: ImportConfig) -> dict:
    """The manifest entry of one imported shape (before its mesh is written)."""
    sid = f"{family}_{index:03d}"
    info = loaded.info
    entry = {"id": sid, "family": family, "index": index, "seed": shape_seed(cfg.seed, family, index),
             "faces": int(len(loaded.faces)), "mesh": f"meshes/{sid}.ply", **info, "scale": scale,
             SIZE: metres_per_unit(scale, cfg.units),
             "transform": frame_transform(rotated_bounds(loaded.vertices, cfg.up), scale, cfg.up).tolist()}
    why = [w for w, yes in (("open", info["open"]), ("self-intersecting", info["self_intersecting_faces"])) if yes]
    if why:
        entry[SIGN_MODE] = "winding"
        entry["sign_reason"] = " and ".join(why)
    return entry


def _assign_splits(shapes: list[dict], cfg: ImportConfig) -> None:
    """Per family: ``split_names``'s train/test counts, shuffled by (seed, family): reproducible."""
    by_family: dict[str, list[dict]] = {}
    for s in shapes:
        by_family.setdefault(s["family"], []).append(s)
    for fam, members in by_family.items():
        rng = np.random.default_rng([cfg.seed, zlib.crc32(fam.encode())])
        splits = np.array(split_names(len(members), cfg.test_fraction))[rng.permutation(len(members))]
        for s, split in zip(members, splits):
            s["split"] = str(split)


def _check_places(src: Path, out: Path) -> None:
    """Refuse (one line) a missing or non-folder DIR and an output that overlaps it."""
    if not src.exists():
        raise SdfnetError(f"{src}: no such folder")
    if not src.is_dir():
        raise SdfnetError(f"{src}: not a folder (sdfnet import takes a folder of meshes)")
    s, o = resolved(src), resolved(out)
    if o == s or s in o.parents:
        raise SdfnetError(f"{out}: output inside the input folder {src}; a second import would read it back")
    meshes = o / "meshes"
    if s == meshes or meshes in s.parents:
        raise SdfnetError(f"{src}: input inside the output's meshes folder {meshes}; choose another --out")
    check_outputs([out / MANIFEST, out / "meshes" / "any.ply"], [src])  # probes both folders


def _summary(files: int, ignored: int, shapes: list[dict], rejected: list[dict]) -> dict:
    """The manifest's ``import.summary``: counts of mesh files, imported, open, self-intersecting,
    winding-signed, cleaned and rejected (by reason) meshes, and of other files ignored."""
    reasons: dict[str, int] = {}
    for r in rejected:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return {"mesh_files": files, "imported": len(shapes), "open": sum(s["open"] for s in shapes),
            "self_intersecting": sum(bool(s["self_intersecting_faces"]) for s in shapes),
            "winding_sign": sum(SIGN_MODE in s for s in shapes), "cleaned": sum(bool(s["cleaned"]) for s in shapes),
            "rejected": len(rejected), "rejected_by_reason": reasons, "other_files_ignored": ignored}


def summary_line(manifest: dict) -> str:
    """One line on what an import did: files read, open, self-intersecting, cleaned, rejected and why."""
    s = manifest["import"]["summary"]
    why = ", ".join(f"{k} {v}" for k, v in sorted(s["rejected_by_reason"].items()))
    return (f"read {s['mesh_files']} mesh files: imported {s['imported']} ({s['open']} open, "
            f"{s['self_intersecting']} self-intersecting -> {s['winding_sign']} with winding-number sign; "
            f"{s['cleaned']} cleaned), rejected {s['rejected']}" + (f" ({why})" if why else "")
            + f"; scale {manifest['scale_mode']}")


def _manifest(src: Path, cfg: ImportConfig, shapes: list[dict], rejected: list[dict], counts: tuple) -> dict:
    """The dataset manifest: generate's top-level keys (format, frame, recipe, versions, shapes)
    plus ``scale_mode``, ``scale_mode_reason`` and ``import`` (config, summary, rejected files)."""
    families: dict[str, int] = {}
    for s in shapes:
        families[s["family"]] = families.get(s["family"], 0) + 1
    frame = frame_record()
    if cfg.scale == "set":
        frame["normalisation"] = (f"set: one scale for the whole set (the largest mesh fits inside [-{FIT}, {FIT}]^3, "
                                  f"floor at y = {FLOOR_Y}; relative sizes kept); each entry's scale")
    return {
        "format": FORMAT,
        "frame": frame,
        "scale_mode": cfg.scale,
        "scale_mode_reason": SCALE_CHOICE,
        "recipe": {"name": resolved(src).name, "source": str(resolved(src)), "families": families,
                   "seed": cfg.seed, "test_fraction": cfg.test_fraction},
        "import": {"config": dataclasses.asdict(cfg), "summary": _summary(*counts, shapes, rejected),
                   "rejected": rejected},
        "versions": versions(),
        "shapes": shapes,
    }


class _Writer:
    """Writes imported shapes into ``out`` in order: ids ``<family>_<nnn>`` numbered per family,
    meshes in the dataset frame, and the previous manifest's samples disowned before the first
    mesh is replaced (as ``generate_dataset`` does), so nothing is written for an empty import."""

    def __init__(self, out: Path, cfg: ImportConfig, old: dict):
        self.out, self.cfg = out, cfg
        self.old = old
        self.before = {s.get("id"): s for s in self.old.get("shapes", [])}
        self.counts: dict[str, int] = {}
        self.shapes: list[dict] = []

    def add(self, rel: PurePosixPath, loaded: Loaded, scale: float) -> None:
        """Number, place and write one shape at ``scale``; keep its old samples if its mesh is unchanged."""
        family = family_of(rel, self.cfg.family_from)
        index = self.counts.get(family, 0)
        self.counts[family] = index + 1
        entry = _entry(loaded, family, index, scale, self.cfg)
        if not self.shapes:
            disown_samples(self.out, self.old)
        path = self.out / entry["mesh"]
        write_mesh(path, apply_transform(np.asarray(entry["transform"]), loaded.vertices), loaded.faces)
        entry[MESH_HASH] = sha256_hex(path.read_bytes())
        prev = self.before.get(entry["id"], {})
        if prev.get(MESH_HASH) == entry[MESH_HASH] and prev.get("seed") == entry["seed"]:
            entry.update({f: prev[f] for f in SAMPLED_FIELDS if f in prev})
        self.shapes.append(entry)


def _ticker(progress: Callable | None, total: int) -> Callable[[str], None]:
    """``tick(name)``: one more of ``total`` steps, passed on to ``progress(k, total, name)``."""
    k = 0

    def tick(name: str) -> None:
        nonlocal k
        k += 1
        if progress:
            progress(k, total, name)
    return tick


def _load_or_reject(src: Path, rel: PurePosixPath, cfg: ImportConfig, rejected: list) -> Loaded | None:
    """``load_source``, or None with the rejection appended to ``rejected``."""
    try:
        return load_source(src / rel, rel, cfg)
    except Rejected as e:
        rejected.append({"source": str(rel), "reason": e.reason, "message": str(e)})
        return None


def _no_usable(src: Path, files: int, rejected: list) -> SdfnetError:
    """The one-line error for a folder whose every mesh file was rejected."""
    why = ", ".join(sorted({r["reason"] for r in rejected}))
    return SdfnetError(f"{src}: no usable mesh among {files} mesh files (rejected: {why})")


def _import_per_shape(src: Path, rels: list, writer: _Writer, tick: Callable, rejected: list) -> None:
    """One pass: each usable mesh scaled to fit on its own and written at once."""
    for rel in rels:
        loaded = _load_or_reject(src, rel, writer.cfg, rejected)
        if loaded is not None:
            writer.add(rel, loaded, fit_scale(rotated_bounds(loaded.vertices, writer.cfg.up)))
        tick(str(rel))
    if not writer.shapes:
        raise _no_usable(src, len(rels), rejected)


def _import_as_set(src: Path, rels: list, writer: _Writer, tick: Callable, rejected: list) -> None:
    """Two passes, so no more than one mesh is held at a time: check every mesh and size the set
    (the scale at which the largest fits), then read each usable one again and write it."""
    cfg = writer.cfg
    usable = {}
    for rel in rels:
        loaded = _load_or_reject(src, rel, cfg, rejected)
        if loaded is not None:
            usable[rel] = (loaded.info, fill_scale(rotated_bounds(loaded.vertices, cfg.up)))
        tick(str(rel))
    if not usable:
        raise _no_usable(src, len(rels), rejected)
    scale = min(s for _, s in usable.values())
    for rel in rels:
        if rel in usable:
            try:
                loaded = load_source(src / rel, rel, cfg, test_intersections=False)
            except Rejected:
                loaded = None
            if loaded is None or loaded.info["source_sha256"] != usable[rel][0]["source_sha256"]:
                raise SdfnetError(f"{src / rel}: changed while it was being imported; run the import again")
            loaded.info = usable[rel][0]
            writer.add(rel, loaded, scale)
        tick(str(rel))


def import_meshes(src_dir: str | Path, out: str | Path, cfg: ImportConfig = ImportConfig(),
                  progress: Callable | None = None, force: bool = False) -> dict:
    """Import every mesh file under ``src_dir`` into the dataset folder ``out``; returns the
    manifest (also written to ``out/dataset.json``).

    Rejected files are skipped and listed in ``manifest["import"]["rejected"]`` (source, reason,
    message); DIR missing, not a folder, without mesh files or without a usable one is a
    one-line SdfnetError, with nothing written. As in ``generate_dataset``, importing the same
    folder with the same settings again keeps a shape's sampling fields only where its mesh came
    out byte-identical, and another dataset in ``out`` is refused unless ``force`` (replaced, the
    meshes it listed and the new one does not are deleted). ``progress(k, n, name)`` follows the
    files (twice over with ``scale = set``: one pass to size the set, one to write).
    """
    src, out = Path(src_dir), Path(out)
    _check_places(src, out)
    old = check_replace(out, ("import", str(resolved(src)), dataclasses.asdict(cfg)), force)
    rels, ignored = find_meshes(src)
    if not rels:
        raise SdfnetError(f"{src}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder or below")
    if len(rels) > cfg.max_meshes:
        raise SdfnetError(f"{src}: {len(rels)} mesh files, over --max-meshes {cfg.max_meshes}")
    writer, rejected = _Writer(out, cfg, old), []
    if cfg.scale == "set":
        _import_as_set(src, rels, writer, _ticker(progress, 2 * len(rels)), rejected)
    else:
        _import_per_shape(src, rels, writer, _ticker(progress, len(rels)), rejected)
    _assign_splits(writer.shapes, cfg)
    manifest = _manifest(src, cfg, writer.shapes, rejected, (len(rels), ignored))
    if "sampling" in writer.old and any("samples" in s for s in writer.shapes):
        manifest["sampling"] = writer.old["sampling"]
    write_json(out / MANIFEST, manifest)
    remove_orphans(out, old, manifest)
    return manifest
