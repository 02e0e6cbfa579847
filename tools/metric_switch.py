"""Before/after of the metric switch (issue 11): the same predicted meshes scored by the old
protocol (F-score thresholds of the bbox diagonal, 30 k samples, mesh-unit Chamfer, IoU in the
gt's bbox + 5 % with a signed inside test; ``sdfnet/metrics.py`` at commit 767abf0, read from
git) and by ConvONet's (today's ``sdfnet/metrics.py``).

    python tools/metric_switch.py PRED_DIR DATASET_DIR [--out tools/results/metric_switch.md]

PRED_DIR holds ``<shape id>_<method>.ply`` (``tools/bench_capture.py --save``).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sdfnet.files import load_mesh
from sdfnet.metrics import evaluate_meshes

OLD_COMMIT = "767abf0"
KEYS = ("chamfer_l1", "fscore@0.01", "fscore@0.02", "iou")


def old_metrics():
    """The pre-switch metrics module, loaded from git."""
    root = Path(__file__).resolve().parent.parent
    src = subprocess.run(["git", "-C", str(root), "show", f"{OLD_COMMIT}:sdfnet/metrics.py"], capture_output=True,
                         text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "old_metrics.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("old_metrics", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pred_dir")
    ap.add_argument("dataset")
    ap.add_argument("--out", default="tools/results/metric_switch.md")
    args = ap.parse_args()
    old = old_metrics()
    rows = []
    for p in sorted(Path(args.pred_dir).glob("*.ply")):
        family, number, method = p.stem.split("_", 2)
        shape = f"{family}_{number}"
        pred, gt = load_mesh(p), load_mesh(Path(args.dataset) / "meshes" / f"{shape}.ply")
        a, b = old.evaluate_meshes(pred, gt, n=30_000), evaluate_meshes(pred, gt)
        rows.append((shape, method, a, b))
        print(shape, method, "  ".join(f"{k} {a[k]:.4f} -> {b[k]:.4f}" for k in KEYS), flush=True)
    lines = ["# The metric switch on the same meshes", "",
             f"`python tools/metric_switch.py {args.pred_dir} {args.dataset}`: {len(rows)} predicted meshes "
             "(`tools/bench_capture.py --save`), scored by the old protocol (diagonal thresholds, 30 k samples, "
             "Chamfer-L1 in frame units, IoU in the gt bbox + 5 %) and by ConvONet's (longest-edge thresholds, "
             "100 k samples, Chamfer-L1 in longest edges, IoU in the 1.1x cube, orientation-free). Medians.", "",
             "| method | n | Chamfer-L1 old | new | F@1 % old | new | F@2 % old | new | IoU old | new |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m in dict.fromkeys(r[1] for r in rows):
        sel = [r for r in rows if r[1] == m]
        med = lambda i, k: float(np.median([r[i][k] for r in sel]))
        lines.append(f"| {m} | {len(sel)} | " + " | ".join(f"{med(2, k):.4f} | {med(3, k):.4f}" for k in KEYS) + " |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[4:]))


if __name__ == "__main__":
    sys.exit(main())
