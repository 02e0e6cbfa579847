import numpy as np
import pytest
import trimesh

from sdfnet.config import ExtractConfig
from sdfnet.errors import SdfnetError
from sdfnet.geometry.extract import extract_mesh, grid_axes
from sdfnet.frame import FRAME_BOUNDS
from sdfnet.shapes import box_sdf, sphere_sdf, torus_sdf


def _dc(m):
    return m.decoder, m.codes



# Marching cubes puts each vertex on a grid edge (length h) where the linear interpolant L of
# the two corner values vanishes. For a C^2 field f on that edge |f - L| <= h^2/8 max|f''|, so
# |f(vertex)| <= h^2/8 max|f''|; for an exact SDF |f(vertex)| IS the vertex's distance to the
# surface. Along a line, the second derivative of |p - c| is rho^2/|p - c|^3 <= 1/|p - c|
# (rho: the line's distance from c), and a crossing edge has one corner outside, so every point
# on it is at least r - h from c: the sphere's bound is h^2 / (8 (r - h)) (~h^2/(8r)). The
# torus's SDF is |q| - r with q the offset from the core circle: its Hessian has eigenvalues 0,
# 1/|q| and |cos|/rho <= 1/rho, so with |q| >= r - h and rho >= major - r - h the bound is
# h^2 / (8 min(r - h, major - r - h)). A box whose faces all sit half a step between grid
# planes has every inside corner near the surface at depth exactly h/2 on each axis it is
# near, so along each crossing edge the field is the linear max(q) = q_axis: zero error.
# On top, float32: the volume and skimage's vertex arithmetic are float32, a few ulps of
# 2^-23 at |x| <= 1, so 1e-6 covers them.
R_ANALYTIC = 48
H_ANALYTIC = 2.0 / (R_ANALYTIC - 1)
FLOAT32_SLACK = 1e-6


def _half_step_box(lo_k, hi_k):
    """A box whose faces lie half a grid step past grid planes ``lo_k`` and ``hi_k`` (3 each)."""
    lo = -1.0 + (np.asarray(lo_k) + 0.5) * H_ANALYTIC
    hi = -1.0 + (np.asarray(hi_k) + 0.5) * H_ANALYTIC
    return box_sdf((hi - lo) / 2, (hi + lo) / 2)


_ANALYTIC = {
    "sphere": (sphere_sdf(0.55, (0.05, -0.1, 0.0)), H_ANALYTIC ** 2 / (8 * (0.55 - H_ANALYTIC))),
    "torus": (torus_sdf(0.5, 0.2), H_ANALYTIC ** 2 / (8 * min(0.2 - H_ANALYTIC, 0.5 - 0.2 - H_ANALYTIC))),
    "box": (_half_step_box((10, 15, 5), (35, 30, 40)), 0.0),
}


@pytest.mark.parametrize("name", sorted(_ANALYTIC))
def test_vertices_lie_on_analytic_surfaces_within_interpolation_error(name):
    field, bound = _ANALYTIC[name]
    cfg = dict(resolution=R_ANALYTIC, min_component=0)
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
    s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", **cfg))
    assert len(d.faces) > 1000
    err = np.abs(field(d.vertices))  # = distance to the surface: the fields are exact SDFs
    # measured: sphere 4.09e-4 of 4.46e-4, torus 1.08e-3 of 1.44e-3, box 0 of 0; half a cell
    # of misplacement (an off-by-one in the grid origin) would be 2e-2
    assert err.max() <= bound + FLOAT32_SLACK, (err.max(), bound)
    # sparse evaluates every corner of every crossing cell, with the same float64 field and the
    # same float32 cast: marching cubes sees bit-identical inputs there, so bit-identical output
    assert np.array_equal(d.vertices, s.vertices) and np.array_equal(d.faces, s.faces)
    assert s.queries < 0.2 * d.queries


def test_sphere_mesh_is_closed_and_has_the_sphere_volume():
    r, c = 0.55, np.array([0.05, -0.1, 0.0])
    h = H_ANALYTIC
    res = extract_mesh(sphere_sdf(r, c), FRAME_BOUNDS, ExtractConfig(resolution=R_ANALYTIC, method="dense"))
    m = trimesh.Trimesh(res.vertices, res.faces)
    assert m.is_watertight and m.is_winding_consistent
    # every vertex lies within eps = h^2/(8(r-h)) of the sphere (above), so the flat faces lie
    # inside the ball of radius r + eps (convex). A face's edges join points of one cell, so are
    # at most its diagonal sqrt(3) h; a triangle inscribed in a sphere of radius r' dips below
    # it at most rho^2 / (2 r'), with rho its circumradius when acute (<= edge / sqrt(3) = h) or
    # half its longest edge when not: so no face point is deeper than eps + h^2 / (2 (r - eps)).
    # (bounds: volume ratio 0.9886 .. 1.0024; measured 0.9964)
    eps = h * h / (8 * (r - h)) + FLOAT32_SLACK
    vol = lambda rad: 4 / 3 * np.pi * rad ** 3
    assert vol(r - eps - h * h / (2 * (r - eps))) <= m.volume <= vol(r + eps), m.volume / vol(r)


