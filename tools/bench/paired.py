"""Two bench CSVs of the same shapes, paired: the mean per-shape difference A - B with its standard
error, how many shapes each side wins, and the same per family. A median moves by ±0.02 between
two draws of 18 shapes; a paired difference on the same shapes resolves far less.

    python -m tools.bench.paired A.csv B.csv                       # auto-depth rows, F@1 %
    python -m tools.bench.paired A.csv B.csv --method "user depth" --metric fscore@0.01 --key object

Rows are matched by ``--key`` (``shape`` in the pose and capture benches, ``object`` in the real
one) within ``--method``; a shape on one side only is counted and left out. Wins count differences
beyond ``--tie`` (0.001 by default, below the F-score's resolution on 100 k points).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def read_metric(path: Path, method: str, metric: str, key: str) -> dict[str, tuple[str, float]]:
    """``{key: (family, value)}`` of the ``method`` rows of a bench CSV."""
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("method") == method]
    if rows and (metric not in rows[0] or key not in rows[0]):
        raise KeyError(f"{path}: no column {metric!r} or {key!r}")
    return {r[key]: (r.get("family", ""), float(r[metric])) for r in rows if r[metric] not in ("", "nan")}


def paired_summary(diffs: np.ndarray, tie: float) -> str:
    """``mean (se), better / worse`` of per-shape differences ``(n,)``."""
    se = diffs.std(ddof=1) / np.sqrt(len(diffs)) if len(diffs) > 1 else float("nan")
    return (f"{diffs.mean():+.3f} (se {se:.3f}), {int((diffs > tie).sum())} better / "
            f"{int((diffs < -tie).sum())} worse of {len(diffs)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.paired", description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--method", default="auto-depth")
    ap.add_argument("--metric", default="fscore@0.01")
    ap.add_argument("--key", default="shape")
    ap.add_argument("--tie", type=float, default=1e-3)
    args = ap.parse_args(argv)
    try:
        a, b = (read_metric(p, args.method, args.metric, args.key) for p in (args.a, args.b))
    except (OSError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    common = sorted(set(a) & set(b))
    if not common:
        print(f"error: {args.a} and {args.b} share no {args.method} rows", file=sys.stderr)
        return 2
    va, vb = np.array([a[k][1] for k in common]), np.array([b[k][1] for k in common])
    print(f"{len(common)} shapes paired ({len(set(a) ^ set(b))} on one side only); {args.metric}, {args.method}")
    print(f"medians: A {np.median(va):.3f}, B {np.median(vb):.3f}; A - B {paired_summary(va - vb, args.tie)}")
    by_family = defaultdict(list)
    for k, x, y in zip(common, va, vb):
        by_family[a[k][0]].append(x - y)
    for family, d in by_family.items():
        print(f"  {family:10s} {paired_summary(np.array(d), args.tie)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
