import numpy as np
import pytest
import trimesh

from sdfnet.metrics import evaluate_meshes, point_metrics


def test_chamfer_of_concentric_spheres_is_the_radius_gap():
    a = trimesh.creation.icosphere(5, radius=0.5)
    b = trimesh.creation.icosphere(5, radius=0.55)
    m = evaluate_meshes(a, b, n=20_000)
    assert m["chamfer_l1"] == pytest.approx(0.05, abs=2e-3)
    assert m["chamfer_l2"] == pytest.approx(2 * 0.05 ** 2, rel=0.1)
    assert m["normal_consistency"] > 0.99
    assert m["fscore@0.01"] == 0.0  # 0.05 > 1 % of the diagonal (0.019)
    assert m["fscore@0.02"] == 0.0  # 0.05 > 2 % (0.038)


def test_identical_meshes_score_perfectly():
    a = trimesh.creation.box((1, 0.5, 0.3))
    n = 20_000
    m = evaluate_meshes(a, a, n=n)
    # two independent uniform samplings: nearest-neighbour distances follow a 2-D Poisson process,
    # P(d > t) = exp(-n pi t^2 / area), mean d = 0.5 sqrt(area / n)
    t = 0.01 * np.linalg.norm([1, 0.5, 0.3])
    miss = np.exp(-n * np.pi * t * t / a.area)
    assert m["fscore@0.01"] > 1 - 2 * miss
    assert m["chamfer_l1"] < 0.6 * np.sqrt(a.area / n)
    assert m["normal_consistency"] > 0.97


def test_empty_prediction_scores_the_defined_worst():
    gt = trimesh.creation.box((1, 1, 1))
    m = evaluate_meshes(trimesh.Trimesh(), gt)
    assert m["fscore@0.01"] == 0.0 and m["normal_consistency"] == 0.0 and m["iou"] == 0.0
    assert m["chamfer_l1"] == pytest.approx(np.sqrt(3)) and all(np.isfinite(list(m.values())))


def test_fscore_half_precision():
    g = np.zeros((2, 3))
    p = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    n = np.tile([0.0, 0, 1], (2, 1))
    m = point_metrics(p, n, g, n, diagonal=10.0)
    # precision 1/2, recall 1 -> F = 2/3 at 1 % of 10 = 0.1
    assert m["fscore@0.01"] == pytest.approx(2 / 3)


def test_iou_of_nested_boxes_is_the_volume_ratio():
    outer = trimesh.creation.box((1.0, 1.0, 1.0))
    inner = trimesh.creation.box((0.5, 1.0, 1.0))
    iou = evaluate_meshes(inner, outer, n=5000)["iou"]
    # binomial estimate of 0.5 on ~100k * (1/1.1^3) points: std < 0.003
    assert iou == pytest.approx(0.5, abs=0.015)
    assert evaluate_meshes(outer, outer, n=5000)["iou"] == 1.0


def test_hausdorff_90_of_concentric_spheres():
    a = trimesh.creation.icosphere(5, radius=0.5)
    b = trimesh.creation.icosphere(5, radius=0.6)
    assert evaluate_meshes(a, b, n=20_000)["hausdorff_90"] == pytest.approx(0.1, abs=3e-3)
