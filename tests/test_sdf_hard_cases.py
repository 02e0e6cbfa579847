"""Ground-truth SDF on hard meshes: real libigl through ``sdfnet.distance``, no mocks.

Every expected value comes from maths: analytic SDFs (box exact; sphere and torus within a
faceting bound computed from the mesh itself) or exact distances to the triangles of a soup.
Float64 throughout, so "exact" means a few ulps of the mesh size: ``EXACT = 1e-12`` relative.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import igl
from sdfnet.config import SampleConfig
from sdfnet.geometry.distance import MeshSDF, bodies_overlap, mesh_field, split_long_triangles
from sdfnet.geometry.meshes import check_and_clean
from sdfnet.data.sampling import sample_mesh
from sdfnet.shapes import box_sdf, sphere_sdf, torus_sdf

EXACT = 1e-12  # relative: float64 distance arithmetic is good to ~1e-16; leave room for sqrt etc.
MODES = ("pseudonormal", "winding")


def _sdf(mesh: trimesh.Trimesh, points: np.ndarray, sign: str) -> np.ndarray:
    """The field of ``mesh`` at ``points``, asserting the no-NaN/Inf contract on the way."""
    out = MeshSDF(mesh.vertices, mesh.faces, sign)(points)
    assert out.shape == (len(points),) and np.isfinite(out).all()
    return out


def _box(half=(0.5, 0.3, 0.4), center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(2 * np.asarray(half, float)).apply_translation(center)


def _probe(n: int, half: float, seed: int = 0, band: float | None = None, around=None) -> np.ndarray:
    """``(n, 3)`` points: half uniform in the cube of half side ``half``, half within ``band`` of
    the points ``around`` (near-surface, where signs are hard)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-half, half, (n, 3))
    if around is not None:
        k = n // 2
        p[:k] = around[rng.integers(len(around), size=k)] + rng.normal(size=(k, 3)) * band
    return p


def _sphere_facet(mesh: trimesh.Trimesh, r: float) -> float:
    """Hausdorff bound between a sphere of radius ``r`` and a mesh with vertices on it.

    A triangle inscribed in the sphere lies in a plane at distance sqrt(r² - R²) from the
    centre (R its circumradius) and no point of it is nearer, so it dips at most
    r - sqrt(r² - R²) below the sphere; radial projection then bounds both directions.
    """
    a, b, c = (np.linalg.norm(mesh.triangles[:, i] - mesh.triangles[:, j], axis=1)
               for i, j in ((1, 2), (2, 0), (0, 1)))
    big = a * b * c / (4 * mesh.area_faces)
    return float((r - np.sqrt(np.maximum(r * r - big ** 2, 0))).max())


# ------------------------------------------------------------------------------------------
# Analytic solids
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sign", MODES)
def test_box_is_exact(sign):
    box = _box()
    p = _probe(20_000, 1.0, around=box.sample(2000, seed=0), band=0.02)
    exact = box_sdf((0.5, 0.3, 0.4))(p)
    got = _sdf(box, p, sign)
    assert np.abs(got - exact).max() <= EXACT
    assert np.all(np.sign(got[np.abs(exact) > EXACT]) == np.sign(exact[np.abs(exact) > EXACT]))


def test_box_samples_are_exact_pairs_in_float32():
    # the stored sdf is the exact sdf of the stored float32 point, then rounded to float32:
    # |error| <= half an ulp = 2^-24 |sdf| (plus the float64 part)
    s = sample_mesh(_box(), SampleConfig(points=20_000, surface_points=100), seed=0)
    exact = box_sdf((0.5, 0.3, 0.4))(s["points"].astype(np.float64))
    assert s["points"].dtype == s["sdf"].dtype == np.float32 and s["sign"] == "pseudonormal"
    assert np.all(np.abs(s["sdf"] - exact) <= 2.0 ** -24 * np.abs(exact) + EXACT)


