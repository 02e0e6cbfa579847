"""End-to-end functions the CLI verbs wrap: reconstruct a cloud with a trained run, and the demo.

Imports every stage; nothing imports it but the CLI.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sdfnet.config import DemoConfig, ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.extract import extract_mesh
from sdfnet.files import load_cloud, load_mesh, versions, write_json, write_mesh
from sdfnet.infer import build_constraints, fit_latent, prepare_cloud
from sdfnet.model import LatentField, resolve_device
from sdfnet.scan import read_viewpoint
from sdfnet.shapes import FRAME_BOUNDS
from sdfnet.train import decoder_from_checkpoint, load_checkpoint


def reconstruct(run_dir: str | Path, cloud_path: str | Path, out: str | Path,
                viewpoint: np.ndarray | None = None, infer_cfg: InferConfig = InferConfig(),
                extract_cfg: ExtractConfig = ExtractConfig(), device: str = "auto",
                log: Callable[[str], None] | None = None) -> dict:
    """Fit a fresh latent code to the cloud at ``cloud_path`` (dataset frame) with the frozen
    decoder of ``run_dir`` and write the extracted mesh to ``out``.

    The viewpoint comes from ``viewpoint`` or, if None, from the scan's side-car file; without
    one only the surface constraints are used (weaker: nothing says which side is empty).
    Returns a report: settings, per-stage seconds, decoder queries, code and loss.
    """
    out = Path(out)
    t = {"total": time.perf_counter()}
    t0 = time.perf_counter()
    state = load_checkpoint(run_dir)
    dev = resolve_device(device)
    decoder, codes = decoder_from_checkpoint(state, dev)
    train_cfg = json.loads(state["train_config"])
    infer_cfg = dataclasses.replace(infer_cfg, clamp=train_cfg.get("clamp", infer_cfg.clamp))
    cloud, normals = load_cloud(cloud_path)
    n_in = len(cloud)
    if normals is not None and len(np.unique(cloud, axis=0)) != len(cloud):
        normals = None
    cloud = prepare_cloud(cloud, infer_cfg, str(cloud_path))
    if normals is not None and len(normals) != len(cloud):
        normals = None
    lo, hi = FRAME_BOUNDS
    outside = ((cloud < lo - 0.5) | (cloud > hi + 0.5)).any(1).mean()
    if outside > 0.5:
        raise SdfnetError(f"{cloud_path}: {outside:.0%} of the points lie far outside the dataset frame "
                          f"{FRAME_BOUNDS.tolist()}; reconstruct expects clouds in the frame the model was trained in")
    if viewpoint is None:
        viewpoint = read_viewpoint(cloud_path)
    warnings = []
    if viewpoint is None:
        warnings.append("no viewpoint given or recorded: fitting surface points only (weaker; pass --viewpoint)")
    seconds = {"load": time.perf_counter() - t0}
    t0 = time.perf_counter()
    cons = build_constraints(cloud, viewpoint, infer_cfg, normals)
    seconds["constraints"] = time.perf_counter() - t0
    init = codes.mean(0) if infer_cfg.init == "mean" else torch.zeros(codes.shape[1])
    code, fit = fit_latent(decoder, cons, init, infer_cfg)
    seconds["optimise"] = fit["seconds"]
    field = LatentField(decoder, code)
    res = extract_mesh(field, FRAME_BOUNDS, extract_cfg)
    seconds["extract"] = res.seconds
    t0 = time.perf_counter()
    write_mesh(out, res.vertices, res.faces)
    seconds["write"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t["total"]
    report = {
        "run": str(run_dir), "cloud": str(cloud_path), "out": str(out), "points_in": n_in,
        "points_used": len(cloud), "viewpoint": None if viewpoint is None else [float(x) for x in viewpoint],
        "infer": dataclasses.asdict(infer_cfg), "extract": dataclasses.asdict(extract_cfg),
        "iters_run": fit["iters"], "final_loss": fit["final_loss"], "constraints": fit["constraints"],
        "decoder_queries": res.queries, "dense_queries": res.dense_queries,
        "vertices": len(res.vertices), "faces": len(res.faces), "seconds": seconds,
        "device": str(dev), "warnings": warnings, "versions": versions(),
    }
    if log:
        for w in warnings:
            log(f"warning: {w}")
        log("  ".join(f"{k} {v:.2f}s" for k, v in seconds.items()))
    return report




def recipe_path(name_or_path: str) -> Path:
    """``demo`` -> ``datasets/demo.toml`` (of the working directory or the source tree); a
    ``.toml`` path is returned as is."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        return p
    for root in (Path.cwd(), Path(__file__).resolve().parent.parent):
        if (root / "datasets" / f"{name_or_path}.toml").is_file():
            return root / "datasets" / f"{name_or_path}.toml"
    raise SdfnetError(f"unknown recipe '{name_or_path}' (give a path to a .toml file)")


def demo(out: str | Path, cfg: DemoConfig = DemoConfig(), log: Callable[[str], None] = print) -> dict:
    """generate → sample → train → scan a held-out shape → reconstruct → evaluate → render.

    Writes ``out/data/``, ``out/run/``, ``out/reconstruction.ply``, ``out/reconstruction.png``,
    ``out/scan.ply`` (+ ``scan.json``) and ``out/summary.json``. Returns the summary.
    """
    from sdfnet.data import generate_dataset, load_recipe, load_samples, read_manifest, sample_dataset
    from sdfnet.metrics import evaluate_meshes
    from sdfnet.model import PRESETS
    from sdfnet.config import ScanConfig
    from sdfnet.scan import scan_file
    from sdfnet.config import TrainConfig
    from sdfnet.train import train
    from sdfnet.viz import render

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
    train(samples, out / "run", PRESETS["small"], TrainConfig(epochs=cfg.epochs, seed=cfg.seed, device=cfg.device),
          extra={"dataset": str(out / "data")})
    timings["train"] = time.perf_counter() - t0
    test = [s for s in read_manifest(out / "data")["shapes"] if s["split"] == "test"]
    target = test[0]
    gt_path = out / "data" / target["mesh"]
    log(f"[4/6] scanning held-out shape {target['id']} from {list(cfg.viewpoint)}")
    t0 = time.perf_counter()
    scan_file(gt_path, np.array(cfg.viewpoint), out / "scan.ply", ScanConfig(points=cfg.scan_points, seed=cfg.seed))
    timings["scan"] = time.perf_counter() - t0
    log("[5/6] reconstructing from the partial scan")
    rep = reconstruct(out / "run", out / "scan.ply", out / "reconstruction.ply",
                      extract_cfg=ExtractConfig(resolution=cfg.resolution),
                      device=cfg.device, log=lambda s: log("      " + s))
    timings["reconstruct"] = rep["seconds"]["total"]
    log("[6/6] scoring against the ground truth and rendering")
    t0 = time.perf_counter()
    pred, gt = load_mesh(out / "reconstruction.ply"), load_mesh(gt_path)
    scores = evaluate_meshes(pred, gt)
    from scipy.spatial import cKDTree

    err = cKDTree(gt.sample(20000)).query(pred.vertices)[0]
    from sdfnet.files import load_cloud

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
