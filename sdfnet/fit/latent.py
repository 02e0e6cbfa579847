"""Inference: freeze the decoder and optimise a fresh latent code to fit a (partial) point cloud.

Constraints follow the DeepSDF paper's shape-completion recipe:
surface points (sdf = 0); points at +-eta along normals oriented toward the viewpoint
(sdf = +-eta); free-space points on the camera rays in front of each observed point, where the
sdf must lie in [0, distance to the nearest observed point] (a one-sided loss, both bounds exact).
Depth captures add the same one-sided rows on every ray a pixel proves empty end to end (no return,
or a background hit behind the object): ``evidence.EmptyRays``.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import ENCODER_INITS, INITS, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.fit.constraints import Constraints, constraint_loss, constraint_tensors
from sdfnet.prior.model import Decoder, autocast_for, frozen
from sdfnet.runtime import adapt_cpu_threads

SELECT_ROWS = 16384
"""Rows on which several starts are compared before one continues: every row of a typical
single-view capture (3 k points x 5 rows), at the cost of ~4 fit iterations per start."""

SCREEN_ROWS, FINALISTS = 2048, 2
"""Before that comparison, every start is screened on the first 2048 of those rows and only
the best two are scored on all: for 8 starts on a 12 k-row capture 40 k rows instead of 96 k
(which took 0.15-0.19 s of a ~2 s reconstruction here), still 16x the rows a start sees in a fit
step. On 18 held-out shapes the median F@1 % stayed 0.804."""

RANDOM_INIT_STD = 0.01
"""Std of ``init = "random"`` codes: DeepSDF's reconstruction starts from N(0, 0.01^2)."""

BEST_INIT_SUBSET = 1024
"""Constraints (a fixed seeded subset) on which ``init = "best"`` scores every candidate code:
one decoder forward of this many rows per training code. Not measured (a cost/noise trade-off)."""

LR_DROP_FACTOR = 10
"""The learning rate is divided by this at ``InferConfig.lr_drop_at``: DeepSDF's reconstruction
multiplies it by 0.1."""

ADAPT_THREADS_EVERY = 25
"""Iterations between checks of the machine's load (sdfnet/runtime.py): ~0.25 s of fitting
against ~0.1 ms for the check."""
IMPROVEMENT_RATIO = 0.999
"""Early stopping: a step counts as an improvement when its loss is below this times the best so
far (0.1 %, as ``InferConfig.patience`` documents). Not measured."""

EARLY_STOP_AFTER = 4
"""Early stopping is allowed only after ``iters // EARLY_STOP_AFTER`` iterations (the first
quarter always runs). Not measured."""

FINAL_LOSS_WINDOW = 10
"""``stats["final_loss"]`` is the mean of the last this-many iterations' minibatch losses (one
minibatch is noisy). Not measured."""


SCORE_CHUNK_ROWS = 1 << 14
"""``score_codes`` runs at most this many rows (codes x constraints) per decoder forward: 16 k
rows keep a 256-wide decoder's activations in cache (``ExtractConfig.query_batch``)."""


