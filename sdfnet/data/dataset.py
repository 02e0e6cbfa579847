"""Datasets: recipes, generation (meshes + manifest), parallel sampling, and the in-memory
training set the trainer streams from.

Layout of a dataset directory::

    DIR/dataset.json          manifest: frame, recipe, and one entry per shape (its real size
                              ``metres_per_unit`` among them: None where the units are unknown)
    DIR/meshes/<id>.ply       watertight CSG meshes in the canonical frame (``sdfnet.frame``)
    DIR/metric/<id>.ply       generated shapes at their real size: metres, +y up, on the floor y = 0
    DIR/samples/<id>.npz      points (n,3) f32, sdf (n,) f32, surface_points, surface_normals
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import Recipe, SampleConfig, config_from_dict, read_toml
from sdfnet.errors import SdfnetError
from sdfnet.io import read_json, resolved, versions, write_json, write_mesh
from sdfnet.geometry.meshes import Mesh
from sdfnet.runtime import cpu_cores
from sdfnet.data.sampling import sample_mesh, save_samples
from sdfnet.frame import CANONICAL_HEIGHT, FLOOR_Y, FRAME_BOUNDS, metric_transform
from sdfnet.shapes import family, make_shape, shape_seed

MANIFEST = "dataset.json"
FORMAT = "sdfnet-dataset/2"
"""Version 2: meshes in the canonical frame, each shape's real size in ``metres_per_unit``."""
SIZE = "metres_per_unit"
"""Key of a shape's real size in its manifest entry: metres per canonical unit (None: unknown)."""


def frame_record() -> dict:
    """The manifest's ``frame``: what the meshes' and samples' coordinates mean."""
    return {"up": "+y", "floor_y": FLOOR_Y, "bounds": FRAME_BOUNDS.tolist(), "height": CANONICAL_HEIGHT,
            "units": f"canonical units: each shape {CANONICAL_HEIGHT:g} tall unless its footprint would leave the "
                     f"frame; its real size is its entry's {SIZE}",
            "normalisation": "per shape (sdfnet.frame.canonical_transform): box centred in x/z, floor at floor_y, "
                             "scaled to the height"}


def load_recipe(path: str | Path) -> Recipe:
    """Read a TOML recipe (see ``datasets/*.toml``): ``[families]`` name = count, optional
    ``[sampling]`` (SampleConfig fields) and top-level ``seed``, ``test_fraction``, ``segments``,
    ``name``. Unknown tables and keys, unknown families and bad values are one-line errors."""
    path = Path(path)
    raw = read_toml(path)
    fams = raw.get("families")
    if not isinstance(fams, dict) or not fams:
        raise SdfnetError(f"{path}: needs a [families] table of name = count")
    for name in fams:
        family(name)
    raw.setdefault("name", path.stem)
    return config_from_dict(Recipe, raw, str(path))


def split_names(count: int, test_fraction: float) -> list[str]:
    n_test = int(round(count * test_fraction))
    if count > 1 and test_fraction > 0:
        n_test = max(1, n_test)
    return ["train"] * (count - n_test) + ["test"] * n_test


MESH_HASH = "mesh_sha256"
"""Key of a mesh's SHA-256 (of its file bytes) in the manifest's shape entry and in its samples."""
SAMPLED_FIELDS = ("mesh_report", "sign", "samples", "points")
"""Per-shape manifest fields that describe the shape's samples (written by ``sample_dataset``)."""


SIGN_MODE = "sign_mode"
"""Per-shape manifest key: a sign mode the shape's mesh needs, used over the sampling config's
(``sdfnet import`` writes "winding" for open or self-intersecting meshes, whose pseudonormal
signs are wrong)."""


def _shape_config(cfg: SampleConfig, shape: dict) -> SampleConfig:
    """``cfg`` with the sign mode the shape's manifest entry asks for, if it names one."""
    mode = shape.get(SIGN_MODE)
    return cfg if mode is None or mode == cfg.sign else dataclasses.replace(cfg, sign=mode)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def previous_manifest(out: Path) -> dict:
    """The manifest already in ``out`` (empty when none or unreadable: it is being replaced)."""
    try:
        return read_manifest(out) if (out / MANIFEST).is_file() else {}
    except SdfnetError:
        return {}


