"""Pose: the similarity transform from the model's frame into a capture's, fitted with the code.

Groundwork for ``--pose auto`` (issue 13); ``pipeline`` does not call it yet.

A capture's points are first turned so that its up direction is +y (``up_rotation``; the
support plane's normal, an extrinsic's world +y, or the user's ``--up``). What is left is a yaw
about +y, a shift and a scale: a point ``m`` of the model's frame lands at

    c = scale * R_yaw(yaw) m + shift        (in the up-turned capture frame)

with ``shift[1]`` tied to the floor, so the model's floor (y = ``FLOOR_Y``) lands on the capture's
floor height. ``fit_pose`` optimises yaw, the shift on the floor, log scale and the code together
(DSP-SLAM fits the same 7-DoF pose with Gauss-Newton; here Adam, several starts batched through the
decoder as one tensor as ``infer.fit_latent`` does). Constraints stay in capture units; the
decoder sees their points mapped into its frame and its sdf is compared with ``target / scale``, so
the loss keeps the model's clamp whatever the capture's units.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from sdfnet.capture import up_rotation  # noqa: F401  (part of this stage's interface)
from sdfnet.config import InferConfig
from sdfnet.infer import Constraints, LR_DROP_FACTOR, SELECT_ROWS, _tensors, adam_step, constraint_loss
from sdfnet.model import Decoder
from sdfnet.shapes import FLOOR_Y

YAW_HYPOTHESES = 12
"""Yaw starts every 30 degrees from the footprint's principal axis. The loss's basin in yaw is
about +-20 degrees wide (a held-out table: 8x the minimum 20 degrees off), and one view's
footprint axis was 25 degrees off the table's own, so the axis and its quarter turns alone
missed it."""

POSE_LR_YAW, POSE_LR_SHIFT, POSE_LR_LOG_SCALE = 0.02, 0.01, 0.01
"""Adam step sizes for yaw (radians), the shift (in units of the initial scale) and log scale:
about 1 degree, 1 % of the object and 1 % of its size per step, so 300 steps can turn a start a
quarter turn and move it half its size. Not measured."""

POSE_ONLY = 0.3
"""Share of the iterations in which only the pose moves (the code stays at its start)."""

POSE_FAMILY_STARTS = 4
"""Of a posed fit's starts, this many go to the best hypothesis of each family not yet among them:
with unknown scale, a shelf code scaled to a chair's height won every start on a held-out chair
(F@1 % 0.27; with family starts 0.80, the unposed fit's 0.82)."""

START_ROWS = 256
"""Rows on which every (yaw, training code) hypothesis is scored before the fit, at the code's
height-matched scale (``code_heights`` reads heights to ~10 %, which the fit refines): one decoder
pass of ``yaws x codes x START_ROWS`` rows (12 x 200 x 256 = 0.6 M, half a fit's 300 steps)."""


def yaw_matrix(yaw: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``yaw`` radians about +y (x toward -z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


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


def _pose_rows(decoder: Decoder, code, yaw, shift_xz, log_scale, P, T, U, F, floor_y: float,
               cfg: InferConfig, scale0: float) -> torch.Tensor:
    """Per-start mean constraint loss ``(k,)`` on the rows ``P (k, b, 3)`` (targets ``T, U, F
    (k, b)`` in capture units): clamped in the model's units, then weighed in capture units
    (times scale / ``scale0``). In model units alone a larger scale always costs less (every
    residual shrinks with it), and the fit blew a chair up 2.6x to fold the rows onto one wall."""
    m, s = _to_model(P, yaw, shift_xz, log_scale, floor_y)
    k, b = P.shape[:2]
    pred = decoder(code.repeat_interleave(b, 0), m.reshape(-1, 3)).view(k, b)
    rows = constraint_loss(pred.reshape(-1), (T / s[:, None]).reshape(-1), (U / s[:, None]).reshape(-1),
                           F.reshape(-1), cfg)
    return rows.view(k, b).mean(1) * s / scale0


@torch.no_grad()
def pose_starts(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, floor_y: float,
                yaws: np.ndarray, shift_xz: np.ndarray, scales, cfg: InferConfig,
                families: list[str] | None = None) -> tuple:
    """The ``cfg.starts`` best (code, yaw, scale) hypotheses: every candidate code (the training
    ``codes (c, d)``) at every yaw in ``yaws``, at the scale ``scales`` (one number, or ``(c,)``,
    one per code: where that training shape would be as tall as the observation), scored on
    ``START_ROWS`` seeded rows. The first ``starts - POSE_FAMILY_STARTS`` are the best hypotheses at
    distinct yaws (left to the scores alone, every start crowded onto one wrong yaw: a chair a
    quarter turn off, where its seat still fits), the rest the best of each family (``families``,
    one per code) not yet chosen (a shelf's front fits one view of almost anything).
    Returns ``(code (k, d), yaw (k,), shift_xz (k, 2), log_scale (k,))`` tensors, best first."""
    device = codes.device
    P, T, U, F = _tensors(constraints, device)
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:START_ROWS].to(device)
    k = len(codes)
    base = np.log(np.broadcast_to(np.asarray(scales, dtype=np.float64), (k,)))
    ref = float(np.exp(np.median(base)))
    sxz = torch.as_tensor(np.tile(shift_xz, (k, 1)), dtype=torch.float32, device=device)
    rows = _same_rows(P, T, U, F, idx, k)
    lsc = torch.as_tensor(base, dtype=torch.float32, device=device)
    scores = torch.stack([_pose_rows(decoder, codes, torch.full((k,), float(y), device=device), sxz, lsc, *rows,
                                     floor_y, cfg, ref).cpu() for y in yaws])
    order = [divmod(int(i), k) for i in scores.flatten().argsort()]
    fam = families or [None] * k
    chosen, yaws_used, fams_used = [], set(), set()
    for y, c in order:
        if len(chosen) >= max(1, cfg.starts - POSE_FAMILY_STARTS):
            break
        if y not in yaws_used:
            chosen.append((y, c))
            yaws_used.add(y)
            fams_used.add(fam[c])
    for y, c in order:
        if len(chosen) >= cfg.starts:
            break
        if fam[c] is not None and fam[c] not in fams_used:
            chosen.append((y, c))
            fams_used.add(fam[c])
    chosen += [h for h in order if h not in chosen][:cfg.starts - len(chosen)]
    ys, cs = [y for y, _ in chosen], [c for _, c in chosen]
    yaw = torch.as_tensor(np.asarray(yaws)[ys], dtype=torch.float32, device=device)
    log_scale = torch.as_tensor(base[cs], dtype=torch.float32, device=device)
    chosen_xz = torch.as_tensor(np.tile(shift_xz, (len(cs), 1)), dtype=torch.float32, device=device)
    return codes[torch.as_tensor(cs, device=device)].clone(), yaw, chosen_xz, log_scale


def fit_pose(decoder: Decoder, constraints: Constraints, floor_y: float, starts: tuple,
             scale0: float, cfg: InferConfig = InferConfig()) -> tuple[torch.Tensor, Pose, dict]:
    """Optimise code, yaw, shift on the floor and log scale of each start in ``starts``
    (``pose_starts``'s tuple) on ``constraints`` (up-turned capture frame and units), all starts
    sharing each step's ``cfg.batch`` rows; keep the one with the lowest loss on the same
    ``SELECT_ROWS`` rows. ``scale0`` sets the shift's step size. Returns ``(code (d,), Pose
    (up = identity: the caller composes its up rotation), stats)``."""
    device = starts[0].device
    decoder.eval()
    for p in decoder.parameters():
        p.requires_grad_(False)
    P, T, U, F = _tensors(constraints, device)
    params = [t.detach().clone().requires_grad_(True) for t in starts]
    code, yaw, sxz, log_scale = params
    opt = torch.optim.Adam([{"params": [code], "lr": cfg.lr}, {"params": [yaw], "lr": POSE_LR_YAW},
                            {"params": [sxz], "lr": POSE_LR_SHIFT * scale0},
                            {"params": [log_scale], "lr": POSE_LR_LOG_SCALE}])
    g = torch.Generator().manual_seed(cfg.seed)
    k = len(code)
    per = max(1, min(cfg.batch, len(P)) // k)
    t0, losses = time.perf_counter(), []
    pose_only, drop = int(cfg.iters * POSE_ONLY), int(cfg.iters * cfg.lr_drop_at)
    try:
        for it in range(cfg.iters):
            # the first POSE_ONLY share moves the pose alone: with the code free from the start, a
            # smaller shape of the family scaled up (or a turned one) fitted as well and stuck
            opt.param_groups[0]["lr"] = 0.0 if it < pose_only else cfg.lr / (LR_DROP_FACTOR if it >= drop else 1)
            if it == drop:
                for grp in opt.param_groups[1:]:
                    grp["lr"] /= LR_DROP_FACTOR
            idx = torch.randint(len(P), (k, per), generator=g).to(device)
            per_start = _pose_rows(decoder, code, yaw, sxz, log_scale, P[idx], T[idx], U[idx], F[idx], floor_y, cfg,
                                   scale0) + cfg.code_reg * code.pow(2).mean(1)
            adam_step(opt, per_start.sum(), "pose optimisation", it)
            losses.append(float(per_start.detach().min()))
    finally:
        for p in decoder.parameters():
            p.requires_grad_(True)
    with torch.no_grad():
        sel = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed + 1))[:SELECT_ROWS].to(device)
        final = _pose_rows(decoder, code, yaw, sxz, log_scale, *_same_rows(P, T, U, F, sel, k), floor_y, cfg, scale0)
    j = int(final.argmin())
    s = float(log_scale.detach()[j].exp())
    shift = np.array([float(sxz.detach()[j, 0]), floor_y - FLOOR_Y * s, float(sxz.detach()[j, 1])])
    pose = Pose(float(yaw.detach()[j]) % (2 * np.pi), shift, s)
    stats = {"iters": cfg.iters, "final_loss": float(final[j]), "losses": final.tolist(), "kept_start": j,
             "starts": k, "seconds": time.perf_counter() - t0}
    return code.detach()[j], pose, stats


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
