"""What a partial observation says about the field: constraint rows from a point cloud, and
the loss that scores a field against them.

Constraints follow the DeepSDF paper's shape-completion recipe:
surface points (sdf = 0); points at +-eta along normals oriented toward the viewpoint
(sdf = +-eta); free-space points on the camera rays in front of each observed point, where the
sdf must lie in [0, distance to the nearest observed point] (a one-sided loss, both bounds exact).
Depth captures add the same one-sided rows on every ray a pixel proves empty end to end (no return,
or a background hit behind the object): ``sensing.evidence.EmptyRays``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from sdfnet.config import InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.sensing.evidence import EmptyRays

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

EMPTY_NEAR_SHARE, EMPTY_NEAR_CLAMPS = 0.75, 4
"""Three quarters of the empty-ray rows lie within 4 clamps of an observed point (there the
bound [0, d] and the sign both bite: a square corner where the truth is round), the rest
anywhere on the rays (floaters far from the object). Not measured."""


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


def constraint_tensors(constraints: Constraints, device: torch.device):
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
