"""``--budget``: plan the fit's iterations and the extraction's resolution to fit a time budget,
from speeds measured on this machine.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import torch

from sdfnet.config import ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.prior.model import Decoder, autocast_for

# The --budget cost model (each constant measured on the 2-core dev machine; rerun
# `sdfnet bench` and refit them if the pipeline's stages change):
BUDGET_FIXED_S = 0.3
"""Model load, viewpoint checks and best-code search: 0.2-0.35 s whatever the cloud."""


BUDGET_PER_CONSTRAINT_S = 2e-5
"""Normal estimation (pymeshlab, k = 10) and the free-space KD-tree: ~0.24 s per 12 k constraints."""
SPARSE_COARSE_DIVISOR = 8
"""Sparse extraction spends about (R / 8)^3 queries on its coarse levels on our families ..."""
SPARSE_SURFACE_FACTOR = 12
"""... plus about 12 R^2 near the surface (tools/bench/reconstruct.py: 1.9 % of 256^3 = 12.2 x 256^2)."""
MARCHING_CUBES_S_PER_POINT = 4e-8
"""scikit-image marching cubes: 0.5 s for 256^3 points on a sphere field (measured on the 2-core dev machine), ~3e-8 s each."""
BUDGET_SAFETY = 0.85
"""Plan for 85 % of the budget: timings measured on the spot vary by ~10 % between runs."""
PLAN_ITERS = (50, 100, 150, 200, 300, 400, 600, 800)
PLAN_RESOLUTIONS = (48, 64, 96, 128, 160, 192, 256)

ITERS_FULL, RESOLUTION_FULL = 300, 128
"""Where more stops paying: in `sdfnet bench` error fell 2.4x from 50 to 300 iterations but
barely moved from resolution 64 to 128, so iterations weigh twice as much in the score."""


def plan_cost(iters: int, resolution: int, seconds_per_iter: float, seconds_per_query: float,
              n_constraints: int) -> float:
    """Predicted seconds of a reconstruction with this many iterations and this sparse grid."""
    R = resolution
    queries = (R / SPARSE_COARSE_DIVISOR) ** 3 + SPARSE_SURFACE_FACTOR * R * R
    return (BUDGET_FIXED_S + n_constraints * BUDGET_PER_CONSTRAINT_S + iters * seconds_per_iter
            + queries * seconds_per_query + MARCHING_CUBES_S_PER_POINT * R ** 3)


def choose_plan(budget_s: float, seconds_per_iter: float, seconds_per_query: float,
                n_constraints: int = 12_000) -> tuple[int, int, float, bool]:
    """``(iters, resolution, predicted seconds, fits)``: the best-scoring setting whose predicted
    cost is within ``BUDGET_SAFETY`` of the budget, or the cheapest one (``fits`` False)."""
    best, choice = -1.0, None
    for iters in PLAN_ITERS:
        for R in PLAN_RESOLUTIONS:
            cost = plan_cost(iters, R, seconds_per_iter, seconds_per_query, n_constraints)
            score = 2 * min(iters / ITERS_FULL, 1) + min(R / RESOLUTION_FULL, 1) + 1e-4 * (iters + R)
            if cost <= BUDGET_SAFETY * budget_s and score > best:
                best, choice = score, (iters, R, cost)
    if choice is None:
        iters, R = PLAN_ITERS[0], PLAN_RESOLUTIONS[0]
        return iters, R, plan_cost(iters, R, seconds_per_iter, seconds_per_query, n_constraints), False
    return (*choice, True)


def measure_speeds(decoder: Decoder, infer_cfg: InferConfig,
                   clock: Callable[[], float] = time.perf_counter) -> tuple[float, float]:
    """``(seconds per optimisation step, seconds per extraction query)`` of this decoder here:
    one step = forward + backward to the code of ``infer_cfg.batch`` points (after two warm-up
    steps), in eval mode; leaves no gradients on the decoder."""
    device = next(decoder.parameters()).device
    decoder.eval()
    z = torch.zeros(1, decoder.cfg.latent_dim, device=device, requires_grad=True)
    x = torch.rand(infer_cfg.batch, 3, device=device)
    autocast = autocast_for(device, infer_cfg.precision)
    for _ in range(3):  # warm-up, then time the last
        t0 = clock()
        with autocast:
            y = decoder(z.expand(len(x), -1), x).float()
        torch.autograd.grad(y.sum(), z)  # the fit differentiates the code only, as here
        t_iter = clock() - t0
    with torch.no_grad():
        xq = torch.rand(1 << 15, 3, device=device)
        t0 = clock()
        decoder(z.detach().expand(len(xq), -1), xq)
        t_query = (clock() - t0) / len(xq)
    return t_iter, t_query


def check_budget(budget_s: float) -> None:
    """Refuse (one line) a budget that is not a positive, finite number of seconds."""
    if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
        raise SdfnetError(f"--budget must be a positive number of seconds, got {budget_s!r}")


def plan_budget(decoder: Decoder, budget_s: float, infer_cfg: InferConfig, extract_cfg: ExtractConfig,
                n_constraints: int = 12_000, clock: Callable[[], float] = time.perf_counter
                ) -> tuple[InferConfig, ExtractConfig, dict]:
    """Choose iterations and resolution that fit ``budget_s`` seconds, from speeds measured now
    (``measure_speeds``) and the cost model above (``choose_plan``). The plan's ``warning`` is
    set when even the cheapest setting is predicted to overrun ``BUDGET_SAFETY`` of the budget."""
    check_budget(budget_s)
    t_iter, t_query = measure_speeds(decoder, infer_cfg, clock)
    iters, R, cost, fits = choose_plan(budget_s, t_iter, t_query, n_constraints)
    plan = {"budget_s": budget_s, "iters": iters, "resolution": R, "predicted_s": cost,
            "seconds_per_iter": t_iter, "seconds_per_query": t_query, "warning": None}
    if not fits:
        plan["warning"] = (f"--budget {budget_s:g} s leaves no room for even the cheapest setting ({iters} "
                           f"iterations, resolution {R}: about {cost:.1f} s here, planned within "
                           f"{BUDGET_SAFETY:.0%} of the budget); running that")
    return (dataclasses.replace(infer_cfg, iters=iters),
            dataclasses.replace(extract_cfg, resolution=R, method="sparse"), plan)
