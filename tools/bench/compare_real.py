"""Per object: F@1 % (diagonal) and Chamfer-L1 of several ``tools.bench.real`` results side by
side, with medians and means (a median over 17 objects hides most of what moves).

    python -m tools.bench.compare_real 2026-12-15_eight-family-prior latest   # tools/results/real/[archive/]<name>.csv
    python -m tools.bench.compare_real latest /tmp/variant.csv                # or a path to a CSV

A bare name is looked up as ``tools/results/real/<name>.csv``, then
``tools/results/real/archive/<name>.csv``; a name ending in ``.csv`` is a path. A method that some of
the results lack (``python -m tools.bench.real --methods``) is left out.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "tools" / "results" / "real"
"""Where ``python -m tools.bench.real`` writes by default (``latest.csv``; older ones in ``archive/``)."""


def resolve(name: str) -> Path:
    """The CSV that ``name`` means: a path when it ends in ``.csv``, else ``RESULTS/<name>.csv`` or
    ``RESULTS/archive/<name>.csv`` (the first that exists; the first when neither does)."""
    if name.endswith(".csv"):
        return Path(name)
    candidates = [RESULTS / f"{name}.csv", RESULTS / "archive" / f"{name}.csv"]
    return next((c for c in candidates if c.is_file()), candidates[0])


def load(path: Path) -> dict:
    """``(object, method) -> row`` of one ``tools.bench.real`` CSV."""
    with open(path, newline="") as f:
        return {(r["object"], r["method"]): r for r in csv.DictReader(f)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.compare_real", description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", metavar="RESULT",
                    help="a result name (tools/results/real/<name>.csv, or archive/<name>.csv) or a path to a CSV")
    a = ap.parse_args(argv)
    names = a.results
    paths = [resolve(n) for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"error: no such result: {', '.join(missing)}", file=sys.stderr)
        return 1
    sets = [load(p) for p in paths]
    objs = list(dict.fromkeys(k[0] for k in sets[0]))
    for method in ("ours cloud", "ours depth"):
        if not all(any(k[1] == method for k in s) for s in sets):
            continue
        print(f"\n{method}: F@1 % diagonal / CD-L1 per object ({' | '.join(names)} | poisson)")
        print("| object | " + " | ".join(names) + " | poisson |")
        print("|---|" + "---|" * (len(names) + 1))
        cols = [[] for _ in names]
        pois = []
        for o in objs:
            vals = [s[(o, method)] for s in sets]
            p = sets[0][(o, "poisson")]
            for c, v in zip(cols, vals):
                c.append((float(v["f1_diagonal"]), float(v["chamfer_l1"])))
            pois.append((float(p["f1_diagonal"]), float(p["chamfer_l1"])))
            print(f"| {o} | " + " | ".join(f"{float(v['f1_diagonal']):.3f} / {float(v['chamfer_l1']):.4f}" for v in vals)
                  + f" | {float(p['f1_diagonal']):.3f} / {float(p['chamfer_l1']):.4f} |")
        for n, c in zip(names + ["poisson"], cols + [pois]):
            arr = np.array(c)
            print(f"{n}: median F {np.median(arr[:,0]):.3f} mean F {arr[:,0].mean():.3f} median CD "
                  f"{np.median(arr[:,1]):.4f} mean CD {arr[:,1].mean():.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
