"""Metrics between a predicted and a ground-truth mesh, in ConvONet's evaluation protocol.

The protocol is the literature's: Occupancy Networks' ``im2mesh/eval.py`` and Convolutional
Occupancy Networks' ``src/eval.py`` (github.com/autonomousvision/occupancy_networks and
.../convolutional_occupancy_networks). They scale the ground truth so its
bounding box's **longest edge** ``L`` is 1; here the meshes keep their units and every
normalised length is divided by ``L`` instead, which is the same thing.

Let P and G be ``n`` points sampled area-uniformly on the predicted and ground-truth surfaces
(``EvalConfig.samples``: ONet/ConvONet's 100 000 each, independent seeds) and d(x, Y) the
distance from x to its nearest neighbour in Y (point to point, as theirs).

==================  =========================================================  ===============
key                 definition                                                 units
==================  =========================================================  ===============
accuracy            mean_{p in P} d(p, G)  (ONet's accuracy)                   L
completeness        mean_{g in G} d(g, P)  (ONet's completeness)               L
chamfer_l1          (accuracy + completeness) / 2, mean *unsquared* distances  L
                    (ONet's / ConvONet's Chamfer-L1, reported in their unit
                    longest-edge frame)
chamfer_l2          mean_P d(p, G)^2 + mean_G d(g, P)^2, the *sum* of the two   mesh units^2
                    mean squares (DeepSDF's ``compute_trimesh_chamfer``, which
                    maps the reconstruction back to the ground truth's own
                    frame first; *not* ONet's half-sum)
fscore@t            2 PR / (P + R), precision = frac of P with d(p, G) <= t L,  1
                    recall = frac of G with d(g, P) <= t L (ConvONet's
                    ``dist <= t``); t = 0.01 (ConvONet's ``f-score``) and
                    0.02 (its ``f-score-20``)
normal_consistency  mean over both directions of |n_p . n_nn| (ONet's           1
                    "normals"; the absolute value ignores orientation)
hausdorff_90        max of the two directions' 90th-percentile nearest-        L
                    neighbour distance (ours, not in either paper; in L like
                    the other lengths so it compares with the F thresholds)
iou                 |inside(pred) & inside(gt)| / |union| on ``IOU_POINTS``     1
                    uniform points in the axis-aligned cube of side
                    (1 + ``IOU_PADDING``) L centred on gt's bounding-box centre
                    (ONet/ConvONet's padded cube), so volume a prediction puts
                    outside gt's bounding box counts against it
longest_edge        L, the ground truth's bounding-box longest edge            mesh units
diagonal            the ground truth's bounding-box diagonal                   mesh units
==================  =========================================================  ===============

Multiply a length in L by ``longest_edge`` to get mesh units; divide ``chamfer_l2`` by
``longest_edge ** 2`` to get it in ConvONet's normalised frame (×10³ as DeepSDF reports it).

Inside test: |generalized winding number| > ``INSIDE_WINDING`` (libigl's fast winding number).
The absolute value makes it orientation-free: an inside-out mesh (faces wound the wrong way,
w = -1 inside) is still solid, so an inverted copy of the ground truth scores IoU 1. On an open
mesh |w| still falls to 0 away from it and the 0.5 split is sensible. (ONet/ConvONet use a
ray-parity ``check_mesh_contains``, orientation-free too but wrong on open meshes.)

An empty prediction (no faces, or zero area) scores the worst defined values, as if every
nearest-neighbour distance were one longest edge: accuracy = completeness = chamfer_l1 =
hausdorff_90 = 1.0 (L), chamfer_l2 = 2 L^2 (mesh units^2), fscore = iou = normal_consistency
= 0. (ConvONet's own worst case uses sqrt(3), the unit cube's diagonal, for accuracy and
completeness and -1 for normals; ours keep every metric in its natural range.)
"""

from __future__ import annotations

import warnings

import numpy as np

from sdfnet.config import EvalConfig
from sdfnet.errors import SdfnetError
from sdfnet.frame import INSIDE_WINDING

