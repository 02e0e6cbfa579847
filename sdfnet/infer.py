"""Inference: freeze the decoder and optimise a fresh latent code to fit a (partial) point cloud.

Constraints follow the DeepSDF paper's shape-completion recipe:
surface points (sdf = 0); points at +-eta along normals oriented toward the viewpoint
(sdf = +-eta); free-space points on the camera rays in front of each observed point, where the
sdf must lie in [0, distance to the nearest observed point] (a one-sided loss, both bounds exact).
Depth captures add the same one-sided rows on every ray a pixel proves empty end to end (no return,
or a background hit behind the object): ``evidence.EmptyRays``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import ENCODER_INITS, INITS, InferConfig
from sdfnet.evidence import EmptyRays
from sdfnet.errors import SdfnetError
from sdfnet.model import Decoder, autocast_for
from sdfnet.runtime import adapt_cpu_threads

NORMAL_LENGTH_FLOOR = 1e-12
"""Divisor floor when normalising estimated normals: a zero-length normal stays zero instead of
becoming NaN; a unit normal is far longer. Not measured."""

FREE_SPACE_NEAR_ETAS = 2
"""Free-space samples start this many ``eta`` in front of their observed point along its camera
ray: the point's own +eta sample lies ``eta`` from it, so its free-space samples stay at least
``eta`` away from that equality row. Not measured."""

FREE_SPACE_FAR_CLAMPS = 4
"""Free-space samples end at most this many ``clamp`` in front of their observed point. Past
``clamp`` a row only asks for a non-negative prediction (the upper bound is clamped to ``clamp``
in ``constraint_loss``); the factor 4 was not measured."""

FREE_SPACE_RAY_FRACTION = 0.9
"""Free-space samples also end at most this fraction of the way from their point to the
viewpoint, so none reaches the camera (the ray is known empty only between the two). Not
measured."""

UPPER_CAP = 1e6
"""Equality rows' upper bound (``inf``) enters the float32 tensors capped at this finite value.
``constraint_loss`` clamps the upper bound to ``clamp`` (at most 2.0, ``InferConfig``'s bound),
so any cap above 2 gives the same loss; the cap only keeps the tensor finite (that an ``inf``
would do harm there was not measured)."""

EMPTY_CANDIDATES = 8
"""``empty_ray_points`` draws this many candidates per row it keeps, so the near-silhouette
share can be met even when most of the empty rays pass far from the object. Not measured."""

EMPTY_NEAR_SHARE, EMPTY_NEAR_CLAMPS = 0.75, 4
"""Three quarters of the empty-ray rows lie within 4 clamps of an observed point (there the
bound [0, d] and the sign both bite: a square corner where the truth is round), the rest
anywhere on the rays (floaters far from the object). Not measured."""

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

VIEWPOINT_ON_POINT = 1e-9
"""``check_viewpoint``: a viewpoint closer than this (frame units) to a cloud point lies on it;
the direction to that point is then undefined. Not measured."""

AXIS_DEGENERATE = 1e-6
"""``check_viewpoint``: when the mean unit direction to the points is shorter than this, the
directions cancel out (points all around the viewpoint) and every point counts as behind. Not
measured."""

BEHIND_FRACTION_MAX = 0.01
"""``check_viewpoint``: the largest fraction of points allowed behind the plane through the
viewpoint normal to the mean viewing direction. One depth view sees a cone narrower than a
half-space, but the mean direction only estimates its axis, and noise adds strays: this slack
was not measured."""

MIN_DISTINCT_POINTS = 3
"""``prepare_cloud`` refuses clouds with fewer distinct points: three are the fewest that fit a
plane, hence a normal (``InferConfig.normals_k`` has the same floor)."""


def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, k: int = InferConfig.normals_k) -> np.ndarray:
    """Unit normals ``(n, 3) float64`` of a cloud ``points (n, 3)``, oriented toward ``viewpoint
    (3,)`` (pymeshlab's PCA fit over ``k`` neighbours)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, dtype=np.float64)))
    ms.compute_normal_for_point_clouds(k=k, flipflag=True, viewpos=np.asarray(viewpoint, dtype=np.float64))
    n = ms.current_mesh().vertex_normal_matrix().copy()
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), NORMAL_LENGTH_FLOOR)
    return n


@dataclasses.dataclass
class Constraints:
    """Observations turned into supervision: ``points (m, 3)``, target sdf ``target (m,)`` and,
    for free-space rows, an upper bound ``upper (m,)`` (``inf`` where the target is an equality),
    all in frame units; ``free (m,) bool`` marks the one-sided rows."""
    points: np.ndarray
    target: np.ndarray
    upper: np.ndarray
    free: np.ndarray  # bool mask: one-sided rows