def disown_samples(out: Path, old: dict) -> None:
    """Rewrite an existing manifest with no mesh hashes and no sampling fields before any mesh is
    replaced: if generation stops half way, no samples can pass as drawn from the new meshes."""
    if not old:
        return
    stripped = {k: v for k, v in old.items() if k != "sampling"}
    stripped["shapes"] = [{k: v for k, v in s.items() if k not in SAMPLED_FIELDS and k != MESH_HASH}
                          for s in old["shapes"]]
    write_json(out / MANIFEST, stripped)


def comparable(key) -> list:
    """``key`` as it reads back from JSON (tuples as lists), so a recorded and a new one compare."""
    return json.loads(json.dumps(key, default=str))


def made_by(manifest: dict) -> list:
    """What made a dataset: ``("generate", recipe)`` or ``("import", source folder, import
    config)``, ``comparable``."""
    recipe = manifest.get("recipe") or {}
    key = (("import", recipe.get("source"), manifest["import"].get("config")) if isinstance(manifest.get("import"), dict)
           else ("generate", recipe))
    return comparable(key)


def check_replace(out: Path, new: tuple, force: bool) -> dict:
    """The manifest already in ``out`` (empty when none), after refusing (one line) to replace a
    dataset that another recipe, another source folder or the other verb made, unless ``force``:
    its meshes would be overwritten and its samples disowned. Running the same recipe (or
    importing the same folder with the same settings) again may: it writes the same files and
    keeps the samples that still hold."""
    old = previous_manifest(out)
    if old and not force and made_by(old) != comparable(new):
        what = (f"imported from {old['recipe'].get('source')}" if isinstance(old.get("import"), dict)
                else f"generated from recipe '{(old.get('recipe') or {}).get('name', '?')}'")
        raise SdfnetError(f"{out}: already holds another dataset ({what}); pass --force to replace it, or "
                          f"choose another --out")
    return old


def remove_orphans(out: Path, old: dict, manifest: dict) -> None:
    """Delete the mesh and sample files of the shapes that the replaced manifest ``old`` listed
    and the new ``manifest`` does not: files sdfnet wrote, which nothing would name any more."""
    ids = {s.get("id") for s in manifest["shapes"]}
    keep = {s.get(k) for s in manifest["shapes"] for k in ("mesh", "samples", "metric_mesh")}
    root = resolved(out)
    for s in old.get("shapes", []):
        if s.get("id") in ids:
            continue
        for k in ("mesh", "samples", "metric_mesh"):
            rel = s.get(k)
            if isinstance(rel, str) and rel not in keep:
                path = resolved(out / rel)
                if root in path.parents and path.is_file():
                    path.unlink()


