"""The point encoder (amortised inference): its invariances, its training after the decoder, the
starts it gives the fit (always beside the best-scoring training codes), and the CLI around it."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from sdfnet.config import EncoderConfig, InferConfig, ScanConfig
from sdfnet.prior.model import PointEncoder, TrainedModel, encoder_inputs

from conftest import assert_user_error, run_cli

TINY = EncoderConfig(width=16, points=128, views=4, steps=600, shapes_per_batch=4, samples_per_shape=256)


@pytest.fixture(scope="module")
def encoder_run(tiny_run, tiny_dataset, tmp_path_factory):
    """The tiny run with a tiny encoder trained on it."""
    from sdfnet.prior.encoder import train_encoder
    from sdfnet.data.dataset import load_samples

    run = tmp_path_factory.mktemp("encoder_run") / "run"
    shutil.copytree(tiny_run, run)
    summary = train_encoder(run, load_samples(tiny_dataset), TINY, progress=False)
    return run, summary


def test_encoder_is_blind_to_point_order_and_repeats():
    torch.manual_seed(0)
    enc = PointEncoder(EncoderConfig(width=8), 4).eval()
    pts, view = torch.rand(1, 50, 3), torch.rand(1, 50, 3)
    perm = torch.randperm(50)
    twice = torch.cat([pts, pts[:, :10]], 1), torch.cat([view, view[:, :10]], 1)
    with torch.no_grad():
        a, b, c = enc(pts, view), enc(pts[:, perm], view[:, perm]), enc(*twice)
    assert torch.allclose(a, b, atol=1e-6) and torch.allclose(a, c, atol=1e-6)


def test_encoder_inputs_repeat_small_clouds_and_point_views_at_the_camera():
    rng = np.random.default_rng(0)
    cloud = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    pts, view = encoder_inputs(cloud, np.array([0.0, 0, 5]), 10, rng)
    assert pts.shape == (10, 3) and {tuple(p) for p in pts} <= {tuple(p) for p in cloud.astype(np.float32)}
    np.testing.assert_allclose(np.linalg.norm(view, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(view[(pts == 0).all(1)], [[0, 0, 1]] * int((pts == 0).all(1).sum()), atol=1e-6)
    assert not encoder_inputs(cloud, None, 4, rng)[1].any()


def test_train_encoder_learns_and_is_stored_with_the_run(encoder_run, tiny_dataset):
    from sdfnet.prior.encoder import train_encoder
    from sdfnet.data.dataset import load_samples

    run, summary = encoder_run
    assert summary["retrained"] and summary["steps"] == TINY.steps and np.isfinite(summary["final_loss"])
    model = TrainedModel.load(run, "cpu")
    assert model.encoder is not None and model.encoder.cfg == TINY
    recorded = json.loads((run / "config.json").read_text())["encoder"]
    assert recorded["steps"] == TINY.steps and recorded["final_loss"] == summary["final_loss"]
    again = train_encoder(run, load_samples(tiny_dataset), TINY, progress=False)  # same settings: kept
    assert not again["retrained"] and again["final_loss"] == summary["final_loss"]


def _view_of(model: TrainedModel, dataset, shape_id: str, eye=(1.6, 1.2, 2.0), points=400):
    from sdfnet.io import load_mesh
    from sdfnet.sensing.scan import scan_mesh

    mesh = load_mesh(dataset / "meshes" / f"{shape_id}.ply")
    return scan_mesh(mesh, np.array(eye), ScanConfig(points=points)), np.array(eye)


def test_proposal_lands_nearer_its_shapes_code_than_the_mean_code(encoder_run, tiny_dataset):
    """The encoder learnt something: from a view of each training shape (one it was not trained
    on: another camera) its code lies nearer the shape's auto-decoded code than the mean
    training code (the fit's blind start) does: in the median, and for half the shapes at least.
    (A width-16 encoder on four shapes places the chairs and not the mugs: on the canonical tiny
    set the proposals lay 0.026, 0.034, 0.067 and 0.272 from their codes, the mean code 0.083,
    0.088, 0.046 and 0.197; 1500 steps instead of 600 moved the mugs' by 0.01 at most.)"""
    run, _ = encoder_run
    model = TrainedModel.load(run, "cpu")
    ours, blind = [], []
    for i, sid in enumerate(model.shape_ids):
        cloud, eye = _view_of(model, tiny_dataset, sid)
        z = model.propose([cloud], [eye])[0]
        ours.append(float((z - model.codes[i]).norm()))
        blind.append(float((model.codes.mean(0) - model.codes[i]).norm()))
    assert np.median(ours) < 0.8 * np.median(blind), (ours, blind)
    assert sum(a < b for a, b in zip(ours, blind)) >= len(ours) / 2, (model.shape_ids, ours, blind)


def test_encoder_starts_are_the_proposals_neighbours_and_the_best_scoring_codes(encoder_run, tiny_dataset):
    from sdfnet.fit.latent import BEST_INIT_SUBSET, initial_code, score_codes
    from sdfnet.fit.constraints import build_constraints, constraint_tensors

    run, _ = encoder_run
    model = TrainedModel.load(run, "cpu")
    sid = model.shape_ids[0]
    cloud, eye = _view_of(model, tiny_dataset, sid)
    cfg = InferConfig(init="encoder", starts=2, clamp=model.clamp)
    cons = build_constraints(cloud, eye, cfg)
    cands = torch.cat([model.codes.mean(0, keepdim=True), model.codes])
    P, T, U, F = constraint_tensors(cons, torch.device("cpu"))
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:BEST_INIT_SUBSET]
    scores = score_codes(model.decoder, cands, P[idx], T[idx], U[idx], F[idx], cfg)
    far = torch.full_like(model.codes[:1], 50.0)  # a proposal nearest the code of largest norm
    nearest = int((cands - far).norm(dim=1).argmin())
    starts = initial_code(model.decoder, model.codes, cons, cfg, proposal=far)
    rows = {tuple(r.tolist()) for r in starts}
    assert tuple(cands[nearest].tolist()) in rows  # the proposal's neighbour, even if it scores badly
    best = int(scores.argmin()) if int(scores.argmin()) != nearest else int(scores.argsort()[1])
    assert tuple(cands[best].tolist()) in rows and len(starts) == 2  # and the best of the others
    assert torch.equal(initial_code(model.decoder, model.codes, cons, dataclasses.replace(cfg, init="proposal"),
                                    proposal=far), far)


def test_fit_with_zero_iterations_keeps_the_start(encoder_run, tiny_dataset):
    from sdfnet.fit.constraints import build_constraints
    from sdfnet.fit.latent import fit_latent

    run, _ = encoder_run
    model = TrainedModel.load(run, "cpu")
    cloud, eye = _view_of(model, tiny_dataset, model.shape_ids[1])
    cfg = InferConfig(iters=0, clamp=model.clamp)
    start = model.propose([cloud], [eye])
    code, stats = fit_latent(model.decoder, build_constraints(cloud, eye, cfg), start, cfg)
    assert torch.equal(code, start[0]) and stats["iters"] == 0 and np.isfinite(stats["final_loss"])


@pytest.mark.parametrize("case", ["ten-points", "million-points", "outliers", "noise", "other-family"])
def test_encoder_start_never_fits_worse_than_the_best_training_code(encoder_run, tiny_dataset, case):
    """Hard inputs: whatever the encoder proposes, the starts the fit gets include one that
    scores no worse than the best training code on the same rows."""
    from sdfnet.fit.latent import BEST_INIT_SUBSET, initial_code, score_codes
    from sdfnet.fit.constraints import build_constraints, constraint_tensors

    run, _ = encoder_run
    model = TrainedModel.load(run, "cpu")
    cloud, eye = _view_of(model, tiny_dataset, model.shape_ids[2])
    rng = np.random.default_rng(0)
    if case == "ten-points":
        cloud = cloud[:10]
    elif case == "million-points":  # subsampled to max_points before anything sees it
        from sdfnet.fit.constraints import prepare_cloud

        dense = np.repeat(cloud, 2500, axis=0) + rng.normal(scale=1e-3, size=(2500 * len(cloud), 3))
        cloud, _ = prepare_cloud(dense, InferConfig())
        assert len(dense) >= 1_000_000 and len(cloud) == InferConfig.max_points
    elif case == "other-family":  # a lamp: the tiny run knows chairs and mugs only
        import trimesh

        from sdfnet.sensing.scan import scan_mesh
        from sdfnet.shapes import make_shape

        lamp = make_shape("lamp", 7, segments=24)
        cloud = scan_mesh(trimesh.Trimesh(lamp.vertices, lamp.faces), eye, ScanConfig(points=400))
    elif case == "outliers":
        stray = rng.random(len(cloud)) < 0.2
        cloud = np.where(stray[:, None], rng.uniform(-1, 1, cloud.shape), cloud)
    else:
        cloud = cloud + rng.normal(scale=0.01 * 1.5, size=cloud.shape)  # 1 % of a ~1.5-unit shape
    cfg = InferConfig(init="encoder", clamp=model.clamp)
    cons = build_constraints(cloud, eye, cfg)
    starts = initial_code(model.decoder, model.codes, cons, cfg, proposal=model.propose([cloud], [eye]))
    P, T, U, F = constraint_tensors(cons, torch.device("cpu"))
    idx = torch.randperm(len(P), generator=torch.Generator().manual_seed(cfg.seed))[:BEST_INIT_SUBSET]
    rows = P[idx], T[idx], U[idx], F[idx]
    best_code = float(score_codes(model.decoder, model.codes, *rows, cfg).min())
    assert float(score_codes(model.decoder, starts, *rows, cfg).min()) <= best_code + 1e-6


def test_reconstruct_uses_the_encoder_by_default(encoder_run, tiny_dataset, tmp_path):
    from sdfnet.pipelines.reconstruct import reconstruct
    from sdfnet.sensing.scan import scan_file

    run, _ = encoder_run
    scan = tmp_path / "scan.ply"
    scan_file(tiny_dataset / "meshes" / f"{TrainedModel.load(run, 'cpu').shape_ids[0]}.ply", [1.6, 1.2, 2.0], scan,
              ScanConfig(points=500))
    rep = reconstruct(run, scan, tmp_path / "rec.ply", pose="given", infer_cfg=InferConfig(iters=5, adapt_iters=0), device="cpu")
    assert rep["infer"]["init"] == "encoder" and rep["iters_run"] == 5 and "start" in rep["seconds"]
    assert (tmp_path / "rec.ply").is_file()


def test_cli_no_encoder_and_init_encoder_refused_without_one(tiny_dataset, tiny_run, tmp_path):
    run = tmp_path / "run"
    p = run_cli("train", tiny_dataset, "--out", run, "--epochs", "1", "--no-encoder", "--device", "cpu")
    assert p.returncode == 0, p.stderr
    assert "encoder" not in torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    scan = tmp_path / "scan.ply"
    assert run_cli("scan", tiny_dataset / "meshes" / "chair_000.ply", "--viewpoint", "1.6,1.2,2", "--out", scan,
                   "--points", "300").returncode == 0
    assert_user_error(run_cli("reconstruct", run, scan, "--out", tmp_path / "r.ply", "--pose", "given", "--init", "encoder"),
                      "no encoder", "--init best")


def test_cli_trains_the_encoder_after_the_decoder(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    p = run_cli("train", tiny_dataset, "--out", run, "--epochs", "2", "--device", "cpu", "--encoder-steps", "20",
                "--encoder-views", "2", "--encoder-width", "8", "--encoder-points", "64")
    assert p.returncode == 0, p.stderr
    assert "trained the encoder: 20 steps" in p.stdout
    assert TrainedModel.load(run, "cpu").encoder is not None
    # --resume keeps the run's recorded encoder settings, as it keeps its training settings
    p = run_cli("train", tiny_dataset, "--out", run, "--resume", "--epochs", "2")
    assert p.returncode == 0 and "kept the run's encoder" in p.stdout, p.stderr
    # --resume --no-encoder that trains on: the encoder stays (a warning says it lags the codes) ...
    p = run_cli("train", tiny_dataset, "--out", run, "--resume", "--epochs", "3", "--no-encoder")
    assert p.returncode == 0 and "kept the run's encoder" in p.stderr, p.stderr
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert state["epoch"] == 3 and "encoder" in state and "encoder" in json.loads((run / "config.json").read_text())
    assert TrainedModel.load(run, "cpu").encoder is not None
    # ... and asked for again it is retrained on the codes that moved
    p = run_cli("train", tiny_dataset, "--out", run, "--resume", "--epochs", "4")
    assert p.returncode == 0 and "trained the encoder: 20 steps" in p.stdout, p.stdout + p.stderr
    assert_user_error(run_cli("train", tiny_dataset, "--out", tmp_path / "r2", "--encoder-steps", "0"),
                      "--encoder-steps")


def test_posed_fit_adds_the_encoders_pose_hypotheses(encoder_run, tiny_dataset):
    """``--pose auto`` on a run with an encoder: a proposal for every (yaw, scale) hypothesis,
    the best ``PROPOSAL_STARTS`` of them, best first, at the hypotheses' own yaws and scales; the
    whole posed reconstruction runs with them and returns a finite mesh and pose."""
    from sdfnet.config import ExtractConfig
    from sdfnet.fit.constraints import build_constraints
    from sdfnet.pipelines.posed import reconstruct_posed
    from sdfnet.fit.pose import PROPOSAL_SCALE_QUANTILES, PROPOSAL_STARTS, Pose, proposal_starts, yaw_hypotheses
    from sdfnet.frame import FLOOR_Y

    run, _ = encoder_run
    model = TrainedModel.load(run, "cpu")
    cloud, eye = _view_of(model, tiny_dataset, model.shape_ids[0], points=800)
    moved = Pose(np.deg2rad(60), np.array([1.5, 0.2 - FLOOR_Y * 1.3, -0.5]), 1.3)
    pts, vp = moved.to_capture(cloud), moved.to_capture(eye[None])[0]
    cfg = InferConfig(clamp=model.clamp)
    yaws = yaw_hypotheses(pts)
    scales = np.array([1.0, 1.2, 1.5, 2.0])
    codes, yaw, _, log_scale = proposal_starts(model.propose, model.decoder, build_constraints(pts, vp, cfg), pts, vp,
                                               0.2, yaws, pts[:, [0, 2]].mean(0), scales, cfg)
    assert codes.shape == (PROPOSAL_STARTS, model.model_cfg.latent_dim) and torch.isfinite(codes).all()
    assert np.isin(np.round(yaw.numpy(), 5), np.round(yaws.astype(np.float32), 5)).all()
    allowed = np.log(np.quantile(scales, PROPOSAL_SCALE_QUANTILES)).astype(np.float32)
    assert np.isclose(log_scale.numpy()[:, None], allowed[None], atol=1e-5).any(1).all()
    res, info = reconstruct_posed(model, pts, vp, np.array([0.0, 1.0, 0.0]),
                                  InferConfig(pose_iters=60, adapt_iters=0), ExtractConfig(resolution=24), floor=0.2)
    assert info["infer"].init == "encoder" and len(res.faces) and np.isfinite(res.vertices).all()
    assert np.isfinite(info["pose"]["scale"]) and info["pose"]["scale"] > 0


def test_cli_refuses_an_encoder_batch_beyond_memory_before_training(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    assert_user_error(run_cli("train", tiny_dataset, "--out", run, "--encoder-points", "65536",
                              "--encoder-shapes-per-batch", "4096", "--encoder-width", "2048"), "encoder batch")
    assert not (run / "checkpoints").exists()
