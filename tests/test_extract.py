import numpy as np
import pytest
import trimesh

from sdfnet.config import ExtractConfig
from sdfnet.errors import SdfnetError
from sdfnet.extract import extract_mesh, grid_axes
from sdfnet.shapes import FRAME_BOUNDS, box_sdf, sphere_sdf, torus_sdf


def _dc(m):
    return m.decoder, m.codes



def test_sphere_vertices_lie_at_the_radius_within_grid_error():
    r, R = 0.55, 48
    res = extract_mesh(sphere_sdf(r, (0.05, -0.1, 0.0)), FRAME_BOUNDS, ExtractConfig(resolution=R, method="dense"))
    h = 2.0 / (R - 1)
    d = np.linalg.norm(res.vertices - [0.05, -0.1, 0.0], axis=1)
    # linear interpolation of a smooth SDF along an edge: error O(h^2 / r)
    assert np.abs(d - r).max() < h * h / r
    m = trimesh.Trimesh(res.vertices, res.faces)
    assert m.is_watertight and m.volume == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.02)


def test_grid_corners_map_exactly_to_the_bounds():
    b = np.array([[-1.0, -0.5, -2.0], [1.0, 1.5, 0.25]])
    for R in (5, 64, 257):
        axes = grid_axes(b, R)
        for a in range(3):
            assert axes[a][0] == b[0, a] and axes[a][-1] == b[1, a]
    # a box that touches the far corner is meshed up to it exactly (DeepSDF's `/` vs `//` trap)
    res = extract_mesh(box_sdf((0.5, 0.5, 0.5)), np.array([[-0.5] * 3, [1.0] * 3]),
                       ExtractConfig(resolution=16, method="dense", min_component=0))
    assert np.allclose(res.vertices.min(0), -0.5 + 1e-12, atol=1.5 / 15)


@pytest.mark.parametrize("field", [torus_sdf(0.5, 0.2), box_sdf((0.3, 0.5, 0.2), (0.1, 0, 0))])
def test_sparse_gives_the_dense_mesh(field):
    cfg = dict(resolution=97, min_component=0)
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
    s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", **cfg))
    assert np.array_equal(d.faces, s.faces)
    assert np.abs(d.vertices - s.vertices).max() <= 1e-6 * np.sqrt(12)
    assert s.queries < 0.3 * d.queries


def _gyroid(freq: float):
    """A gyroid level set scaled to gradient norm <= 1: saddles everywhere, so many cells hit
    marching cubes' ambiguous cases (their tests read all 8 corner values)."""
    def f(p):
        x, y, z = (freq * p).T
        g = np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x)
        return (g + 0.3) / (3 * np.sqrt(2) * freq)
    return f


@pytest.mark.parametrize("R, stride", [(64, 2), (100, 4), (64, 8), (100, 32)])  # 99 = 3^2 x 11: ragged
def test_sparse_gives_the_dense_mesh_at_any_stride_and_ragged_grids(stride, R):
    for field in (_gyroid(9.0), torus_sdf(0.5, 0.2)):
        cfg = dict(resolution=R, min_component=0)
        d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
        s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", coarse_stride=stride, **cfg))
        assert len(d.faces) > 0 and np.array_equal(d.faces, s.faces)
        assert np.abs(d.vertices - s.vertices).max() <= 1e-6 * np.sqrt(12)


def test_thin_feature_near_the_coarse_spacing_survives():
    # a plate 1.5 fine cells thick, far thinner than the coarse block (16 cells)
    R = 129
    h = 2 / (R - 1)
    plate = box_sdf((0.6, 0.75 * h, 0.6), (0.0, 0.3 + 0.37 * h, 0.0))
    d = extract_mesh(plate, FRAME_BOUNDS, ExtractConfig(resolution=R, method="dense"))
    s = extract_mesh(plate, FRAME_BOUNDS, ExtractConfig(resolution=R, method="sparse"))
    assert len(s.faces) > 0 and np.array_equal(d.faces, s.faces)


def test_no_zero_crossing_is_a_clear_error():
    with pytest.raises(SdfnetError, match="positive"):
        extract_mesh(sphere_sdf(0.1, (5, 5, 5)), FRAME_BOUNDS, ExtractConfig(resolution=16))
    with pytest.raises(SdfnetError, match="negative"):
        extract_mesh(sphere_sdf(10.0), FRAME_BOUNDS, ExtractConfig(resolution=16, method="dense"))


def test_nan_from_a_field_is_refused():
    with pytest.raises(SdfnetError, match="NaN"):
        extract_mesh(lambda p: np.full(len(p), np.nan), FRAME_BOUNDS, ExtractConfig(resolution=8))


def test_small_floaters_are_dropped_and_large_parts_kept():
    big_a, big_b = box_sdf((0.3, 0.3, 0.3), (-0.5, 0, 0)), box_sdf((0.3, 0.3, 0.3), (0.5, 0, 0))
    speck = sphere_sdf(0.05, (0, 0.7, 0))
    field = lambda p: np.minimum(np.minimum(big_a(p), big_b(p)), speck(p))
    res = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(resolution=64))
    parts = trimesh.Trimesh(res.vertices, res.faces).split(only_watertight=False)
    assert len(parts) == 2 and all(p.is_watertight for p in parts)


def test_sparse_gives_the_dense_mesh_on_a_trained_decoder(tiny_run):
    from sdfnet.model import LatentField
    from sdfnet.model import TrainedModel

    decoder, codes = _dc(TrainedModel.load(tiny_run, 'cpu'))
    field = LatentField(decoder, codes[0])
    cfg = dict(resolution=65, min_component=0)
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
    s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", **cfg))
    assert len(d.faces) > 0 and np.array_equal(d.faces, s.faces)
    assert np.abs(d.vertices - s.vertices).max() <= 1e-6 * np.sqrt(12)
    assert s.queries < d.queries
