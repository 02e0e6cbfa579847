import numpy as np
import pytest
import trimesh

from sdfnet.config import ExtractConfig, InferConfig, ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.errors import SdfnetError
from sdfnet.io import load_mesh, write_cloud
from sdfnet.fit.latent import FINALISTS, SCREEN_ROWS
from sdfnet.fit.constraints import build_constraints
from sdfnet.pipelines.reconstruct import reconstruct
from sdfnet.sensing.scan import scan_file, scan_mesh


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
    rep = reconstruct(tiny_run, cloud, tmp_path / "rec.ply", pose="given", infer_cfg=InferConfig(iters=30),
                      extract_cfg=ExtractConfig(resolution=32))
    m = load_mesh(tmp_path / "rec.ply")
    assert len(m.faces) > 0 and np.isfinite(m.vertices).all()
    assert rep["viewpoint"] == [1.5, 1.0, 2.0] and rep["decoder_queries"] <= 32 ** 3
    assert rep["warnings"] == []


def test_missing_viewpoint_warns_and_still_works(tiny_run, tiny_dataset, tmp_path):
    cloud = tmp_path / "c.xyz"
    write_cloud(cloud, scan_mesh(load_mesh(_test_shape(tiny_dataset)), (1.5, 1.0, 2.0), ScanConfig(points=300)))
    rep = reconstruct(tiny_run, cloud, tmp_path / "rec.ply", pose="given", infer_cfg=InferConfig(iters=10),
                      extract_cfg=ExtractConfig(resolution=24))
    assert any("viewpoint" in w for w in rep["warnings"])


def _train_shape(ds):
    return ds / next(s["mesh"] for s in read_manifest(ds)["shapes"] if s["split"] == "train")


def _distance_to_mesh(mesh, points):
    """Exact distance from each point to the triangles of ``mesh`` (libigl)."""
    import igl

    d2 = igl.point_mesh_squared_distance(np.asarray(points, np.float64), np.asarray(mesh.vertices, np.float64),
                                         np.asarray(mesh.faces, np.int64))[0]
    return np.sqrt(d2)


def test_hard_clouds_are_refused_in_one_line_and_leave_nothing(tiny_run, tmp_path):
    out = tmp_path / "rec.ply"
    cfg, ext = InferConfig(iters=5), ExtractConfig(resolution=16)
    one = tmp_path / "one.xyz"
    one.write_text("0 0 0\n")
    with pytest.raises(SdfnetError, match="at least 3 distinct points, got 1"):
        reconstruct(tiny_run, one, out, pose="given", infer_cfg=cfg, extract_cfg=ext)
    dup = tmp_path / "dup.npy"
    np.save(dup, np.zeros((100, 3)))  # 100 points, one place
    with pytest.raises(SdfnetError, match="at least 3 distinct points, got 1"):
        reconstruct(tiny_run, dup, out, pose="given", infer_cfg=cfg, extract_cfg=ext)
    far = tmp_path / "far.npy"
    np.save(far, np.random.default_rng(0).normal(size=(100, 3)) + 50)
    with pytest.raises(SdfnetError, match="outside the dataset frame"):
        reconstruct(tiny_run, far, out, pose="given", infer_cfg=cfg, extract_cfg=ext)
    assert not out.exists()
    assert not any(p.name.startswith(".rec") for p in tmp_path.iterdir())  # no temporary left behind


def test_a_million_point_scan_is_subsampled_to_max_points(tiny_run, tiny_dataset, tmp_path):
    """A 1 M-point scan of a shape the tiny model was trained on: a surface exists, so the run
    must succeed, and the report must say 10^6 points came in and exactly max_points were used."""
    vp = np.array([1.5, 1.0, 2.0])
    scan = scan_mesh(load_mesh(_train_shape(tiny_dataset)), vp, ScanConfig(points=20_000))
    # 50 copies of the scan, each jittered by 1e-4 (far below the 16-grid's step 0.13, far above
    # float32's 6e-8 at |x| < 1): 10^6 distinct points on the surface, for the cost of a 20 k scan
    rng = np.random.default_rng(0)
    big_cloud = (np.repeat(scan, 50, axis=0) + rng.normal(scale=1e-4, size=(1_000_000, 3))).astype(np.float32)
    big = tmp_path / "big.npy"
    np.save(big, big_cloud)
    out = tmp_path / "rec.ply"
    cfg = InferConfig(iters=5, max_points=2000)
    rep = reconstruct(tiny_run, big, out, pose="given", viewpoint=vp, infer_cfg=cfg, extract_cfg=ExtractConfig(resolution=16))
    assert rep["points_in"] == 1_000_000 and rep["points_used"] == cfg.max_points
    assert rep["infer"]["max_points"] == cfg.max_points and rep["warnings"] == []
    m = load_mesh(out)
    assert len(m.faces) == rep["faces"] > 0 and np.isfinite(m.vertices).all()


