"""sdfnet.metrics against analytic answers, in ConvONet's protocol (lengths in the ground truth's
longest edge L, F thresholds 1 % / 2 % of L, IoU in the cube of side 1.1 L around gt).

Every tolerance is derived here from the geometry: the tessellation sag of an icosphere, the
nearest-neighbour law of n independent area-uniform samples, and the binomial spread of the
uniform IoU points."""

import numpy as np
import pytest
import trimesh

from sdfnet.eval.metrics import FSCORE_THRESHOLDS, IOU_PADDING, IOU_POINTS, evaluate_meshes, point_metrics, sample_surface


def _sag(sphere, radius):
    """Relative tessellation sag of an icosphere: every point of its surface lies at a radius in
    [radius (1 - sag), radius]. Vertices are on the sphere and faces are chords (so nothing is
    outside it); a face's points are at least its plane's distance from the centre."""
    plane = np.einsum("ij,ij->i", sphere.face_normals, sphere.vertices[sphere.faces[:, 0]])
    return 1.0 - plane.min() / radius


def test_concentric_spheres_separate_the_protocols():
    # gt: icosphere radius 1, pred: the same mesh scaled by R = 1.03. Every sample of either lies
    # within relative sag s of its sphere (s = 2.8e-4 at subdivision 5, computed below), so a
    # pred-gt sample pair is at least R (1 - s) - 1 = 0.0297 apart and, in direction theta, at most
    # |p - g|^2 <= (R - (1 - s))^2 + 4 R sin^2(theta / 2).
    R, n = 1.03, 100_000
    gt = trimesh.creation.icosphere(5, radius=1.0)
    pred = gt.copy().apply_scale(R)
    s = _sag(gt, 1.0)
    L = gt.extents.max()  # 2: the icosphere has vertices on the axes
    assert s < 1e-3 and L == pytest.approx(2.0, abs=2 * s)
    lo_d, hi_d = R * (1 - s) - 1, R - (1 - s)  # radial gap bounds, ~0.0297 and ~0.0303
    m = evaluate_meshes(pred, gt, n=n)
    # F@1 %: threshold 0.01 L = 0.02 < every distance (>= 0.0297): exactly 0 (precision = recall = 0)
    assert lo_d > 0.01 * L and m["fscore@0.01"] == 0.0
    # F@2 %: threshold t = 0.04. A sample misses when no sample of the other mesh lies within angle
    # theta_0, 4 R sin^2(theta_0 / 2) = t^2 - hi_d^2, of it; that cap holds at least (1 - s)^2 of its
    # solid angle 4 pi sin^2(theta_0 / 2) in area, so P(miss) <= exp(-n (1-s)^2 pi (t^2 - hi_d^2) / (R A)),
    # A = gt.area (pred's R^2 A pairs with its (R (1 - s))^2), 6e-8 here: by the union bound all 2n samples are within with probability >= 1 - 1.3e-2.
    t2 = 0.02 * L
    miss2 = np.exp(-n * (1 - s) ** 2 * np.pi * (t2 ** 2 - hi_d ** 2) / (R * gt.area))
    assert 2 * n * miss2 < 0.02 and m["fscore@0.02"] == 1.0
    # the old protocol (thresholds of the diagonal 2 sqrt 3, 1 %: 0.0346) puts most pairs inside F@1 %:
    # expected miss fraction <= miss_d, observed below it plus 5 binomial sigmas
    diag = np.linalg.norm(gt.extents)
    miss_d = np.exp(-n * (1 - s) ** 2 * np.pi * ((0.01 * diag) ** 2 - hi_d ** 2) / (R * gt.area))
    old = point_metrics(*sample_surface(pred, n, 1), *sample_surface(gt, n, 0), scale=diag)
    assert old["fscore@0.01"] >= 1 - (miss_d + 5 * np.sqrt(miss_d / n)) > 0.99
    # Chamfer-L1 = mean distance / L ~ 0.03 / 2 = 0.015: each distance >= lo_d; by Jensen and
    # E[4 sin^2(theta / 2)] <= A / (pi n (1 - s)^2) (the same cap law) E[d] <= sqrt(hi_d^2 + R A / (pi n (1-s)^2));
    # the mean of 2n samples adds ~1e-6 of noise, far inside the bounds' 3e-4 margin for s.
    jitter = R * gt.area / (np.pi * n * (1 - s) ** 2)
    assert lo_d / L <= m["chamfer_l1"] <= np.sqrt(hi_d ** 2 + jitter) / L
    assert lo_d / L <= m["accuracy"] and lo_d / L <= m["completeness"]
    assert m["chamfer_l1"] == pytest.approx(0.015, abs=0.0005)
    # Chamfer-L2 (DeepSDF: sum of two mean squares, mesh units^2) ~ 2 x 0.03^2
    assert 2 * lo_d ** 2 <= m["chamfer_l2"] <= 2 * (hi_d ** 2 + jitter)
    # Hausdorff-90: the 90th percentile of d obeys the cap law at P = 0.09 (0.1 less a margin for the
    # empirical quantile's spread, 3 sqrt(0.09 / n) ~ 0.003)
    assert lo_d / L <= m["hausdorff_90"] <= np.sqrt(hi_d ** 2 + jitter * np.log(1 / 0.09)) / L
    # a face normal is within alpha = acos(1 - s) of the radial direction at each of its points, so two
    # samples theta apart have normals within 2 alpha + theta; theta ~ sqrt(A / n) / R ~ 0.01 at most typically
    assert m["normal_consistency"] > np.cos(2 * np.arccos(1 - s) + 0.01)
    # IoU of a scaled copy = vol ratio R^-3 = 0.9151 exactly; binomial sigma on the points in the union
    n_union = IOU_POINTS * pred.volume / ((1 + IOU_PADDING) * L) ** 3
    p = R ** -3
    assert m["iou"] == pytest.approx(p, abs=5 * np.sqrt(p * (1 - p) / n_union))
    assert m["longest_edge"] == L and m["diagonal"] == pytest.approx(diag)