def generate_dataset(recipe: Recipe, out: str | Path, progress: Callable | None = None, force: bool = False) -> dict:
    """Build every shape of ``recipe`` as a manifold3d solid and write meshes + manifest.

    Each shape entry records its mesh file's SHA-256 (``mesh_sha256``). Generating the same
    recipe into its dataset again keeps a shape's sampling fields only where its mesh came out
    byte-identical (its samples still hold); the others are dropped and ``load_samples`` refuses
    their samples. Another dataset in ``out`` is refused unless ``force`` (``check_replace``);
    replaced, the meshes it listed and the new one does not are deleted.
    Returns the manifest dict (also written to ``out/dataset.json``).
    """
    out = Path(out)
    old = check_replace(out, ("generate", dataclasses.asdict(recipe)), force)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    (out / "metric").mkdir(exist_ok=True)
    before = {s.get("id"): s for s in old.get("shapes", [])}
    disown_samples(out, old)
    shapes = []
    jobs = [(fam, i, split) for fam, count in recipe.families.items()
            for i, split in enumerate(split_names(count, recipe.test_fraction))]
    for k, (fam, i, split) in enumerate(jobs):
        s = make_shape(fam, shape_seed(recipe.seed, fam, i), recipe.segments, stretch=recipe.stretch)
        sid = f"{fam}_{i:03d}"
        path = out / "meshes" / f"{sid}.ply"
        write_mesh(path, s.vertices, s.faces)
        m = metric_transform(s.metres_per_unit)
        write_mesh(out / "metric" / f"{sid}.ply", s.vertices @ m[:3, :3].T + m[:3, 3], s.faces)
        entry = {"id": sid, "family": fam, "index": i, "seed": s.seed, "draws": s.draws,
                 "split": split, "params": s.params, "faces": int(len(s.faces)),
                 "mesh": f"meshes/{sid}.ply", MESH_HASH: sha256_hex(path.read_bytes()),
                 SIZE: s.metres_per_unit, "height_m": s.metres_per_unit * float(np.ptp(s.vertices[:, 1])),
                 "metric_mesh": f"metric/{sid}.ply"}
        prev = before.get(sid, {})
        if prev.get(MESH_HASH) == entry[MESH_HASH] and prev.get("seed") == entry["seed"]:
            entry.update({f: prev[f] for f in SAMPLED_FIELDS if f in prev})
        shapes.append(entry)
        if progress:
            progress(k + 1, len(jobs), sid)
    manifest = {
        "format": FORMAT,
        "frame": frame_record(),
        "recipe": dataclasses.asdict(recipe),
        "versions": versions(),
        "shapes": shapes,
    }
    if "sampling" in old and any("samples" in s for s in shapes):
        manifest["sampling"] = old["sampling"]
    write_json(out / MANIFEST, manifest)
    remove_orphans(out, old, manifest)
    return manifest


def read_manifest(dataset_dir: str | Path) -> dict:
    """The manifest of a dataset directory, checked."""
    path = Path(dataset_dir) / MANIFEST
    if not path.is_file():
        raise SdfnetError(f"{dataset_dir}: not a dataset directory (no {MANIFEST}); run `sdfnet generate` first")
    m = read_json(path)
    if m.get("format") == "sdfnet-dataset/1":
        raise SdfnetError(f"{path}: made by an older sdfnet, whose frame keeps each family's own sizes; generate "
                          f"or import it again (the canonical frame holds proportions only)")
    if m.get("format") != FORMAT or "shapes" not in m:
        raise SdfnetError(f"{path}: not an sdfnet dataset manifest")
    return m


# write_mesh's layout (trimesh's binary PLY): parsed with numpy in ~0.5 ms where trimesh.load
# takes ~5 ms, and a pool worker that reads meshes this way never imports trimesh (0.4-0.7 s).
_PLY = re.compile(rb"ply\nformat binary_little_endian 1\.0\n(?:comment [^\n]*\n)*"
                  rb"element vertex (\d+)\nproperty (float|double) x\nproperty \2 y\nproperty \2 z\n"
                  rb"element face (\d+)\nproperty list uchar (int|uint) vertex_indices\nend_header\n")


def _parse_ply(data: bytes) -> Mesh | None:
    """The mesh in PLY bytes laid out exactly as ``write_mesh`` writes them; None for any other."""
    m = _PLY.match(data)
    if not m:
        return None
    nv, nf = int(m[1]), int(m[3])
    vt = np.dtype("<f4" if m[2] == b"float" else "<f8")
    ft = np.dtype([("n", "u1"), ("i", "<i4" if m[4] == b"int" else "<u4", (3,))])
    at = m.end() + nv * 3 * vt.itemsize
    if nf == 0 or len(data) != at + nf * ft.itemsize:
        return None
    faces = np.frombuffer(data, ft, nf, at)
    if (faces["n"] != 3).any():
        return None
    vertices = np.frombuffer(data, vt, nv * 3, m.end()).reshape(nv, 3)
    return Mesh(vertices.astype(np.float64), faces["i"].astype(np.int64))


