"""Metrics between a predicted and a ground-truth mesh (Occupancy Networks / ConvONet protocol).

Let P and G be ``n`` points sampled uniformly on the predicted and ground-truth surfaces, and
d(x, Y) the distance from x to its nearest neighbour in Y.

- accuracy = mean_{p in P} d(p, G); completeness = mean_{g in G} d(g, P)
- **chamfer_l1** = (accuracy + completeness) / 2   (mean distances, not squared)
- **chamfer_l2** = mean_P d(p, G)^2 + mean_G d(g, P)^2   (DeepSDF's sum of mean squares)
- **fscore@t** = 2 PR / (P + R), precision P = frac of P within t of G, recall R = frac of G
  within t of P; t = 1 % and 2 % of the ground truth's bounding-box diagonal
- **normal_consistency** = mean over both directions of |n_p . n_nn| (1 = perfect)
- **hausdorff_90** = max of the two directions' 90th-percentile nearest-neighbour distance
- **iou** = |inside(pred) ∩ inside(gt)| / |union| on uniform points in the ground truth's
  bounding box grown by 5 %; inside = generalized winding number > 0.5 (works on open meshes)

Lengths are in the meshes' units. An empty prediction scores the worst defined values:
chamfer and Hausdorff = the ground truth's diagonal, fscore = iou = normal consistency = 0.
"""

from __future__ import annotations

import numpy as np

from sdfnet.config import EvalConfig
from sdfnet.errors import SdfnetError
from sdfnet.shapes import INSIDE_WINDING

FSCORE_THRESHOLDS = (0.01, 0.02)
"""F-score distance thresholds, as fractions of the ground truth's bounding-box diagonal: 1 %
is the ONet/ConvONet threshold (theirs of the longest edge, 1.6-1.7x tighter on our shapes:
../shared/ANCHORS.md), 2 % a looser second one. Keys ``fscore@0.01`` and ``fscore@0.02``."""

HAUSDORFF_PERCENTILE = 90
"""``hausdorff_90`` takes this percentile of each direction's nearest-neighbour distances
instead of the maximum, so a few stray samples do not decide it (the key names the value).
Not measured."""

IOU_POINTS = 100_000
"""Uniform points for the volumetric IoU: ONet/ConvONet's 100 k."""

IOU_PAD = 0.05
"""The IoU box is the ground truth's bounding box grown by this fraction of its size on each
side, after ONet/ConvONet's cube of 1.1x the longest edge (5 % a side), so a prediction that
overshoots the ground truth is counted."""



def sample_surface(mesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform points on a trimesh (seeded) and their face normals: two ``(n, 3)
    float64`` arrays, in the mesh's units."""
    import trimesh

    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=np.random.default_rng(seed))
    return np.asarray(pts), np.asarray(mesh.face_normals[fi])


def point_metrics(pred_pts: np.ndarray, pred_nrm: np.ndarray, gt_pts: np.ndarray, gt_nrm: np.ndarray,
                  diagonal: float, thresholds=FSCORE_THRESHOLDS) -> dict[str, float]:
    """Metrics from surface samples ``pred_pts, pred_nrm (p, 3)`` and ``gt_pts, gt_nrm (g, 3)``
    (unit normals; see the module docstring). ``diagonal`` (mesh units) sets the F-score scale:
    each of ``thresholds`` is a fraction of it. Lengths come out in mesh units."""
    from scipy.spatial import cKDTree

    if len(pred_pts) == 0:
        out = {"chamfer_l1": diagonal, "chamfer_l2": diagonal ** 2, "normal_consistency": 0.0,
               "accuracy": diagonal, "completeness": diagonal, "hausdorff_90": diagonal}
        out.update({f"fscore@{t:g}": 0.0 for t in thresholds})
        return out
    d_pg, i_pg = cKDTree(gt_pts).query(pred_pts)
    d_gp, i_gp = cKDTree(pred_pts).query(gt_pts)
    nc = 0.5 * (np.abs(np.einsum("ij,ij->i", pred_nrm, gt_nrm[i_pg])).mean()
                + np.abs(np.einsum("ij,ij->i", gt_nrm, pred_nrm[i_gp])).mean())
    out = {"chamfer_l1": 0.5 * (d_pg.mean() + d_gp.mean()),
           "chamfer_l2": (d_pg ** 2).mean() + (d_gp ** 2).mean(),
           "normal_consistency": float(nc), "accuracy": d_pg.mean(), "completeness": d_gp.mean(),
           "hausdorff_90": max(np.percentile(d_pg, HAUSDORFF_PERCENTILE),
                               np.percentile(d_gp, HAUSDORFF_PERCENTILE))}
    for t in thresholds:
        p, r = (d_pg < t * diagonal).mean(), (d_gp < t * diagonal).mean()
        out[f"fscore@{t:g}"] = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {k: float(v) for k, v in out.items()}


def volume_iou(pred, gt, n: int = IOU_POINTS, seed: int = 0) -> float:
    """Volumetric IoU in [0, 1] of trimeshes ``pred`` (None or empty: 0) and ``gt`` on ``n``
    seeded uniform points in gt's bounding box grown by ``IOU_PAD``."""
    import igl

    if pred is None or len(pred.faces) == 0:
        return 0.0
    lo, hi = gt.bounds
    pad = IOU_PAD * (hi - lo)
    q = np.random.default_rng(seed).uniform(lo - pad, hi + pad, size=(n, 3))

    def inside(m):
        w = igl.fast_winding_number(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), q)
        return w > INSIDE_WINDING

    a, b = inside(pred), inside(gt)
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 0.0


def evaluate_meshes(pred, gt, n: int = EvalConfig.samples, seed: int = 0, iou: bool = True) -> dict[str, float]:
    """All metrics of mesh ``pred`` against mesh ``gt`` (trimesh objects), ``n`` samples each
    (``EvalConfig.samples``: DeepSDF's 30 000), plus ``diagonal``, the ground truth's bounding-box
    diagonal; lengths in the meshes' units."""
    if gt is None or len(gt.faces) == 0 or gt.area <= 0:
        raise SdfnetError("ground-truth mesh has no surface")
    diagonal = float(np.linalg.norm(gt.bounds[1] - gt.bounds[0]))
    g_pts, g_nrm = sample_surface(gt, n, seed)
    if pred is None or len(pred.faces) == 0 or pred.area <= 0:
        p_pts, p_nrm = np.zeros((0, 3)), np.zeros((0, 3))
    else:
        p_pts, p_nrm = sample_surface(pred, n, seed + 1)  # another seed: independent of gt's samples
    out = point_metrics(p_pts, p_nrm, g_pts, g_nrm, diagonal)
    if iou:
        out["iou"] = volume_iou(pred if len(p_pts) else None, gt, seed=seed)
    out["diagonal"] = diagonal
    return out


def evaluate_files(pred_path, gt_path, n: int = EvalConfig.samples, seed: int = 0) -> dict[str, float]:
    """``evaluate_meshes`` on two mesh files."""
    from sdfnet.files import load_mesh

    return evaluate_meshes(load_mesh(pred_path), load_mesh(gt_path), n, seed)
