"""Speed against error: reconstruct held-out scans with a sweep of settings and with classical
baselines, score everything the same way, and write a report a user can read at a glance."""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.baselines import reconstruct_classical
from sdfnet.config import BenchConfig, ExtractConfig, InferConfig, ScanConfig, TrainConfig
from sdfnet.errors import SdfnetError
from sdfnet.extract import extract_mesh
from sdfnet.files import atomic_path, load_mesh, versions, write_json
from sdfnet.metrics import evaluate_meshes
from sdfnet.model import LatentField, TrainedModel
from sdfnet.pipeline import deepsdf_protocol, plan_budget, recipe_path, reconstruct_cloud
from sdfnet.scan import scan_mesh
from sdfnet.shapes import FRAME_BOUNDS

METRICS = ("chamfer_l1", "chamfer_l2", "fscore@0.01", "fscore@0.02", "normal_consistency", "iou", "hausdorff_90")


def quick_config(cfg: BenchConfig) -> BenchConfig:
    """The ``--quick`` variant of a config."""
    return dataclasses.replace(cfg, recipe="demo" if cfg.recipe == "standard" else cfg.recipe, shapes=3,
                               viewpoints=1, resolutions=(64, 128), oracle_shapes=2, epochs=cfg.epochs or 600)


def viewpoints(n: int, radius: float = 2.6) -> list[np.ndarray]:
    """``n`` camera positions around the frame, above the floor, looking at the centre."""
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


def _trimesh(v, f):
    import trimesh

    return trimesh.Trimesh(v, f, process=False)


def prepare(out: Path, cfg: BenchConfig, run: str | Path | None, log: Callable) -> tuple[Path, Path]:
    """Generate + sample the recipe's dataset (unless present) and train (unless ``run``)."""
    from sdfnet.data import generate_dataset, load_recipe, load_samples, sample_dataset
    from sdfnet.model import PRESETS
    from sdfnet.train import train

    data = out / "data"
    if not (data / "dataset.json").is_file() or not (data / "samples").is_dir():
        recipe = load_recipe(recipe_path(cfg.recipe))
        log(f"generating and sampling {sum(recipe.families.values())} shapes ({recipe.name})")
        generate_dataset(recipe, data)
        sample_dataset(data)
    if run is not None:
        return data, Path(run)
    run = out / "run"
    tcfg = TrainConfig(seed=cfg.seed)
    if cfg.epochs:
        tcfg = dataclasses.replace(tcfg, epochs=cfg.epochs)
    log(f"training the default model ({tcfg.epochs} epochs)")
    train(load_samples(data), run, PRESETS["small"], tcfg, resume=True, extra={"dataset": str(data)})
    return data, run


