"""Pose: the similarity transform from the model's frame into a capture's, fitted with the code.

What ``--pose auto`` runs (``pipelines.posed.reconstruct_posed``).

A capture's points are first turned so that its up direction is +y (``up_rotation``; the
support plane's normal, an extrinsic's world +y, or the user's ``--up``). What is left is a yaw
about +y, a shift and a scale: a point ``m`` of the model's frame lands at

    c = scale * R_yaw(yaw) m + shift        (in the up-turned capture frame)

with ``shift[1]`` tied to the floor, so the model's floor (y = ``FLOOR_Y``) lands on the capture's
floor height. ``fit_pose`` optimises yaw, the shift on the floor, log scale and the code together
(DSP-SLAM fits the same 7-DoF pose with Gauss-Newton; here Adam, several starts batched through the
decoder as one tensor as ``fit.latent.fit_latent`` does: many hypotheses aligned pose-only, the best
few fitted with their codes). Constraints stay in capture units; the decoder sees their points
mapped into its frame and its sdf, times the scale, is compared with the targets in capture
units at a fixed clamp (``_pose_rows`` says why neither unit alone works).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import InferConfig
from sdfnet.fit.constraints import Constraints, constraint_loss, constraint_tensors
from sdfnet.fit.latent import LR_DROP_FACTOR, SELECT_ROWS, adam_step, keep_rows, top_up_by_family
from sdfnet.frame import FLOOR_Y, yaw_matrix
from sdfnet.prior.model import Decoder, autocast_for, frozen

YAW_HYPOTHESES = 12
"""Yaw starts every 30 degrees from the footprint's principal axis. The loss's basin in yaw is
about +-20 degrees wide (a held-out table: 8x the minimum 20 degrees off), and one view's
footprint axis was 25 degrees off the table's own, so the axis and its quarter turns alone
missed it."""

POSE_LR_YAW, POSE_LR_SHIFT, POSE_LR_LOG_SCALE = 0.02, 0.01, 0.01
"""Adam step sizes for yaw (radians), the shift (in units of the initial scale) and log scale:
about 1 degree, 1 % of the object and 1 % of its size per step, so 300 steps can turn a start a
quarter turn and move it half its size. Not measured."""

POSE_SCALE_SLACK = 1.5
"""A start's scale stays within 1.5x of where it began (its code's height-matched scale; the
code's own height moves in the fit too): where no code fits, the trained field far
from its shapes saturates, and shrinking the object always lowered the loss (a mug at 5 % of
its size)."""

POSE_ONLY = 0.3
"""Share of the iterations in which only the pose moves (the code stays at its start)."""

SEARCH_STARTS = 4
"""A posed fit aligns ``SEARCH_STARTS x cfg.starts`` hypotheses in its pose-only phase and
continues with the best ``cfg.starts``: scored before alignment (the centre guessed, the scale
read from heights), the right code at the right scale ranked below shorter codes scaled up (a
held-out table's starts all 1.2-1.4x too big, where the true pose's loss was lower). The
pose-only steps cost the same whatever the number of starts (they share each step's rows)."""

def posed_fit_config(cfg: InferConfig) -> InferConfig:
    """``cfg`` as ``fit_pose`` runs it: ``pose_iters`` iterations of ``pose_batch`` rows at
    ``pose_lr`` (the posed fit was measured at these; the code fit's own are tuned apart)."""
    return dataclasses.replace(cfg, iters=cfg.pose_iters, batch=cfg.pose_batch, lr=cfg.pose_lr)


SEARCH_SELECT_ROWS = 4096
"""Rows on which the aligned hypotheses are ranked (shared by all: 32 x 4096 = 0.13 M rows)."""

POSE_FAMILY_STARTS = 4
"""Of the hypotheses a posed fit aligns, this many go to the best of each family not yet among
them: with unknown scale, a shelf code scaled to a chair's height won every start on a held-out
chair (F@1 % 0.27; with family starts 0.80, the unposed fit's 0.82). Once aligned, the best
``cfg.starts`` go on whatever their family."""

@dataclasses.dataclass
class Pose:
    """Model frame -> capture frame: ``c = up.T @ (scale * yaw_matrix(yaw) @ m + shift)``."""
    yaw: float
    shift: np.ndarray
    scale: float
    up: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous model -> capture transform (row-major, column vectors)."""
        m = np.eye(4)
        m[:3, :3] = self.up.T @ (self.scale * yaw_matrix(self.yaw))
        m[:3, 3] = self.up.T @ np.asarray(self.shift, dtype=np.float64)
        return m

    def to_capture(self, points: np.ndarray) -> np.ndarray:
        """``points (n, 3)`` of the model's frame in the capture's frame."""
        m = self.matrix()
        return np.asarray(points) @ m[:3, :3].T + m[:3, 3]

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """``points (n, 3)`` of the capture's frame in the model's frame (the inverse of ``to_capture``)."""
        m = np.linalg.inv(self.matrix())
        return np.asarray(points) @ m[:3, :3].T + m[:3, 3]


def yaw_hypotheses(points: np.ndarray, count: int = YAW_HYPOTHESES) -> np.ndarray:
    """``(count,)`` yaw starts (radians) from the principal axis of the xz footprint of
    ``points (n, 3)`` (up-turned capture frame) and its turns by ``2 pi / count``."""
    xz = np.asarray(points)[:, [0, 2]]
    xz = xz - xz.mean(0)
    _, vecs = np.linalg.eigh(xz.T @ xz)
    major = vecs[:, -1]
    # the model's x axis (yaw 0) along the major axis: R_yaw maps +x to (cos, -sin) in (x, z)
    base = float(np.arctan2(-major[1], major[0]))
    return base + 2 * np.pi * np.arange(count) / count


def _to_model(P: torch.Tensor, yaw: torch.Tensor, shift_xz: torch.Tensor, log_scale: torch.Tensor,
              floor_y: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Points ``P (k, b, 3)`` of the up-turned capture frame mapped into the model's frame by each
    start's pose (``yaw, log_scale (k,)``, ``shift_xz (k, 2)``), and each start's scale ``(k,)``."""
    s = log_scale.exp()
    ty = floor_y - FLOOR_Y * s  # the model's floor lands on the capture's
    t = torch.stack([shift_xz[:, 0], ty, shift_xz[:, 1]], 1)
    q = (P - t[:, None]) / s[:, None, None]
    c, sn = yaw.cos()[:, None], yaw.sin()[:, None]
    m = torch.stack([c * q[..., 0] - sn * q[..., 2], q[..., 1], sn * q[..., 0] + c * q[..., 2]], -1)
    return m, s


def _same_rows(P, T, U, F, idx: torch.Tensor, k: int) -> tuple:
    """The rows ``idx`` of ``P, T, U, F``, the same for each of ``k`` starts: ``(k, b, 3)`` and ``(k, b)`` views."""
    return P[idx].expand(k, -1, -1), T[idx].expand(k, -1), U[idx].expand(k, -1), F[idx].expand(k, -1)


def _start_rows(constraints: Constraints, cfg: InferConfig, k: int, device: torch.device,
                rows: int | None = None) -> tuple:
    """The first ``rows`` (default ``cfg.pose_start_rows``) of the seeded rows every hypothesis is
    scored on, for ``k`` of them (``_same_rows``): fewer rows are a prefix of the same draw."""
    P, T, U, F = constraint_tensors(constraints, device)
    n = cfg.pose_start_rows if rows is None else min(rows, cfg.pose_start_rows)
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:n].to(device)
    return _same_rows(P, T, U, F, idx, k)


