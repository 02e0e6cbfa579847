"""``sdfnet demo``: generate, sample, train a small prior, scan a held-out shape, reconstruct,
score and render it, end to end.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import PRESETS, DemoConfig, ExtractConfig, ScanConfig, TrainConfig
from sdfnet.data.dataset import generate_dataset, load_recipe, load_samples, sample_dataset
from sdfnet.errors import SdfnetError
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.io import load_cloud, load_mesh, versions, write_json
from sdfnet.pipelines.reconstruct import reconstruct
from sdfnet.prior.train import train
from sdfnet.sensing.scan import scan_file
from sdfnet.viz import distance_to, render


def recipe_path(name_or_path: str) -> Path:
    """``demo`` -> ``datasets/demo.toml`` (of the working directory or the source tree); a
    ``.toml`` path is returned as is."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        return p
    for root in (Path.cwd(), Path(__file__).resolve().parents[2]):  # the repo root of a source checkout
        if (root / "datasets" / f"{name_or_path}.toml").is_file():
            return root / "datasets" / f"{name_or_path}.toml"
    raise SdfnetError(f"unknown recipe '{name_or_path}' (give a path to a .toml file)")


def demo(out: str | Path, cfg: DemoConfig = DemoConfig(), log: Callable[[str], None] = print) -> dict:
    """generate → sample → train → scan a held-out shape → reconstruct → evaluate → render.

    Writes ``out/data/``, ``out/run/``, ``out/reconstruction.ply``, ``out/reconstruction.png``,
    ``out/scan.ply`` (+ ``scan.json``) and ``out/summary.json``. Returns the summary.
    """

    out = Path(out)
    timings = {}
    t0 = time.perf_counter()
    recipe = load_recipe(recipe_path(cfg.recipe))
    recipe = dataclasses.replace(recipe, seed=recipe.seed + cfg.seed)
    log(f"[1/6] generating {sum(recipe.families.values())} shapes ({', '.join(recipe.families)})")
    generate_dataset(recipe, out / "data")
    timings["generate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log("[2/6] sampling signed distances (libigl)")
    manifest = sample_dataset(out / "data")
    timings["sample"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log(f"[3/6] training the auto-decoder for {cfg.epochs} epochs")
    samples = load_samples(out / "data", "train")
    # the demo rebuilds its whole folder: a run left by an earlier demo there is replaced
    train(samples, out / "run", PRESETS["small"], TrainConfig(epochs=cfg.epochs, seed=cfg.seed, device=cfg.device),
          extra={"dataset": str(out / "data")}, force=True)
    timings["train"] = time.perf_counter() - t0
    test = [s for s in manifest["shapes"] if s["split"] == "test"]
    target = test[0]
    gt_path = out / "data" / target["mesh"]
    log(f"[4/6] scanning held-out shape {target['id']} from {list(cfg.viewpoint)}")
    t0 = time.perf_counter()
    scan_file(gt_path, np.array(cfg.viewpoint), out / "scan.ply", ScanConfig(points=cfg.scan_points, seed=cfg.seed))
    timings["scan"] = time.perf_counter() - t0
    log("[5/6] reconstructing from the partial scan")
    rep = reconstruct(out / "run", out / "scan.ply", out / "reconstruction.ply",
                      extract_cfg=ExtractConfig(resolution=cfg.resolution), pose="given",
                      device=cfg.device, log=lambda s: log("      " + s))
    timings["reconstruct"] = rep["seconds"]["total"]
    log("[6/6] scoring against the ground truth and rendering")
    t0 = time.perf_counter()
    pred, gt = load_mesh(out / "reconstruction.ply"), load_mesh(gt_path)
    scores = evaluate_meshes(pred, gt)
    err = distance_to(gt, pred.vertices)
    render([(pred.vertices, pred.faces)], [load_cloud(out / "scan.ply")[0]], screenshot=out / "reconstruction.png",
           scalars=[err], titles=[f"{target['id']}: reconstruction (colour = error) + scan"])
    timings["evaluate"] = time.perf_counter() - t0
    summary = {"shape": target["id"], "family": target["family"], "scores": scores,
               "timings_s": timings, "reconstruct": rep, "config": dataclasses.asdict(cfg),
               "versions": versions(), "files": {k: str(out / v) for k, v in {
                   "dataset": "data", "run": "run", "scan": "scan.ply", "mesh": "reconstruction.ply",
                   "png": "reconstruction.png"}.items()}}
    write_json(out / "summary.json", summary)
    log(f"done: {target['id']}  chamfer-L1 {scores['chamfer_l1']:.4f}  F@1% {scores['fscore@0.01']:.3f}  "
        f"F@2% {scores['fscore@0.02']:.3f}  NC {scores['normal_consistency']:.3f}  "
        f"({sum(timings.values()):.0f} s)  -> {out / 'summary.json'}")
    return summary