def bench(out: str | Path, cfg: BenchConfig = BenchConfig(), run: str | Path | None = None,
          log: Callable[[str], None] = print) -> list[dict]:
    """Run the benchmark and write ``out/results.csv``, ``report.md``, ``pareto.png`` and
    ``gallery.png``. Returns the result rows (one per shape x viewpoint x method x setting)."""
    from sdfnet.data import read_manifest

    out = Path(out)
    if cfg.quick:
        cfg = quick_config(cfg)
    data, run = prepare(out, cfg, run, log)
    model = TrainedModel.load(run)
    decoder, codes, clamp = model.decoder, model.codes, model.clamp
    manifest = read_manifest(data)
    tests = pick_shapes([s for s in manifest["shapes"] if s["split"] == "test"], cfg.shapes)
    if not tests:
        raise SdfnetError(f"{data}: no held-out shapes to benchmark")
    icfg0 = InferConfig(clamp=clamp, seed=cfg.seed)
    rows: list[dict] = []
    gallery = []

    def add(shape, vp_i, method, setting, mesh, seconds, extra=None):
        m = evaluate_meshes(mesh, gt)
        rows.append({"shape": shape["id"], "family": shape["family"], "viewpoint": vp_i, "method": method,
                     "setting": setting, **{k: m[k] for k in METRICS}, "seconds": seconds, **(extra or {})})
        return m

    for si, shape in enumerate(tests):
        gt = load_mesh(data / shape["mesh"])
        for vi, vp in enumerate(viewpoints(cfg.viewpoints)):
            cloud = scan_mesh(gt, vp, ScanConfig(points=cfg.scan_points, seed=cfg.seed + vi))
            log(f"[{si + 1}/{len(tests)}] {shape['id']} view {vi}: {len(cloud)} points")
            ours_best = None
            for iters in cfg.iters:
                for R in cfg.resolutions:
                    t0 = time.perf_counter()
                    res, info = reconstruct_cloud(decoder, codes, cloud, vp, dataclasses.replace(icfg0, iters=iters),
                                                  ExtractConfig(resolution=R), name=shape["id"])
                    sec = time.perf_counter() - t0
                    mesh = _trimesh(res.vertices, res.faces)
                    add(shape, vi, "ours", f"it{iters}-r{R}", mesh, sec, {"queries": res.queries})
                    if iters == max(cfg.iters) and R == max(cfg.resolutions):
                        ours_best = mesh
            t0 = time.perf_counter()
            bi, be, plan = plan_budget(decoder, cfg.budget, icfg0, ExtractConfig())
            res, info = reconstruct_cloud(decoder, codes, cloud, vp, bi, be, name=shape["id"])
            add(shape, vi, "ours-budget", f"{cfg.budget:g}s", _trimesh(res.vertices, res.faces),
                time.perf_counter() - t0, {"queries": res.queries, "chosen": f"it{plan['iters']}-r{plan['resolution']}"})
            poisson = None
            for method in ("poisson", "ball_pivoting"):
                try:
                    v, f, sec = reconstruct_classical(cloud, vp, method)
                    mesh = _trimesh(v, f)
                except Exception as e:  # a baseline failing on a cloud is a result, not a crash
                    log(f"    {method} failed: {e}")
                    mesh, sec = None, float("nan")
                add(shape, vi, method, "default", mesh, sec)
                if method == "poisson":
                    poisson = mesh
            if si < cfg.deepsdf_shapes and vi == 0:
                di, de = deepsdf_protocol()
                if cfg.quick:  # the full 256^3 grid would take minutes: mesh at 128, time 256 by scaling
                    de = dataclasses.replace(de, resolution=128)
                log("    DeepSDF protocol (800 iterations, dense grid) ...")
                t0 = time.perf_counter()
                res, info = reconstruct_cloud(decoder, codes, cloud, vp, dataclasses.replace(di, clamp=clamp), de,
                                              name=shape["id"])
                sec = time.perf_counter() - t0
                setting = "800it-dense256"
                if cfg.quick:
                    sec += info["seconds"]["extract"] * 7  # 256^3 = 8 x 128^3 queries
                    setting = "800it-dense128 (256 time extrapolated x8)"
                add(shape, vi, "deepsdf", setting, _trimesh(res.vertices, res.faces), sec, {"queries": res.queries})
            if vi == 0 and len(gallery) < 4:
                gallery.append((shape["id"], cloud, ours_best, poisson, gt))
    train_ids = [s for s in manifest["shapes"] if s["split"] == "train"]
    code_ids = model.shape_ids
    for shape in pick_shapes(train_ids, cfg.oracle_shapes):
        if shape["id"] not in code_ids:
            continue
        gt = load_mesh(data / shape["mesh"])
        t0 = time.perf_counter()
        res = extract_mesh(LatentField(decoder, codes[code_ids.index(shape["id"])]), FRAME_BOUNDS,
                           ExtractConfig(resolution=max(cfg.resolutions)))
        add(shape, -1, "oracle", f"train code, r{max(cfg.resolutions)}", _trimesh(res.vertices, res.faces),
            time.perf_counter() - t0)
    write_results(out, rows, cfg, run)
    render_gallery(out / "gallery.png", gallery)
    log(f"wrote {out / 'report.md'}, results.csv, pareto.png, gallery.png")
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """One entry per (method, setting): median and IQR of every metric, median seconds."""
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["method"], r["setting"]), []).append(r)
    out = []
    for (method, setting), rs in groups.items():
        e = {"method": method, "setting": setting, "n": len(rs),
             "seconds": float(np.nanmedian([r["seconds"] for r in rs]))}
        for k in METRICS:
            v = np.array([r[k] for r in rs], float)
            e[k] = float(np.median(v))
            e[k + "_iqr"] = float(np.subtract(*np.percentile(v, [75, 25])))
        out.append(e)
    return out


