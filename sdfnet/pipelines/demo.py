"""``sdfnet demo``: a depth capture reconstructed with the shipped prior first (no training),
then generate, sample, train a small prior, scan a held-out shape, reconstruct, score and
render it, end to end.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import PRESETS, DemoConfig, ExtractConfig, ScanConfig, TrainConfig
from sdfnet.frame import FLOOR_Y
from sdfnet.data.dataset import generate_dataset, load_recipe, load_samples, sample_dataset
from sdfnet.errors import SdfnetError
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.io import load_cloud, load_mesh, versions, write_json
from sdfnet.pipelines.reconstruct import reconstruct
from sdfnet.prior.shipped import resolve_prior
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


def shipped_capture(out: Path, data: Path, shape: dict, cfg: DemoConfig, log: Callable[[str], None]) -> dict:
    """The shipped prior on what a user holds: a depth capture (``out/capture.png`` and its
    Open3D camera file) of the generated ``shape`` at its real size (``data/<metric_mesh>``:
    metres, on the floor y = 0) from ``cfg.viewpoint`` (canonical units, moved with the shape),
    reconstructed with ``--pose auto`` (``out/shipped.ply``, in the capture's frame), scored
    against the metric mesh and rendered (``out/shipped.png``). Returns the summary's entry."""
    metric = data / shape["metric_mesh"]
    eye = (np.asarray(cfg.viewpoint) - [0.0, FLOOR_Y, 0.0]) * shape["metres_per_unit"]
    seen = scan_file(metric, eye, out / "capture.png", ScanConfig(floor=True, seed=cfg.seed))
    ckpt, prior = resolve_prior(None)
    rep = reconstruct(ckpt, out / "capture.png", out / "shipped.ply", device=cfg.device,
                      extract_cfg=ExtractConfig(resolution=cfg.resolution), log=lambda s: log("      " + s))
    pred, gt = load_mesh(out / "shipped.ply"), load_mesh(metric)
    scores = evaluate_meshes(pred, gt)
    render([(pred.vertices, pred.faces)], [seen[seen[:, 1] > 0.01 * shape["height_m"]]], screenshot=out / "shipped.png",
           scalars=[distance_to(gt, pred.vertices)],
           titles=[f"{shape['id']}: the shipped prior from one depth capture (colour = error, m)"])
    log(f"      {shape['id']} at {shape['height_m']:.2f} m: F@1% {scores['fscore@0.01']:.3f}, fitted "
        f"{rep['pose']['size']['height_m']:.2f} m tall, {rep['seconds']['total']:.0f} s, no training")
    return {"shape": shape["id"], "scores": scores, "prior": prior, "reconstruct": rep}


def demo(out: str | Path, cfg: DemoConfig = DemoConfig(), log: Callable[[str], None] = print) -> dict:
    """generate → the shipped prior on a depth capture → sample → train → scan a held-out shape
    → reconstruct → evaluate → render.

    Writes ``out/data/``, ``out/capture.png`` (+ ``capture.json``), ``out/shipped.ply`` and
    ``.png``, ``out/run/``, ``out/reconstruction.ply``, ``out/reconstruction.png``,
    ``out/scan.ply`` (+ ``scan.json``) and ``out/summary.json``. Returns the summary.
    """

    out = Path(out)
    timings = {}
    t0 = time.perf_counter()
    recipe = load_recipe(recipe_path(cfg.recipe))
    recipe = dataclasses.replace(recipe, seed=recipe.seed + cfg.seed)
    log(f"[1/7] generating {sum(recipe.families.values())} shapes ({', '.join(recipe.families)})")
    manifest = generate_dataset(recipe, out / "data")
    timings["generate"] = time.perf_counter() - t0
    target = [s for s in manifest["shapes"] if s["split"] == "test"][0]
    t0 = time.perf_counter()
    log(f"[2/7] a depth capture of {target['id']} at its real size, reconstructed with the shipped prior")
    first = shipped_capture(out, out / "data", target, cfg, log)
    timings["shipped"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log("[3/7] sampling signed distances (libigl)")
    sample_dataset(out / "data")
    timings["sample"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log(f"[4/7] training a small prior of your own for {cfg.epochs} epochs")
    samples = load_samples(out / "data", "train")
    # the demo rebuilds its whole folder: a run left by an earlier demo there is replaced
    train(samples, out / "run", PRESETS["small"], TrainConfig(epochs=cfg.epochs, seed=cfg.seed, device=cfg.device),
          extra={"dataset": str(out / "data")}, force=True)
    timings["train"] = time.perf_counter() - t0
    gt_path = out / "data" / target["mesh"]
    log(f"[5/7] scanning held-out shape {target['id']} from {list(cfg.viewpoint)}")
    t0 = time.perf_counter()
    scan_file(gt_path, np.array(cfg.viewpoint), out / "scan.ply", ScanConfig(points=cfg.scan_points, seed=cfg.seed))
    timings["scan"] = time.perf_counter() - t0
    log("[6/7] reconstructing from the partial scan with your prior")
    rep = reconstruct(out / "run", out / "scan.ply", out / "reconstruction.ply",
                      extract_cfg=ExtractConfig(resolution=cfg.resolution), pose="given",
                      device=cfg.device, log=lambda s: log("      " + s))
    timings["reconstruct"] = rep["seconds"]["total"]
    log("[7/7] scoring against the ground truth and rendering")
    t0 = time.perf_counter()
    scores = _score_and_render(out, gt_path, target["id"])
    timings["evaluate"] = time.perf_counter() - t0
    summary = {"shape": target["id"], "family": target["family"], "scores": scores, "shipped": first,
               "timings_s": timings, "reconstruct": rep, "config": dataclasses.asdict(cfg),
               "versions": versions(), "files": {k: str(out / v) for k, v in {
                   "dataset": "data", "capture": "capture.png", "shipped_mesh": "shipped.ply", "run": "run",
                   "scan": "scan.ply", "mesh": "reconstruction.ply", "png": "reconstruction.png"}.items()}}
    write_json(out / "summary.json", summary)
    log(f"done: {target['id']}  chamfer-L1 {scores['chamfer_l1']:.4f}  F@1% {scores['fscore@0.01']:.3f}  "
        f"F@2% {scores['fscore@0.02']:.3f}  NC {scores['normal_consistency']:.3f}  "
        f"({sum(timings.values()):.0f} s)  -> {out / 'summary.json'}")
    return summary


def _score_and_render(out: Path, gt_path: Path, shape_id: str) -> dict:
    """``out/reconstruction.ply`` scored against ``gt_path`` and rendered with ``out/scan.ply``."""
    pred, gt = load_mesh(out / "reconstruction.ply"), load_mesh(gt_path)
    scores = evaluate_meshes(pred, gt)
    render([(pred.vertices, pred.faces)], [load_cloud(out / "scan.ply")[0]], screenshot=out / "reconstruction.png",
           scalars=[distance_to(gt, pred.vertices)], titles=[f"{shape_id}: reconstruction (colour = error) + scan"])
    return scores
