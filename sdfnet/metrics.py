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

from sdfnet.errors import SdfnetError


def sample_surface(mesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform points on a trimesh and their face normals: two ``(n, 3)`` arrays."""
    import trimesh

    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=np.random.default_rng(seed))
    return np.asarray(pts), np.asarray(mesh.face_normals[fi])


def point_metrics(pred_pts: np.ndarray, pred_nrm: np.ndarray, gt_pts: np.ndarray, gt_nrm: np.ndarray,
                  diagonal: float, thresholds=(0.01, 0.02)) -> dict[str, float]:
    """Metrics from surface samples (see the module docstring); ``diagonal`` sets the F-score scale."""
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
           "hausdorff_90": max(np.percentile(d_pg, 90), np.percentile(d_gp, 90))}
    for t in thresholds:
        p, r = (d_pg < t * diagonal).mean(), (d_gp < t * diagonal).mean()
        out[f"fscore@{t:g}"] = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {k: float(v) for k, v in out.items()}


def volume_iou(pred, gt, n: int = 100_000, seed: int = 0) -> float:
    """Volumetric IoU of two meshes on ``n`` uniform points in gt's bounding box (+5 %)."""
    import igl

    if pred is None or len(pred.faces) == 0:
        return 0.0
    lo, hi = gt.bounds
    pad = 0.05 * (hi - lo)
    q = np.random.default_rng(seed).uniform(lo - pad, hi + pad, size=(n, 3))

    def inside(m):
        return igl.fast_winding_number(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), q) > 0.5

    a, b = inside(pred), inside(gt)
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 0.0


def evaluate_meshes(pred, gt, n: int = 30_000, seed: int = 0, iou: bool = True) -> dict[str, float]:
    """All metrics of mesh ``pred`` against mesh ``gt`` (trimesh objects), ``n`` samples each."""
    if gt is None or len(gt.faces) == 0 or gt.area <= 0:
        raise SdfnetError("ground-truth mesh has no surface")
    diagonal = float(np.linalg.norm(gt.bounds[1] - gt.bounds[0]))
    g_pts, g_nrm = sample_surface(gt, n, seed)
    if pred is None or len(pred.faces) == 0 or pred.area <= 0:
        p_pts, p_nrm = np.zeros((0, 3)), np.zeros((0, 3))
    else:
        p_pts, p_nrm = sample_surface(pred, n, seed + 1)
    out = point_metrics(p_pts, p_nrm, g_pts, g_nrm, diagonal)
    if iou:
        out["iou"] = volume_iou(pred if len(p_pts) else None, gt, seed=seed)
    out["diagonal"] = diagonal
    return out


def evaluate_files(pred_path, gt_path, n: int = 30_000, seed: int = 0) -> dict[str, float]:
    """``evaluate_meshes`` on two mesh files."""
    from sdfnet.files import load_mesh

    return evaluate_meshes(load_mesh(pred_path), load_mesh(gt_path), n, seed)