@pytest.mark.parametrize("sign", MODES)
def test_sphere_within_its_faceting_bound(sign):
    r = 0.5
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    facet = _sphere_facet(sphere, r)
    assert 1e-4 < facet < 1e-3  # the bound is meaningful: ~r (edge/sqrt 3)^2 / 2r
    p = _probe(20_000, 1.0, around=sphere.vertices, band=0.01)
    exact = sphere_sdf(r)(p)
    got = _sdf(sphere, p, sign)
    assert np.abs(got - exact).max() <= facet + EXACT
    far = np.abs(exact) > facet
    assert np.all(np.sign(got[far]) == np.sign(exact[far]))


def _torus_mesh(major: float = 0.5, minor: float = 0.2) -> trimesh.Trimesh:
    import manifold3d as m

    solid = m.Manifold.revolve(m.CrossSection.circle(minor, 64).translate((major, 0)), 128)
    mesh = solid.rotate((-90, 0, 0)).to_mesh()  # axis z -> y, as torus_sdf expects
    return trimesh.Trimesh(np.asarray(mesh.vert_properties[:, :3], np.float64), mesh.tri_verts, process=False)


@pytest.mark.parametrize("sign", MODES)
def test_torus_within_its_faceting_bound(sign):
    major, minor = 0.5, 0.2
    torus = _torus_mesh(major, minor)
    sdf = torus_sdf(major, minor)
    # vertices lie on the torus up to manifold3d's float32 output
    assert np.abs(sdf(torus.vertices)).max() < 1e-6
    # Linear interpolation of g = torus sdf over a triangle whose corners have g = 0 errs by at
    # most H R² / 2 (R circumradius, H a bound of the Hessian norm). Within 0.01 of the surface
    # the Hessian's eigenvalues are 1/s (s = tube-centre distance >= minor - 0.01) and
    # cos(phi)/rho (rho >= major - minor - 0.01), so H = 1 / (minor - 0.01). The distance bound
    # holds both ways because the mesh is a closed surface inside that band.
    a, b, c = (np.linalg.norm(torus.triangles[:, i] - torus.triangles[:, j], axis=1)
               for i, j in ((1, 2), (2, 0), (0, 1)))
    big = a * b * c / (4 * torus.area_faces)
    facet = float((big ** 2).max() / (2 * (minor - 0.01))) + 1e-6
    assert facet < 0.01  # consistent with the band assumed for H
    p = _probe(20_000, 1.0, around=torus.vertices, band=0.01)
    exact = sdf(p)
    got = _sdf(torus, p, sign)
    assert np.abs(got - exact).max() <= facet
    far = np.abs(exact) > facet
    assert np.all(np.sign(got[far]) == np.sign(exact[far]))


@pytest.mark.parametrize("sign", MODES)
def test_thin_plate_signs_and_distances(sign):
    # a 1 x 1 x 0.002 plate (0.2 % of its size), rotated so no box of the tree is axis-aligned
    half = np.array([0.5, 0.5, 0.001])
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    plate = trimesh.creation.box(2 * half).apply_transform(np.block([[rot, np.zeros((3, 1))], [0, 0, 0, 1]]))
    rng = np.random.default_rng(0)
    local = np.column_stack([rng.uniform(-0.6, 0.6, (20_000, 2)), rng.uniform(-0.004, 0.004, 20_000)])
    local[:5000] = rng.uniform(-1, 1, (5000, 3)) * [0.499, 0.499, 0.00099]  # inside the plate
    p = local @ rot.T
    exact = box_sdf(half)(local)  # the plate's sdf is the box sdf of the local coordinates
    got = _sdf(plate, p, sign)
    # no faceting: exact up to rounding of the rotation (a few ulps of the size)
    assert np.abs(got - exact).max() <= EXACT
    assert np.all(np.sign(got[np.abs(exact) > EXACT]) == np.sign(exact[np.abs(exact) > EXACT]))
    assert (got[:5000] < 0).all()


# ------------------------------------------------------------------------------------------
# Open meshes, soups and defects
# ------------------------------------------------------------------------------------------

def _open_sphere(r: float = 0.5, cut: float = 0.35) -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    keep = sphere.triangles_center[:, 2] < cut  # a hole of radius ~ sqrt(r² - cut²) at the top
    return trimesh.Trimesh(sphere.vertices, sphere.faces[keep])


