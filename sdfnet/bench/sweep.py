"""Speed against error: reconstruct held-out scans with a sweep of settings and with classical
baselines, score everything the same way, and hand the rows to ``sdfnet.report`` to write.

Everything that can be refused (the run, the recipe, a stale ``out/data``) is checked before
any shape is generated; the dataset is built beside ``out/data`` and renamed onto it complete.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

from sdfnet.eval.baselines import METHODS as CLASSICAL, reconstruct_classical
from sdfnet.config import BenchConfig, EncoderConfig, ExtractConfig, InferConfig, Recipe, ScanConfig, TrainConfig
from sdfnet.data.dataset import MANIFEST, generate_dataset, load_recipe, load_samples, read_manifest, sample_dataset
from sdfnet.errors import SdfnetError
from sdfnet.geometry.extract import extract_mesh
from sdfnet.io import load_mesh
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.prior.model import TrainedModel
from sdfnet.pipelines.cloud import deepsdf_protocol, reconstruct_cloud
from sdfnet.pipelines.budget import plan_budget
from sdfnet.pipelines.demo import recipe_path
from sdfnet.bench.report import RECALL_POINTS, METRICS, GalleryRow, render_gallery, write_results, write_scene_results
from sdfnet.sensing.scan import scan_mesh
from sdfnet.frame import FRAME_BOUNDS

if TYPE_CHECKING:
    import trimesh

GALLERY_ROWS = 4
"""Shapes shown in gallery.png: four rows of four 250 px panels keep it one square page."""


def quick_config(cfg: BenchConfig) -> BenchConfig:
    """The ``--quick`` variant of a config."""
    return dataclasses.replace(cfg, recipe="demo" if cfg.recipe == "standard" else cfg.recipe, shapes=3,
                               viewpoints=1, resolutions=(64, 128), oracle_shapes=2, epochs=cfg.epochs or 600,
                               encoder_steps=cfg.encoder_steps or 1500)


def viewpoints(n: int, radius: float = 2.6) -> list[np.ndarray]:
    """``n`` camera positions ``(3,)`` around the frame, above the floor, looking at the centre.

    ``radius`` 2.6 keeps the camera outside the frame cube's corners (sqrt(3) from the centre)
    with room for the whole shape in view."""
    out = []
    for k in range(n):
        a = np.deg2rad(35 + 360 * k / max(n, 1))
        out.append(np.array([np.sin(a) * radius * 0.8, radius * 0.5, np.cos(a) * radius * 0.8]))
    return out


def pick_shapes(shapes: list[dict], n: int) -> list[dict]:
    """Round-robin over families so every family is represented."""
    by_fam: dict[str, list] = {}
    for s in shapes:
        by_fam.setdefault(s["family"], []).append(s)
    out, k = [], 0
    while len(out) < min(n, len(shapes)):
        for fam in by_fam.values():
            if k < len(fam) and len(out) < n:
                out.append(fam[k])
        k += 1
    return out


def _trimesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    import trimesh

    return trimesh.Trimesh(vertices, faces, process=False)


def _has_dataset(data: Path) -> bool:
    """Whether ``data`` holds a finished dataset; one-line error for a directory that is not one
    (left half-built by an older version, or someone else's), which bench will not overwrite."""
    if (data / MANIFEST).is_file() and (data / "samples").is_dir():
        return True
    if data.exists():
        raise SdfnetError(f"{data}: exists but is not a sampled dataset (no {MANIFEST} or samples/): "
                          "remove it or choose another --out")
    return False


def build_dataset(data: Path, recipe: Recipe, log: Callable[[str], None]) -> None:
    """Generate and sample ``recipe`` into a temporary sibling of ``data``, renamed onto
    ``data`` only once complete: a failure or an interrupt leaves no half-built dataset."""
    log(f"generating and sampling {sum(recipe.families.values())} shapes ({recipe.name})")
    data.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{data.name}.partial-", dir=data.parent))
    try:
        generate_dataset(recipe, tmp)
        sample_dataset(tmp)
        tmp.rename(data)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # gone already when the rename succeeded


def train_default(run: Path, data: Path, cfg: BenchConfig, log: Callable[[str], None]) -> Path:
    """Train the default (small) model on ``data`` into ``run``, resuming a checkpoint there."""
    from sdfnet.config import PRESETS
    from sdfnet.prior.train import train  # only here: reconstruction itself never needs the trainer

    tcfg = TrainConfig(seed=cfg.seed)
    if cfg.epochs:
        tcfg = dataclasses.replace(tcfg, epochs=cfg.epochs)
    from sdfnet.prior.encoder import train_encoder

    log(f"training the default model ({tcfg.epochs} epochs, then its encoder)")
    samples = load_samples(data)
    train(samples, run, PRESETS["small"], tcfg, resume=True, extra={"dataset": str(data)})
    enc = EncoderConfig(steps=cfg.encoder_steps) if cfg.encoder_steps else EncoderConfig()
    train_encoder(run, samples, enc, log=log)
    return run


def score(shape: dict, view: int, gt: trimesh.Trimesh, method: str, setting: str, mesh: trimesh.Trimesh | None,
          seconds: float, **extra) -> dict:
    """A result row (see ``sdfnet.report``): ``mesh`` (None: the method failed) scored against ``gt``."""
    m = evaluate_meshes(mesh, gt)
    return {"shape": shape["id"], "family": shape["family"], "viewpoint": view, "method": method,
            "setting": setting, **{k: m[k] for k in METRICS}, "seconds": seconds, **extra}


@dataclasses.dataclass
class Scan:
    """One benchmark input: a held-out shape's ground truth scanned from viewpoint ``view``."""
    shape: dict
    """Its manifest entry."""
    view: int
    viewpoint: np.ndarray
    """(3,) float, dataset frame."""
    gt: trimesh.Trimesh
    cloud: np.ndarray
    """(n, 3) float, dataset frame."""

    def row(self, method: str, setting: str, mesh: trimesh.Trimesh | None, seconds: float, **extra) -> dict:
        return score(self.shape, self.view, self.gt, method, setting, mesh, seconds, **extra)


def ours(model: TrainedModel, scan: Scan, infer_cfg: InferConfig, extract_cfg: ExtractConfig
         ) -> tuple[trimesh.Trimesh, float, int, dict]:
    """Our reconstruction of a scan: ``(mesh, seconds, decoder queries, info)``."""
    t0 = time.perf_counter()
    res, info = reconstruct_cloud(model, scan.cloud, scan.viewpoint, infer_cfg, extract_cfg, name=scan.shape["id"])
    return _trimesh(res.vertices, res.faces), time.perf_counter() - t0, res.queries, info


def ours_sweep(model: TrainedModel, scan: Scan, cfg: BenchConfig) -> tuple[list[dict], trimesh.Trimesh]:
    """Rows for every (iterations, resolution) of the sweep, and the mesh of the largest (for the
    gallery); a run with an encoder sweeps both starts: ``ours`` (the encoder's, the default)
    and ``ours-best`` (the best training codes')."""
    rows, best = [], None
    inits = [("ours", "auto")] + ([("ours-best", "best")] if model.encoder is not None else [])
    for method, init in inits:
        base = InferConfig(seed=cfg.seed, init=init)
        for iters in cfg.iters:
            for res in cfg.resolutions:
                mesh, sec, queries, _ = ours(model, scan, dataclasses.replace(base, iters=iters),
                                             ExtractConfig(resolution=res))
                rows.append(scan.row(method, f"it{iters}-r{res}", mesh, sec, queries=queries))
                if method == "ours" and (iters, res) == (max(cfg.iters), max(cfg.resolutions)):
                    best = mesh
    return rows, best


def ours_budget(model: TrainedModel, scan: Scan, cfg: BenchConfig) -> dict:
    """The row of ``--budget`` mode: planning (it measures speeds now) counts in its seconds."""
    t0 = time.perf_counter()
    base = InferConfig(seed=cfg.seed)
    infer_cfg, extract_cfg, plan = plan_budget(model.decoder, cfg.budget, base, ExtractConfig())
    mesh, _, queries, _ = ours(model, scan, infer_cfg, extract_cfg)
    return scan.row("ours-budget", f"{cfg.budget:g}s", mesh, time.perf_counter() - t0, queries=queries,
                    chosen=f"it{plan['iters']}-r{plan['resolution']}")


def classical(scan: Scan, log: Callable[[str], None]) -> tuple[list[dict], trimesh.Trimesh | None]:
    """Rows of every classical baseline, and the screened-Poisson mesh (None if it failed)."""
    rows, meshes = [], {}
    for method in CLASSICAL:
        try:
            v, f, sec = reconstruct_classical(scan.cloud, scan.viewpoint, method)
            meshes[method] = _trimesh(v, f)
        except Exception as e:  # a baseline failing on a cloud is a result (worst scores), not a crash
            log(f"    {method} failed: {e}")
            meshes[method], sec = None, float("nan")
        rows.append(scan.row(method, "default", meshes[method], sec))
    return rows, meshes.get("poisson")


def deepsdf(model: TrainedModel, scan: Scan, quick: bool, log: Callable[[str], None]) -> dict:
    """The row of DeepSDF's own protocol (800 iterations, dense 256^3 grid) with our decoder.

    ``quick`` meshes at 128^3 and adds 7x that extraction's time: 256^3 is 8x the queries and
    would take minutes."""
    infer_cfg, extract_cfg = deepsdf_protocol()
    if quick:
        extract_cfg = dataclasses.replace(extract_cfg, resolution=128)
    log("    DeepSDF protocol (800 iterations, dense grid) ...")
    mesh, sec, queries, info = ours(model, scan, infer_cfg, extract_cfg)
    if quick:
        return scan.row("deepsdf", "800it-dense128 (256 time extrapolated x8)", mesh,
                        sec + info["seconds"]["extract"] * 7, queries=queries)
    return scan.row("deepsdf", "800it-dense256", mesh, sec, queries=queries)


def oracle(model: TrainedModel, data: Path, manifest: dict, cfg: BenchConfig) -> list[dict]:
    """Training shapes meshed from their own training code: the prior's error without inference's."""
    res_max = max(cfg.resolutions)
    rows = []
    for shape in pick_shapes([s for s in manifest["shapes"] if s["split"] == "train"], cfg.oracle_shapes):
        if shape["id"] not in model.shape_ids:
            continue
        gt = load_mesh(data / shape["mesh"])
        t0 = time.perf_counter()
        res = extract_mesh(model.field(model.code_of(shape["id"])), FRAME_BOUNDS, ExtractConfig(resolution=res_max))
        rows.append(score(shape, -1, gt, "oracle", f"train code, r{res_max}", _trimesh(res.vertices, res.faces),
                          time.perf_counter() - t0))
    return rows


def scans(data: Path, manifest: dict, cfg: BenchConfig) -> Iterator[tuple[int, int, Scan]]:
    """Yield ``(k, n, Scan)``: every view of each of the ``n`` held-out shapes benchmarked (``k``: its index)."""
    tests = pick_shapes([s for s in manifest["shapes"] if s["split"] == "test"], cfg.shapes)
    if not tests:
        raise SdfnetError(f"{data}: no held-out shapes to benchmark")
    for k, shape in enumerate(tests):
        gt = load_mesh(data / shape["mesh"])
        for vi, vp in enumerate(viewpoints(cfg.viewpoints)):
            cloud = scan_mesh(gt, vp, ScanConfig(points=cfg.scan_points, seed=cfg.seed + vi))
            yield k, len(tests), Scan(shape, vi, vp, gt, cloud)


# ---------------------------------------------------------------------------- the scene section

SCENE_CAPTURE = (640, 480)
"""The scene section's depth captures: VGA, a common depth sensor's size, at which a 10 cm mug
3-4 m away still shows about 200 pixels."""

VISIBLE_DISTANCE = 0.005
"""A capture pixel belongs to the object whose mesh is nearest, within 5 mm (the scan is exact)."""


def visible_counts(points: np.ndarray, meshes: list) -> np.ndarray:
    """``(k,)`` of ``points (n, 3)``, how many lie on each of ``meshes`` (nearest, within
    ``VISIBLE_DISTANCE``)."""
    from sdfnet.geometry.distance import MeshSDF

    if not meshes:
        return np.zeros(0, int)
    d = np.stack([np.abs(MeshSDF(m.vertices, m.faces)(points)) for m in meshes], 1)
    near = d.min(1) < VISIBLE_DISTANCE
    return np.bincount(d.argmin(1)[near], minlength=len(meshes))


def single_object(model: TrainedModel, mesh, viewpoint, scan_cfg: ScanConfig) -> tuple[float, float]:
    """``(F@1 %, seconds)`` of ``mesh`` captured alone from ``viewpoint`` (floor in view) and
    reconstructed with ``--pose auto``: the single-object posed result a scene's objects are
    compared with."""
    from sdfnet.config import CaptureConfig
    from sdfnet.pipelines.capture import reconstruct_capture
    from sdfnet.sensing.scan import scan_depth

    depth, cam = scan_depth(mesh, viewpoint, scan_cfg)
    t0 = time.perf_counter()
    res, _ = reconstruct_capture(model, depth, cam, CaptureConfig(), InferConfig(), ExtractConfig(), "single",
                                 pose="auto")
    seconds = time.perf_counter() - t0
    return evaluate_meshes(_trimesh(res.vertices, res.faces), mesh, iou=False)["fscore@0.01"], seconds


def bench_scene(model: TrainedModel, scene_json: Path, work: Path, singles: int) -> dict:
    """One scene of the scene section: its capture from its own viewpoint (``SCENE_CAPTURE``,
    floor in view, extrinsic into the scene's frame), the map (``pipelines.scene.reconstruct_scene``,
    defaults), its evaluation, and the ``singles`` largest visible objects captured alone.
    Returns the scene's figures, ``objects`` (one row per true object), and its capture."""
    from sdfnet.config import CaptureConfig, EvalConfig, SceneConfig  # EvalConfig: ConvONet's 100 000 samples
    from sdfnet.pipelines.scene import evaluate_scene, reconstruct_scene, write_scene_map
    from sdfnet.sensing.scan import scan_depth
    from sdfnet.data.scenes import read_scene

    doc = read_scene(scene_json)
    meshes = [load_mesh(scene_json.parent / o["mesh"]) for o in doc["objects"]]
    scan_cfg = ScanConfig(floor=True, width=SCENE_CAPTURE[0], height=SCENE_CAPTURE[1])
    depth, cam = scan_depth(load_mesh(scene_json.parent / doc["mesh"]), doc["viewpoint"], scan_cfg)
    visible = visible_counts(cam.back_project(depth, np.isfinite(depth)), meshes)
    t0 = time.perf_counter()
    results, info = reconstruct_scene(model, depth, cam, CaptureConfig(), InferConfig(), ExtractConfig(),
                                      SceneConfig(), name=doc["id"])
    seconds = time.perf_counter() - t0
    map_dir = work / doc["id"]
    write_scene_map(map_dir, results, info)
    ev = evaluate_scene(map_dir, scene_json, EvalConfig())
    by_true = {m["true"]: m for m in ev["matches"]}
    alone = {int(j): single_object(model, meshes[j], doc["viewpoint"], scan_cfg)
             for j in np.argsort(-visible)[:singles] if visible[j] >= RECALL_POINTS}
    nan = float("nan")
    objects = [{"scene": doc["id"], "object": j, "family": o["family"], "on_top": o["on"] is not None,
                "visible": int(visible[j]), "found": j in by_true,
                "fscore@0.01": by_true[j]["fscore@0.01"] if j in by_true else nan,
                "chamfer_l1": by_true[j]["chamfer_l1"] if j in by_true else nan,
                "fitted_family": by_true[j]["pred_family"] if j in by_true else "",
                "single_fscore@0.01": alone.get(j, (nan, nan))[0], "single_seconds": alone.get(j, (nan, nan))[1]}
               for j, o in enumerate(doc["objects"])]
    return {"id": doc["id"], "k": len(meshes), "seconds": seconds, "found": len(results),
            "invented": len(ev["invented"]), "queries": info["queries"], "query_ratio": info["query_ratio"],
            "query_ratio_coarsest": info["query_ratio_coarsest"],
            "scene_fscore@0.01": ev.get("scene", {}).get("fscore@0.01", nan),
            "scene_chamfer_l1": ev.get("scene", {}).get("chamfer_l1", nan),
            "objects": objects, "capture": (depth, cam), "map": map_dir, "truth": scene_json}


def scene_section(model: TrainedModel, recipe, singles: int, work: Path, log: Callable[[str], None] = print) -> list[dict]:
    """Every scene of the scene recipe ``recipe`` (``config.SceneRecipe``), generated into
    ``work`` and benchmarked (``bench_scene``)."""
    from sdfnet.data.scenes import generate_scenes

    manifest = generate_scenes(recipe, work / "scenes")
    scenes = []
    for entry in manifest["scenes"]:
        if not entry["objects"]:
            log(f"{entry['id']}: no objects, skipped")
            continue
        s = bench_scene(model, work / "scenes" / entry["json"], work / "maps", singles)
        log(f"{s['id']}: {s['k']} objects, {s['found']} found, {s['invented']} invented, {s['seconds']:.1f} s")
        scenes.append(s)
    return scenes


def bench(out: str | Path, cfg: BenchConfig = BenchConfig(), run: str | Path | None = None,
          log: Callable[[str], None] = print) -> list[dict]:
    """Run the benchmark and write ``out/results.csv``, ``report.md``, ``pareto.png`` and
    ``gallery.png``. Returns the result rows (one per shape x viewpoint x method x setting)."""
    out = Path(out)
    cfg = quick_config(cfg) if cfg.quick else cfg
    model = TrainedModel.load(run) if run is not None else None  # refuse a bad run before any work
    recipe = load_recipe(recipe_path(cfg.recipe))
    data = out / "data"
    if not _has_dataset(data):
        build_dataset(data, recipe, log)
    if model is None:
        run = train_default(out / "run", data, cfg, log)
        model = TrainedModel.load(run)
    manifest = read_manifest(data)
    rows: list[dict] = []
    gallery: list[GalleryRow] = []
    for k, n, scan in scans(data, manifest, cfg):
        log(f"[{k + 1}/{n}] {scan.shape['id']} view {scan.view}: {len(scan.cloud)} points")
        sweep, best = ours_sweep(model, scan, cfg)
        budget = ours_budget(model, scan, cfg)
        baselines, poisson = classical(scan, log)
        rows += [*sweep, budget, *baselines]
        if k < cfg.deepsdf_shapes and scan.view == 0:
            rows.append(deepsdf(model, scan, cfg.quick, log))
        if scan.view == 0 and len(gallery) < GALLERY_ROWS:
            gallery.append(GalleryRow(scan.shape["id"], scan.cloud, best, poisson, scan.gt))
    rows += oracle(model, data, manifest, cfg)
    write_results(out, rows, cfg, Path(run))
    render_gallery(out / "gallery.png", gallery)
    log(f"wrote {out / 'report.md'}, results.csv, pareto.png, gallery.png")
    if cfg.scenes:
        from sdfnet.data.scenes import load_scene_recipe

        recipe = dataclasses.replace(load_scene_recipe(recipe_path(cfg.scene_recipe)), scenes=cfg.scenes)
        with tempfile.TemporaryDirectory(dir=out) as tmp:
            scenes = scene_section(model, recipe, cfg.scene_singles, Path(tmp), log)
            write_scene_results(out / "scenes", scenes, f"sdfnet bench --scenes {cfg.scenes}", gallery_scene=0,
                                provenance={"recipe": dataclasses.asdict(recipe), "run": str(run)})
        log(f"wrote {out / 'scenes.md'}, scenes.csv, scenes_gallery.png")
    return rows
