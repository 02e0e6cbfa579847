"""Datasets: recipes, generation (meshes + manifest), parallel sampling, and the in-memory
training set the trainer streams from.

Layout of a dataset directory::

    DIR/dataset.json          manifest: frame, recipe, and one entry per shape
    DIR/meshes/<id>.ply       watertight CSG meshes in the dataset frame
    DIR/samples/<id>.npz      points (n,3) f32, sdf (n,) f32, surface_points, surface_normals
"""

from __future__ import annotations

import contextlib
import hashlib
import dataclasses
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import config_from_dict
from sdfnet.errors import SdfnetError
from sdfnet.files import read_json, versions, write_json, write_mesh
from sdfnet.sampling import SampleConfig, sample_mesh, save_samples
from sdfnet.shapes import FLOOR_Y, FRAME_BOUNDS, family, make_shape, shape_seed

MANIFEST = "dataset.json"


@dataclasses.dataclass
class Recipe:
    """Which shapes a dataset holds. Same recipe -> byte-identical meshes."""
    families: dict[str, int]
    """Shapes per family."""
    seed: int = 0
    test_fraction: float = 0.2
    """Per family, the last round(count * test_fraction) shapes (at least one when count > 1) are test."""
    segments: int = 48
    """Circular segments of every round primitive (tessellation)."""
    name: str = "custom"
    sampling: SampleConfig = dataclasses.field(default_factory=SampleConfig)


def load_recipe(path: str | Path) -> Recipe:
    """Read a TOML recipe (see ``datasets/*.toml``) with one-line errors for mistakes."""
    path = Path(path)
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SdfnetError(f"{path}: not valid TOML ({e})") from None
    fams = raw.pop("families", None)
    if not isinstance(fams, dict) or not fams:
        raise SdfnetError(f"{path}: needs a [families] table of name = count")
    for name, count in fams.items():
        family(name)
        if not isinstance(count, int) or count < 1:
            raise SdfnetError(f"{path}: family '{name}' count must be a positive integer")
    samp = raw.pop("sampling", {})
    try:
        return Recipe(families=fams, sampling=config_from_dict(SampleConfig, samp), name=raw.pop("name", path.stem), **raw)
    except (TypeError, SdfnetError) as e:
        raise SdfnetError(f"{path}: {e}") from None


def _split(count: int, test_fraction: float) -> list[str]:
    n_test = int(round(count * test_fraction))
    if count > 1 and test_fraction > 0:
        n_test = max(1, n_test)
    return ["train"] * (count - n_test) + ["test"] * n_test


def generate_dataset(recipe: Recipe, out: str | Path, progress: Callable | None = None) -> dict:
    """Build every shape of ``recipe`` as a manifold3d solid and write meshes + manifest.

    Returns the manifest dict (also written to ``out/dataset.json``).
    """
    out = Path(out)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    shapes = []
    jobs = [(fam, i, split) for fam, count in recipe.families.items()
            for i, split in enumerate(_split(count, recipe.test_fraction))]
    for k, (fam, i, split) in enumerate(jobs):
        s = make_shape(fam, shape_seed(recipe.seed, fam, i), recipe.segments)
        sid = f"{fam}_{i:03d}"
        write_mesh(out / "meshes" / f"{sid}.ply", s.vertices, s.faces)
        shapes.append({"id": sid, "family": fam, "index": i, "seed": s.seed, "draws": s.draws,
                       "split": split, "params": s.params, "faces": int(len(s.faces)),
                       "mesh": f"meshes/{sid}.ply"})
        if progress:
            progress(k + 1, len(jobs), sid)
    manifest = {
        "format": "sdfnet-dataset/1",
        "frame": {"up": "+y", "floor_y": FLOOR_Y, "bounds": FRAME_BOUNDS.tolist(),
                  "units": "frame units (1 = half the side of the [-1,1]^3 frame cube)",
                  "normalisation": "none: every family is built in this frame; no per-shape scaling"},
        "recipe": dataclasses.asdict(recipe),
        "versions": versions(),
        "shapes": shapes,
    }
    write_json(out / MANIFEST, manifest)
    return manifest