def test_sphere_with_a_hole_has_winding_signs():
    r = 0.5
    mesh = _open_sphere(r)
    assert not mesh.is_watertight and mesh_field(mesh).sign == "winding"
    facet = _sphere_facet(mesh, r)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = -np.abs(d[:, 2])  # lower half: the hole (z > 0.35) subtends at most ~0.6 pi sr,
    # so the winding number there is >= 1 - 0.6 pi / 4 pi = 0.85 inside and <= 0.15 outside
    radius = np.concatenate([rng.uniform(0.0, r - 0.01, 2000), rng.uniform(r + 0.01, 1.5, 2000)])
    p = d * radius[:, None]
    got = _sdf(mesh, p, "winding")
    assert (got[:2000] < 0).all() and (got[2000:] > 0).all()
    # below the equator the nearest point of the full sphere is on the intact part, so the
    # distance is the sphere's within the faceting bound (the open mesh is a subset of the
    # closed one, and the intact faces lie within the bound of the sphere)
    assert np.abs(got - sphere_sdf(r)(p)).max() <= facet + EXACT
    # far above the hole the sign is still that of the sphere
    assert _sdf(mesh, np.array([[0.0, 0.0, 2.0]]), "winding")[0] > 0


def _two_box_soup():
    """Two overlapping boxes as one triangle soup (no boolean): a watertight-looking mesh
    whose surfaces cross."""
    a, b = ((0.5, 0.3, 0.4), (0, 0, 0)), ((0.3, 0.3, 0.3), (0.4, 0.2, 0.1))
    soup = trimesh.util.concatenate([_box(*a), _box(*b)])
    sa, sb = box_sdf(*a), box_sdf(*b)

    def exact(p):
        # inside either box is inside; the distance is to the nearest triangle of either box
        da, db = sa(p), sb(p)
        return np.where((da < 0) | (db < 0), -1.0, 1.0) * np.minimum(np.abs(da), np.abs(db))

    return soup, exact


def test_overlapping_box_soup_winding_is_exact():
    soup, exact = _two_box_soup()
    p = _probe(20_000, 1.0, around=soup.sample(4000, seed=1), band=0.02)
    e = exact(p)
    got = _sdf(soup, p, "winding")
    assert np.abs(got - e).max() <= EXACT
    assert np.all(np.sign(got[np.abs(e) > EXACT]) == np.sign(e[np.abs(e) > EXACT]))


def test_overlapping_box_soup_is_detected_and_sampled_with_winding():
    soup, exact = _two_box_soup()
    # trimesh calls it watertight and consistent: only the overlap test can tell
    assert soup.is_watertight and soup.is_winding_consistent and bodies_overlap(soup)
    assert mesh_field(soup).sign == "winding"
    # ... and it matters: pseudonormal signs are wrong inside A near B's buried faces
    p = np.array([[0.45, 0.25, 0.0]])  # inside both boxes
    q = np.array([[0.05, 0.0, 0.0]])   # inside A only, nearest to B's buried face x = 0.1
    assert exact(q)[0] < 0 and _sdf(soup, q, "pseudonormal")[0] > 0
    assert _sdf(soup, p, "winding")[0] < 0 and _sdf(soup, q, "winding")[0] < 0
    s = sample_mesh(soup, SampleConfig(points=5000, surface_points=100), seed=0)
    assert s["sign"] == "winding"
    e = exact(s["points"].astype(np.float64))
    assert np.all(np.abs(s["sdf"] - e) <= 2.0 ** -24 * np.abs(e) + EXACT)


