"""Adaptation: leave the prior where the observation disagrees with it.

After the code fit (``fit.latent.fit_latent``) the field can only be something the decoder was
trained to draw; a real object outside that span (square legs where the prior knows round
ones, an apron, a bin) keeps a residual on its own observation. ``adapt_decoder`` fine-tunes a
*copy* of the decoder's weights, the code fixed, on the same constraints, with a functional
anchor that keeps the field where nothing was observed: anchor points far from every
constraint row (behind and inside the object, where one view says nothing) hold the fitted
prior's values. So the observed side follows the evidence and the unobserved side keeps the
prior's completion (as in test-time training of a network's weights on its own input; the
anchor plays the part of a weight-space regulariser such as an L2 to the trained weights, but
it acts on what the field draws, which is what must not move).

With ``InferConfig.adapt_layers`` only the decoder's last few linear layers move: the frozen
layers below them run once on every constraint row and anchor (``Decoder.trunk``), and each step
runs, and back-propagates through, the head alone (``Decoder.head``). Cheaper, but on held-out
shapes it kept half of what adapting every layer (the default) gains.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

from sdfnet.config import InferConfig
from sdfnet.fit.constraints import Constraints, constraint_loss, constraint_tensors
from sdfnet.fit.latent import ADAPT_THREADS_EVERY, adam_step
from sdfnet.frame import FRAME_BOUNDS
from sdfnet.prior.model import Decoder, autocast_for, freeze
from sdfnet.runtime import adapt_cpu_threads

ANCHOR_CANDIDATES = 1 << 14
"""Uniform candidates in the frame cube from which anchors are picked, in one 16 k-row no-grad
forward (~30 ms here). Of 32 k, the thinnest of six held-out standard shapes' fits (a lamp) had
3118 unobserved candidates within 2 clamps of its surface, so 16 k still meet the 1536 near
anchors wanted (``ANCHOR_NEAR_SHARE`` of 4 x 512); 32 k cost 80 ms."""

ANCHOR_NEAR_SHARE, ANCHOR_NEAR_CLAMPS = 0.75, 2
"""Three quarters of the anchors lie within 2 clamps of the fitted surface (|sdf| < 2 clamp),
where the clamped loss and the mesh live; the rest anywhere (floaters). Not measured."""

ANCHOR_ROWS_FRACTION = 0.5
"""Anchor rows per iteration, as a fraction of the constraint rows (``InferConfig.batch``)."""

TRUNK_CHUNK_ROWS = 1 << 14
"""Rows per no-grad pass of the frozen layers (16 k keep a 256-wide decoder's activations in
cache: ``ExtractConfig.query_batch``)."""

DRIFT_PROBE_ROWS = 1024
"""Observed-surface points, and anchors, on which the report measures how far the field moved
(a mean over 1024 points: its standard error is 1/32 of the spread, ~3 % of the mean when the
spread is about the mean; not measured)."""


@torch.no_grad()
def anchor_points(decoder: Decoder, code: torch.Tensor, constraints: Constraints, cfg: InferConfig
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Points ``(a, 3)`` where no constraint row lies within ``cfg.adapt_radius`` (what the view
    leaves unobserved) and the fitted field's values there ``(a,)``, clamped: the targets that
    keep the prior's completion while the observed side adapts. Empty when the evidence covers
    the whole cube."""
    device = code.device
    rng = np.random.default_rng(cfg.seed + 2)
    lo, hi = FRAME_BOUNDS
    cand = rng.uniform(lo, hi, size=(ANCHOR_CANDIDATES, 3))
    from scipy.spatial import cKDTree

    far = cKDTree(constraints.points).query(cand, distance_upper_bound=cfg.adapt_radius)[0] > cfg.adapt_radius
    cand = cand[far]
    if len(cand) == 0:
        return torch.zeros(0, 3, device=device), torch.zeros(0, device=device)
    P = torch.as_tensor(cand, dtype=torch.float32, device=device)
    with autocast_for(device, cfg.precision):  # the values the fit's own precision draws
        values = decoder(code.reshape(1, -1).expand(len(P), -1), P).float()
    near = torch.nonzero(values.abs() < ANCHOR_NEAR_CLAMPS * cfg.clamp).flatten().cpu().numpy()
    want = int(ANCHOR_ROWS_FRACTION * cfg.batch * 4)  # a pool 4x the rows drawn per iteration
    n_near = min(len(near), int(ANCHOR_NEAR_SHARE * want))
    pick = np.concatenate([rng.choice(near, n_near, replace=False),
                           rng.choice(len(P), min(len(P), want - n_near), replace=False)])
    pick = torch.as_tensor(pick, device=device)
    return P[pick], values[pick].clamp(-cfg.clamp, cfg.clamp)


def _parameter_distance(decoder: Decoder, reference: list[torch.Tensor]) -> float:
    """``||theta - theta_0|| / ||theta_0||`` over every weight of the decoder."""
    num = sum(float((p.detach() - r).pow(2).sum()) for p, r in zip(decoder.parameters(), reference))
    den = sum(float(r.pow(2).sum()) for r in reference)
    return float(np.sqrt(num / max(den, 1e-30)))


@torch.no_grad()
def _drift(before: Decoder, after: Decoder, code: torch.Tensor, points: torch.Tensor, clamp: float) -> float:
    """Mean |change| of the clamped field at ``points (n, 3)`` (0 when there are none)."""
    if len(points) == 0:
        return 0.0
    z = code.reshape(1, -1).expand(len(points), -1)
    return float((after(z, points).clamp(-clamp, clamp) - before(z, points).clamp(-clamp, clamp)).abs().mean())