def write_results(out: Path, rows: list[dict], cfg: BenchConfig, run: Path) -> None:
    """results.csv, report.md and pareto.png."""
    cols = ["shape", "family", "viewpoint", "method", "setting", *METRICS, "seconds", "queries", "chosen"]
    with atomic_path(out / "results.csv") as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, cols, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    summ = summarise(rows)
    poisson = next((s for s in summ if s["method"] == "poisson"), None)
    lines = ["# sdfnet bench", "",
             f"Run `{run}`, {len({r['shape'] for r in rows if r['method'] != 'oracle'})} held-out shapes x "
             f"{cfg.viewpoints} view(s), {cfg.scan_points} scan points each. Median (IQR) over shapes x views; "
             "lengths in frame units (the frame cube is 2 wide). Oracle rows are training shapes meshed from "
             "their own code (the prior's error alone).", "",
             "| method | setting | n | Chamfer-L1 | Chamfer-L2 ×10³ | F@1% | F@2% | NC | IoU | H90 | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summ:
        def c(k, scale=1.0, fmt="{:.3f}"):
            return f"{fmt.format(s[k] * scale)} ({fmt.format(s[k + '_iqr'] * scale)})"
        lines.append(f"| {s['method']} | {s['setting']} | {s['n']} | {c('chamfer_l1', fmt='{:.4f}')} | "
                     f"{c('chamfer_l2', 1e3, '{:.2f}')} | {c('fscore@0.01')} | {c('fscore@0.02')} | "
                     f"{c('normal_consistency')} | {c('iou')} | {c('hausdorff_90')} | {s['seconds']:.2f} |")
    if poisson:
        lines += ["", "Ratios to screened Poisson (median Chamfer-L1):", ""]
        for s in summ:
            if s["method"].startswith("ours") or s["method"] == "deepsdf":
                lines.append(f"- {s['method']} {s['setting']}: {s['chamfer_l1'] / poisson['chamfer_l1']:.2f}x")
    front = pareto_front([s for s in summ if s["method"] in ("ours", "ours-budget")])
    if front:
        lines += ["", "Pareto front of our settings (no other is both faster and more accurate):", ""]
        lines += [f"- {s['method']} {s['setting']}: {s['seconds']:.2f} s, Chamfer-L1 {s['chamfer_l1']:.4f}, "
                  f"F@1% {s['fscore@0.01']:.3f}" for s in front]
    lines += ["", f"Versions: {versions()}", ""]
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text("\n".join(lines))
    write_json(out / "bench_config.json", {"config": dataclasses.asdict(cfg), "run": str(run), "versions": versions()})
    plot_pareto(out / "pareto.png", summ)


def pareto_front(entries: list[dict], x: str = "seconds", y: str = "chamfer_l1") -> list[dict]:
    """The entries no other entry beats on both ``x`` and ``y`` (lower is better), by ``x``."""
    front, best = [], float("inf")
    for e in sorted(entries, key=lambda e: (e[x], e[y])):
        if e[y] < best:
            front.append(e)
            best = e[y]
    return front


def plot_pareto(path: Path, summ: list[dict]) -> None:
    """Median Chamfer-L1 against median seconds, log-x: a curve for our sweep, points for the rest."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ours = sorted((s for s in summ if s["method"] == "ours"), key=lambda s: s["seconds"])
    if ours:
        front = pareto_front(ours)
        ax.plot([s["seconds"] for s in ours], [s["chamfer_l1"] for s in ours], "o", color="C0", alpha=0.35,
                label="ours (sweep)")
        ax.plot([s["seconds"] for s in front], [s["chamfer_l1"] for s in front], "o-", color="C0",
                label="ours: Pareto front")
        for s in front:
            ax.annotate(s["setting"], (s["seconds"], s["chamfer_l1"]), fontsize=7, alpha=0.8,
                        xytext=(3, 3), textcoords="offset points")
    markers = {"ours-budget": "*", "poisson": "s", "ball_pivoting": "^", "deepsdf": "D", "oracle": "x"}
    for s in summ:
        if s["method"] in markers:
            ax.plot(s["seconds"], s["chamfer_l1"], markers[s["method"]], ms=9, label=f"{s['method']} {s['setting']}")
    ax.set(xscale="log", xlabel="median seconds per shape (2-core CPU)", ylabel="median Chamfer-L1",
           title="speed against error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def render_gallery(path: Path, items: list) -> None:
    """A pyvista grid, one row per shape: input cloud, ours (coloured by distance to the ground
    truth), screened Poisson, ground truth."""
    if not items:
        return
    from scipy.spatial import cKDTree

    from sdfnet.viz import _polydata, _pyvista, set_frame_camera

    pv = _pyvista(off_screen=True)
    p = pv.Plotter(off_screen=True, shape=(len(items), 4), window_size=[1000, 250 * len(items)], border=False)
    p.set_background("white")
    for r, (sid, cloud, ours, poisson, gt) in enumerate(items):
        gt_pts = gt.sample(20000)
        for c, (title, mesh) in enumerate([("scan", None), ("ours", ours), ("Poisson", poisson), ("ground truth", gt)]):
            p.subplot(r, c)
            p.add_text(f"{sid}: {title}" if c == 0 else title, font_size=8, color="black")
            if c == 0:
                p.add_points(np.asarray(cloud), color="#c0392b", point_size=3)
            elif mesh is not None and len(mesh.faces):
                pd = _polydata(pv, mesh.vertices, mesh.faces)
                if c == 1:
                    pd["error"] = cKDTree(gt_pts).query(mesh.vertices)[0]
                    p.add_mesh(pd, scalars="error", cmap="viridis", clim=[0, 0.05], show_scalar_bar=r == 0,
                               scalar_bar_args={"title": "error", "color": "black", "n_labels": 3, "fmt": "%.2f",
                                                    "position_x": 0.55, "width": 0.4})
                else:
                    p.add_mesh(pd, color="#d9c28f" if c == 2 else "#8fb3d9", smooth_shading=True)
            set_frame_camera(p)
    p.link_views()
    with atomic_path(path) as tmp:
        p.screenshot(str(tmp))
    p.close()