def test_duplicate_and_zero_area_faces_are_cleaned_and_exact():
    box = _box()
    v = np.vstack([box.vertices, (box.vertices[0] + box.vertices[1]) / 2])  # a point on an edge
    mid = len(v) - 1
    f = np.vstack([box.faces, box.faces[:3], box.faces[3:5, ::-1],  # duplicates, some reversed
                   [[0, 0, 1], [0, mid, 1]]])                        # index- and shape-degenerate
    raw = trimesh.Trimesh(v, f, process=False)
    cleaned, rep = check_and_clean(raw)
    assert rep.duplicate_faces == 5 and rep.degenerate_faces == 2 and not rep.clean
    assert len(cleaned.faces) == 12 and cleaned.is_watertight and mesh_field(cleaned).sign == "pseudonormal"
    p = _probe(10_000, 1.0, around=box.sample(2000, seed=0), band=0.02)
    exact = box_sdf((0.5, 0.3, 0.4))(p)
    assert np.abs(_sdf(cleaned, p, "pseudonormal") - exact).max() <= EXACT
    # Same-orientation duplicates do not even need the cleaning for the winding sign (w is in
    # [1, 2) inside and (-1/2, 0] outside; igl's own winding mode would return (1 - 2w) d there,
    # up to -3d); reversed duplicates cancel their originals' solid angle, i.e. make a hole,
    # which is why cleaning drops duplicates whatever their orientation.
    same = trimesh.Trimesh(v, np.vstack([box.faces, box.faces[:3], [[0, 0, 1], [0, mid, 1]]]), process=False)
    assert np.abs(_sdf(same, p, "winding") - exact).max() <= EXACT


def test_flipped_orientation_is_fixed():
    box = _box()
    exact = box_sdf((0.5, 0.3, 0.4))
    p = _probe(10_000, 1.0, around=box.sample(2000, seed=0), band=0.02)
    # every face flipped: watertight and consistent but inside out (negative volume)
    inside_out = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    assert inside_out.volume < 0
    cleaned, rep = check_and_clean(inside_out)
    assert rep.inside_out and not rep.clean and cleaned.volume > 0
    assert np.abs(_sdf(cleaned, p, "pseudonormal") - exact(p)).max() <= EXACT
    # some faces flipped: inconsistent winding, repaired then oriented outward
    f = box.faces.copy()
    f[[0, 5, 7]] = f[[0, 5, 7], ::-1]
    cleaned, rep = check_and_clean(trimesh.Trimesh(box.vertices, f, process=False))
    assert not rep.winding_consistent and cleaned.is_winding_consistent and cleaned.volume > 0
    assert np.abs(_sdf(cleaned, p, "pseudonormal") - exact(p)).max() <= EXACT
    s = sample_mesh(inside_out, SampleConfig(points=4000, surface_points=100), seed=0)
    e = exact(s["points"].astype(np.float64))
    assert np.all(np.abs(s["sdf"] - e) <= 2.0 ** -24 * np.abs(e) + EXACT)
    # an open mesh with every third face flipped: w ~ 1/3 inside until cleaning repairs it
    sphere = _open_sphere()
    f = sphere.faces.copy()
    f[::3] = f[::3, ::-1]
    q = np.array([[0.0, 0.0, -0.2], [0.1, 0.1, 0.0], [0.0, 0.0, -0.9]])
    raw = trimesh.Trimesh(sphere.vertices, f, process=False)
    assert _sdf(raw, q, "winding")[0] > 0  # wrong before cleaning
    cleaned, rep = check_and_clean(raw)
    assert not rep.winding_consistent and cleaned.is_winding_consistent
    got = _sdf(cleaned, q, "winding")
    assert got[0] < 0 and got[1] < 0 < got[2]
    # an open mesh cannot be turned outward by its volume; its winding sign uses |w|
    flipped_open = _open_sphere()
    flipped_open = trimesh.Trimesh(flipped_open.vertices, flipped_open.faces[:, ::-1], process=False)
    got = _sdf(flipped_open, np.array([[0.0, 0.0, -0.2], [0.0, 0.0, -0.9]]), "winding")
    assert got[0] < 0 < got[1]


def test_unreferenced_vertices_change_nothing():
    box = _box()
    v = np.vstack([box.vertices, [[5.0, 5.0, 5.0], [0.0, 0.0, 0.0], [np.pi, 0.0, 0.0]]])
    raw = trimesh.Trimesh(v, box.faces, process=False)
    cleaned, rep = check_and_clean(raw)
    assert rep.unreferenced_vertices == 3 and len(cleaned.vertices) == 8
    p = _probe(5000, 1.0, around=box.sample(1000, seed=0), band=0.02)
    exact = box_sdf((0.5, 0.3, 0.4))(p)
    for sign in MODES:  # not even needed: the tree only sees faces
        assert np.abs(_sdf(raw, p, sign) - exact).max() <= EXACT
        assert np.abs(_sdf(cleaned, p, sign) - exact).max() <= EXACT