FSCORE_THRESHOLDS = (0.01, 0.02)
"""F-score distance thresholds as fractions of the ground truth's bounding-box longest edge:
ConvONet's ``src/eval.py`` scales the ground truth to a unit longest edge and reports the F-score
at 0.01 (``f-score``) and 0.02 (``f-score-20``), a distance counting when ``<=`` the threshold.
Keys ``fscore@0.01`` and ``fscore@0.02``. (Before, they were fractions of the bbox diagonal,
1.6-1.7x looser on our shapes and not comparable with published numbers.)"""

HAUSDORFF_PERCENTILE = 90
"""``hausdorff_90`` takes this percentile of each direction's nearest-neighbour distances
instead of the maximum, so a few stray samples do not decide it (the key names the value).
Not measured."""

IOU_POINTS = 100_000
"""Uniform points for the volumetric IoU: ONet/ConvONet's 100 k (their ``points.npz``)."""

IOU_PADDING = 0.1
"""The IoU cube's side is ``1 + IOU_PADDING`` times the ground truth's longest edge, centred on
its bounding-box centre: ONet/ConvONet's ``padding = 0.1`` (points uniform in [-0.55, 0.55]^3
around a shape scaled to a unit longest edge). It is a cube, not the ground truth's own box, so
volume a prediction puts beside a thin ground truth is counted."""


def bbox_scales(mesh) -> tuple[float, float]:
    """``(longest_edge, diagonal)`` of a trimesh's axis-aligned bounding box, in its units."""
    ext = np.asarray(mesh.bounds[1] - mesh.bounds[0], np.float64)
    return float(ext.max()), float(np.linalg.norm(ext))


def sample_surface(mesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform points on a trimesh (seeded) and their face normals: two ``(n, 3)
    float64`` arrays, in the mesh's units."""
    import trimesh

    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=np.random.default_rng(seed))
    return np.asarray(pts), np.asarray(mesh.face_normals[fi])


def point_metrics(pred_pts: np.ndarray, pred_nrm: np.ndarray, gt_pts: np.ndarray, gt_nrm: np.ndarray,
                  scale: float | None = None, thresholds=FSCORE_THRESHOLDS, *,
                  diagonal: float | None = None) -> dict[str, float]:
    """Metrics from surface samples ``pred_pts, pred_nrm (p, 3)`` and ``gt_pts, gt_nrm (g, 3)``
    (unit normals, points in mesh units; see the module docstring). ``scale`` is the length unit,
    in mesh units: the ground truth's longest edge for ConvONet's protocol. Each of
    ``thresholds`` is a fraction of it, and accuracy, completeness, chamfer_l1 and hausdorff_90
    come out divided by it; chamfer_l2 stays in mesh units squared (DeepSDF's).

    ``diagonal=`` is the former name of ``scale`` (deprecated; it now also sets the unit of the
    lengths): passing a diagonal reproduces the old protocol's F-scores, not ConvONet's."""
    if diagonal is not None:
        if scale is not None:
            raise TypeError("point_metrics: give scale or diagonal (its deprecated name), not both")
        warnings.warn("point_metrics(diagonal=) is now point_metrics(scale=): thresholds and lengths are "
                      "fractions of it; pass the ground truth's longest edge for ConvONet's protocol",
                      DeprecationWarning, stacklevel=2)
        scale = diagonal
    if scale is None or not scale > 0:
        raise ValueError(f"point_metrics needs a positive scale, got {scale!r}")
    from scipy.spatial import cKDTree

    if len(pred_pts) == 0:  # every distance taken as one scale: the worst defined values
        out = {"chamfer_l1": 1.0, "chamfer_l2": 2.0 * scale ** 2, "normal_consistency": 0.0,
               "accuracy": 1.0, "completeness": 1.0, "hausdorff_90": 1.0}
        out.update({f"fscore@{t:g}": 0.0 for t in thresholds})
        return out
    d_pg, i_pg = cKDTree(gt_pts).query(pred_pts)
    d_gp, i_gp = cKDTree(pred_pts).query(gt_pts)
    nc = 0.5 * (np.abs(np.einsum("ij,ij->i", pred_nrm, gt_nrm[i_pg])).mean()
                + np.abs(np.einsum("ij,ij->i", gt_nrm, pred_nrm[i_gp])).mean())
    accuracy, completeness = d_pg.mean() / scale, d_gp.mean() / scale
    out = {"chamfer_l1": 0.5 * (accuracy + completeness),
           "chamfer_l2": (d_pg ** 2).mean() + (d_gp ** 2).mean(),
           "normal_consistency": float(nc), "accuracy": accuracy, "completeness": completeness,
           "hausdorff_90": max(np.percentile(d_pg, HAUSDORFF_PERCENTILE),
                               np.percentile(d_gp, HAUSDORFF_PERCENTILE)) / scale}
    for t in thresholds:
        p, r = (d_pg <= t * scale).mean(), (d_gp <= t * scale).mean()
        out[f"fscore@{t:g}"] = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {k: float(v) for k, v in out.items()}