def _read_mesh(path: Path) -> tuple[Mesh, str]:
    """A dataset mesh and the SHA-256 of the very bytes it was parsed from."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SdfnetError(f"{path}: no such file; run `sdfnet generate` again") from None
    mesh = _parse_ply(data)
    if mesh is None:  # another layout (a hand-placed mesh, another trimesh version): trimesh reads it
        from sdfnet.io import load_mesh

        mesh = load_mesh(path)
    return mesh, sha256_hex(data)


def _sample_one(args) -> tuple[str, dict]:
    mesh_path, out_path, cfg, seed, sid, want = args
    mesh, sha = _read_mesh(mesh_path)
    if want is not None and sha != want:
        raise SdfnetError(f"{mesh_path}: changed since `sdfnet generate` wrote it (SHA-256 differs from "
                          f"{MANIFEST}); run `sdfnet generate` again")
    s = sample_mesh(mesh, cfg, seed, bounds=FRAME_BOUNDS, name=str(mesh_path))
    s[MESH_HASH] = np.asarray(sha)  # a 0-d string array: save_samples stores arrays only
    save_samples(out_path, s)
    return sid, {"mesh_report": dataclasses.asdict(s["report"]), "sign": s["sign"],
                 "samples": f"samples/{sid}.npz", "points": int(len(s["sdf"])), MESH_HASH: sha}


def _worker_init(threads: int) -> None:
    # libigl sizes its thread pool once, at its first parallel call, from IGL_NUM_THREADS
    # (default: every core). With a process per core more threads only contend: on 2 cores a
    # 160 k-point MeshSDF call took 0.49 s wall / 0.83 s CPU with 2 threads, 0.56 s / 0.56 s with
    # one. (A parent that already ran libigl passes its own size on to forked workers.)
    os.environ.setdefault("IGL_NUM_THREADS", str(threads))


def _pool(workers: int, cores: int) -> ProcessPoolExecutor:
    # Forked workers inherit the modules loaded here, so import the sampler's libraries once
    # rather than in every worker (scipy's csgraph alone is 0.3-0.6 s of each worker's start).
    import igl  # noqa: F401
    import scipy.sparse.csgraph  # noqa: F401

    return ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(max(1, cores // workers),))


def sample_dataset(dataset_dir: str | Path, cfg: SampleConfig | None = None, workers: int | None = None,
                   shard: tuple[int, int] = (0, 1), progress: Callable | None = None) -> dict:
    """Sample every mesh of a dataset (or shard ``i`` of ``n``) into ``samples/<id>.npz``.

    Samples use the dataset frame box, so Gaussian scales are the same for every shape. Meshes are
    processed in a process pool (``workers`` defaults to the usable cores, each worker's libigl
    then single-threaded). The manifest records each shape's mesh report, sign mode and mesh
    SHA-256, which the samples file records too (``load_samples`` checks they agree). A mesh
    whose bytes differ from the hash ``generate_dataset`` recorded is refused. A shape whose
    entry names a sign mode (``SIGN_MODE``) is sampled with that one.
    """
    dataset_dir = Path(dataset_dir)
    manifest = read_manifest(dataset_dir)
    if cfg is None:
        cfg = config_from_dict(SampleConfig, manifest.get("recipe", {}).get("sampling", {}))
    i, n = shard
    if not (n >= 1 and 0 <= i < n):
        raise SdfnetError(f"bad shard {i}/{n}: need 0 <= I < N")
    todo = [s for k, s in enumerate(manifest["shapes"]) if k % n == i]
    (dataset_dir / "samples").mkdir(exist_ok=True)
    jobs = [(dataset_dir / s["mesh"], dataset_dir / "samples" / f"{s['id']}.npz", _shape_config(cfg, s), s["seed"],
             s["id"], s.get(MESH_HASH)) for s in todo]
    cores = cpu_cores()
    workers = max(1, min(workers or cores, len(jobs)))
    results = {}
    with contextlib.nullcontext() if workers == 1 else _pool(workers, cores) as pool:
        for k, (sid, info) in enumerate((map if workers == 1 else pool.map)(_sample_one, jobs)):
            results[sid] = info
            if progress:
                progress(k + 1, len(jobs), sid)
    manifest = read_manifest(dataset_dir)  # re-read: other shards may have written meanwhile
    for s in manifest["shapes"]:
        got = results.get(s["id"])
        # a mesh regenerated meanwhile has a new hash: leave it unsampled rather than vouch for it
        if got and s.get(MESH_HASH, got[MESH_HASH]) == got[MESH_HASH]:
            s.update(got)
    manifest["sampling"] = dataclasses.asdict(cfg)
    write_json(dataset_dir / MANIFEST, manifest)
    return manifest


SURFACE_SDF_BAND = 0.01
"""``sample_heights`` reads a shape's top from its samples within this distance of the surface
(frame units; the surface share of the samples lies on it or within the sampling noise)."""


@dataclasses.dataclass
class SampleSet:
    """All samples of a split in one contiguous block: ``points (s, n, 3)``, ``sdf (s, n)`` float32."""
    ids: list[str]
    points: np.ndarray
    sdf: np.ndarray
    families: list[str] = dataclasses.field(default_factory=list)
    """Family of each shape (same order as ``ids``)."""
    dataset_id: str = ""
    """SHA-256 of the ids and the sample arrays: what a checkpoint records, so resuming onto
    other data (even with as many shapes) is refused."""
    meshes: list[Path] = dataclasses.field(default_factory=list)
    """Each shape's mesh file (same order as ``ids``; empty when unknown): what the encoder's
    training views are scanned from."""
    sizes: np.ndarray | None = None
    """``(s,)`` each shape's real size, metres per canonical unit (its manifest entry's
    ``metres_per_unit``; NaN where its units are unknown). None: all unknown."""

    def __post_init__(self):
        if not self.families:
            self.families = [i.rsplit("_", 1)[0] for i in self.ids]
        self.sizes = (np.full(len(self.ids), np.nan) if self.sizes is None
                      else np.asarray(self.sizes, dtype=np.float64).reshape(len(self.ids)))
        if not self.dataset_id:
            h = hashlib.sha256("\n".join(self.ids).encode())
            h.update(np.ascontiguousarray(self.points, np.float32).tobytes())
            h.update(np.ascontiguousarray(self.sdf, np.float32).tobytes())
            self.dataset_id = h.hexdigest()

    @functools.cached_property
    def heights(self) -> np.ndarray:
        """``sample_heights`` of this set, computed once (every checkpoint stores them)."""
        return sample_heights(self)


def _check_tied(path: Path, drawn_from: str | None, shape: dict, dataset_dir: Path) -> None:
    """Refuse samples not drawn from the mesh the manifest lists for their shape."""
    fix = f"run `sdfnet sample {dataset_dir}`"
    if drawn_from is None:
        raise SdfnetError(f"{path}: samples record no mesh hash (drawn before samples were tied to meshes); {fix}")
    if shape.get(MESH_HASH) is None:
        raise SdfnetError(f"{path}: {MANIFEST} records no hash for mesh {shape['mesh']}, so these samples "
                          f"cannot be checked against it; {fix}")
    if drawn_from != shape[MESH_HASH]:
        raise SdfnetError(f"{path}: stale, drawn from another version of {shape['mesh']} (mesh SHA-256 "
                          f"differs from {MANIFEST}); {fix}")


def sample_heights(samples: SampleSet) -> np.ndarray:
    """``(s,)`` height of each shape's top above the floor ``FLOOR_Y`` (frame units): the highest
    ``y - |sdf|`` among its samples within ``SURFACE_SDF_BAND`` of the surface (exact for a
    sample straight above the top, lower for any other). What ``--pose auto`` sizes each
    training code's start by; a train-time fact, stored in the checkpoint."""
    near = np.abs(samples.sdf) < SURFACE_SDF_BAND
    lowered = np.where(near, samples.points[..., 1] - np.abs(samples.sdf), -np.inf)
    top = lowered.max(axis=1)
    top = np.where(np.isfinite(top), top, samples.points[..., 1].max(axis=1))  # no surface sample: the highest
    return (top - FLOOR_Y).astype(np.float64)