# ------------------------------------------------------------------------------------------
# Scale, size, special points
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_relative_accuracy_holds_at_any_scale(scale):
    r = 0.5 * scale
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=r)
    facet = _sphere_facet(sphere, r)
    p = _probe(5000, 2 * r, around=sphere.vertices, band=0.02 * scale)
    for sign in MODES:
        got = _sdf(sphere, p, sign)
        assert np.abs(got - sphere_sdf(r)(p)).max() <= facet + EXACT * scale
    # a soup (every face with its own vertices) needs merging: at 1e-3 the merge tolerance must
    # follow the scale, and the result is still the exact box
    box = _box(np.array([0.5, 0.3, 0.4]) * scale)
    soup = trimesh.Trimesh(box.triangles.reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)
    cleaned, rep = check_and_clean(soup)
    assert not rep.watertight and cleaned.is_watertight and len(cleaned.vertices) == 8
    s = sample_mesh(soup, SampleConfig(points=4000, surface_points=100), seed=0)
    assert s["sign"] == "pseudonormal"
    e = box_sdf(np.array([0.5, 0.3, 0.4]) * scale)(s["points"].astype(np.float64))
    assert np.all(np.abs(s["sdf"] - e) <= 2.0 ** -24 * np.abs(e) + EXACT * scale)


def test_a_327k_face_mesh():
    r = 0.5
    sphere = trimesh.creation.icosphere(subdivisions=7, radius=r)
    assert len(sphere.faces) == 327_680
    field = mesh_field(check_and_clean(sphere)[0])
    assert field.sign == "pseudonormal"
    p = _probe(4000, 1.0, around=sphere.vertices, band=0.005)
    got = field(p)
    assert np.isfinite(got).all()
    facet = _sphere_facet(sphere, r)
    assert np.abs(got - sphere_sdf(r)(p)).max() <= facet + EXACT
    far = np.abs(sphere_sdf(r)(p)) > facet
    assert np.all(np.sign(got[far]) == np.sign(sphere_sdf(r)(p)[far]))


def _csg() -> trimesh.Trimesh:
    """A small CSG solid with long fan triangles: box ∩ sphere − three cylinders."""
    import manifold3d as m

    M = m.Manifold
    cyl = [M.cylinder(2, 0.35, -1, 48, center=True).rotate(r) for r in [(0, 0, 0), (90, 0, 0), (0, 90, 0)]]
    s = ((M.cube((1.2, 1.2, 1.2), center=True) ^ M.sphere(0.8, 48)) - M.batch_boolean(cyl, m.OpType.Add)).to_mesh()
    return trimesh.Trimesh(np.asarray(s.vert_properties[:, :3], np.float64), s.tri_verts, process=False)


@pytest.mark.parametrize("mesh_name", ["csg", "sphere", "box"])
def test_points_on_vertices_edges_faces_are_zero(mesh_name):
    mesh = {"csg": _csg, "sphere": lambda: trimesh.creation.icosphere(3, 0.5), "box": _box}[mesh_name]()
    t = mesh.triangles
    rng = np.random.default_rng(0)
    w = rng.dirichlet((1, 1, 1), len(t))
    on = np.concatenate([mesh.vertices, (t[:, 0] + t[:, 1]) / 2, (t[:, 1] + t[:, 2]) / 2,
                         t.mean(axis=1), np.einsum("fk,fkd->fd", w, t)])
    size = float(np.linalg.norm(mesh.extents))
    for sign in MODES:
        assert np.abs(_sdf(mesh, on, sign)).max() <= 1e-9 * size


