"""The --budget planner of sdfnet/pipelines/budget.py: plan_cost, choose_plan, measure_speeds, plan_budget."""

import itertools
import math

import pytest
import torch

from sdfnet.config import ExtractConfig, InferConfig, ModelConfig
from sdfnet.errors import SdfnetError
from sdfnet.prior.model import Decoder
from sdfnet.pipelines.budget import BUDGET_SAFETY, ITERS_FULL, PLAN_ITERS, PLAN_RESOLUTIONS, RESOLUTION_FULL, choose_plan, measure_speeds, plan_budget, plan_cost

SETTINGS = list(itertools.product(PLAN_ITERS, PLAN_RESOLUTIONS))


def score(iters, R):
    """choose_plan's documented score (pipeline.ITERS_FULL's docstring): iterations weigh twice
    resolution, neither counts past ITERS_FULL / RESOLUTION_FULL, ties go to the larger setting."""
    return 2 * min(iters / ITERS_FULL, 1) + min(R / RESOLUTION_FULL, 1) + 1e-4 * (iters + R)


SPEEDS = list(itertools.product(
    (1e-4, 1e-3, 5e-3, 2e-2, 1e-1),   # seconds per optimisation step: a GPU .. a slow CPU
    (1e-8, 1e-7, 1e-6, 1e-5),         # seconds per extraction query
    (1_000, 12_000, 100_000),         # constraints
))
BUDGETS = (0.3, 1.0, 2.0, 5.0, 10.0, 30.0, 120.0)


def test_plan_cost_grows_with_every_input():
    base = plan_cost(100, 64, 1e-3, 1e-6, 12_000)
    assert plan_cost(200, 64, 1e-3, 1e-6, 12_000) - base == pytest.approx(100 * 1e-3, rel=1e-12)
    assert plan_cost(100, 128, 1e-3, 1e-6, 12_000) > base
    assert plan_cost(100, 64, 1e-3, 2e-6, 12_000) > base
    assert plan_cost(100, 64, 1e-3, 1e-6, 24_000) > base
    for (i, R), (i2, R2) in itertools.product(SETTINGS, SETTINGS):  # so the first setting is the cheapest
        if i <= i2 and R <= R2:
            assert plan_cost(i, R, 1e-3, 1e-6, 12_000) <= plan_cost(i2, R2, 1e-3, 1e-6, 12_000)


@pytest.mark.parametrize("budget", BUDGETS)
def test_choose_plan_is_the_best_setting_that_fits(budget):
    outcomes = set()
    for t_iter, t_query, n in SPEEDS:
        iters, R, predicted, fits = choose_plan(budget, t_iter, t_query, n)
        assert (iters, R) in SETTINGS
        assert predicted == plan_cost(iters, R, t_iter, t_query, n)
        cost = {s: plan_cost(*s, t_iter, t_query, n) for s in SETTINGS}
        fitting = [s for s in SETTINGS if cost[s] <= BUDGET_SAFETY * budget]  # brute force
        outcomes.add(fits)
        if fits:
            assert predicted <= BUDGET_SAFETY * budget
            assert max(score(*s) for s in fitting) == score(iters, R), (budget, t_iter, t_query, n)
            # whatever the weights: no fitting setting has at least as many iterations and as
            # fine a grid, and more of one
            assert not [s for s in fitting if s != (iters, R) and s[0] >= iters and s[1] >= R]
        else:
            assert fitting == []
            assert (iters, R) == (PLAN_ITERS[0], PLAN_RESOLUTIONS[0]) and predicted == min(cost.values())
    if budget in (1.0, 5.0):
        assert outcomes == {True, False}  # the speed grid exercises both branches here


def test_a_bigger_budget_never_gives_a_worse_plan():
    for t_iter, t_query, n in SPEEDS:
        plans = [choose_plan(b, t_iter, t_query, n) for b in BUDGETS]
        scores = [score(i, R) if fits else -1 for i, R, _, fits in plans]
        assert scores == sorted(scores), (t_iter, t_query, n, plans)


def test_a_tiny_budget_gives_the_cheapest_setting_unfitted():
    iters, R, predicted, fits = choose_plan(0.01, 1e-3, 1e-6, 12_000)
    assert not fits and (iters, R) == (min(PLAN_ITERS), min(PLAN_RESOLUTIONS))
    assert predicted == plan_cost(iters, R, 1e-3, 1e-6, 12_000) > 0.01


