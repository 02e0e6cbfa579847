import numpy as np
import pytest
import trimesh

from sdfnet.config import SampleConfig
from sdfnet.errors import SdfnetError
from sdfnet.geometry.distance import MeshSDF
from sdfnet.geometry.meshes import check_and_clean
from sdfnet.data.sampling import sample_mesh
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


# ---------------------------------------------------------------------------------------------
# The numpy checks and surface sampler sample_mesh uses instead of trimesh's: same answers
# ---------------------------------------------------------------------------------------------

def _meshes() -> dict[str, trimesh.Trimesh]:
    box = trimesh.creation.box((1.0, 0.6, 0.8))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    f = box.faces.copy()
    f[[0, 5, 7]] = f[[0, 5, 7], ::-1]
    other = box.copy().apply_translation((0.3, 0.1, 0.0))
    return {
        "box": box,
        "inside out": trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False),
        "three faces flipped": trimesh.Trimesh(box.vertices, f, process=False),
        "open": trimesh.Trimesh(sphere.vertices, sphere.faces[sphere.triangles_center[:, 2] < 0.3], process=False),
        "duplicates": trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:2], box.faces[2:3, ::-1]]),
                                      process=False),
        "index-degenerate": trimesh.Trimesh(box.vertices, np.vstack([box.faces, [[0, 0, 1]]]), process=False),
        "two-box soup": trimesh.util.concatenate([box, other]),
        "unreferenced": trimesh.Trimesh(np.vstack([box.vertices, [[5.0, 5, 5]]]), box.faces, process=False),
    }


@pytest.mark.parametrize("name", list(_meshes()))
def test_numpy_mesh_checks_agree_with_trimesh(name):
    from sdfnet.geometry.distance import _part_labels
    from sdfnet.geometry.meshes import inspect_arrays

    mesh = _meshes()[name]
    got = inspect_arrays(mesh.vertices, mesh.faces, name)
    rep = got.report
    assert (rep.watertight, rep.winding_consistent) == (mesh.is_watertight, mesh.is_winding_consistent)
    assert got.closed == (mesh.is_watertight and mesh.is_winding_consistent)
    assert rep.duplicate_faces == len(mesh.faces) - len(np.unique(np.sort(mesh.faces, axis=1), axis=0))
    assert rep.unreferenced_vertices == len(mesh.vertices) - len(np.unique(mesh.faces))
    assert rep.degenerate_faces == int((mesh.area_faces <= (1e-12 * np.ptp(mesh.vertices, axis=0).max()) ** 2).sum())
    # the same divergence-theorem sum as trimesh's volume, summed in another order: a few ulps
    assert abs(got.volume - mesh.volume) <= 1e-12 * max(1.0, abs(mesh.volume))
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    assert np.array_equal(_part_labels(got), labels)


def test_surface_samples_and_normals_are_trimeshs_bit_for_bit():
    from sdfnet.geometry.meshes import face_normals, inspect_arrays
    from sdfnet.data.sampling import _surface_samples

    for name, mesh in _meshes().items():
        got = inspect_arrays(mesh.vertices, mesh.faces, name)
        p, face = _surface_samples(got, 5000, np.random.default_rng(3))
        q, qface = trimesh.sample.sample_surface(mesh, 5000, seed=np.random.default_rng(3))
        assert np.array_equal(face, qface) and np.array_equal(p, q), name
        assert np.array_equal(face_normals(got.cross), mesh.face_normals), name


def test_surface_samples_are_area_uniform_on_the_surface():
    from sdfnet.geometry.meshes import inspect_arrays
    from sdfnet.data.sampling import _surface_samples

    box = trimesh.creation.box((1.0, 0.6, 0.8))
    n = 60_000
    p, face = _surface_samples(inspect_arrays(box.vertices, box.faces, "box"), n, np.random.default_rng(0))
    # on a face: a face's normal coordinate is copied exactly, the others are three roundings
    # of numbers below 1 away from inside it
    assert np.abs(box_sdf((0.5, 0.3, 0.4))(p)).max() <= 3 * np.finfo(float).eps
    share = np.bincount(face, minlength=len(box.faces)) / n
    area = box.area_faces / box.area
    # each face's count is binomial(n, area share): within 5 standard deviations
    assert np.all(np.abs(share - area) <= 5 * np.sqrt(area * (1 - area) / n))


def test_edge_lengths_are_numpys_norms_bit_for_bit():
    from sdfnet.geometry.distance import _edge_lengths

    t = np.random.default_rng(0).normal(size=(1000, 3, 3)) * 10.0 ** np.arange(-3, 3, 0.006)[:, None, None]
    ref = np.stack([np.linalg.norm(t[:, i] - t[:, j], axis=1) for i, j in ((1, 2), (2, 0), (0, 1))], axis=1)
    assert np.array_equal(_edge_lengths(t), ref)


def test_pseudonormal_signs_hold_beside_the_edges_of_slivers():
    # A hollow cone's rim is fans of slivers (angle ~0.5 degrees at the apex). A closest point
    # exactly on a sliver's edge gets barycentric coordinates off by ~eps / sin^2(angle) ~ 3e-12,
    # above libigl's 1e-12 "on the edge" test: read as interior, its face normal gave wrong
    # signs 0.1 from the surface. The exact winding number (0 or 1 on a closed solid) decides.
    import igl
    import manifold3d as m

    outer = m.Manifold.cylinder(0.35, 0.25, 0.1, 160)
    inner = m.Manifold.cylinder(0.37, 0.23, 0.08, 160).translate((0, 0, -0.01))
    mesh = (outer - inner).to_mesh()
    v, f = np.asarray(mesh.vert_properties[:, :3], np.float64), np.asarray(mesh.tri_verts, np.int64)
    t = trimesh.Trimesh(v, f, process=False)
    # probes off every edge, along the mean normal of its two faces, 0.02-0.2 out and in
    n = t.face_normals[t.face_adjacency].sum(axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    ends = v[t.face_adjacency_edges]
    s = rng.uniform(0, 1, (len(n), 6, 1))
    off = rng.uniform(0.02, 0.2, (len(n), 6, 1)) * rng.choice([-1.0, 1.0], (len(n), 6, 1))
    p = (ends[:, None, 0] * (1 - s) + ends[:, None, 1] * s + off * n[:, None]).reshape(-1, 3)
    inside = np.abs(igl.winding_number(v, f, p)) > 0.5
    for split in (8.0, None):
        got = MeshSDF(v, f, "pseudonormal", split=split)(p)
        assert np.array_equal(got < 0, inside), split
        # magnitudes stay libigl's exact distances (float64 rounding of the mesh size)
        raw = igl.signed_distance(p, v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
        assert np.abs(np.abs(got) - np.abs(raw)).max() <= 1e-12