def read_manifest(dataset_dir: str | Path) -> dict:
    """The manifest of a dataset directory, checked."""
    path = Path(dataset_dir) / MANIFEST
    if not path.is_file():
        raise SdfnetError(f"{dataset_dir}: not a dataset directory (no {MANIFEST}); run `sdfnet generate` first")
    m = read_json(path)
    if m.get("format") != "sdfnet-dataset/1" or "shapes" not in m:
        raise SdfnetError(f"{path}: not an sdfnet dataset manifest")
    return m


def _sample_one(args) -> tuple[str, dict]:
    mesh_path, out_path, cfg, seed, sid = args
    from sdfnet.files import load_mesh

    s = sample_mesh(load_mesh(mesh_path), cfg, seed, bounds=FRAME_BOUNDS, name=str(mesh_path))
    save_samples(out_path, s)
    return sid, {"mesh_report": dataclasses.asdict(s["report"]), "sign": s["sign"],
                 "samples": f"samples/{sid}.npz", "points": int(len(s["sdf"]))}


def sample_dataset(dataset_dir: str | Path, cfg: SampleConfig | None = None, workers: int | None = None,
                   shard: tuple[int, int] = (0, 1), progress: Callable | None = None) -> dict:
    """Sample every mesh of a dataset (or shard ``i`` of ``n``) into ``samples/<id>.npz``.

    Samples use the dataset frame box, so Gaussian scales are the same for every shape. Meshes are
    processed in a process pool (``workers`` defaults to the CPU count). The manifest records each
    shape's mesh report and sign mode.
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
    jobs = [(dataset_dir / s["mesh"], dataset_dir / "samples" / f"{s['id']}.npz", cfg, s["seed"], s["id"])
            for s in todo]
    workers = workers or os.cpu_count() or 1
    results = {}
    serial = workers == 1 or len(jobs) == 1
    with contextlib.nullcontext() if serial else ProcessPoolExecutor(workers) as pool:
        for k, (sid, info) in enumerate((map if serial else pool.map)(_sample_one, jobs)):
            results[sid] = info
            if progress:
                progress(k + 1, len(jobs), sid)
    manifest = read_manifest(dataset_dir)  # re-read: other shards may have written meanwhile
    for s in manifest["shapes"]:
        if s["id"] in results:
            s.update(results[s["id"]])
    manifest["sampling"] = dataclasses.asdict(cfg)
    write_json(dataset_dir / MANIFEST, manifest)
    return manifest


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

    def __post_init__(self):
        if not self.families:
            self.families = [i.rsplit("_", 1)[0] for i in self.ids]
        if not self.dataset_id:
            h = hashlib.sha256("\n".join(self.ids).encode())
            h.update(np.ascontiguousarray(self.points, np.float32).tobytes())
            h.update(np.ascontiguousarray(self.sdf, np.float32).tobytes())
            self.dataset_id = h.hexdigest()


def load_samples(dataset_dir: str | Path, split: str = "train") -> SampleSet:
    """Read every shape's samples of ``split`` once into one array (no file access while training)."""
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
        except Exception as e:
            raise SdfnetError(f"{path}: cannot read samples ({type(e).__name__}: {e})") from None
        if p.ndim != 2 or p.shape[1] != 3 or d.shape != (len(p),) or not (np.isfinite(p).all() and np.isfinite(d).all()):
            raise SdfnetError(f"{path}: samples must be finite points (n,3) and sdf (n,)")
        pts.append(p)
        sdf.append(d)
    n = min(len(p) for p in pts)
    return SampleSet([s["id"] for s in shapes], np.stack([p[:n] for p in pts]), np.stack([d[:n] for d in sdf]),
                     [s["family"] for s in shapes])