def empty_ray_points(empty: EmptyRays, count: int, cloud_tree, clamp: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points on the ``empty`` rays and their exact sdf upper bounds (distance to the
    nearest observed point, from ``cloud_tree``, a cKDTree of the cloud): ``(points (m, 3),
    upper (m,))``. ``EMPTY_CANDIDATES`` x count candidates are drawn uniformly over rays and
    along them; ``EMPTY_NEAR_SHARE`` of the rows come from those within ``EMPTY_NEAR_CLAMPS``
    clamps of the cloud (silhouettes: where an empty ray decides the shape), the rest from all."""
    m = len(empty.near)
    if count == 0 or m == 0:
        return np.zeros((0, 3)), np.zeros(0)
    k = EMPTY_CANDIDATES * count
    ray = rng.integers(m, size=k)
    t = rng.uniform(empty.near[ray], empty.far[ray])
    pts = empty.origin + empty.directions[ray] * t[:, None]
    upper = cloud_tree.query(pts)[0]
    near = np.flatnonzero(upper < EMPTY_NEAR_CLAMPS * clamp)
    n_near = min(len(near), int(round(EMPTY_NEAR_SHARE * count)))
    pick = np.concatenate([rng.choice(near, n_near, replace=False),
                           rng.choice(k, count - n_near, replace=False)])
    return pts[pick], upper[pick]


def build_constraints(cloud: np.ndarray, viewpoint: np.ndarray | None, cfg: InferConfig,
                      normals: np.ndarray | None = None, empty: EmptyRays | None = None) -> Constraints:
    """Surface, +-eta and free-space constraints from ``cloud (n, 3)`` seen from ``viewpoint
    (3,)`` (None: surface rows only), with optional ``normals (n, 3)`` (estimated when absent;
    flipped toward the viewpoint when given), plus ``cfg.empty_rays`` x n rows on the rays a
    depth capture proves ``empty`` (``empty_ray_points``). See the module docstring."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(cfg.seed)
    pts = [cloud]
    tgt = [np.zeros(len(cloud))]
    if viewpoint is not None:
        if normals is None:
            normals = estimate_normals(cloud, viewpoint, cfg.normals_k)
        else:
            flip = np.einsum("ij,ij->i", normals, viewpoint - cloud) < 0
            normals = np.where(flip[:, None], -normals, normals)
        pts += [cloud + cfg.eta * normals, cloud - cfg.eta * normals]
        tgt += [np.full(len(cloud), cfg.eta), np.full(len(cloud), -cfg.eta)]
    eq_pts, eq_tgt = np.concatenate(pts), np.concatenate(tgt)
    free_pts = np.zeros((0, 3))
    if viewpoint is not None and cfg.free_space > 0:
        rep = np.repeat(cloud, cfg.free_space, axis=0)
        ray = viewpoint - rep
        dist = np.linalg.norm(ray, axis=1, keepdims=True)
        far = np.minimum(FREE_SPACE_FAR_CLAMPS * cfg.clamp, FREE_SPACE_RAY_FRACTION * dist[:, 0])
        t = rng.uniform(FREE_SPACE_NEAR_ETAS * cfg.eta, far)[:, None]
        free_pts = rep + ray / dist * t
    upper = np.full(len(eq_pts), np.inf)
    tree = cKDTree(cloud)
    free_upper = tree.query(free_pts)[0] if len(free_pts) else np.zeros(0)
    if empty is not None:
        e_pts, e_upper = empty_ray_points(empty, cfg.empty_rays * len(cloud), tree, cfg.clamp, rng)
        free_pts, free_upper = np.concatenate([free_pts, e_pts]), np.concatenate([free_upper, e_upper])
    return Constraints(np.concatenate([eq_pts, free_pts]), np.concatenate([eq_tgt, np.zeros(len(free_pts))]),
                       np.concatenate([upper, free_upper]),
                       np.concatenate([np.zeros(len(eq_pts), bool), np.ones(len(free_pts), bool)]))


def _tensors(constraints: Constraints, device: torch.device):
    """The constraints as float32 tensors ``points (m, 3)``, ``target (m,)``, ``upper (m,)``
    (capped at ``UPPER_CAP``) and the bool mask ``free (m,)``."""
    P = torch.as_tensor(constraints.points, dtype=torch.float32, device=device)
    T = torch.as_tensor(constraints.target, dtype=torch.float32, device=device)
    U = torch.as_tensor(np.minimum(constraints.upper, UPPER_CAP), dtype=torch.float32, device=device)
    F = torch.as_tensor(constraints.free, device=device)
    return P, T, U, F


def constraint_loss(pred: torch.Tensor, target: torch.Tensor, upper: torch.Tensor, free: torch.Tensor,
                    cfg: InferConfig) -> torch.Tensor:
    """Per-row loss ``(b,)`` from predictions ``pred (b,)`` against ``target``, ``upper`` ``(b,)``
    and the mask ``free (b,)``: clamped L1 on equality rows; on free-space rows, the distance of
    the prediction from the interval [0, upper] (zero inside it)."""
    c = cfg.clamp
    pc = pred.clamp(-c, c)
    eq = (pc - target.clamp(-c, c)).abs()
    one_sided = torch.relu(-pred) + torch.relu(pc - upper.clamp(max=c))
    return torch.where(free, cfg.free_weight * one_sided, eq)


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
    P, T, U, F = _tensors(constraints, device)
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
    chosen = order[:max(1, cfg.starts - cfg.family_starts)]
    seen = {fam[i] for i in chosen}
    for i in order:
        if len(chosen) == cfg.starts:
            break
        if i not in chosen and fam[i] is not None and fam[i] not in seen:
            chosen.append(i)
            seen.add(fam[i])
    chosen += [i for i in order if i not in chosen][:cfg.starts - len(chosen)]  # fewer families than starts
    return chosen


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


def _keep_start(opt: torch.optim.Adam, code: torch.Tensor, k: int) -> torch.Tensor:
    """Continue with start ``k`` alone: a new leaf ``(1, d)`` that inherits its Adam moments."""
    state = opt.state.pop(code)
    kept = code.detach()[k:k + 1].clone().requires_grad_(True)
    opt.param_groups[0]["params"] = [kept]
    opt.state[kept] = {"step": state["step"], "exp_avg": state["exp_avg"][k:k + 1].clone(),
                       "exp_avg_sq": state["exp_avg_sq"][k:k + 1].clone()}
    return kept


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
    decoder.eval()
    for p in decoder.parameters():
        p.requires_grad_(False)
    g = torch.Generator().manual_seed(cfg.seed)
    P, T, U, F = _tensors(constraints, device)
    code = init_code.detach().clone().to(device).reshape(-1, init_code.shape[-1]).requires_grad_(True)
    starts, kept_start = len(code), None
    opt = torch.optim.Adam([code], lr=cfg.lr)
    autocast = autocast_for(device, cfg.precision)
    best, since, losses = np.inf, 0, []
    t0 = time.perf_counter()
    it = 0
    try:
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
    finally:
        for p in decoder.parameters():
            p.requires_grad_(True)
    ends = _start_losses(decoder, code.detach(), P, T, U, F, cfg) if len(code) > 1 or not losses else np.zeros(1)
    final = int(np.argmin(ends))
    return code.detach()[final], {"iters": it + 1 if losses else 0,
                                  "final_loss": float(np.mean(losses[-FINAL_LOSS_WINDOW:]) if losses else ends[final]),
                                  "seconds": time.perf_counter() - t0, "constraints": len(P),
                                  "starts": starts, "kept_start": final if kept_start is None else kept_start}


def check_viewpoint(cloud: np.ndarray, viewpoint: np.ndarray, name: str = "cloud") -> np.ndarray:
    """The viewpoint as a ``(3,)`` array, or a one-line error when no single depth view from it
    could have produced ``cloud (n, 3)``: not finite, on the cloud, or surrounded by points (a
    camera sees less than a half-space in front of it; a viewpoint inside a closed shape sees
    its walls on all sides)."""
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise SdfnetError(f"{name}: viewpoint must be 3 finite numbers, got {np.asarray(viewpoint).tolist()}")
    d = cloud - vp
    r = np.linalg.norm(d, axis=1)
    if r.min() < VIEWPOINT_ON_POINT:
        raise SdfnetError(f"{name}: viewpoint {vp.tolist()} lies on a point of the cloud")
    u = d / r[:, None]
    axis = u.mean(0)
    behind = float((u @ axis <= 0).mean()) if np.linalg.norm(axis) > AXIS_DEGENERATE else 1.0
    if behind > BEHIND_FRACTION_MAX:
        raise SdfnetError(f"{name}: {behind:.0%} of the points lie behind viewpoint {vp.tolist()}: no single "
                          f"depth view sees all around itself (is the viewpoint inside the shape?)")
    return vp


def prepare_cloud(cloud: np.ndarray, cfg: InferConfig, name: str = "cloud",
                  normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Check a cloud ``(n, 3)`` (finite, non-empty), drop duplicate points (keeping the first
    one's normal), subsample to ``cfg.max_points``. Returns ``(cloud (m, 3), normals (m, 3) | None)``."""
    cloud = np.asarray(cloud, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0:
        raise SdfnetError(f"{name}: expected a non-empty (n, 3) point cloud, got shape {cloud.shape}")
    if not np.isfinite(cloud).all():
        raise SdfnetError(f"{name}: point cloud has NaN or Inf coordinates")
    if normals is not None and np.shape(normals) != cloud.shape:
        raise SdfnetError(f"{name}: {len(normals)} normals for {len(cloud)} points")
    # rows as opaque 24-byte keys: 4-7x faster than np.unique(axis=0) on 10^6 points
    # (+ 0.0 turns -0.0 into 0.0, which np.unique(axis=0) counted as equal)
    rows = np.ascontiguousarray(cloud + 0.0).view(np.dtype((np.void, cloud.dtype.itemsize * 3))).ravel()
    _, keep = np.unique(rows, return_index=True)
    keep = np.sort(keep)
    if len(keep) < MIN_DISTINCT_POINTS:
        raise SdfnetError(f"{name}: need at least {MIN_DISTINCT_POINTS} distinct points, got {len(keep)}")
    if len(keep) > cfg.max_points:
        keep = np.sort(np.random.default_rng(cfg.seed).choice(keep, cfg.max_points, replace=False))
    return cloud[keep], (None if normals is None else np.asarray(normals, np.float64)[keep])
