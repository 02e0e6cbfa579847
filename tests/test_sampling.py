import numpy as np
import pytest
import trimesh

from sdfnet.config import SampleConfig
from sdfnet.errors import SdfnetError
from sdfnet.sampling import MeshSDF, check_and_clean, sample_mesh
from sdfnet.shapes import box_sdf, sphere_sdf, torus_sdf


def test_box_samples_match_the_analytic_sdf_exactly():
    box = trimesh.creation.box((1.0, 0.6, 0.8))
    s = sample_mesh(box, SampleConfig(points=20_000), seed=0)
    exact = box_sdf((0.5, 0.3, 0.4))(s["points"].astype(np.float64))
    # distances exact up to float32 storage of points and values
    assert np.abs(s["sdf"] - exact).max() < 1e-6
    assert np.all(np.sign(s["sdf"][np.abs(exact) > 1e-6]) == np.sign(exact[np.abs(exact) > 1e-6]))


def test_sphere_samples_within_faceting_error_and_no_sign_errors():
    r = 0.5
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    # faceting error: max gap between the sphere and its inscribed triangles
    edge = sphere.edges_unique_length.max()
    facet = r - np.sqrt(r * r - (edge / np.sqrt(3)) ** 2)
    s = sample_mesh(sphere, SampleConfig(points=20_000), seed=1)
    exact = sphere_sdf(r)(s["points"])
    assert np.abs(s["sdf"] - exact).max() <= facet + 1e-6
    far = np.abs(exact) > facet
    assert np.all(np.sign(s["sdf"][far]) == np.sign(exact[far]))
    # most samples near the surface, where the clamped loss looks
    assert np.mean(np.abs(s["sdf"]) < 0.1) > 0.7


def test_samples_keep_the_mesh_units_at_large_scale():
    box = trimesh.creation.box((1000.0, 600.0, 800.0))
    s = sample_mesh(box, SampleConfig(points=5000), seed=0)
    exact = box_sdf((500.0, 300.0, 400.0))(s["points"].astype(np.float64))
    assert np.abs(s["sdf"] - exact).max() / 1000.0 < 1e-6


def test_winding_sign_is_robust_on_an_open_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    keep = sphere.triangles_center[:, 2] < 0.45  # cut a hole at the top
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[keep])
    f = MeshSDF(open_mesh.vertices, open_mesh.faces, "winding")
    inside = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0]])
    outside = np.array([[0.0, 0.0, -0.8], [0.9, 0.0, 0.0]])
    assert (f(inside) < 0).all() and (f(outside) > 0).all()


def test_torus_sdf_matches_mesh():
    import manifold3d as m

    solid = m.Manifold.revolve(m.CrossSection.circle(0.2, 64).translate((0.5, 0)), 128).rotate((-90, 0, 0))
    mesh = solid.to_mesh()
    t = trimesh.Trimesh(mesh.vert_properties[:, :3], mesh.tri_verts)
    p = np.random.default_rng(0).uniform(-1, 1, (5000, 3))
    err = MeshSDF(t.vertices, t.faces)(p) - torus_sdf(0.5, 0.2)(p)
    assert np.abs(err).max() < 2e-3


def test_cleaning_reports_and_fixes_defects():
    box = trimesh.creation.box((1, 1, 1))
    v = np.vstack([box.vertices, [[5.0, 5.0, 5.0]]])  # unreferenced vertex
    f = np.vstack([box.faces, box.faces[:1], [[0, 0, 1]]])  # duplicate + degenerate face
    cleaned, rep = check_and_clean(trimesh.Trimesh(v, f, process=False))
    assert rep.duplicate_faces == 1 and rep.degenerate_faces == 1 and rep.unreferenced_vertices == 1
    assert cleaned.is_watertight and len(cleaned.faces) == 12


def test_mesh_with_no_inside_is_refused():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    with pytest.raises(SdfnetError, match="degenerate"):
        check_and_clean(trimesh.Trimesh(v, [[0, 1, 2]], process=False))