def iou_points(gt, n: int = IOU_POINTS, seed: int = 0) -> np.ndarray:
    """``n`` seeded uniform points ``(n, 3) float64`` in the IoU cube of trimesh ``gt``: side
    ``(1 + IOU_PADDING)`` times its longest edge, centred on its bounding-box centre."""
    lo, hi = np.asarray(gt.bounds, np.float64)
    half = 0.5 * (1.0 + IOU_PADDING) * float((hi - lo).max())
    centre = 0.5 * (lo + hi)
    return np.random.default_rng(seed).uniform(centre - half, centre + half, size=(n, 3))


def inside_mesh(mesh, q: np.ndarray) -> np.ndarray:
    """Boolean ``(len(q),)``: |generalized winding number| of trimesh ``mesh`` at points ``q``
    exceeds ``INSIDE_WINDING`` (orientation-free; see the module docstring)."""
    import igl

    w = igl.fast_winding_number(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                                np.asarray(q, np.float64))
    return np.abs(w) > INSIDE_WINDING


def volume_iou(pred, gt, n: int = IOU_POINTS, seed: int = 0) -> float:
    """Volumetric IoU in [0, 1] of trimeshes ``pred`` (None or empty: 0) and ``gt`` on ``n``
    seeded uniform points of ``iou_points`` (ConvONet's padded cube around gt)."""
    if pred is None or len(pred.faces) == 0:
        return 0.0
    q = iou_points(gt, n, seed)
    a, b = inside_mesh(pred, q), inside_mesh(gt, q)
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 0.0


def evaluate_meshes(pred, gt, n: int = EvalConfig.samples, seed: int = 0, iou: bool = True,
                    thresholds=FSCORE_THRESHOLDS) -> dict[str, float]:
    """All metrics of mesh ``pred`` against mesh ``gt`` (trimesh objects; ``pred`` may be None
    or empty), ``n`` surface samples each (``EvalConfig.samples``: ONet/ConvONet's 100 000),
    in ConvONet's protocol: the module docstring gives every key and its unit (lengths in gt's
    longest edge, chamfer_l2 in mesh units squared), plus ``longest_edge`` and ``diagonal`` of
    gt's bounding box in mesh units. ``thresholds``: F-score thresholds as fractions of the
    longest edge (keys ``fscore@{t:g}``)."""
    if gt is None or len(gt.faces) == 0 or gt.area <= 0:
        raise SdfnetError("ground-truth mesh has no surface")
    longest_edge, diagonal = bbox_scales(gt)
    g_pts, g_nrm = sample_surface(gt, n, seed)
    if pred is None or len(pred.faces) == 0 or pred.area <= 0:
        p_pts, p_nrm = np.zeros((0, 3)), np.zeros((0, 3))
    else:
        p_pts, p_nrm = sample_surface(pred, n, seed + 1)  # another seed: independent of gt's samples
    out = point_metrics(p_pts, p_nrm, g_pts, g_nrm, longest_edge, thresholds)
    if iou:
        out["iou"] = volume_iou(pred if len(p_pts) else None, gt, seed=seed)
    out["longest_edge"] = longest_edge
    out["diagonal"] = diagonal
    return out


def evaluate_files(pred_path, gt_path, n: int = EvalConfig.samples, seed: int = 0) -> dict[str, float]:
    """``evaluate_meshes`` on two mesh files."""
    from sdfnet.io import load_mesh

    return evaluate_meshes(load_mesh(pred_path), load_mesh(gt_path), n, seed)