def load_samples(dataset_dir: str | Path, split: str = "train") -> SampleSet:
    """Read every shape's samples of ``split`` once into one array (no file access while training).

    Refuses any samples file whose recorded mesh hash is missing or is not the manifest's for its
    shape (stale samples of a regenerated mesh)."""
    dataset_dir = Path(dataset_dir)
    manifest = read_manifest(dataset_dir)
    shapes = [s for s in manifest["shapes"] if split == "all" or s["split"] == split]
    if not shapes:
        raise SdfnetError(f"{dataset_dir}: no shapes in split '{split}'")
    pts, sdf = [], []
    for s in shapes:
        path = dataset_dir / "samples" / f"{s['id']}.npz"
        if not path.is_file():
            raise SdfnetError(f"{path}: missing; run `sdfnet sample {dataset_dir}` first")
        try:
            with np.load(path, allow_pickle=False) as z:
                p, d = z["points"].astype(np.float32), z["sdf"].astype(np.float32)
                drawn_from = str(z[MESH_HASH]) if MESH_HASH in z.files else None
        except Exception as e:
            raise SdfnetError(f"{path}: cannot read samples ({type(e).__name__}: {e})") from None
        _check_tied(path, drawn_from, s, dataset_dir)
        if p.ndim != 2 or p.shape[1] != 3 or d.shape != (len(p),) or not (np.isfinite(p).all() and np.isfinite(d).all()):
            raise SdfnetError(f"{path}: samples must be finite points (n,3) and sdf (n,)")
        pts.append(p)
        sdf.append(d)
    n = min(len(p) for p in pts)
    return SampleSet([s["id"] for s in shapes], np.stack([p[:n] for p in pts]), np.stack([d[:n] for d in sdf]),
                     [s["family"] for s in shapes], meshes=[dataset_dir / s["mesh"] for s in shapes],
                     sizes=[real_size(s, dataset_dir) for s in shapes])