# measure_speeds times three warm-up steps (clock before and after each; only the last counts)
# and then one batch of 2^15 queries (clock before and after). Binary fractions keep the
# scripted differences exact: the last step takes 2^-6 s, the queries 2^-5 s in all, 2^-20 s each.
STEP_S, QUERY_S, QUERY_BATCH = 2.0 ** -6, 2.0 ** -20, 1 << 15


def _scripted_clock(times):
    it = iter(times)
    calls = []

    def clock():
        calls.append(1)
        return next(it)

    clock.calls = calls
    return clock


def _clock_for_speeds():
    # the first two steps are slow (5 s, 3 s): a planner that timed one of them would plan for
    # a step 200x slower and not fit the budgets below
    return _scripted_clock([0.0, 5.0, 5.0, 8.0, 8.0, 8.0 + STEP_S, 100.0, 100.0 + QUERY_S * QUERY_BATCH])


@pytest.fixture(scope="module")
def decoder():
    torch.manual_seed(0)
    return Decoder(ModelConfig(latent_dim=8, hidden=32, layers=2, skip=()))


def test_measure_speeds_reads_the_clock_it_is_given(decoder):
    clock = _clock_for_speeds()
    t_iter, t_query = measure_speeds(decoder, InferConfig(batch=256), clock)
    assert (t_iter, t_query) == (STEP_S, QUERY_S) and len(clock.calls) == 8
    # with the real clock: positive, finite, and a step of 256 points forward + backward costs
    # more than one query of a point forward only
    t_iter, t_query = measure_speeds(decoder, InferConfig(batch=256))
    assert 0 < t_query < t_iter < 10 and math.isfinite(t_iter)


@pytest.mark.parametrize("budget", [2.0, 10.0, 60.0])
def test_plan_budget_plans_for_the_measured_speeds(decoder, budget):
    n = 12_000
    clock = _clock_for_speeds()
    icfg, ecfg = InferConfig(batch=256, lr=3e-3), ExtractConfig(method="dense", resolution=32, min_component=0)
    infer_cfg, extract_cfg, plan = plan_budget(decoder, budget, icfg, ecfg, n, clock)
    iters, R, predicted, fits = choose_plan(budget, STEP_S, QUERY_S, n)
    assert fits and plan["warning"] is None
    assert plan == {"budget_s": budget, "iters": iters, "resolution": R, "predicted_s": predicted,
                    "seconds_per_iter": STEP_S, "seconds_per_query": QUERY_S, "warning": None}
    assert infer_cfg.iters == iters and (infer_cfg.lr, infer_cfg.batch) == (3e-3, 256)  # the rest kept
    assert (extract_cfg.resolution, extract_cfg.method, extract_cfg.min_component) == (R, "sparse", 0)
    assert len(clock.calls) == 8


def test_plan_budget_warns_when_even_the_cheapest_setting_overruns(decoder):
    n = 12_000
    cheapest = plan_cost(PLAN_ITERS[0], PLAN_RESOLUTIONS[0], STEP_S, QUERY_S, n)
    budget = cheapest / 4
    infer_cfg, extract_cfg, plan = plan_budget(decoder, budget, InferConfig(batch=256), ExtractConfig(), n,
                                               _clock_for_speeds())
    assert (plan["iters"], plan["resolution"]) == (PLAN_ITERS[0], PLAN_RESOLUTIONS[0])
    assert (infer_cfg.iters, extract_cfg.resolution) == (PLAN_ITERS[0], PLAN_RESOLUTIONS[0])
    assert plan["predicted_s"] == cheapest
    w = plan["warning"]
    assert w and f"--budget {budget:g} s" in w and f"{PLAN_ITERS[0]} iterations" in w
    assert f"resolution {PLAN_RESOLUTIONS[0]}" in w and f"{cheapest:.1f} s" in w


@pytest.mark.parametrize("budget", [0, -1.0, float("nan"), float("inf"), "5"])
def test_plan_budget_refuses_a_bad_budget_before_measuring(decoder, budget):
    clock = _scripted_clock([])  # any reading of the clock would raise StopIteration
    with pytest.raises(SdfnetError, match="--budget must be a positive number"):
        plan_budget(decoder, budget, InferConfig(), ExtractConfig(), 12_000, clock)
    assert clock.calls == []
