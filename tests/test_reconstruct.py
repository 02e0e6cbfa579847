import numpy as np
import pytest
import trimesh

from sdfnet.config import ExtractConfig, InferConfig, ScanConfig
from sdfnet.data import read_manifest
from sdfnet.errors import SdfnetError
from sdfnet.files import load_mesh, write_cloud
from sdfnet.infer import build_constraints
from sdfnet.pipeline import reconstruct
from sdfnet.scan import scan_file, scan_mesh


def _test_shape(ds):
    return ds / next(s["mesh"] for s in read_manifest(ds)["shapes"] if s["split"] == "test")


def test_scan_keeps_only_what_the_camera_sees():
    sphere = trimesh.creation.icosphere(4, radius=0.5)
    vp = np.array([0.0, 0.0, 3.0])
    pts = scan_mesh(sphere, vp, ScanConfig(points=2000))
    assert len(pts) == 2000
    assert np.abs(np.linalg.norm(pts, axis=1) - 0.5).max() < 2e-3
    # a camera at distance D sees the cap z >= r^2 / D of a sphere of radius r
    assert (pts[:, 2] > 0.5 ** 2 / 3.0 - 2e-3).all()
    assert pts[:, 2].min() < 0.5 ** 2 / 3.0 + 0.02  # and all of it, to the horizon


def test_scan_from_inside_is_refused():
    with pytest.raises(SdfnetError, match="inside"):
        scan_mesh(trimesh.creation.box((1, 1, 1)), (0.1, 0.0, 0.0))


def test_free_space_bounds_are_valid_for_a_sphere():
    sphere = trimesh.creation.icosphere(4, radius=0.5)
    vp = np.array([0.0, 0.0, 2.0])
    pts = scan_mesh(sphere, vp, ScanConfig(points=2000))
    c = build_constraints(pts, vp, InferConfig())
    true = np.linalg.norm(c.points, axis=1) - 0.5
    assert (true[c.free] >= -1e-3).all() and (true[c.free] <= c.upper[c.free] + 1e-3).all()
    eq = ~c.free
    assert np.abs(true[eq] - c.target[eq]).max() < 5e-3  # +-eta points on the right side


def test_reconstruct_on_a_tiny_model_returns_a_mesh(tiny_run, tiny_dataset, tmp_path):
    cloud = tmp_path / "scan.ply"
    scan_file(_test_shape(tiny_dataset), (1.5, 1.0, 2.0), cloud, ScanConfig(points=500))
    rep = reconstruct(tiny_run, cloud, tmp_path / "rec.ply", infer_cfg=InferConfig(iters=30),
                      extract_cfg=ExtractConfig(resolution=32))
    m = load_mesh(tmp_path / "rec.ply")
    assert len(m.faces) > 0 and np.isfinite(m.vertices).all()
    assert rep["viewpoint"] == [1.5, 1.0, 2.0] and rep["decoder_queries"] <= 32 ** 3
    assert rep["warnings"] == []


def test_missing_viewpoint_warns_and_still_works(tiny_run, tiny_dataset, tmp_path):
    cloud = tmp_path / "c.xyz"
    write_cloud(cloud, scan_mesh(load_mesh(_test_shape(tiny_dataset)), (1.5, 1.0, 2.0), ScanConfig(points=300)))
    rep = reconstruct(tiny_run, cloud, tmp_path / "rec.ply", infer_cfg=InferConfig(iters=10),
                      extract_cfg=ExtractConfig(resolution=24))
    assert any("viewpoint" in w for w in rep["warnings"])


def test_hard_clouds(tiny_run, tmp_path):
    out = tmp_path / "rec.ply"
    cfg, ext = InferConfig(iters=5), ExtractConfig(resolution=16)
    one = tmp_path / "one.xyz"
    one.write_text("0 0 0\n")
    with pytest.raises(SdfnetError, match="at least 3 distinct"):
        reconstruct(tiny_run, one, out, infer_cfg=cfg, extract_cfg=ext)
    dup = tmp_path / "dup.npy"
    np.save(dup, np.zeros((100, 3)))
    with pytest.raises(SdfnetError, match="distinct"):
        reconstruct(tiny_run, dup, out, infer_cfg=cfg, extract_cfg=ext)
    far = tmp_path / "far.npy"
    np.save(far, np.random.default_rng(0).normal(size=(100, 3)) + 50)
    with pytest.raises(SdfnetError, match="outside the dataset frame"):
        reconstruct(tiny_run, far, out, infer_cfg=cfg, extract_cfg=ext)
    big = tmp_path / "big.npy"
    np.save(big, np.random.default_rng(0).uniform(-0.5, 0.5, (1_000_000, 3)).astype(np.float32))
    try:
        rep = reconstruct(tiny_run, big, out, infer_cfg=cfg, extract_cfg=ext)
        assert rep["points_used"] == cfg.max_points and rep["points_in"] == 1_000_000
    except SdfnetError as e:  # a tiny model may see no surface in a random cloud: a clear message
        assert "no surface" in str(e)
    assert not any(p.name.startswith(".rec") for p in tmp_path.iterdir())


