"""Depth captures against clouds: the same capture of each held-out shape reconstructed by
today's cloud path (its object pixels + the viewpoint) and by the depth path (every pixel's
evidence), without and with the floor in view. ConvONet's metrics (sdfnet/eval/metrics.py).

    python -m tools.bench.capture RUN_DIR DATASET_DIR [--shapes 18] [--out tools/results/capture/latest]

Rows per shape (one view, ``sdfnet.bench.sweep.viewpoints(1)``):
  cloud        the capture's hit pixels back-projected, + viewpoint (reconstruct_cloud)
  depth        the same capture, misses as empty rays (reconstruct_capture)
  depth+floor  a capture that also sees the floor: plane found and removed, its rays empty
Writes OUT.md (per-family medians, times, ratios) and OUT.csv (default OUT
``tools/results/capture/latest``); with --gallery a PNG row of one shape by both paths
(OUT_gallery.png).
"""

from __future__ import annotations

import csv
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from sdfnet.bench.sweep import pick_shapes, viewpoints
from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig, ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.io import load_mesh
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.prior.model import TrainedModel
from sdfnet.pipelines.capture import reconstruct_capture
from sdfnet.pipelines.cloud import reconstruct_cloud
from sdfnet.sensing.scan import scan_depth
from tools.bench.provenance import titled
from tools.bench._args import heldout_parser

KEYS = ("fscore@0.01", "fscore@0.02", "chamfer_l1", "iou")


def top_iou(pred, gt, shape: dict, n: int = 50_000) -> float:
    """IoU of a table's top: uniform points in the slab of the ground truth's top (its top
    thickness below its highest y), over its x/z extent grown 20 % (a square fitted where the
    truth is round overshoots the corners); NaN for other shapes."""
    from sdfnet.eval.metrics import inside_mesh

    if shape["family"] != "table" or pred is None:
        return float("nan") if pred is not None else 0.0
    lo, hi = gt.bounds
    grow = 0.2 * (hi - lo)
    box_lo = np.array([lo[0] - grow[0], hi[1] - shape["params"]["top_thickness"], lo[2] - grow[2]])
    box_hi = np.array([hi[0] + grow[0], hi[1], hi[2] + grow[2]])
    q = np.random.default_rng(0).uniform(box_lo, box_hi, size=(n, 3))
    a, b = inside_mesh(pred, q), inside_mesh(gt, q)
    return float((a & b).sum() / max(1, (a | b).sum()))


def adapt_columns(info: dict) -> dict:
    """What the decoder's adaptation cost and moved (sdfnet/fit/adapt.py; zeros when it was off)."""
    a = info.get("adapt") or {}
    return {"adapt_seconds": a.get("seconds", 0.0), "fit_loss": a.get("loss_before", info["final_loss"]),
            "adapted_loss": a.get("loss_after", info["final_loss"]), "surface_drift": a.get("surface_drift", 0.0),
            "unobserved_drift": a.get("unobserved_drift", 0.0)}


def run_shape(model, shape, root: Path, view, infer_cfg, extract_cfg, scan_cfg, capture_cfg,
              methods=("cloud", "depth", "depth+floor")) -> tuple[list[dict], dict]:
    gt = load_mesh(root / shape["mesh"])
    rows, meshes = [], {}
    plain, cam = scan_depth(gt, view, scan_cfg)
    floor, cam_f = scan_depth(gt, view, dataclasses.replace(scan_cfg, floor=True))
    hit = np.isfinite(plain)
    cloud = cam.back_project(plain, hit)
    runs = {"cloud": lambda: reconstruct_cloud(model, cloud, cam.centre(), infer_cfg, extract_cfg, name=shape["id"]),
            "depth": lambda: reconstruct_capture(model, plain, cam, capture_cfg, infer_cfg, extract_cfg, shape["id"]),
            "depth+floor": lambda: reconstruct_capture(model, floor, cam_f, capture_cfg, infer_cfg, extract_cfg,
                                                       shape["id"])}
    for method, fn in ((m, runs[m]) for m in methods):
        t0 = time.perf_counter()
        res, info = fn()
        seconds = time.perf_counter() - t0
        pred = trimesh.Trimesh(res.vertices, res.faces, process=False) if len(res.faces) else None
        scores = evaluate_meshes(pred, gt)
        meshes[f"mesh:{method}"] = pred
        rows.append({"shape": shape["id"], "family": shape["family"], "method": method, "seconds": seconds,
                     "points": info["points_used"], "plane": bool(info.get("plane") and info["plane"]["removed"]),
                     "top_iou": top_iou(pred, gt, shape), **{k: scores[k] for k in KEYS},
                     **adapt_columns(info)})
    meshes.update(gt=gt, points=cloud)
    return rows, meshes