@pytest.mark.parametrize("offset,align", [((0.0, 0.0, 0.0), "centre"), ((3.0, -2.0, 5.0), "floor")])
def test_iou_counts_volume_outside_the_gt_bbox(offset, align):
    # gt 1 x 1 x 0.1, pred 1 x 1 x 0.3 on the same base, sharing gt's centre or its floor (z = 0),
    # both moved by offset: pred contains gt, so IoU = 0.1 / 0.3 = 1/3 exactly. The IoU cube (side
    # 1.1, centred on gt) holds all of pred; the old box (gt's bbox + 5 % a side: 0.11 tall) cut pred
    # to 0.11 and gave 0.1 / 0.11 = 0.91.
    gt = trimesh.creation.box((1.0, 1.0, 0.1))
    pred = trimesh.creation.box((1.0, 1.0, 0.3))
    if align == "floor":
        gt.apply_translation((0, 0, 0.05))
        pred.apply_translation((0, 0, 0.15))
    gt.apply_translation(offset)
    pred.apply_translation(offset)
    iou = evaluate_meshes(pred, gt, n=1000)["iou"]
    # IoU = hits / points in the union, binomial given the union count: sigma = sqrt(p (1 - p) / n_union),
    # n_union = 100 k x 0.3 / 1.1^3 ~ 22.5 k: sigma = 0.0031
    n_union = IOU_POINTS * 0.3 / (1 + IOU_PADDING) ** 3
    assert iou == pytest.approx(1 / 3, abs=5 * np.sqrt((1 / 3) * (2 / 3) / n_union))


def test_inverted_copy_is_the_same_solid():
    import igl

    gt = trimesh.creation.box((1.0, 0.5, 0.3))
    inv = gt.copy()
    inv.invert()  # faces wound the other way: winding number -1 inside
    w = igl.fast_winding_number(np.asarray(inv.vertices, float), np.asarray(inv.faces, np.int64), np.zeros((1, 3)))
    assert w[0] == pytest.approx(-1.0)  # so the old test w > 0.5 called it empty: IoU 0
    m = evaluate_meshes(inv, gt, n=2000)
    assert m["iou"] == 1.0 and m["normal_consistency"] > 0.9