def test_noisy_and_other_family_clouds_give_finite_meshes(tiny_run, tmp_path):
    from sdfnet.shapes import make_shape

    rng = np.random.default_rng(0)
    lamp = make_shape("lamp", 7, segments=24)  # a family the tiny model never saw
    mesh = trimesh.Trimesh(lamp.vertices, lamp.faces)
    vp = np.array([1.5, 1.0, 2.0])
    clean = scan_mesh(mesh, vp, ScanConfig(points=600))
    noisy = clean + rng.normal(scale=0.01 * np.ptp(clean, axis=0).max(), size=clean.shape)  # sigma = 1 % of size
    for name, cloud in (("lamp", clean), ("noisy", noisy)):
        path = tmp_path / f"{name}.npy"
        np.save(path, cloud)
        try:
            reconstruct(tiny_run, path, tmp_path / f"{name}.ply", viewpoint=vp, infer_cfg=InferConfig(iters=20),
                        extract_cfg=ExtractConfig(resolution=24))
        except SdfnetError as e:  # a one-line "no surface" is a correct answer for a tiny model
            assert "no surface" in str(e)
            continue
        m = load_mesh(tmp_path / f"{name}.ply")
        assert len(m.faces) > 0 and np.isfinite(m.vertices).all()


def test_viewpoint_inside_the_shape(tiny_run, tmp_path):
    """A viewpoint with points all around it is refused in one line; one inside the solid but
    with the points all in front of it must not poison the fit unsaid:
    the fitted solid holding the camera triggers a surface-only refit, said in the warnings."""
    from sdfnet.shapes import make_shape

    mug = make_shape("mug", 1, segments=24)
    mesh = trimesh.Trimesh(mug.vertices, mug.faces)
    around = tmp_path / "around.npy"
    np.save(around, mesh.sample(2000, seed=0))  # the whole surface: no camera sees that
    with pytest.raises(SdfnetError, match=r"behind viewpoint .*inside the shape"):
        reconstruct(tiny_run, around, tmp_path / "a.ply", viewpoint=mesh.centroid,
                    infer_cfg=InferConfig(iters=5), extract_cfg=ExtractConfig(resolution=16))
    # a viewpoint inside the solid the model fits, with the scan wholly in front of it: the
    # cloud alone cannot tell it is wrong
    import torch

    from sdfnet.infer import check_viewpoint
    from sdfnet.model import LatentField
    from sdfnet.model import TrainedModel
    from sdfnet.pipeline import reconstruct_cloud

    m = TrainedModel.load(tiny_run)
    decoder, codes = m.decoder, m.codes
    cloud = scan_mesh(mesh, np.array([1.5, 1.0, 2.0]), ScanConfig(points=600))
    cfg, ext = InferConfig(iters=20), ExtractConfig(resolution=24)
    _, info = reconstruct_cloud(decoder, codes, cloud, np.array([1.5, 1.0, 2.0]), cfg, ext)
    field = LatentField(decoder, torch.as_tensor(info["code"]))
    candidates = np.random.default_rng(0).uniform(-0.9, 0.9, (4000, 3))
    inside = None
    for p in candidates[field(candidates) < -0.02]:
        try:
            inside = check_viewpoint(cloud, p)
            break
        except SdfnetError:
            pass
    assert inside is not None
    res, info = reconstruct_cloud(decoder, codes, cloud, inside, cfg, ext)
    assert any("inside the fitted shape" in w and "surface points only" in w for w in info["warnings"])
    assert len(res.faces) > 0 and np.isfinite(res.vertices).all()
