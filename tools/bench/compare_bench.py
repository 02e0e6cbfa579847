"""Two ``sdfnet bench`` results side by side, row by row: which rows give the same figures to the
digit and which do not. For a change that must not change behaviour (a refactor), run the bench
on one trained run before and after, with a fixed thread count, and compare:

    SDFNET_THREADS=torch sdfnet bench --quick --run RUN --out before   # on the old commit
    SDFNET_THREADS=torch sdfnet bench --quick --run RUN --out after    # on the new one
    python -m tools.bench.compare_bench before/results.csv after/results.csv

Rows are matched by (shape, viewpoint, method, setting). Seconds are never compared. Two kinds of
row differ by design: ``ours-budget`` (its plan follows the speeds it measures) and ``poisson``
(pymeshlab's screened Poisson differs run to run on the same cloud).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

KEY = ("shape", "viewpoint", "method", "setting")
COMPARED = ("chamfer_l1", "chamfer_l2", "fscore@0.01", "fscore@0.02", "normal_consistency", "iou",
            "hausdorff_90", "queries", "chosen")


def read_rows(path: Path) -> dict[tuple, dict]:
    """``results.csv`` as {(shape, viewpoint, method, setting): row}."""
    with open(path, newline="") as f:
        return {tuple(r[k] for k in KEY): r for r in csv.DictReader(f)}


def compare(before: dict, after: dict) -> tuple[list, list, list]:
    """``(same, differing, unmatched)``: keys whose compared columns are all equal, ``(key,
    [(column, before, after), ...])`` for the others, and keys found on one side only."""
    same, differing = [], []
    for key in sorted(set(before) & set(after)):
        d = [(c, before[key].get(c, ""), after[key].get(c, "")) for c in COMPARED
             if before[key].get(c, "") != after[key].get(c, "")]
        (differing.append((key, d)) if d else same.append(key))
    return same, differing, sorted(set(before) ^ set(after))


def report(same: list, differing: list, unmatched: list) -> str:
    lines = [f"{len(same)} rows identical to the digit, {len(differing)} differ, {len(unmatched)} unmatched", ""]
    by_method: dict[str, list[int]] = {}
    for key in same:
        by_method.setdefault(key[2], [0, 0])[0] += 1
    for key, _ in differing:
        by_method.setdefault(key[2], [0, 0])[1] += 1
    lines += ["| method | identical | differing |", "|---|---|---|"]
    lines += [f"| {m} | {s} | {d} |" for m, (s, d) in sorted(by_method.items())]
    for key, d in differing:
        lines.append(f"- {' / '.join(key)}: " + ", ".join(f"{c} {a} -> {b}" for c, a, b in d))
    for key in unmatched:
        lines.append(f"- {' / '.join(key)}: on one side only")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.compare_bench", description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path, help="results.csv of the first bench")
    ap.add_argument("after", type=Path, help="results.csv of the second bench")
    args = ap.parse_args(argv)
    for p in (args.before, args.after):
        if not p.is_file():
            print(f"error: {p}: no such file", file=sys.stderr)
            return 2
    print(report(*compare(read_rows(args.before), read_rows(args.after))), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