def _pose_rows(decoder: Decoder, code, yaw, shift_xz, log_scale, P, T, U, F, floor_y: float,
               cfg: InferConfig) -> torch.Tensor:
    """Per-start mean constraint loss ``(k,)`` on the rows ``P (k, b, 3)`` (targets ``T, U, F
    (k, b)``), all in capture units: the decoder's sdf at the mapped points times the start's
    scale is the moved shape's sdf (an sdf scales with its shape), compared at the clamp
    ``cfg.clamp`` of the capture's units (the caller's ``capture_cfg``). Weighed in model units
    instead, a larger scale always cost less (every residual shrinks with it: a chair blown up
    2.6x); clamped in model units and weighed by the scale, a smaller one did (a poorly fitting
    mug shrank to 5 % of its size, every row at the clamp)."""
    m, s = _to_model(P, yaw, shift_xz, log_scale, floor_y)
    k, b = P.shape[:2]
    with autocast_for(P.device, cfg.precision):  # as the unposed fit: bf16 where it is fast (3.3x on AMX)
        pred = decoder(code.repeat_interleave(b, 0), m.reshape(-1, 3)).float()
    pred = pred.view(k, b) * s[:, None]
    return constraint_loss(pred.reshape(-1), T.reshape(-1), U.reshape(-1), F.reshape(-1), cfg).view(k, b).mean(1)


def capture_cfg(cfg: InferConfig, scale0: float) -> InferConfig:
    """``cfg`` with its clamp in capture units: the model's clamp at the typical scale ``scale0``."""
    return dataclasses.replace(cfg, clamp=cfg.clamp * scale0)


START_REFINE = 4
"""With ``cfg.pose_start_coarse_rows``, the hypotheses rescored on every row: per start kept, this
many of the coarse ranking's best, as many again within each yaw (``pose_starts`` keeps at most
its share per yaw) and this many within each family (it keeps the best of each): what a coarse
ranking must keep for the kept starts to be the fine ranking's. Not measured."""


def _placement_scores(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, floor_y: float,
                      yaws: np.ndarray, centres: np.ndarray, base: np.ndarray, cfg: InferConfig,
                      rows: int | None = None) -> torch.Tensor:
    """``(len(yaws) * m, c)`` loss of every code at every yaw and centre (``start_scores``'s rows)
    on the first ``rows`` seeded rows (``_start_rows``); ``base (c,)``: each code's log scale."""
    device = codes.device
    k = len(codes)
    sel = _start_rows(constraints, cfg, k, device, rows)
    lsc = torch.as_tensor(base, dtype=torch.float32, device=device)
    ccfg = capture_cfg(cfg, float(np.exp(np.median(base))))
    xz = [torch.as_tensor(np.tile(c, (k, 1)), dtype=torch.float32, device=device) for c in centres]
    return torch.stack([_pose_rows(decoder, codes, torch.full((k,), float(y), device=device), sxz, lsc, *sel,
                                   floor_y, ccfg).cpu() for y in yaws for sxz in xz])


