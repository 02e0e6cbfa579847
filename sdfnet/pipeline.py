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
from sdfnet.infer import build_constraints, check_viewpoint, fit_latent, initial_code, prepare_cloud
from sdfnet.model import Decoder, LatentField, TrainedModel, autocast_for
from sdfnet.scan import read_viewpoint
from sdfnet.shapes import FRAME_BOUNDS


def deepsdf_protocol() -> tuple[InferConfig, ExtractConfig]:
    """DeepSDF's reconstruct.py: 800 Adam iterations x 8000 samples, lr 5e-3 dropped x0.1 at 400,
    code init N(0, 0.01^2), no early stop; dense 256^3 grid."""
    return (InferConfig(iters=800, lr=5e-3, lr_drop_at=0.5, batch=8000, init="random", patience=0),
            ExtractConfig(resolution=256, method="dense"))


def plan_budget(decoder: Decoder, budget_s: float, infer_cfg: InferConfig, extract_cfg: ExtractConfig,
                n_constraints: int = 12_000) -> tuple[InferConfig, ExtractConfig, dict]:
    """Choose iterations and resolution that fit ``budget_s`` seconds, from speeds measured now.

    Measures one optimisation step (forward + backward of ``batch`` points) and one batch of
    extraction queries, models the sparse extraction's queries as ``(R/8)^3 + 12 R^2`` (what
    it costs on our families) plus marching cubes at 4e-8 s per grid point, and takes the
    setting that scores best on ``2 min(iters/300, 1) + min(R/128, 1)`` within 85 % of the
    budget: in ``sdfnet bench`` error fell 2.4x from 50 to 300 iterations but barely moved from
    resolution 64 to 128, so iterations come first.
    """
    device = next(decoder.parameters()).device
    z = torch.zeros(1, decoder.cfg.latent_dim, device=device, requires_grad=True)
    x = torch.rand(infer_cfg.batch, 3, device=device)
    autocast = autocast_for(device, infer_cfg.precision)
    for _ in range(3):  # warm-up, then time
        t0 = time.perf_counter()
        with autocast:
            y = decoder(z.expand(len(x), -1), x).float()
        y.sum().backward()
        t_iter = time.perf_counter() - t0
    with torch.no_grad():
        xq = torch.rand(1 << 15, 3, device=device)
        t0 = time.perf_counter()
        decoder(z.detach().expand(len(xq), -1), xq)
        t_query = (time.perf_counter() - t0) / len(xq)
    fixed = 0.3 + n_constraints * 2e-5  # constraints, normals, init, I/O
    best, choice = -1.0, (50, 64)
    for iters in (50, 100, 150, 200, 300, 400, 600, 800):
        for R in (48, 64, 96, 128, 160, 192, 256):
            cost = fixed + iters * t_iter + ((R / 8) ** 3 + 12 * R * R) * t_query + 4e-8 * R ** 3
            score = 2 * min(iters / 300, 1) + min(R / 128, 1) + 1e-4 * (iters + R)
            if cost <= 0.85 * budget_s and score > best:
                best, choice = score, (iters, R)
    plan = {"budget_s": budget_s, "iters": choice[0], "resolution": choice[1],
            "seconds_per_iter": t_iter, "seconds_per_query": t_query}
    return (dataclasses.replace(infer_cfg, iters=choice[0]),
            dataclasses.replace(extract_cfg, resolution=choice[1], method="sparse"), plan)


