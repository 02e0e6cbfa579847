"""Inference: freeze the decoder and optimise a fresh latent code to fit a (partial) point cloud.

Constraints follow the DeepSDF paper's shape-completion recipe:
surface points (sdf = 0); points at +-eta along normals oriented toward the viewpoint
(sdf = +-eta); free-space points on the camera rays in front of each observed point, where the
sdf must lie in [0, distance to the nearest observed point] (a one-sided loss, both bounds exact).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.model import Decoder, autocast_for




def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, k: int = 10) -> np.ndarray:
    """Unit normals ``(n, 3)`` of a cloud, oriented toward ``viewpoint`` (pymeshlab's PCA fit)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, dtype=np.float64)))
    ms.compute_normal_for_point_clouds(k=k, flipflag=True, viewpos=np.asarray(viewpoint, dtype=np.float64))
    n = ms.current_mesh().vertex_normal_matrix().copy()
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n


@dataclasses.dataclass
class Constraints:
    """Observations turned into supervision: points ``(m, 3)``, target sdf ``(m,)``, and for
    free-space points an upper bound (``inf`` where the target is an equality)."""
    points: np.ndarray
    target: np.ndarray
    upper: np.ndarray
    free: np.ndarray  # bool mask: one-sided rows


def build_constraints(cloud: np.ndarray, viewpoint: np.ndarray | None, cfg: InferConfig,
                      normals: np.ndarray | None = None) -> Constraints:
    """Surface, +-eta and free-space constraints from a cloud (see the module docstring)."""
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
        t = rng.uniform(2 * cfg.eta, np.minimum(4 * cfg.clamp, 0.9 * dist[:, 0]))[:, None]
        free_pts = rep + ray / dist * t
    upper = np.full(len(eq_pts), np.inf)
    free_upper = cKDTree(cloud).query(free_pts)[0] if len(free_pts) else np.zeros(0)
    return Constraints(np.concatenate([eq_pts, free_pts]), np.concatenate([eq_tgt, np.zeros(len(free_pts))]),
                       np.concatenate([upper, free_upper]),
                       np.concatenate([np.zeros(len(eq_pts), bool), np.ones(len(free_pts), bool)]))


def _tensors(constraints: Constraints, device: torch.device):
    P = torch.as_tensor(constraints.points, dtype=torch.float32, device=device)
    T = torch.as_tensor(constraints.target, dtype=torch.float32, device=device)
    U = torch.as_tensor(np.minimum(constraints.upper, 1e6), dtype=torch.float32, device=device)
    F = torch.as_tensor(constraints.free, device=device)
    return P, T, U, F


def constraint_loss(pred: torch.Tensor, target: torch.Tensor, upper: torch.Tensor, free: torch.Tensor,
                    cfg: InferConfig) -> torch.Tensor:
    """Per-row loss: clamped L1 on equality rows; on free-space rows, the distance of the
    prediction from the interval [0, upper] (zero inside it)."""
    c = cfg.clamp
    pc = pred.clamp(-c, c)
    eq = (pc - target.clamp(-c, c)).abs()
    one_sided = torch.relu(-pred) + torch.relu(pc - upper.clamp(max=c))
    return torch.where(free, cfg.free_weight * one_sided, eq)


@torch.no_grad()
def initial_code(decoder: Decoder, codes: torch.Tensor, constraints: Constraints, cfg: InferConfig) -> torch.Tensor:
    """The starting code ``(latent_dim,)``: ``mean`` of the training codes, ``zero``, ``random``
    (DeepSDF: N(0, 0.01^2)), or ``best``: the training code (or the mean) with the lowest loss on
    a fixed subset of the constraints."""
    if cfg.init == "mean":
        return codes.mean(0)
    if cfg.init == "zero":
        return torch.zeros(codes.shape[1], device=codes.device)
    if cfg.init == "random":
        return torch.randn(codes.shape[1], generator=torch.Generator().manual_seed(cfg.seed)).to(codes.device) * 0.01
    if cfg.init != "best":
        raise SdfnetError(f"unknown init '{cfg.init}' (use mean, zero, random or best)")
    device = codes.device
    P, T, U, F = _tensors(constraints, device)
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:1024].to(device)
    cands = torch.cat([codes.mean(0, keepdim=True), codes])
    losses = torch.stack([constraint_loss(decoder(z.expand(len(idx), -1), P[idx]), T[idx], U[idx], F[idx], cfg).mean()
                          for z in cands])
    return cands[int(losses.argmin())]


def fit_latent(decoder: Decoder, constraints: Constraints, init_code: torch.Tensor,
               cfg: InferConfig = InferConfig(),
               progress: Callable[[int, int, float], None] | None = None) -> tuple[torch.Tensor, dict]:
    """Optimise one code ``(latent_dim,)`` with the decoder frozen. Returns ``(code, stats)``.

    ``progress(iteration, iters, loss)`` is called after every step (e.g. a progress bar)."""
    device = next(decoder.parameters()).device
    decoder.eval()
    for p in decoder.parameters():
        p.requires_grad_(False)
    g = torch.Generator().manual_seed(cfg.seed)
    P, T, U, F = _tensors(constraints, device)
    code = init_code.detach().clone().to(device).reshape(1, -1).requires_grad_(True)
    opt = torch.optim.Adam([code], lr=cfg.lr)
    autocast = autocast_for(device, cfg.precision)
    best, since, losses = np.inf, 0, []
    t0 = time.perf_counter()
    it = 0
    try:
        for it in range(cfg.iters):
            if it == int(cfg.iters * cfg.lr_drop_at):
                for grp in opt.param_groups:
                    grp["lr"] = cfg.lr / 10
            idx = torch.randint(len(P), (min(cfg.batch, len(P)),), generator=g).to(device)
            with autocast:
                pred = decoder(code.expand(len(idx), -1), P[idx]).float()
            loss = constraint_loss(pred, T[idx], U[idx], F[idx], cfg).mean() + cfg.code_reg * code.pow(2).mean()
            if not torch.isfinite(loss):
                raise SdfnetError(f"latent optimisation diverged at iteration {it + 1} (non-finite loss)")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            lv = loss.item()
            losses.append(lv)
            if progress is not None:
                progress(it + 1, cfg.iters, lv)
            if lv < best * 0.999:
                best, since = lv, 0
            else:
                since += 1
                if cfg.patience and since >= cfg.patience and it > cfg.iters // 4:
                    break
    finally:
        for p in decoder.parameters():
            p.requires_grad_(True)
    return code.detach().reshape(-1), {"iters": it + 1, "final_loss": float(np.mean(losses[-10:])),
                                       "seconds": time.perf_counter() - t0, "constraints": len(P)}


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
    if r.min() < 1e-9:
        raise SdfnetError(f"{name}: viewpoint {vp.tolist()} lies on a point of the cloud")
    u = d / r[:, None]
    axis = u.mean(0)
    behind = float((u @ axis <= 0).mean()) if np.linalg.norm(axis) > 1e-6 else 1.0
    if behind > 0.01:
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
    _, keep = np.unique(cloud, axis=0, return_index=True)
    keep = np.sort(keep)
    if len(keep) < 3:
        raise SdfnetError(f"{name}: need at least 3 distinct points, got {len(keep)}")
    if len(keep) > cfg.max_points:
        keep = np.sort(np.random.default_rng(cfg.seed).choice(keep, cfg.max_points, replace=False))
    return cloud[keep], (None if normals is None else np.asarray(normals, np.float64)[keep])
