"""Amortised inference against today's fit: the same one-view scan of each held-out shape
reconstructed end to end (``pipelines.reconstruct``: load, constraints and normals, start, fit,
adaptation, extraction, write; ``--json``'s total) with a list of settings, side by side in one
process. ConvONet's metrics (sdfnet/eval/metrics.py).

    python -m tools.bench.encoder RUN_DIR DATASET_DIR [--shapes 18] [--rows NAME:k=v,k=v ...]
        [--split test|train] [--out tools/results/encoder/latest]

A row is a name and InferConfig / ExtractConfig overrides, e.g. ``enc+50:init=encoder,iters=50`` or
``r128:extract.resolution=128``;
the first row is the baseline the ratios are taken against. ``--split train`` takes the
shapes the run was trained on (how far the encoder generalises: its proposal on seen shapes
against held-out ones). Writes OUT.md (medians, 10th
percentiles, times and ratios per row, per-family medians) and OUT.csv (one line per shape and
row).
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
from pathlib import Path

import numpy as np

from sdfnet.bench.sweep import pick_shapes, viewpoints
from sdfnet.config import ExtractConfig, InferConfig, ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.io import load_mesh
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.pipelines.reconstruct import reconstruct
from sdfnet.sensing.scan import scan_file
from tools.bench.provenance import titled
from tools.bench.real import apply_sets
from tools.bench._args import heldout_parser

DEFAULT_ROWS = (
    "before:init=best,iters=300,batch=4096,lr=0.01,extract.resolution=128",  # the defaults until 2026-12-15
    "best+100:init=best,adapt_iters=0",
    "proposal+0:init=proposal,iters=0,adapt_iters=0",
    "encoder+0:init=encoder,iters=0,adapt_iters=0",
    "encoder+30:init=encoder,iters=30,adapt_iters=0",
    "encoder+60:init=encoder,iters=60,adapt_iters=0",
    "encoder+100:init=encoder,adapt_iters=0",
    "encoder+100+adapt:init=encoder",
    "encoder+100@128:init=encoder,adapt_iters=0,extract.resolution=128",
)
"""Unless a row sets it, the resolution is ExtractConfig's default."""


def parse_row(spec: str) -> tuple[str, InferConfig, ExtractConfig]:
    """``NAME:k=v,k=v`` -> ``(name, InferConfig, ExtractConfig)`` (``tools.bench.real.apply_sets``'s
    keys: an InferConfig field, or ``extract.FIELD``)."""
    name, _, rest = spec.partition(":")
    infer, extract, _ = apply_sets([kv for kv in rest.split(",") if kv], InferConfig(), ExtractConfig())
    return name, infer, extract


def _shape_count(text: str) -> int:
    n = int(text)
    if not 1 <= n <= 1000:
        raise argparse.ArgumentTypeError(f"must be in [1, 1000], got {n}")
    return n


def quantile(rows: list[dict], key: str, q: float) -> float:
    return float(np.quantile([r[key] for r in rows], q))


def summarise(rows: list[dict], names: list[str]) -> str:
    base = [r for r in rows if r["row"] == names[0]]
    b_f, b_t = quantile(base, "fscore@0.01", 0.5), quantile(base, "seconds", 0.5)
    lines = ["| row | F@1 % median | F@1 % 10th pct | CD-L1 median | seconds median | stages (median s) | "
             "F / baseline | time / baseline |", "|---|---|---|---|---|---|---|---|"]
    for name in names:
        mine = [r for r in rows if r["row"] == name]
        f, t = quantile(mine, "fscore@0.01", 0.5), quantile(mine, "seconds", 0.5)
        stages = " + ".join(f"{k} {quantile(mine, 's_' + k, 0.5):.2f}" for k in
                            ("load", "constraints", "start", "optimise", "adapt", "extract", "write")
                            if "s_" + k in mine[0])
        lines.append(f"| {name} | {f:.3f} | {quantile(mine, 'fscore@0.01', 0.1):.3f} | "
                     f"{quantile(mine, 'chamfer_l1', 0.5):.4f} | {t:.2f} | {stages} | {f / b_f:.2f} | {t / b_t:.2f} |")
    fams = list(dict.fromkeys(r["family"] for r in rows))
    lines += ["", "| family | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for fam in fams:
        lines.append(f"| {fam} | " + " | ".join(
            f"{quantile([r for r in rows if r['row'] == n and r['family'] == fam], 'fscore@0.01', 0.5):.3f}"
            for n in names) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = heldout_parser("python -m tools.bench.encoder", __doc__.splitlines()[0], 18, _shape_count)
    ap.add_argument("--rows", nargs="+", default=list(DEFAULT_ROWS), help="NAME:k=v,k=v (first = baseline)")
    ap.add_argument("--out", default="tools/results/encoder/latest", help="writes OUT.md and OUT.csv")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--split", choices=("test", "train"), default="test", help="held-out (default) or training shapes")
    args = ap.parse_args(argv)
    root = Path(args.dataset)
    specs = [parse_row(r) for r in args.rows]
    split = [s for s in read_manifest(root)["shapes"] if s["split"] == args.split]
    shapes = pick_shapes(split, args.shapes)
    view = viewpoints(1)[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        reconstruct(args.run, *_scan(root, shapes[0], view, tmp), device=args.device, pose="given")  # warm-up: imports, threads
        for s in shapes:
            gt = load_mesh(root / s["mesh"])
            scan, out = _scan(root, s, view, tmp)
            for name, infer_cfg, extract_cfg in specs:
                rep = reconstruct(args.run, scan, out, infer_cfg=infer_cfg, extract_cfg=extract_cfg, device=args.device,
                                  pose="given")
                m = evaluate_meshes(load_mesh(out), gt, iou=False)
                rows.append({"shape": s["id"], "family": s["family"], "row": name, "seconds": rep["seconds"]["total"],
                             "iters_run": rep["iters_run"],
                             **{f"s_{k}": v for k, v in rep["seconds"].items() if k != "total"},
                             **{k: m[k] for k in ("fscore@0.01", "fscore@0.02", "chamfer_l1")}})
                r = rows[-1]
                print(f"{s['id']:<11} {name:<10} F@1 {r['fscore@0.01']:.3f} CD {r['chamfer_l1']:.4f} "
                      f"{r['seconds']:.2f}s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, restval=0.0)
        w.writeheader()
        w.writerows(rows)
    for r in rows:  # a row without adaptation has no adapt stage
        for k in keys:
            r.setdefault(k, 0.0)
    table = summarise(rows, [n for n, _, _ in specs])
    out.with_suffix(".md").write_text(titled(
        f"# Amortised inference against today's fit\n\n`python -m tools.bench.encoder {' '.join(argv)}`: "
        f"{len(shapes)} {'held-out' if args.split == 'test' else 'training'} shapes, one {ScanConfig.points}-point view from {np.round(view, 3).tolist()}, "
        f"every stage of `reconstruct --json`'s total, ConvONet's F@1 % (of the longest edge).\n\n{table}\n"))
    print(table)
    return 0


def _scan(root: Path, shape: dict, view: np.ndarray, tmp: Path) -> tuple[Path, Path]:
    scan = tmp / f"{shape['id']}.ply"
    if not scan.is_file():
        scan_file(root / shape["mesh"], view, scan)
    return scan, tmp / f"{shape['id']}_rec.ply"


if __name__ == "__main__":
    sys.exit(main())