def test_identical_meshes_score_perfectly():
    # a 1 x 0.1 x 0.1 bar: L = 1, area A = 0.42. Two independent uniform samplings of n points: the
    # area of surface within rho of any point is >= (3/4) pi rho^2 (a box corner's three quarter
    # discs are the least), so P(d > rho) <= exp(-(3/4) n pi rho^2 / A).
    a = trimesh.creation.box((1.0, 0.1, 0.1))
    n, L, A = 50_000, 1.0, a.area
    m = evaluate_meshes(a, a, n=n)
    # F@1 %: t = 0.01: P(miss) <= exp(-28) per sample, so all 2n are within: F = 1 exactly
    assert 2 * n * np.exp(-0.75 * n * np.pi * (FSCORE_THRESHOLDS[0] * L) ** 2 / A) < 1e-6
    assert m["fscore@0.01"] == 1.0 and m["fscore@0.02"] == 1.0
    # Chamfer floor: E[d] <= int exp(-(3/4) n pi rho^2 / A) d rho = 0.577 sqrt(A / n) (0.5 on a flat
    # face); the mean of 2n samples adds < 1 % of noise
    assert 0 < m["chamfer_l1"] < 0.6 * np.sqrt(A / n) / L
    assert m["iou"] == 1.0 and m["normal_consistency"] > 0.97


def test_empty_prediction_scores_the_defined_worst():
    gt = trimesh.creation.box((2.0, 1.0, 1.0))  # L = 2
    m = evaluate_meshes(trimesh.Trimesh(), gt, n=1000)
    assert m["fscore@0.01"] == m["fscore@0.02"] == m["normal_consistency"] == m["iou"] == 0.0
    # every distance taken as one longest edge: 1.0 in units of L; chamfer_l2 = 2 L^2 in mesh units
    assert m["chamfer_l1"] == m["accuracy"] == m["completeness"] == m["hausdorff_90"] == 1.0
    assert m["chamfer_l2"] == pytest.approx(8.0) and m["longest_edge"] == 2.0
    assert m["diagonal"] == pytest.approx(np.sqrt(6)) and all(np.isfinite(list(m.values())))
    assert evaluate_meshes(None, gt, n=1000)["chamfer_l1"] == 1.0


def test_point_metrics_units():
    # one point each, 0.3 apart, scale 2: lengths in the scale's unit, chamfer_l2 in mesh units^2
    n = np.array([[0.0, 0, 1]])
    m = point_metrics(np.array([[0.3, 0, 0]]), n, np.zeros((1, 3)), n, 2.0)
    assert m["accuracy"] == m["completeness"] == m["chamfer_l1"] == m["hausdorff_90"] == pytest.approx(0.15)
    assert m["chamfer_l2"] == pytest.approx(2 * 0.09) and m["normal_consistency"] == 1.0
    # F thresholds 0.02 and 0.04 of the scale; ConvONet counts d <= t
    assert m["fscore@0.01"] == 0.0
    assert point_metrics(np.array([[0.04, 0, 0]]), n, np.zeros((1, 3)), n, 2.0)["fscore@0.02"] == 1.0


def test_fscore_half_precision():
    g = np.zeros((2, 3))
    p = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    n = np.tile([0.0, 0, 1], (2, 1))
    m = point_metrics(p, n, g, n, scale=10.0)
    # precision 1/2, recall 1 -> F = 2/3 at 1 % of 10 = 0.1
    assert m["fscore@0.01"] == pytest.approx(2 / 3)
    with pytest.warns(DeprecationWarning, match="scale"):  # the old keyword still works, as scale
        assert point_metrics(p, n, g, n, diagonal=10.0) == m


def test_iou_of_nested_boxes_is_the_volume_ratio():
    outer = trimesh.creation.box((1.0, 1.0, 1.0))
    inner = trimesh.creation.box((0.5, 1.0, 1.0))
    iou = evaluate_meshes(inner, outer, n=1000)["iou"]
    # binomial estimate of 0.5 on 100 k / 1.1^3 = 75 k points in the union: sigma = 0.0018
    n_union = IOU_POINTS / (1 + IOU_PADDING) ** 3
    assert iou == pytest.approx(0.5, abs=5 * np.sqrt(0.25 / n_union))
    assert evaluate_meshes(outer, outer, n=1000)["iou"] == 1.0


def test_hausdorff_90_of_concentric_spheres():
    # radii 0.6 (gt, L = 1.2) and 0.5: every distance is 0.1 + O(sag + sampling): 0.1 / 1.2 in L
    a = trimesh.creation.icosphere(5, radius=0.5)
    b = trimesh.creation.icosphere(5, radius=0.6)
    assert evaluate_meshes(a, b, n=20_000, iou=False)["hausdorff_90"] == pytest.approx(0.1 / 1.2, abs=3e-3 / 1.2)
