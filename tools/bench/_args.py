"""Arguments the held-out benches share, declared once (a helper: no bench of its own, hence the underscore)."""

from __future__ import annotations

import argparse


def heldout_parser(prog: str, description: str, shapes: int | None = 18, shapes_type=int) -> argparse.ArgumentParser:
    """A parser with RUN (a trained run), DATASET (its sampled dataset, whose test split holds the
    held-out shapes) and, unless ``shapes`` is None, ``--shapes`` (how many, spread over the families)."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("run", help="a trained run folder (sdfnet train --out RUN)")
    ap.add_argument("dataset", help="the run's sampled dataset folder; its test split holds the shapes")
    if shapes is not None:
        ap.add_argument("--shapes", type=shapes_type, default=shapes, help="held-out shapes, spread over the families")
    return ap