@torch.no_grad()
def score_codes(decoder: Decoder, codes: torch.Tensor, P, T, U, F, cfg: InferConfig) -> torch.Tensor:
    """Mean constraint loss ``(k,)`` of each code ``(k, d)`` on the same rows ``P (m, 3)``, ``T``,
    ``U``, ``F`` ``(m,)`` (``constraint_loss``), batched over codes under the fit's autocast."""
    autocast = autocast_for(P.device, cfg.precision)
    per = max(1, SCORE_CHUNK_ROWS // len(P))
    out = []
    for s in range(0, len(codes), per):
        z = codes[s:s + per]
        with autocast:
            pred = decoder(z.repeat_interleave(len(P), 0), P.repeat(len(z), 1)).float()
        rows = constraint_loss(pred, T.repeat(len(z)), U.repeat(len(z)), F.repeat(len(z)), cfg)
        out.append(rows.view(len(z), -1).mean(1))
    return torch.cat(out)


PRESCREEN_ROWS, PRESCREEN_KEEP = 128, 4
"""With init = encoder, every training code is first scored on this many of the
``BEST_INIT_SUBSET`` rows, and only the best ``PRESCREEN_KEEP x starts`` of them on all: a
sixth of the cost of scoring every code on every row. Not measured for accuracy."""


@torch.no_grad()
def initial_code(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, cfg: InferConfig,
                 families: list[str] | None = None, proposal: torch.Tensor | None = None) -> torch.Tensor:
    """The starting codes ``(k, latent_dim)`` from the training ``codes (c, latent_dim)``: ``mean``
    of them, ``zero``, ``random`` (DeepSDF: N(0, 0.01^2)) (k = 1); ``best``: the ``cfg.starts``
    training codes (or the mean) with the lowest loss on a fixed subset of ``BEST_INIT_SUBSET``
    constraints, best first; with ``families`` (one per code), ``cfg.family_starts`` of them are
    the best code of each family not yet chosen. ``encoder``: ``starts // 2`` starts are the
    training codes nearest the encoder's ``proposal (1, d)``, the rest the best-scoring others
    (every code scored on ``PRESCREEN_ROWS`` rows, the best ``PRESCREEN_KEEP x starts`` of those
    on all), ordered by score: however wrong the proposal, the prescreen's best code is among
    the starts (at ``starts`` 1 it is the only one); ``family_starts`` applies to ``best`` only;
    ``proposal``: the proposal itself (k = 1). ``auto``: encoder when a
    proposal is given, else best.

    Why the proposal's neighbours and not the proposal: on 8 held-out shapes (100 iterations),
    fits from the raw proposal reached lower constraint losses but worse shapes (median F@1 %
    0.64; a chair 0.64 against 0.71): the encoder's codes lie off the codes the decoder was
    trained on, where a field fits the visible side and invents the rest. Its nearest training
    codes (0.75) and those beside the best-scoring ones (0.77) did better than the best-scoring
    alone (0.73)."""
    init = cfg.init if cfg.init != "auto" else "encoder" if proposal is not None else "best"
    if init == "mean":
        return codes.mean(0, keepdim=True)
    if init == "zero":
        return torch.zeros(1, codes.shape[1], device=codes.device)
    if init == "random":
        z = torch.randn(1, codes.shape[1], generator=torch.Generator().manual_seed(cfg.seed))
        return z.to(codes.device) * RANDOM_INIT_STD
    if init not in ("best", "encoder", "proposal"):
        raise SdfnetError(f"unknown init '{init}' (use {', '.join(INITS)})")
    if init in ENCODER_INITS and proposal is None:
        raise SdfnetError(f"init '{init}' needs the encoder's proposal (TrainedModel.propose)")
    if init == "proposal":
        return proposal.reshape(1, -1).to(codes.device)
    device = codes.device
    P, T, U, F = constraint_tensors(constraints, device)
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:BEST_INIT_SUBSET].to(device)
    rows = P[idx], T[idx], U[idx], F[idx]
    cands = torch.cat([codes.mean(0, keepdim=True), codes])
    fam = None if not families else [None] + list(families)  # the mean belongs to no family
    if init == "best":
        return cands[_chosen_starts(score_codes(decoder, cands, *rows, cfg).argsort().tolist(), fam, cfg)]
    # encoder: the training codes nearest the proposal, then the best-scoring ones; the fast path
    # scores every code on a few rows first and only the likely winners on all
    near = (cands - proposal.to(device).reshape(1, -1)).norm(dim=1).argsort()[:cfg.starts // 2].tolist()
    few = tuple(r[:PRESCREEN_ROWS] for r in rows)
    ranked = score_codes(decoder, cands, *few, cfg).argsort()[:PRESCREEN_KEEP * cfg.starts].tolist()
    pool = list(dict.fromkeys(near + ranked))
    losses = score_codes(decoder, cands[pool], *rows, cfg)
    by_score = [pool[i] for i in losses.argsort().tolist()]
    chosen = near + [i for i in by_score if i not in near][:cfg.starts - len(near)]
    return cands[sorted(chosen, key=by_score.index)]


def _chosen_starts(order: list[int], fam: list[str | None] | None, cfg: InferConfig) -> list[int]:
    """Indices of ``cfg.starts`` candidates in score ``order``, ``cfg.family_starts`` of them the
    best of a family (``fam``: each candidate's, None for the mean) not yet chosen."""
    if not fam or cfg.family_starts == 0:
        return order[:cfg.starts]
    return top_up_by_family(order[:max(1, cfg.starts - cfg.family_starts)], order, fam.__getitem__, cfg.starts)


def top_up_by_family(chosen: list, order: list, family_of: Callable, n: int) -> list:
    """``chosen`` topped up to ``n`` candidates from ``order`` (best first): the best of each family
    (``family_of(candidate)``, None for none) not yet among them, then, with fewer families than
    places, the best of the rest. A box's front fits one view of almost anything: without this,
    every start can be a shelf."""
    seen = {family_of(c) for c in chosen}
    for c in order:
        if len(chosen) >= n:
            break
        f = family_of(c)
        if c not in chosen and f is not None and f not in seen:
            chosen.append(c)
            seen.add(f)
    return chosen + [c for c in order if c not in chosen][:n - len(chosen)]


@torch.no_grad()
def _start_losses(decoder: Decoder, code: torch.Tensor, P, T, U, F, cfg: InferConfig) -> np.ndarray:
    """Loss ``(k,)`` of each start ``code (k, d)`` (code prior included) on the same seeded
    ``SELECT_ROWS`` constraint rows (minibatch losses of a few hundred rows per start are too
    noisy to choose by: on a held-out bottle they picked a start at F@1 % 0.73 over one at
    0.99); inf for the starts the screen drops (``SCREEN_ROWS``)."""
    g = torch.Generator().manual_seed(cfg.seed + 1)
    idx = torch.randperm(len(P), generator=g)[:SELECT_ROWS].to(P.device)
    prior = cfg.code_reg * code.pow(2).mean(1)
    if len(code) <= FINALISTS or len(idx) <= SCREEN_ROWS:
        return (score_codes(decoder, code, P[idx], T[idx], U[idx], F[idx], cfg) + prior).cpu().numpy()
    few = idx[:SCREEN_ROWS]
    screened = score_codes(decoder, code, P[few], T[few], U[few], F[few], cfg) + prior
    final = screened.argsort()[:FINALISTS]
    out = torch.full((len(code),), float("inf"), device=code.device)
    out[final] = score_codes(decoder, code[final], P[idx], T[idx], U[idx], F[idx], cfg) + prior[final]
    return out.cpu().numpy()


def keep_rows(opt: torch.optim.Adam, group: dict, param: torch.Tensor, rows) -> torch.Tensor:
    """Continue with the ``rows`` (an index or a slice) of ``param``, a stack of starts, alone: a
    new leaf in ``param``'s place in ``group`` (one of ``opt.param_groups``) that inherits those
    rows' Adam moments (none before the first step)."""
    kept = param.detach()[rows].clone().requires_grad_(True)
    state = opt.state.pop(param, None)
    if state:
        opt.state[kept] = {"step": state["step"], "exp_avg": state["exp_avg"][rows].clone(),
                           "exp_avg_sq": state["exp_avg_sq"][rows].clone()}
    group["params"] = [kept]
    return kept


def _keep_start(opt: torch.optim.Adam, code: torch.Tensor, k: int) -> torch.Tensor:
    """Continue with start ``k`` alone: a new leaf ``(1, d)`` that inherits its Adam moments."""
    return keep_rows(opt, opt.param_groups[0], code, slice(k, k + 1))


def adam_step(opt: torch.optim.Optimizer, loss: torch.Tensor, what: str, iteration: int) -> None:
    """One optimiser step on ``loss``, refusing a non-finite loss in one line (``what`` diverged
    at ``iteration``, 0-based) so NaN never reaches the parameters."""
    if not torch.isfinite(loss):
        raise SdfnetError(f"{what} diverged at iteration {iteration + 1} (non-finite loss)")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def fit_latent(decoder: Decoder, constraints: Constraints, init_code: torch.Tensor,
               cfg: InferConfig = InferConfig(),
               progress: Callable[[int, int, float], None] | None = None) -> tuple[torch.Tensor, dict]:
    """Optimise a code from ``init_code`` (``(latent_dim,)``, or ``(k, latent_dim)``: k starts)
    with the decoder frozen. Several starts share each iteration's ``cfg.batch`` rows (one
    decoder forward, the same FLOPs as one start) until ``cfg.prune_at`` of the iterations, when
    the start with the lowest loss on the same rows (``_start_losses``) continues alone; starts
    still side by side at the end are chosen the same way. Returns ``(code (latent_dim,),
    stats)``: ``iters`` run, ``final_loss`` (mean of the last ``FINAL_LOSS_WINDOW`` losses),
    ``seconds`` (wall time), ``constraints`` (rows), ``starts`` and ``kept_start``.

    ``progress(iteration, iters, loss)`` is called after every step (e.g. a progress bar)."""
    device = next(decoder.parameters()).device
    g = torch.Generator().manual_seed(cfg.seed)
    P, T, U, F = constraint_tensors(constraints, device)
    code = init_code.detach().clone().to(device).reshape(-1, init_code.shape[-1]).requires_grad_(True)
    starts, kept_start = len(code), None
    opt = torch.optim.Adam([code], lr=cfg.lr)
    autocast = autocast_for(device, cfg.precision)
    best, since, losses = np.inf, 0, []
    t0 = time.perf_counter()
    it = 0
    with frozen(decoder):
        for it in range(cfg.iters):
            if it % ADAPT_THREADS_EVERY == 0:
                adapt_cpu_threads(cfg.threads)
            if it == int(cfg.iters * cfg.lr_drop_at):
                for grp in opt.param_groups:
                    grp["lr"] = cfg.lr / LR_DROP_FACTOR
            if len(code) > 1 and it >= int(cfg.iters * cfg.prune_at):
                kept_start = int(np.argmin(_start_losses(decoder, code.detach(), P, T, U, F, cfg)))
                code = _keep_start(opt, code, kept_start)
            k = len(code)
            per = max(1, min(cfg.batch, len(P)) // k)
            idx = torch.randint(len(P), (k * per,), generator=g).to(device)
            with autocast:
                pred = decoder(code.repeat_interleave(per, 0), P[idx]).float()
            rows = constraint_loss(pred, T[idx], U[idx], F[idx], cfg).view(k, per).mean(1)
            per_start = rows + cfg.code_reg * code.pow(2).mean(1)
            adam_step(opt, per_start.sum(), "latent optimisation", it)
            lv = float(per_start.detach().min())
            losses.append(lv)
            if progress is not None:
                progress(it + 1, cfg.iters, lv)
            if lv < best * IMPROVEMENT_RATIO:
                best, since = lv, 0
            else:
                since += 1
                if cfg.patience and since >= cfg.patience and it > cfg.iters // EARLY_STOP_AFTER and k == 1:
                    break
    ends = _start_losses(decoder, code.detach(), P, T, U, F, cfg) if len(code) > 1 or not losses else np.zeros(1)
    final = int(np.argmin(ends))
    return code.detach()[final], {"iters": it + 1 if losses else 0,
                                  "final_loss": float(np.mean(losses[-FINAL_LOSS_WINDOW:]) if losses else ends[final]),
                                  "seconds": time.perf_counter() - t0, "constraints": len(P),
                                  "starts": starts, "kept_start": final if kept_start is None else kept_start}