@pytest.mark.parametrize("sign", MODES)
def test_far_points_are_finite_and_correct(sign):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    p = 1e3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    box = _box()
    exact = box_sdf((0.5, 0.3, 0.4))(p)
    assert np.abs(_sdf(box, p, sign) - exact).max() <= EXACT * 1e3
    sphere = trimesh.creation.icosphere(3, 0.5)
    got = _sdf(sphere, p, sign)
    assert (got > 0).all() and np.abs(got - sphere_sdf(0.5)(p)).max() <= _sphere_facet(sphere, 0.5) + EXACT * 1e3


# ------------------------------------------------------------------------------------------
# Sign-mode choice and the speed machinery (which must not change any value)
# ------------------------------------------------------------------------------------------

def test_auto_sign_choice():
    assert mesh_field(_box()).sign == "pseudonormal"
    assert mesh_field(_csg()).sign == "pseudonormal"
    assert mesh_field(_open_sphere()).sign == "winding"
    assert mesh_field(_two_box_soup()[0]).sign == "winding"
    outer, inner = trimesh.creation.icosphere(3, 0.5), trimesh.creation.icosphere(3, 0.3)
    # a hollow ball (inner shell facing inward) is a valid solid: pseudonormal, and correct
    hollow = trimesh.util.concatenate([outer, trimesh.Trimesh(inner.vertices, inner.faces[:, ::-1])])
    assert not bodies_overlap(hollow) and mesh_field(hollow).sign == "pseudonormal"
    p = _probe(5000, 0.7, seed=3)
    exact = np.maximum(sphere_sdf(0.5)(p), -sphere_sdf(0.3)(p))
    facet = max(_sphere_facet(outer, 0.5), _sphere_facet(inner, 0.3))
    got = mesh_field(hollow)(p)
    assert np.abs(got - exact).max() <= facet + EXACT
    # two nested spheres facing outward count the core twice: winding
    nested = trimesh.util.concatenate([outer, inner])
    assert bodies_overlap(nested) and mesh_field(nested).sign == "winding"


def test_pseudonormal_matches_raw_libigl_on_csg():
    mesh = _csg()
    rng = np.random.default_rng(0)
    surf = mesh.sample(20_000, seed=0)
    p = np.concatenate([surf + rng.normal(size=surf.shape) * 0.01, rng.uniform(-1, 1, (5000, 3))])
    raw = igl.signed_distance(p, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                              igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
    for split in (None, 8.0, 2.0):  # long-triangle splitting must not change a value
        f = MeshSDF(mesh.vertices, mesh.faces, split=split)
        assert np.abs(f(p) - raw).max() <= EXACT
    assert len(MeshSDF(mesh.vertices, mesh.faces, split=2.0)._tf) > len(mesh.faces)
    # winding sign with exact magnitude: the same values on a clean solid away from the surface
    w = MeshSDF(mesh.vertices, mesh.faces, "winding")(p)
    assert np.abs(np.abs(w) - np.abs(raw)).max() <= EXACT
    assert np.all(np.sign(w) == np.sign(raw))


def test_split_long_triangles_tiles_each_parent():
    mesh = _csg()
    v, f, parent = split_long_triangles(mesh.vertices, mesh.faces, max_edge=0.05, max_faces=10**7)
    t = v[f]
    assert np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).max() <= 0.05
    piece_area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    assert np.allclose(np.bincount(parent, piece_area, len(mesh.faces)), mesh.area_faces, rtol=1e-9, atol=0)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert (np.einsum("ij,ij->i", n, mesh.face_normals[parent]) > 0).all()  # orientation kept


def test_forked_workers_give_identical_values():
    mesh = _csg()
    p = np.random.default_rng(0).uniform(-1, 1, (100_000, 3))  # at the parallel threshold
    one = MeshSDF(mesh.vertices, mesh.faces)(p)
    field = MeshSDF(mesh.vertices, mesh.faces, workers=2)
    assert np.array_equal(field(p), one)
    # and the forked path really ran (it falls back to serial only where it cannot fork)
    q = np.ascontiguousarray(p[:1000])
    forked = field._eval_parallel(q, 2)
    assert forked is not None and np.array_equal(forked, field._eval(q))