def _refine_set(coarse: torch.Tensor, per_placement: int, count: int, families: list | None) -> np.ndarray:
    """Flat indices into ``coarse (p, c)`` (``p = yaws x per_placement`` placements) to rescore:
    the best ``START_REFINE * count`` overall, the best ``START_REFINE * ceil(count / yaws)`` of
    each yaw and the best ``START_REFINE`` of each family."""
    p, c = coarse.shape
    flat = coarse.flatten().numpy()
    n_yaws = p // per_placement
    keep = [np.argsort(flat)[:START_REFINE * count]]
    per_yaw = START_REFINE * -(-count // n_yaws)
    by_yaw = coarse.view(n_yaws, per_placement * c).numpy()
    for y in range(n_yaws):
        keep.append(y * per_placement * c + np.argsort(by_yaw[y])[:per_yaw])
    fam = np.asarray(families if families is not None else [None] * c, dtype=object)
    for f in set(fam.tolist()):
        cols = np.flatnonzero(fam == f)
        sub = coarse[:, cols].numpy()
        best = np.argsort(sub.ravel())[:START_REFINE]
        keep.append((best // len(cols)) * c + cols[best % len(cols)])
    return np.unique(np.concatenate(keep))


@torch.no_grad()
def start_scores(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, floor_y: float,
                 yaws: np.ndarray, centres: np.ndarray, scales, cfg: InferConfig,
                 families: list[str] | None = None, count: int | None = None) -> torch.Tensor:
    """``(len(yaws) * m, c)`` loss of every training code ``codes (c, d)`` at every yaw and every
    centre of ``centres (m, 2)`` (or one, ``(2,)``; row ``i * m + j``: yaw ``i``, centre ``j``), at
    its scale in ``scales`` (one, or ``(c,)``), on ``cfg.pose_start_rows`` seeded rows: what
    ``pose_starts`` ranks. With ``cfg.pose_start_coarse_rows`` (under ``pose_start_rows``), every
    hypothesis is scored on that many rows first and only ``_refine_set``'s (for ``count`` kept
    starts, ``families`` one per code) on all of them; the rest rank after those, by their coarse
    loss (their entries are that loss shifted above every rescored one)."""
    k = len(codes)
    centres = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    base = np.log(np.broadcast_to(np.asarray(scales, dtype=np.float64), (k,)))
    coarse_rows = cfg.pose_start_coarse_rows
    if not 0 < coarse_rows < cfg.pose_start_rows:
        return _placement_scores(decoder, codes, constraints, floor_y, yaws, centres, base, cfg)
    coarse = _placement_scores(decoder, codes, constraints, floor_y, yaws, centres, base, cfg, coarse_rows)
    flat = _refine_set(coarse, len(centres), count or cfg.starts, families)
    pl, ci = np.divmod(flat, k)
    device = codes.device
    yaw = torch.as_tensor(np.asarray(yaws, dtype=np.float64)[pl // len(centres)], dtype=torch.float32, device=device)
    sxz = torch.as_tensor(centres[pl % len(centres)], dtype=torch.float32, device=device)
    lsc = torch.as_tensor(base[ci], dtype=torch.float32, device=device)
    fine = _pose_rows(decoder, codes[torch.as_tensor(ci, device=device)], yaw, sxz, lsc,
                      *_start_rows(constraints, cfg, len(flat), device), floor_y,
                      capture_cfg(cfg, float(np.exp(np.median(base))))).cpu()
    ranked = coarse - coarse.min() + fine.max() + 1.0
    ranked.view(-1)[torch.as_tensor(flat)] = fine
    return ranked


@torch.no_grad()
def pose_starts(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, floor_y: float,
                yaws: np.ndarray, centres: np.ndarray, scales, cfg: InferConfig,
                families: list[str] | None = None, count: int | None = None) -> tuple:
    """The ``count`` (default ``cfg.starts``) best (code, yaw, centre, scale) hypotheses: every
    candidate code (the training ``codes (c, d)``) at every yaw in ``yaws`` and every xz centre
    of ``centres (m, 2)`` (or one, ``(2,)``), at the scale ``scales`` (one number, or ``(c,)``,
    one per code: where that training shape would be as tall as the observation), scored on
    ``cfg.pose_start_rows`` seeded rows. The first ``count - POSE_FAMILY_STARTS`` are the best
    hypotheses, at most ``ceil(count / len(yaws))`` per yaw (left to the scores alone, every start
    crowded onto one wrong yaw: a chair a quarter turn off, where its seat still fits), the rest
    the best of each family (``families``, one per code) not yet chosen (a shelf's front fits one
    view of almost anything).
    Returns ``(code (k, d), yaw (k,), shift_xz (k, 2), log_scale (k,))`` tensors, best first."""
    device = codes.device
    k = len(codes)
    centres = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    base = np.log(np.broadcast_to(np.asarray(scales, dtype=np.float64), (k,)))
    n = min(count or cfg.starts, len(yaws) * len(centres) * k)
    scores = start_scores(decoder, codes, constraints, floor_y, yaws, centres, scales, cfg, families, n)
    order = [divmod(int(i), k) for i in scores.flatten().argsort()]  # (placement = yaw * m + centre, code)
    per_yaw = -(-n // len(yaws))
    fam = families or [None] * k
    chosen, per = [], {}
    for p, c in order:
        if len(chosen) >= max(1, n - POSE_FAMILY_STARTS):
            break
        y = p // len(centres)
        if per.get(y, 0) < per_yaw:
            chosen.append((p, c))
            per[y] = per.get(y, 0) + 1
    chosen = top_up_by_family(chosen, order, lambda h: fam[h[1]], n)
    ps, cs = np.array([p for p, _ in chosen]), [c for _, c in chosen]
    yaw = torch.as_tensor(np.asarray(yaws)[ps // len(centres)], dtype=torch.float32, device=device)
    log_scale = torch.as_tensor(base[cs], dtype=torch.float32, device=device)
    chosen_xz = torch.as_tensor(centres[ps % len(centres)], dtype=torch.float32, device=device)
    return codes[torch.as_tensor(cs, device=device)].clone(), yaw, chosen_xz, log_scale



def representative_codes(codes: torch.Tensor, families: list[str], count: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``count`` of the training ``codes (c, d)`` that stand for all of
    them as pose-search starts: each family (``families``, one per code) gets its share of
    ``count`` (at least one code), the code nearest each centre of a seeded k-means++ clustering
    of that family's codes (``scipy.cluster.vq.kmeans2``; two centres may share a nearest code,
    so a family can get fewer). ``count`` 0, or at least ``c``: every index. The starts' scoring
    grows with the codes scored, and a prior trained on 960 shapes scores 5x the hypotheses of one
    trained on 194."""
    import warnings

    from scipy.cluster.vq import kmeans2

    k = len(codes)
    if count <= 0 or count >= k:
        return np.arange(k)
    z = codes.detach().float().cpu().numpy().astype(np.float64)
    fam = np.asarray(families)
    names = list(dict.fromkeys(families))
    rng = np.random.default_rng(seed)
    keep = []
    for name in names:
        idx = np.flatnonzero(fam == name)
        share = min(len(idx), max(1, round(count * len(idx) / k)))
        if share == len(idx):
            keep.extend(idx)
            continue
        with warnings.catch_warnings():  # an empty cluster keeps its centre: its nearest code is still a code
            warnings.simplefilter("ignore", UserWarning)
            centres, _ = kmeans2(z[idx], share, minit="++", seed=rng)
        nearest = ((z[idx][None] - centres[:, None]) ** 2).sum(-1).argmin(1)
        keep.extend(idx[np.unique(nearest)])
    return np.sort(np.asarray(keep, dtype=np.int64))


PROPOSAL_SCALE_QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)
"""The encoder proposes a code for every yaw hypothesis at each of these quantiles of the
training codes' height-matched scales: the scale is what the training codes' scoring got wrong
(a short table scaled up 1.4x outranked the right one), and the encoder sees the points at each
candidate size. Not measured."""

PROPOSAL_STARTS = 8
"""Of the encoder's (yaw, scale) hypotheses, the best this many join the training codes' in
the pose-only alignment (which costs the same whatever the number of starts). Unlike the
unposed fit's starts these are the raw proposals: on 18 held-out depth captures they lifted the
median F@1 % from 0.558 to 0.574 (room extrinsic; intrinsic only 0.588 -> 0.589) for ~0.3 s
(tools/bench/pose.py; tools/results/pose/archive/2026-12-15_encoder-starts.md)."""


@torch.no_grad()
def proposal_starts(propose, decoder: Decoder, constraints: Constraints, points: np.ndarray,
                    viewpoint: np.ndarray | None, floor_y: float, yaws: np.ndarray, shift_xz: np.ndarray,
                    scales, cfg: InferConfig, count: int = PROPOSAL_STARTS) -> tuple:
    """``pose_starts``'s tuple for the encoder: the observed ``points (n, 3)`` (up-turned capture
    frame, seen from ``viewpoint``) mapped into the model's frame by every yaw in ``yaws`` and
    every scale at ``PROPOSAL_SCALE_QUANTILES`` of ``scales``, a code proposed for each
    (``propose(clouds, viewpoints)``, ``TrainedModel.propose``: one forward for all), each
    hypothesis scored on ``cfg.pose_start_rows`` seeded rows; the best ``count``, best first."""
    device = next(decoder.parameters()).device
    qs = np.quantile(np.asarray(scales, dtype=np.float64).reshape(-1), PROPOSAL_SCALE_QUANTILES)
    yaw = torch.as_tensor(np.repeat(yaws, len(qs)), dtype=torch.float32, device=device)
    log_scale = torch.as_tensor(np.tile(np.log(qs), len(yaws)), dtype=torch.float32, device=device)
    k = len(yaw)
    sxz = torch.as_tensor(np.tile(shift_xz, (k, 1)), dtype=torch.float32, device=device)
    pts = torch.as_tensor(points, dtype=torch.float32, device=device)
    clouds, _ = _to_model(pts.expand(k, -1, -1), yaw, sxz, log_scale, floor_y)
    eyes = None if viewpoint is None else _to_model(torch.as_tensor(viewpoint, dtype=torch.float32, device=device)
                                                    .expand(k, 1, 3), yaw, sxz, log_scale, floor_y)[0][:, 0]
    codes = propose(list(clouds.cpu().numpy()), [None] * k if eyes is None else list(eyes.cpu().numpy()), cfg.seed)
    scores = _pose_rows(decoder, codes, yaw, sxz, log_scale, *_start_rows(constraints, cfg, k, device), floor_y,
                        capture_cfg(cfg, float(np.median(qs))))
    best = scores.argsort()[:count]
    return codes[best].clone(), yaw[best], sxz[best], log_scale[best]


def join_starts(*starts: tuple) -> tuple:
    """Several ``pose_starts``-like tuples as one (for ``fit_pose``)."""
    return tuple(torch.cat(parts) for parts in zip(*starts))


SizePriorOf = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""``codes (k, d) -> (mu (k,), inv_var (k,))``: each start's size prior as a normal on its log
scale in the fit's units (``inv_var`` 0: none), ``pipelines.posed.size_prior_of`` makes one."""


def size_prior_term(log_scale: torch.Tensor, prior: tuple | None, weight: float) -> torch.Tensor:
    """``(k,)`` the damping of each start's ``log_scale (k,)`` towards its ``prior`` (``(mu,
    inv_var)``, or None: zero): ``weight * inv_var * (log_scale - mu)^2``."""
    if prior is None or weight == 0:
        return torch.zeros_like(log_scale)
    mu, inv_var = prior
    return weight * inv_var * (log_scale - mu).pow(2)


class _Starts:
    """The starts' parameters ``[code (k, d), yaw (k,), shift_xz (k, 2), log_scale (k,)]``, their
    Adam optimiser (one group each), each scale's bounds (``POSE_SCALE_SLACK``) and size prior
    (``(mu, inv_var)`` or None, fixed per start by its start code)."""

    def __init__(self, starts: tuple, cfg: InferConfig, scale0: float, prior_of: SizePriorOf | None = None):
        self.params = [t.detach().clone().requires_grad_(True) for t in starts]
        lrs = (cfg.lr, POSE_LR_YAW, POSE_LR_SHIFT * scale0, POSE_LR_LOG_SCALE)
        self.opt = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in zip(self.params, lrs)])
        slack = float(np.log(POSE_SCALE_SLACK))
        self.scale_bounds = (self.params[3].detach() - slack, self.params[3].detach() + slack)
        self.prior = None if prior_of is None or cfg.size_prior == 0 else prior_of(self.params[0].detach())
        self.weight = cfg.size_prior
        self.origin = torch.arange(len(starts[0]))
        """Each start's index in ``starts``."""

    def prior_term(self, log_scale: torch.Tensor) -> torch.Tensor:
        return size_prior_term(log_scale, self.prior, self.weight)

    def step(self, loss: torch.Tensor, it: int) -> None:
        adam_step(self.opt, loss, "pose optimisation", it)
        with torch.no_grad():
            self.params[3].copy_(torch.clamp(self.params[3], *self.scale_bounds))

    def keep(self, idx: torch.Tensor) -> None:
        """Continue with the starts ``idx`` alone, each with its Adam moments."""
        self.params = [keep_rows(self.opt, grp, p, idx) for grp, p in zip(self.opt.param_groups, self.params)]
        self.scale_bounds = tuple(b[idx] for b in self.scale_bounds)
        self.origin = self.origin[idx.cpu()]
        if self.prior is not None:
            self.prior = tuple(t[idx] for t in self.prior)


def fit_pose(decoder: Decoder, constraints: Constraints, floor_y: float, starts: tuple,
             scale0: float, cfg: InferConfig = InferConfig(),
             progress: Callable[[int, int, float], None] | None = None,
             prior_of: SizePriorOf | None = None) -> tuple[torch.Tensor, Pose, dict]:
    """Optimise code, yaw, shift on the floor and log scale of each start in ``starts``
    (``pose_starts``'s tuple) on ``constraints`` (up-turned capture frame and units), all starts
    sharing each step's ``cfg.batch`` rows: the pose alone for the first ``POSE_ONLY`` of the
    iterations, after which the best ``cfg.starts`` of them (on ``SEARCH_SELECT_ROWS`` shared
    rows) go on with their codes free, and after ``cfg.pose_keep_at`` of them the best
    ``cfg.pose_keep`` alone, each with its rows per step; keep the one with the lowest loss on
    ``SELECT_ROWS`` shared rows. ``scale0``, the typical scale, sets the shift's step size and the clamp in
    capture units; each scale stays within ``POSE_SCALE_SLACK`` of its start. ``progress(iteration,
    iters, loss)`` is called after every step with the best start's loss, as ``fit.latent.fit_latent``
    does. ``prior_of``: each start's size prior from its start code, damping its log scale
    (``cfg.size_prior``; None: undamped). Returns ``(code (d,), Pose (up = identity: the caller
    composes its up rotation), stats)``: ``kept_start`` its index in ``starts``, ``losses`` the
    final losses of the ``kept`` starts run to the end."""
    device = starts[0].device
    P, T, U, F = constraint_tensors(constraints, device)
    run = _Starts(starts, cfg, scale0, prior_of)
    g = torch.Generator().manual_seed(cfg.seed)
    ccfg = capture_cfg(cfg, scale0)
    searched = len(starts[0])
    t0 = time.perf_counter()
    pose_only, drop = int(cfg.iters * POSE_ONLY), int(cfg.iters * cfg.lr_drop_at)
    keep_at = max(pose_only + 1, int(cfg.iters * cfg.pose_keep_at))  # pose_keep_at 1: never

    def rows_each() -> int:
        return max(1, min(cfg.batch, len(P)) // len(run.params[0]))

    per = rows_each()
    with frozen(decoder):
        for it in range(cfg.iters):
            if it == pose_only and len(run.params[0]) > cfg.starts:
                run.keep(_ranked(decoder, run, P, T, U, F, floor_y, ccfg, cfg.seed + 2)[:cfg.starts])
                per = rows_each()
            if it == keep_at and len(run.params[0]) > cfg.pose_keep:
                # each kept start keeps its rows per step: the steps after this cost kept / starts
                run.keep(_ranked(decoder, run, P, T, U, F, floor_y, ccfg, cfg.seed + 3)[:cfg.pose_keep])
            # the first POSE_ONLY share moves the pose alone: with the code free from the start, a
            # smaller shape of the family scaled up (or a turned one) fitted as well and stuck
            run.opt.param_groups[0]["lr"] = 0.0 if it < pose_only else cfg.lr / (LR_DROP_FACTOR if it >= drop else 1)
            if it == drop:
                for grp in run.opt.param_groups[1:]:
                    grp["lr"] /= LR_DROP_FACTOR
            code, yaw, sxz, log_scale = run.params
            idx = torch.randint(len(P), (len(code), per), generator=g).to(device)
            per_start = _pose_rows(decoder, code, yaw, sxz, log_scale, P[idx], T[idx], U[idx], F[idx], floor_y,
                                   ccfg) + cfg.code_reg * code.pow(2).mean(1) + run.prior_term(log_scale)
            run.step(per_start.sum(), it)
            if progress is not None:
                progress(it + 1, cfg.iters, float(per_start.detach().min()))
    final = shared_losses(decoder, run.params, P, T, U, F, SELECT_ROWS, floor_y, ccfg, cfg.seed + 1)
    final = final + run.prior_term(run.params[3].detach()).cpu()
    code, yaw, sxz, log_scale = (t.detach() for t in run.params)
    j = int(final.argmin())
    s = float(log_scale[j].exp())
    pose = Pose(float(yaw[j]) % (2 * np.pi), np.array([float(sxz[j, 0]), floor_y - FLOOR_Y * s, float(sxz[j, 1])]), s)
    stats = {"iters": cfg.iters, "final_loss": float(final[j]), "losses": final.tolist(),
             "kept_start": int(run.origin[j]), "starts": min(searched, cfg.starts), "kept": len(code),
             "searched": searched, "seconds": time.perf_counter() - t0}
    return code[j], pose, stats


def _ranked(decoder: Decoder, run: _Starts, P, T, U, F, floor_y: float, cfg: InferConfig, seed: int) -> torch.Tensor:
    """The starts of ``run`` best first, by loss on ``SEARCH_SELECT_ROWS`` shared rows plus each
    one's size prior term."""
    return (shared_losses(decoder, run.params, P, T, U, F, SEARCH_SELECT_ROWS, floor_y, cfg, seed)
            + run.prior_term(run.params[3].detach()).cpu()).argsort()


@torch.no_grad()
def shared_losses(decoder: Decoder, params: list, P, T, U, F, rows: int, floor_y: float, cfg: InferConfig,
                   seed: int) -> torch.Tensor:
    """Each start's loss ``(k,)`` on the same ``rows`` seeded constraint rows (code prior included)."""
    sel = torch.randperm(len(P), generator=torch.Generator().manual_seed(seed))[:rows].to(P.device)
    code = params[0].detach()
    k = len(code)
    return (_pose_rows(decoder, code, *(t.detach() for t in params[1:]), *_same_rows(P, T, U, F, sel, k), floor_y, cfg)
            + cfg.code_reg * code.pow(2).mean(1)).cpu()


REFIT_PLACE_STEP = 0.05
"""``second_round`` scores the codes at the fitted place and at the 8 places around it this far
apart on the floor (model units, times the fitted scale): with the size right, the joint fit's
place was 1-6 % of the object off on held-out captures where the true pose had the lower loss
(``tools.experiments.diag_pose``, 6 of 8 of the worst shapes), a basin its own code did not
leave."""


def refit_places(pose: Pose) -> np.ndarray:
    """``(9, 2)`` xz places for ``second_round``: ``pose``'s and a 3 x 3 grid ``REFIT_PLACE_STEP``
    apart (scaled by ``pose.scale``) around it, the fitted place first."""
    offsets = np.array([(i, j) for i in (0, -1, 1) for j in (0, -1, 1)], dtype=np.float64)
    return pose.shift[[0, 2]][None] + REFIT_PLACE_STEP * pose.scale * offsets


def second_round(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, floor_y: float, code: torch.Tensor,
                 pose: Pose, scales: np.ndarray, cfg: InferConfig, iters: int,
                 families: list[str] | None = None, prior_of: SizePriorOf | None = None) -> tuple[torch.Tensor, Pose, dict]:
    """A second search from the first round's ``pose`` (up = identity) and ``code``: every
    training code scored again at the fitted yaw (and its half turn) and at the fitted place and
    the places around it (``refit_places``), each at its own
    height-matched scale (``scales (c,)``), now that the position is about right (scored at the
    guessed centre, short tables scaled up 1.4x outranked tables of the right height); the best
    ``cfg.starts`` and the first round's winner are fitted for ``iters`` steps and the best kept."""
    yaws = np.array([pose.yaw, pose.yaw + np.pi])
    fresh = pose_starts(decoder, codes, constraints, floor_y, yaws, refit_places(pose), scales, cfg, families)
    device = code.device
    winner = (code[None], torch.tensor([pose.yaw], dtype=torch.float32, device=device),
              torch.as_tensor(pose.shift[[0, 2]][None], dtype=torch.float32, device=device),
              torch.tensor([np.log(pose.scale)], dtype=torch.float32, device=device))
    starts = join_starts(fresh, winner)
    run_cfg = dataclasses.replace(posed_fit_config(cfg), iters=iters, starts=len(starts[0]))
    code2, pose2, fit = fit_pose(decoder, constraints, floor_y, starts, 1.0, run_cfg, prior_of=prior_of)
    fit["kept_first_round"] = fit["kept_start"] == len(starts[0]) - 1
    return code2, pose2, fit


SCALE_PROFILE = np.array([0.5, 0.6, 0.71, 0.84, 0.93, 1.0, 1.07, 1.19, 1.41, 1.68, 2.0])
"""The scale factors at which ``scale_interval`` scores the fitted pose: 7 % apart next to the fit
(what a view showing the object's top and floor leaves open), 19 % towards the ends (a face seen
alone: the interval is wide, its ends coarse). 11 scales, not the 21 of an even 7 % grid: the
profile cost 5.7 s of the posed path's 49 (tools/results/pose/archive/2026-12-22_canonical-1500.md)."""

SCALE_INTERVAL_RISE = 0.1
"""``scale_interval`` keeps the scales whose loss lies within 10 % of the fitted one's: what one
seeded batch of rows cannot tell apart. Not measured."""

SCALE_PROFILE_STEPS, SCALE_PROFILE_ROWS, SCALE_PROFILE_LR, SCALE_PROFILE_HALVE = 24, 256, 0.01, 6
"""At each profiled scale the place on the floor is refitted, the code and yaw kept: 24 Adam
steps of 256 rows per scale (68 k rows for 11 scales, a fortieth of the posed fit's 2.5 M), from
0.01 units a step halved every 6, to 0.00125 (Adam at a fixed step jitters by about the step,
which reads as a loss where there is none: ending at 0.0025, a face seen alone read as narrow):
up to 0.11 units of travel, enough as each scale starts grown about the observed surface."""

SCALE_INTERVAL_FLOOR = 0.01
"""... or within a hundredth of the clamp (capture units) where the fitted loss is near zero (an
exact field): a residual that small is below what the constraints resolve."""


def scale_interval(decoder: Decoder, code: torch.Tensor, pose: Pose, constraints: Constraints, floor_y: float,
                   cfg: InferConfig) -> tuple[float, float]:
    """The scales ``(lo, hi)`` (the fit's units) the view leaves open around the fitted ``pose``
    (up = identity) and ``code``: each scale of ``pose.scale * SCALE_PROFILE`` with its place on
    the floor refitted (``SCALE_PROFILE_STEPS``; code, yaw and floor kept, as a profile
    likelihood), scored on ``SELECT_ROWS`` shared rows; the contiguous run around the fitted
    scale whose loss stays within ``SCALE_INTERVAL_RISE`` of its loss. Narrow where the view
    shows the object's top and floor (its height), wide where it does not (the top out of view);
    the profile's ends where nothing bounds it."""
    device = code.device
    P, T, U, F = constraint_tensors(constraints, device)
    k = len(SCALE_PROFILE)
    scales = pose.scale * SCALE_PROFILE
    log_scale = torch.as_tensor(np.log(scales), dtype=torch.float32, device=device)
    yaw = torch.full((k,), float(pose.yaw), device=device)
    # each scale starts grown about the observed surface's centroid, not the object's centre: a
    # face seen alone stays in its plane (grown about the centre, a larger copy's face lands a
    # clamp away, where the clamped loss has no gradient to bring it back)
    on = constraints.target == 0
    c0 = constraints.points[on].mean(0) if on.any() else constraints.points.mean(0)
    m0 = pose.to_model(c0[None])[0]
    turned = (yaw_matrix(pose.yaw) @ m0)[[0, 2]]
    start = c0[[0, 2]][None] - scales[:, None] * turned[None]
    sxz = torch.as_tensor(start, dtype=torch.float32, device=device).requires_grad_(True)
    codes, ccfg = code.detach().expand(k, -1), capture_cfg(cfg, 1.0)
    g = torch.Generator().manual_seed(cfg.seed + 3)
    opt = torch.optim.Adam([sxz], lr=SCALE_PROFILE_LR)
    with frozen(decoder):
        for it in range(SCALE_PROFILE_STEPS):
            opt.param_groups[0]["lr"] = SCALE_PROFILE_LR * 0.5 ** (it // SCALE_PROFILE_HALVE)
            idx = torch.randint(len(P), (k, SCALE_PROFILE_ROWS), generator=g).to(device)
            adam_step(opt, _pose_rows(decoder, codes, yaw, sxz, log_scale, P[idx], T[idx], U[idx], F[idx], floor_y,
                                      ccfg).sum(), "scale profile", it)
    with torch.no_grad():
        sel = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed + 4))[:SELECT_ROWS].to(device)
        loss = _pose_rows(decoder, codes, yaw, sxz.detach(), log_scale, *_same_rows(P, T, U, F, sel, k), floor_y,
                          ccfg).cpu().numpy()
    mid = int(np.argmin(np.abs(SCALE_PROFILE - 1.0)))
    ok = loss <= loss[mid] + max(SCALE_INTERVAL_RISE * loss[mid], SCALE_INTERVAL_FLOOR * ccfg.clamp)
    lo, hi = mid, mid
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < k - 1 and ok[hi + 1]:
        hi += 1
    return float(pose.scale * SCALE_PROFILE[lo]), float(pose.scale * SCALE_PROFILE[hi])


HEIGHT_COLUMNS, HEIGHT_LEVELS = 8, 20
"""``code_heights`` probes each code's field on an 8 x 8 grid of vertical columns over the frame's
floor, 20 heights each (1280 decoder rows a code: 0.25 M rows for 200 codes, about a second)."""


@torch.no_grad()
def code_heights(decoder: Decoder, codes: torch.Tensor, clamp: float) -> np.ndarray:
    """``(c,)`` height above the floor of each code's shape (frame units), from a coarse probe:
    the highest level at which some column comes within ``clamp / 2`` of the surface (a trained
    field's values are only meaningful below its training ``clamp``), less that margin. Exact
    for a flat top; a thin top between columns (a bottle's neck) reads low by up to a third, a
    start for the scale that the fit refines."""
    device = codes.device
    xs = np.linspace(-0.92, 0.92, HEIGHT_COLUMNS)
    tau = 0.5 * clamp
    ys = np.linspace(FLOOR_Y, 1.0, HEIGHT_LEVELS)
    gx, gy, gz = np.meshgrid(xs, ys, xs, indexing="ij")
    pts = torch.as_tensor(np.stack([gx, gy, gz], -1).reshape(-1, 3), dtype=torch.float32, device=device)
    heights = np.empty(len(codes))
    for i, z in enumerate(codes):
        d = decoder(z.expand(len(pts), -1), pts).float().cpu().numpy().reshape(HEIGHT_COLUMNS, HEIGHT_LEVELS, -1)
        near = (d.min(axis=(0, 2)) < tau).nonzero()[0]
        heights[i] = (ys[near[-1]] - tau - FLOOR_Y) if len(near) else ys[-1] - FLOOR_Y
    return np.maximum(heights, ys[1] - ys[0])


def to_model_constraints(constraints: Constraints, pose: Pose) -> Constraints:
    """``constraints`` (up-turned capture frame, capture units) in the model's frame and units
    under ``pose`` (up = identity): what ``adapt.adapt_decoder`` and the model-frame tools take."""
    m = np.linalg.inv(pose.matrix())
    pts = constraints.points @ m[:3, :3].T + m[:3, 3]
    return Constraints(pts, constraints.target / pose.scale, constraints.upper / pose.scale, constraints.free)


YAW_SYMMETRY_TOLERANCE = 0.01
"""A fitted shape counts as turned into itself by a yaw when its clamped field on its own surface
moves by less than this (model units) at 90 % of the points: eta, the finest offset the
constraints resolve. (The median is not enough: a square seat maps onto itself under a quarter
turn while the chair's back does not.)"""


@torch.no_grad()
def yaw_identifiable(decoder: Decoder, code: torch.Tensor, points: np.ndarray, clamp: float) -> bool:
    """Whether the fitted shape's yaw can be told: False when a quarter or half turn about the
    frame's vertical axis leaves its field (clamped to ``clamp``) on ``points (n, 3)`` (model
    frame, on its surface) within ``YAW_SYMMETRY_TOLERANCE`` (a round mug body, a bottle, a
    rectangular table, whose yaw is known only up to a half turn)."""
    device = code.device
    p = torch.as_tensor(points, dtype=torch.float32, device=device)
    base = decoder(code.expand(len(p), -1), p).float().clamp(-clamp, clamp)
    for deg in (90, 180):
        r = torch.as_tensor(yaw_matrix(np.deg2rad(deg)), dtype=torch.float32, device=device)
        turned = decoder(code.expand(len(p), -1), p @ r.T).float().clamp(-clamp, clamp)
        if float((turned - base).abs().quantile(0.9)) < YAW_SYMMETRY_TOLERANCE:
            return False
    return True