def test_grid_corners_map_exactly_to_the_bounds():
    b = np.array([[-1.0, -0.5, -2.0], [1.0, 1.5, 0.25]])
    for R in (5, 64, 257):
        axes = grid_axes(b, R)
        for a in range(3):
            assert axes[a][0] == b[0, a] and axes[a][-1] == b[1, a]
    # boxes flush with the near corner and with the far one (DeepSDF's `/` vs `//` trap: a grid
    # whose last index stops short of bounds[1] meshes the far face up to a step, 0.1, short).
    # Their faces lie on grid planes, where the field is exactly 0, so marching cubes puts the
    # vertices on those planes: exact up to float32 vertex arithmetic (2^-23 at |x| <= 1)
    bounds = np.array([[-0.5] * 3, [1.0] * 3])
    cfg = ExtractConfig(resolution=16, method="dense", min_component=0)
    near = extract_mesh(box_sdf((0.5, 0.5, 0.5)), bounds, cfg)  # [-0.5, 0.5]^3
    far = extract_mesh(box_sdf((0.4, 0.4, 0.4), (0.6, 0.6, 0.6)), bounds, cfg)  # [0.2, 1.0]^3
    assert np.abs(near.vertices.min(0) - bounds[0]).max() <= FLOAT32_SLACK
    assert np.abs(near.vertices.max(0) - 0.5).max() <= FLOAT32_SLACK
    assert np.abs(far.vertices.min(0) - 0.2).max() <= FLOAT32_SLACK
    assert np.abs(far.vertices.max(0) - bounds[1]).max() <= FLOAT32_SLACK


@pytest.mark.parametrize("field", [torus_sdf(0.5, 0.2), box_sdf((0.3, 0.5, 0.2), (0.1, 0, 0))])
def test_sparse_gives_the_dense_mesh(field):
    cfg = dict(resolution=97, min_component=0)
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
    s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", **cfg))
    assert len(d.faces) > 0
    assert np.array_equal(d.faces, s.faces) and np.array_equal(d.vertices, s.vertices)
    assert s.queries < 0.3 * d.queries


def _gyroid(freq: float):
    """A gyroid level set scaled to gradient norm <= 1: saddles everywhere, so many cells hit
    marching cubes' ambiguous cases (their tests read all 8 corner values)."""
    def f(p):
        x, y, z = (freq * p).T
        g = np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x)
        return (g + 0.3) / (3 * np.sqrt(2) * freq)
    return f


@pytest.mark.parametrize("R, stride", [(64, 2), (70, 4), (64, 8), (70, 32)])  # 69 = 3 x 23 cells: ragged
def test_sparse_gives_the_dense_mesh_at_any_stride_and_ragged_grids(stride, R):
    for field in (_gyroid(9.0), torus_sdf(0.5, 0.2)):
        cfg = dict(resolution=R, min_component=0)
        d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
        s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", coarse_stride=stride, **cfg))
        assert len(d.faces) > 0 and np.array_equal(d.faces, s.faces)
        assert np.array_equal(d.vertices, s.vertices)  # analytic fields: bit-identical (see above)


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
    from sdfnet.prior.model import LatentField
    from sdfnet.prior.model import TrainedModel

    decoder, codes = _dc(TrainedModel.load(tiny_run, 'cpu'))
    field = LatentField(decoder, codes[0])
    cfg = dict(resolution=65, min_component=0)
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="dense", **cfg))
    s = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(method="sparse", **cfg))
    assert len(d.faces) > 0 and np.array_equal(d.faces, s.faces)
    assert np.abs(d.vertices - s.vertices).max() <= 1e-6 * np.sqrt(12)
    assert s.queries < d.queries


def test_a_bf16_field_meshes_within_a_fraction_of_a_cell_of_fp32(tiny_run):
    """``LatentField(precision=...)``: the fit's bf16 autocast, used for extraction, moves the
    surface by far less than a grid cell. bf16 keeps 8 mantissa bits (~0.4 % of each layer's
    activations): about 1e-3 of sdf near a trained decoder's surface, 2.5 % of this 48^3 cell.
    The fp32 field at the mesh's own vertices is not zero (marching cubes interpolates
    linearly), so the bf16 mesh's vertices are held to the fp32 mesh's residual plus that."""
    from sdfnet.prior.model import LatentField, TrainedModel

    decoder, codes = _dc(TrainedModel.load(tiny_run, 'cpu'))
    cfg = ExtractConfig(resolution=48, min_component=0)
    exact_field, fast_field = LatentField(decoder, codes[0]), LatentField(decoder, codes[0], precision="bf16")
    exact, fast = extract_mesh(exact_field, FRAME_BOUNDS, cfg), extract_mesh(fast_field, FRAME_BOUNDS, cfg)
    assert not np.array_equal(fast_field(exact.vertices), exact_field(exact.vertices))  # bf16 did run
    cell = (FRAME_BOUNDS[1, 0] - FRAME_BOUNDS[0, 0]) / (cfg.resolution - 1)
    own, moved = (np.quantile(np.abs(exact_field(m.vertices)), 0.99) for m in (exact, fast))
    assert abs(len(fast.faces) - len(exact.faces)) < 0.05 * len(exact.faces)
    assert moved <= own + 0.05 * cell