def test_prepare_cloud_dedups_keeping_first_normals_and_subsamples():
    from sdfnet.fit.constraints import prepare_cloud

    rng = np.random.default_rng(1)
    base = rng.uniform(-0.5, 0.5, (3000, 3))
    normals = rng.normal(size=(3000, 3))
    # every point of the first 1000 again, later, with another normal: the first normal must win
    cloud = np.concatenate([base, base[:1000]])
    nrm = np.concatenate([normals, -normals[:1000] + 0.5])
    cfg = InferConfig(max_points=100_000)
    pts, n = prepare_cloud(cloud, cfg, "c", nrm)
    assert np.array_equal(pts, base) and np.array_equal(n, normals)  # first occurrences, in input order
    pts, n = prepare_cloud(cloud, cfg)
    assert np.array_equal(pts, base) and n is None

    # subsampling: exactly max_points distinct input rows, each with its own normal, seeded
    cfg = InferConfig(max_points=500, seed=4)
    pts, n = prepare_cloud(cloud, cfg, "c", nrm)
    assert pts.shape == n.shape == (500, 3) and len(np.unique(pts, axis=0)) == 500
    row = {tuple(p): i for i, p in enumerate(base)}
    idx = np.array([row[tuple(p)] for p in pts])  # KeyError if a point is not an input point
    assert np.array_equal(n, normals[idx])
    assert (np.diff(idx) > 0).all()  # input order kept
    # a uniform draw of m = 500 of N = 3000 indices has mean (N-1)/2 and standard error about
    # N / sqrt(12 m) = 38.7: a subsample taken from one end of the cloud misses by ~1250
    assert abs(idx.mean() - 1499.5) < 5 * 3000 / np.sqrt(12 * 500)
    again, _ = prepare_cloud(cloud, cfg, "c", nrm)
    other, _ = prepare_cloud(cloud, InferConfig(max_points=500, seed=5), "c", nrm)
    assert np.array_equal(again, pts) and not np.array_equal(other, pts)

    # the distinct count, not the raw count, is what must reach 3
    with pytest.raises(SdfnetError, match="at least 3 distinct points, got 2"):
        prepare_cloud(np.repeat(base[:2], 50, axis=0), cfg)
    assert len(prepare_cloud(np.repeat(base[:3], 50, axis=0), cfg)[0]) == 3
    with pytest.raises(SdfnetError, match="normals"):
        prepare_cloud(base, cfg, "c", normals[:10])