def adapt_decoder(decoder: Decoder, code: torch.Tensor, constraints: Constraints,
                  cfg: InferConfig = InferConfig()) -> tuple[Decoder, dict]:
    """A copy of ``decoder`` fine-tuned for ``cfg.adapt_iters`` Adam steps (lr ``cfg.adapt_lr``)
    on ``constraints`` with ``code (latent_dim,)`` fixed, anchored to its own values away from
    the evidence (``anchor_points``, weight ``cfg.adapt_anchor``). The given decoder is not
    touched. Returns ``(decoder, stats)``: ``iters``, ``seconds``, ``loss_before`` /
    ``loss_after`` (constraint loss on a fixed subset), ``surface_drift`` and
    ``unobserved_drift`` (mean |change| of the clamped field at observed surface points and at
    the anchors, frame units), ``weight_change`` (relative L2), ``anchors``, ``layers`` (how many adapted)."""
    t0 = time.perf_counter()
    device = next(decoder.parameters()).device
    adapted = freeze(copy.deepcopy(decoder))
    reference = [p.detach().clone() for p in adapted.parameters()]
    first = head_start(adapted, cfg.adapt_layers)
    for p in adapted.head_parameters(first):
        p.requires_grad_(True)
    z = code.detach().to(device).reshape(1, -1)
    P, T, U, F = constraint_tensors(constraints, device)
    A, A_target = anchor_points(decoder, z, constraints, cfg)
    g = torch.Generator().manual_seed(cfg.seed + 3)
    probe = torch.randperm(len(P), generator=g)[:cfg.batch].to(device)
    surface = P[torch.nonzero(~F & (T == 0)).flatten()[:DRIFT_PROBE_ROWS]]
    before = _probe_loss(adapted, z, P[probe], T[probe], U[probe], F[probe], cfg)
    _adapt_steps(adapted, first, z, (P, T, U, F), (A, A_target), g, cfg)
    freeze(adapted)
    stats = {"iters": cfg.adapt_iters, "loss_before": before,
             "loss_after": _probe_loss(adapted, z, P[probe], T[probe], U[probe], F[probe], cfg),
             "surface_drift": _drift(decoder, adapted, z, surface, cfg.clamp),
             "unobserved_drift": _drift(decoder, adapted, z, A[::max(1, len(A) // DRIFT_PROBE_ROWS)], cfg.clamp),
             "weight_change": _parameter_distance(adapted, reference), "anchors": len(A),
             "layers": len(adapted.linears) + 1 - first,
             "seconds": time.perf_counter() - t0}
    return adapted, stats


def head_start(decoder: Decoder, layers: int) -> int:
    """The first hidden layer of the last ``layers`` linear layers (the output layer counted; 0 or
    more than there are: all of them)."""
    return 0 if layers == 0 else max(0, len(decoder.linears) + 1 - layers)


def _adapt_steps(adapted: Decoder, first: int, z: torch.Tensor, rows: tuple, anchors: tuple,
                 g: torch.Generator, cfg: InferConfig) -> None:
    """``cfg.adapt_iters`` Adam steps (fused) on the weights of ``adapted``'s layers ``first..``:
    the frozen layers below run once on every constraint row and anchor, and each step's
    constraint ``rows`` and ``anchors`` go through the head as one batch."""
    P, T, U, F = rows
    A, A_target = anchors
    device = P.device
    params = adapted.head_parameters(first)
    opt = torch.optim.Adam(params, lr=cfg.adapt_lr, fused=device.type in ("cpu", "cuda"))
    autocast = autocast_for(device, cfg.precision)
    X = torch.cat([P, A])
    with torch.no_grad(), autocast:  # the trunk's features, at the precision the head will see
        parts = [adapted.trunk(z.expand(len(x), -1), x, first) for x in X.split(TRUNK_CHUNK_ROWS)]
    inp = torch.cat([i for _, i in parts])
    H = inp if first == 0 else torch.cat([h for h, _ in parts])  # below layer 0 the features are the input
    m, n_anchor = min(cfg.batch, len(P)), min(len(A), int(ANCHOR_ROWS_FRACTION * cfg.batch))
    for it in range(cfg.adapt_iters):
        if it % ADAPT_THREADS_EVERY == 0:
            adapt_cpu_threads(cfg.threads)
        idx = torch.randint(len(P), (m,), generator=g).to(device)
        a = torch.randint(len(A), (n_anchor,), generator=g).to(device) if n_anchor else idx[:0]
        pick = torch.cat([idx, a + len(P)])
        h = H[pick]
        with autocast:
            pred = adapted.head(h, h if H is inp else inp[pick], first).float()
        loss = constraint_loss(pred[:m], T[idx], U[idx], F[idx], cfg).mean()
        if n_anchor:
            loss = loss + cfg.adapt_anchor * (pred[m:].clamp(-cfg.clamp, cfg.clamp) - A_target[a]).abs().mean()
        adam_step(opt, loss, "decoder adaptation", it)


@torch.no_grad()
def _probe_loss(decoder: Decoder, z: torch.Tensor, P, T, U, F, cfg: InferConfig) -> float:
    return float(constraint_loss(decoder(z.expand(len(P), -1), P).float(), T, U, F, cfg).mean())
