"""Question: which size normalisation leaves one view of an object least ambiguous: its height,
its bounding-box diagonal (NOCS), or its bounding sphere (DeepSDF)?
Answer: see ``tools/results/normalisation/latest.md`` (the canonical frame normalises height,
``sdfnet.frame.CANONICAL_HEIGHT``).

    python -m tools.experiments.normalisation DATASET [--views 4] [--shapes 0]

Each shape's metric mesh (``DATASET/metric/<id>.ply``: metres, on the floor y = 0) is scanned from
``--views`` viewpoints of the pose bench's kind (yaw all round, 20-45 degrees above the floor,
2-3 object sizes away), and each normaliser is read off the visible points as a fit could read
it, the floor known: the height (highest point above the floor), the box diagonal and the
sphere radius (the largest distance from the box's centre) of the visible points with the box
taken down to the floor. The error of a view is ``|log(true / visible)|``: the share of the
object's size that one view leaves to the prior to guess. Prints a table per normaliser
(median and 90th percentile over views, overall and per family), the provenance line first.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sdfnet.config import ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.io import load_mesh
from sdfnet.sensing.scan import scan_mesh
from tools.bench.provenance import header


def normalisers(points: np.ndarray) -> dict[str, float]:
    """Height, box diagonal and sphere radius of ``points (n, 3)`` (metres, +y up) standing on y = 0."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    lo = np.array([lo[0], 0.0, lo[2]])
    centre = (lo + hi) / 2
    return {"height": float(hi[1]), "diagonal": float(np.linalg.norm(hi - lo)),
            "sphere": float(np.linalg.norm(points - centre, axis=1).max())}


def views(size: float, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``count`` viewpoints around an object of ``size`` (metres) standing at the origin."""
    out = []
    for _ in range(count):
        yaw, elev = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(20, 45))
        dist = size * rng.uniform(2.0, 3.0)
        out.append(dist * np.array([np.cos(elev) * np.cos(yaw), np.sin(elev), np.cos(elev) * np.sin(yaw)])
                   + np.array([0.0, size / 2, 0.0]))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m tools.experiments.normalisation", description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--shapes", type=int, default=0, help="first N shapes per family (0: all)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    root = Path(args.dataset)
    rng = np.random.default_rng(args.seed)
    per: dict[str, list] = {}
    for s in read_manifest(root)["shapes"]:
        if args.shapes and s["index"] >= args.shapes:
            continue
        mesh = load_mesh(root / s["metric_mesh"])
        true = normalisers(np.asarray(mesh.vertices))
        for k, eye in enumerate(views(true["height"], args.views, rng)):
            seen = normalisers(scan_mesh(mesh, eye, ScanConfig(points=2000, seed=k)))
            per.setdefault(s["family"], []).append({n: abs(np.log(true[n] / seen[n])) for n in true})
    rows = [r for v in per.values() for r in v]
    print("# Which normalisation one view leaves least ambiguous\n")
    print(header() + "\n")
    print(f"`python -m tools.experiments.normalisation DATASET --views {args.views} --shapes {args.shapes}`: "
          f"{len(rows)} views; |log(true / visible)|, median / 90th percentile\n")
    names = ["height", "diagonal", "sphere"]
    print("| family | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 1) + "|")
    for fam, v in [("all", rows), *per.items()]:
        cells = [f"{np.median([r[n] for r in v]):.3f} / {np.quantile([r[n] for r in v], 0.9):.3f}" for n in names]
        print(f"| {fam} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