def test_noisy_and_other_family_clouds_give_finite_meshes_near_the_cloud(tiny_run, tmp_path):
    """A lamp (a family the tiny model never saw) and the same scan with 1 % noise: both must
    give a finite mesh inside the frame that passes near the observed points."""
    from sdfnet.frame import FRAME_BOUNDS
    from sdfnet.shapes import make_shape

    rng = np.random.default_rng(0)
    lamp = make_shape("lamp", 7, segments=24)
    mesh = trimesh.Trimesh(lamp.vertices, lamp.faces)
    vp = np.array([1.5, 1.0, 2.0])
    clean = scan_mesh(mesh, vp, ScanConfig(points=600))
    sigma = 0.01 * np.ptp(clean, axis=0).max()  # 1 % of the scan's size
    noisy = clean + rng.normal(scale=sigma, size=clean.shape)
    R = 24
    h = 2.0 / (R - 1)  # grid step over the frame [-1, 1]
    medians = {}
    for name, cloud in (("lamp", clean), ("noisy", noisy)):
        path = tmp_path / f"{name}.npy"
        np.save(path, cloud)
        # the settings this test was calibrated at (the defaults since take more, smaller steps)
        cfg = InferConfig(iters=20, batch=4096, lr=1e-2)
        rep = reconstruct(tiny_run, path, tmp_path / f"{name}.ply", pose="given", viewpoint=vp, infer_cfg=cfg,
                          extract_cfg=ExtractConfig(resolution=R))
        m = load_mesh(tmp_path / f"{name}.ply")
        assert len(m.faces) > 0 and np.isfinite(m.vertices).all() and np.isfinite(rep["final_loss"])
        assert (m.vertices >= FRAME_BOUNDS[0] - 1e-9).all() and (m.vertices <= FRAME_BOUNDS[1] + 1e-9).all()
        # where the fit makes the field vanish at a point, the grid cell holding it has a sign
        # change and is triangulated, so the mesh passes within that cell's diagonal sqrt(3) h.
        # A 20-step fit of a tiny model is not exact everywhere: ask it of 90 % of the points
        # (measured: 98 %), and of the median to be within one step h (measured: 0.44 h).
        d = _distance_to_mesh(m, clean)
        assert (d < np.sqrt(3) * h).mean() >= 0.9, (name, np.percentile(d, [50, 90]))
        medians[name] = np.median(d)
        assert medians[name] < h, (name, medians[name], h)
    # the fit is an L1 (median) fit: zero-mean noise of std sigma shifts the fitted surface by
    # far less than sigma (measured: 0.02 sigma); a fit that follows the noise moves by ~sigma
    assert abs(medians["noisy"] - medians["lamp"]) < sigma, (medians, sigma)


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
        reconstruct(tiny_run, around, tmp_path / "a.ply", pose="given", viewpoint=mesh.centroid,
                    infer_cfg=InferConfig(iters=5), extract_cfg=ExtractConfig(resolution=16))
    # a viewpoint inside the solid the model fits, with the scan wholly in front of it: the
    # cloud alone cannot tell it is wrong
    import torch

    from sdfnet.fit.constraints import check_viewpoint
    from sdfnet.prior.model import LatentField
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.cloud import reconstruct_cloud

    m = TrainedModel.load(tiny_run)
    decoder = m.decoder
    cloud = scan_mesh(mesh, np.array([1.5, 1.0, 2.0]), ScanConfig(points=600))
    cfg, ext = InferConfig(iters=20), ExtractConfig(resolution=24)
    _, info = reconstruct_cloud(m, cloud, np.array([1.5, 1.0, 2.0]), cfg, ext)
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
    res, info = reconstruct_cloud(m, cloud, inside, cfg, ext)
    assert any("inside the fitted shape" in w and "surface points only" in w for w in info["warnings"])
    assert len(res.faces) > 0 and np.isfinite(res.vertices).all()


def test_several_starts_share_the_batch_and_the_best_one_continues(tiny_run):
    """Starts fitted side by side on one batch: the one that already explains the constraints
    (the decoder's own field under a training code) is the one kept, and comes back unharmed."""
    import torch

    from sdfnet.fit.constraints import Constraints
    from sdfnet.fit.latent import fit_latent
    from sdfnet.prior.model import TrainedModel

    model = TrainedModel.load(tiny_run, "cpu")
    true = model.codes[1]
    pts = np.random.default_rng(0).uniform(-0.8, 0.8, size=(3000, 3))
    with torch.no_grad():
        target = model.decoder(true.expand(len(pts), -1), torch.as_tensor(pts, dtype=torch.float32)).numpy()
    cons = Constraints(pts, target.astype(np.float64), np.full(len(pts), np.inf), np.zeros(len(pts), bool))
    starts = torch.stack([true + 3.0, true - 3.0, true, -true + 2.0])
    calls = []
    hook = model.decoder.register_forward_hook(lambda m, args, out: calls.append(len(out)))
    cfg = InferConfig(iters=20, batch=1024, prune_at=0.25, lr=1e-3, code_reg=0.0, patience=0)
    code, stats = fit_latent(model.decoder, cons, starts, cfg)
    hook.remove()
    assert stats["starts"] == 4 and stats["kept_start"] == 2
    # four starts x 256 rows a step, then one x 1024: the same rows per step; at the prune the
    # starts are screened on the same SCREEN_ROWS rows in one forward, and the FINALISTS best
    # scored on all (3000 here, SELECT_ROWS at most)
    assert (SCREEN_ROWS, FINALISTS) == (2048, 2)
    assert calls.count(1024) == cfg.iters and calls.count(4 * 2048) == 1 and calls.count(2 * 3000) == 1
    assert len(calls) == cfg.iters + 2
    assert float((code - true).abs().max()) < 20 * cfg.lr  # Adam moves each entry <= ~lr per step