def real_size(entry: dict, where: Path | str = "") -> float:
    """A manifest entry's real size (metres per canonical unit), NaN where unknown; a size that is
    not a positive finite number is a one-line error."""
    size = entry.get(SIZE)
    if size is None:
        return float("nan")
    if isinstance(size, bool) or not isinstance(size, (int, float)) or not 0 < size < float("inf"):
        raise SdfnetError(f"{where}: shape {entry.get('id')}: {SIZE} must be a positive number, got {size!r}")
    return float(size)


def merge_samples(sets: list[SampleSet], names: list[str]) -> SampleSet:
    """One training set from several (``sdfnet train DATA DATA ...``: generated families mixed
    with a user's imported meshes). Shape ids gain their dataset's name (``names``, one per set)
    as a prefix when two sets share an id (numbered when names repeat); every shape keeps ``min(n)`` samples, as in
    ``load_samples``. One set is returned unchanged."""
    if len(sets) == 1:
        return sets[0]
    seen: dict[str, str] = {}
    for s, name in zip(sets, names):  # the same samples twice would train every shape twice
        if s.dataset_id in seen:
            raise SdfnetError(f"{name}: the same samples as {seen[s.dataset_id]}; give each dataset once")
        seen[s.dataset_id] = name
    all_ids = [i for s in sets for i in s.ids]
    clash = len(set(all_ids)) != len(all_ids)
    if len(set(names)) != len(names):  # two folders of one name: number them
        names = [f"{name}{k}" for k, name in enumerate(names)]
    ids = [f"{name}/{i}" if clash else i for s, name in zip(sets, names) for i in s.ids]
    n = min(s.points.shape[1] for s in sets)
    meshes = [m for s in sets for m in s.meshes] if all(len(s.meshes) == len(s.ids) for s in sets) else []
    return SampleSet(ids, np.concatenate([s.points[:, :n] for s in sets]), np.concatenate([s.sdf[:, :n] for s in sets]),
                     [f for s in sets for f in s.families], meshes=meshes,
                     sizes=np.concatenate([s.sizes for s in sets]))