def reconstruct_cloud(decoder: Decoder, codes: torch.Tensor, cloud: np.ndarray, viewpoint: np.ndarray | None,
                      infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                      normals: np.ndarray | None = None, name: str = "cloud"):
    """Fit a code to ``cloud (n, 3)`` (dataset frame) and extract its mesh.

    Returns ``(ExtractResult, info)`` where info holds per-stage seconds, iterations, loss and
    warnings. Raises SdfnetError for unusable clouds or an empty result.
    """
    n_in = len(cloud)
    if normals is not None and len(np.unique(cloud, axis=0)) != len(cloud):
        normals = None
    cloud = prepare_cloud(cloud, infer_cfg, name)
    if normals is not None and len(normals) != len(cloud):
        normals = None
    lo, hi = FRAME_BOUNDS
    outside = ((cloud < lo - 0.5) | (cloud > hi + 0.5)).any(1).mean()
    if outside > 0.5:
        raise SdfnetError(f"{name}: {outside:.0%} of the points lie far outside the dataset frame "
                          f"{FRAME_BOUNDS.tolist()}; reconstruct expects clouds in the frame the model was trained in")
    warnings = []
    if viewpoint is None:
        warnings.append("no viewpoint given or recorded: fitting surface points only (weaker; pass --viewpoint)")
    else:
        viewpoint = check_viewpoint(cloud, viewpoint, name)
    seconds = {}
    t0 = time.perf_counter()
    cons = build_constraints(cloud, viewpoint, infer_cfg, normals)
    init = initial_code(decoder, codes, cons, infer_cfg)
    seconds["constraints"] = time.perf_counter() - t0
    code, fit = fit_latent(decoder, cons, init, infer_cfg)
    seconds["optimise"] = fit["seconds"]
    if viewpoint is not None and ((viewpoint >= lo) & (viewpoint <= hi)).all() \
            and LatentField(decoder, code)(viewpoint[None])[0] < 0:
        # the fitted solid holds the camera: the view-based constraints were built from a wrong
        # viewpoint (a camera cannot see a surface from inside a solid); refit on the points alone
        warnings.append(f"viewpoint {viewpoint.tolist()} lies inside the fitted shape, so it cannot be where "
                        f"the scan was taken: refitted on surface points only")
        cons = build_constraints(cloud, None, infer_cfg)
        code, fit = fit_latent(decoder, cons, initial_code(decoder, codes, cons, infer_cfg), infer_cfg)
        seconds["optimise"] += fit["seconds"]
    res = extract_mesh(LatentField(decoder, code), FRAME_BOUNDS, extract_cfg)
    seconds["extract"] = res.seconds
    info = {"points_in": n_in, "points_used": len(cloud), "iters_run": fit["iters"],
            "final_loss": fit["final_loss"], "constraints": fit["constraints"], "seconds": seconds,
            "warnings": warnings, "code": code.cpu().numpy()}
    return res, info


def reconstruct(run_dir: str | Path, cloud_path: str | Path, out: str | Path,
                viewpoint: np.ndarray | None = None, infer_cfg: InferConfig = InferConfig(),
                extract_cfg: ExtractConfig = ExtractConfig(), device: str = "auto",
                log: Callable[[str], None] | None = None, budget: float | None = None) -> dict:
    """Fit a fresh latent code to the cloud at ``cloud_path`` (dataset frame) with the frozen
    decoder of ``run_dir`` and write the extracted mesh to ``out`` (format from the extension).

    The viewpoint comes from ``viewpoint`` or, if None, from the scan's side-car file; without
    one only the surface constraints are used (weaker: nothing says which side is empty).
    With ``budget`` (seconds) iterations and resolution are chosen by ``plan_budget``.
    Returns a report: settings, per-stage seconds, decoder queries, iterations and loss.
    """
    t_total = time.perf_counter()
    model = TrainedModel.load(run_dir, device)
    decoder, codes = model.decoder, model.codes
    infer_cfg = dataclasses.replace(infer_cfg, clamp=model.clamp)
    plan = None
    if budget is not None:
        if not budget > 0:
            raise SdfnetError(f"--budget must be a positive number of seconds, got {budget}")
        infer_cfg, extract_cfg, plan = plan_budget(decoder, budget, infer_cfg, extract_cfg)
        if log:
            log(f"budget {budget:g} s: chose {plan['iters']} iterations, resolution {plan['resolution']}")
    cloud, normals = load_cloud(cloud_path)
    if viewpoint is None:
        viewpoint = read_viewpoint(cloud_path)
    load_s = time.perf_counter() - t_total
    res, info = reconstruct_cloud(decoder, codes, cloud, viewpoint, infer_cfg, extract_cfg, normals, str(cloud_path))
    t0 = time.perf_counter()
    write_mesh(out, res.vertices, res.faces)
    seconds = {"load": load_s, **info["seconds"], "write": time.perf_counter() - t0}
    seconds["total"] = time.perf_counter() - t_total
    report = {
        "run": str(run_dir), "cloud": str(cloud_path), "out": str(out),
        "viewpoint": None if viewpoint is None else [float(x) for x in viewpoint],
        "infer": dataclasses.asdict(infer_cfg), "extract": dataclasses.asdict(extract_cfg),
        **{k: info[k] for k in ("points_in", "points_used", "iters_run", "final_loss", "constraints", "warnings")},
        "decoder_queries": res.queries, "dense_queries": res.dense_queries,
        "vertices": len(res.vertices), "faces": len(res.faces), "seconds": seconds,
        "device": str(next(decoder.parameters()).device), "budget_plan": plan, "versions": versions(),
    }
    if log:
        for w in info["warnings"]:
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
    from sdfnet.data import generate_dataset, load_recipe, load_samples, sample_dataset
    from sdfnet.metrics import evaluate_meshes
    from sdfnet.model import PRESETS
    from sdfnet.config import ScanConfig
    from sdfnet.scan import scan_file
    from sdfnet.config import TrainConfig
    from sdfnet.train import train
    from sdfnet.viz import distance_to, render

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
    test = [s for s in manifest["shapes"] if s["split"] == "test"]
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