def test_a_family_hint_starts_only_from_that_familys_codes(tiny_run, tmp_path):
    """``InferConfig.family``: the best-of-codes start is chosen among that family's training
    codes (and their mean) even where another family's code fits the cloud better; an unknown
    family is refused in one line that lists the run's families."""
    import torch

    from sdfnet.fit.latent import initial_code
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.cloud import reconstruct_cloud

    model = TrainedModel.load(tiny_run, "cpu")
    fams = np.array(model.families)
    chair = model.codes[np.flatnonzero(fams == "chair")[0]]
    pts = np.random.default_rng(0).uniform(-0.8, 0.8, size=(2000, 3))
    with torch.no_grad():  # the decoder's own field under a chair code: a chair code fits it best
        target = model.decoder(chair.expand(len(pts), -1), torch.as_tensor(pts, dtype=torch.float32)).numpy()
    from sdfnet.fit.constraints import Constraints

    cons = Constraints(pts, target.astype(np.float64), np.full(len(pts), np.inf), np.zeros(len(pts), bool))
    cfg = InferConfig(starts=2, family_starts=0)
    assert torch.equal(initial_code(model.decoder, model.start_codes()[0], cons, cfg)[0], chair)
    mugs = model.codes[torch.as_tensor(fams == "mug")]
    allowed = torch.cat([mugs.mean(0, keepdim=True), mugs])
    picked = initial_code(model.decoder, model.start_codes("mug")[0], cons, cfg)
    assert len(picked) == 2 and all(any(torch.equal(p, a) for a in allowed) for p in picked)

    with pytest.raises(SdfnetError, match=r"--family lamp: .*no training shapes .*\(it has: chair, mug\)"):
        reconstruct_cloud(model, pts[:500], None, InferConfig(family="lamp", iters=2), ExtractConfig(resolution=16))
    from conftest import assert_user_error, run_cli

    cloud = tmp_path / "c.xyz"
    np.savetxt(cloud, pts[:500])
    assert_user_error(run_cli("reconstruct", tiny_run, cloud, "--out", tmp_path / "o.ply", "--pose", "given", "--family", "lamp"),
                      "--family lamp", "chair, mug")
    assert not (tmp_path / "o.ply").exists()


def test_family_starts_give_every_family_a_start_where_one_family_fits_best(tiny_run):
    """``family_starts``: where a chair code's own field is the observation, the best codes
    overall are chairs and the chair mean; with one family start, the last start is the best mug
    code instead (and with none, no mug is started from)."""
    import torch

    from sdfnet.fit.constraints import Constraints
    from sdfnet.fit.latent import initial_code
    from sdfnet.prior.model import TrainedModel

    model = TrainedModel.load(tiny_run, "cpu")
    codes, fams = model.start_codes()
    chair = codes[fams.index("chair")]
    pts = np.random.default_rng(0).uniform(-0.8, 0.8, size=(2000, 3))
    with torch.no_grad():
        target = model.decoder(chair.expand(len(pts), -1), torch.as_tensor(pts, dtype=torch.float32)).numpy()
    cons = Constraints(pts, target.astype(np.float64), np.full(len(pts), np.inf), np.zeros(len(pts), bool))
    mugs = codes[torch.as_tensor([f == "mug" for f in fams])]

    def is_mug(z):
        return any(torch.equal(z, m) for m in mugs)

    plain = initial_code(model.decoder, codes, cons, InferConfig(starts=2, family_starts=0), fams)
    assert torch.equal(plain[0], chair) and not any(is_mug(z) for z in plain)
    mixed = initial_code(model.decoder, codes, cons, InferConfig(starts=2, family_starts=1), fams)
    assert torch.equal(mixed[0], chair) and is_mug(mixed[1])
    # more family starts than families: the rest are the best remaining codes, no start twice
    many = initial_code(model.decoder, codes, cons, InferConfig(starts=4, family_starts=3), fams)
    assert len(many) == 4 and len({tuple(z.tolist()) for z in many}) == 4 and sum(is_mug(z) for z in many) >= 1