def summarise(rows: list[dict], round_tops: set[str]) -> str:
    """The markdown table: per-family medians per method, then the round-top tables' top IoU."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fams = list(dict.fromkeys(r["family"] for r in rows))

    def med(m, k, f=None):
        return float(np.median([r[k] for r in rows if r["method"] == m and (f is None or r["family"] == f)]))

    out = ["| method | " + " | ".join(f"F@1 % {f}" for f in fams) + " | F@1 % all | worst family | F@2 % | "
           f"Chamfer-L1 | IoU | s / shape | time vs {methods[0]} |", "|" + "---|" * (len(fams) + 8)]
    base_t = med(methods[0], "seconds")
    for m in methods:
        per = [med(m, "fscore@0.01", f) for f in fams]
        out.append(f"| {m} | " + " | ".join(f"{v:.3f}" for v in per) + f" | {med(m, 'fscore@0.01'):.3f} | "
                   f"{min(per):.3f} | {med(m, 'fscore@0.02'):.3f} | {med(m, 'chamfer_l1'):.4f} | {med(m, 'iou'):.3f} | "
                   f"{med(m, 'seconds'):.2f} | {med(m, 'seconds') / base_t:.2f}x |")
    tops = [r for r in rows if r["family"] == "table" and r["shape"] in round_tops]
    if tops:
        out += ["", "Round-top tables, IoU of the top slab against the truth (a square fitted where the truth is "
                "round scores low): " + ", ".join(f"{r['shape']} {r['method']} {r['top_iou']:.3f}" for r in tops)]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = heldout_parser("python -m tools.bench.capture", __doc__.splitlines()[0], 18)
    ap.add_argument("--out", default="tools/results/capture/latest", help="writes OUT.md, OUT.csv (+ OUT_gallery.png)")
    ap.add_argument("--gallery", default="table_024", help="shape id of the gallery row ('' for none)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--starts", type=int, default=InferConfig.starts, help="InferConfig.starts for every row")
    ap.add_argument("--empty-rays", type=int, default=InferConfig.empty_rays, help="InferConfig.empty_rays")
    ap.add_argument("--prune-at", type=float, default=InferConfig.prune_at, help="InferConfig.prune_at")
    ap.add_argument("--adapt-iters", type=int, default=InferConfig.adapt_iters, help="InferConfig.adapt_iters")
    ap.add_argument("--adapt-lr", type=float, default=InferConfig.adapt_lr, help="InferConfig.adapt_lr")
    ap.add_argument("--family-hint", action="store_true", help="InferConfig.family = each shape's family")
    ap.add_argument("--family-starts", type=int, default=InferConfig.family_starts, help="InferConfig.family_starts")
    ap.add_argument("--methods", default="cloud,depth,depth+floor", help="which rows to run")
    ap.add_argument("--save", default=None, help="write every predicted mesh to DIR/<shape>_<method>.ply")
    args = ap.parse_args(argv)
    root = Path(args.dataset)
    model = TrainedModel.load(args.run, args.device)
    test = [s for s in read_manifest(root)["shapes"] if s["split"] == "test"]
    shapes = pick_shapes(test, args.shapes)
    round_tops = {s["id"] for s in test if s["family"] == "table" and s["params"].get("top") == "round"}
    if args.gallery and args.gallery not in [s["id"] for s in shapes]:
        shapes += [s for s in test if s["id"] == args.gallery]
    view = viewpoints(1)[0]
    infer_cfg = InferConfig(starts=args.starts, empty_rays=args.empty_rays, prune_at=args.prune_at,
                            adapt_iters=args.adapt_iters, adapt_lr=args.adapt_lr, family_starts=args.family_starts)
    extract_cfg, scan_cfg, capture_cfg = ExtractConfig(), ScanConfig(), CaptureConfig()
    methods = args.methods.split(",")
    rows, gallery = [], None
    for s in shapes:
        cfg = dataclasses.replace(infer_cfg, family=s["family"]) if args.family_hint else infer_cfg
        r, meshes = run_shape(model, s, root, view, cfg, extract_cfg, scan_cfg, capture_cfg, methods)
        rows += r
        print("  ".join(f"{x['shape']:<11} {x['method']:<12} F@1 {x['fscore@0.01']:.3f} CD {x['chamfer_l1']:.4f} "
                        f"IoU {x['iou']:.3f} {x['seconds']:.2f}s" for x in r[:1]))
        for x in r[1:]:
            print(f"{'':<11} {x['method']:<12} F@1 {x['fscore@0.01']:.3f} CD {x['chamfer_l1']:.4f} "
                  f"IoU {x['iou']:.3f} {x['seconds']:.2f}s")
        if s["id"] == args.gallery:
            gallery = meshes
        if args.save:
            Path(args.save).mkdir(parents=True, exist_ok=True)
            for k, mesh in meshes.items():
                if k.startswith("mesh:") and mesh is not None:
                    mesh.export(Path(args.save) / f"{s['id']}_{k[5:]}.ply")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = summarise(rows, round_tops)
    out.with_suffix(".md").write_text(titled(
        f"# Depth captures against clouds\n\n`python -m tools.bench.capture {' '.join(argv)}`: {len(shapes)} held-out shapes, one view {np.round(view, 3).tolist()}, "
        f"{scan_cfg.width}x{scan_cfg.height} capture, starts {infer_cfg.starts} ({infer_cfg.family_starts} of them family starts; pruned at {infer_cfg.prune_at:g}), empty rays {infer_cfg.empty_rays}, "
        f"adaptation {infer_cfg.adapt_iters} iterations at lr {infer_cfg.adapt_lr:g}, "
        f"{'each shape told its family (--family-hint), ' if args.family_hint else ''}"
        f"other settings default; ConvONet's metrics (F@1 % of the longest "
        f"edge), medians.\n\n{table}\n"))
    print(table)
    if gallery is not None:
        render_row(out.parent / f"{out.name}_gallery.png", args.gallery, gallery)
    return 0


def render_row(path: Path, shape_id: str, m: dict) -> None:
    """One PNG row: the capture's points, each path's mesh coloured by its exact distance to the
    ground truth, and the ground truth."""
    from sdfnet.viz import Panel, distance_to, render_panels

    def panel(title, mesh):
        if mesh is None:
            return Panel(title=f"{title}: empty")
        return Panel(meshes=[(mesh.vertices, mesh.faces)], scalars=[distance_to(m["gt"], mesh.vertices)],
                     title=title, clim=(0.0, 0.05))
    row = [Panel(clouds=[m["points"]], title=f"{shape_id}: capture's points")]
    row += [panel(k.split(":", 1)[1] + " path", v) for k, v in m.items() if k.startswith("mesh:")]
    row += [Panel(meshes=[(m["gt"].vertices, m["gt"].faces)], title="ground truth")]
    render_panels([row], path)


if __name__ == "__main__":
    sys.exit(main())
