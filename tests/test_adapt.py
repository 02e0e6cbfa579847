"""Test-time adaptation of the decoder (sdfnet/fit/adapt.py): it fits the observation better, moves
the field where the evidence is and hardly where there is none, and leaves the run untouched."""

import dataclasses

import numpy as np
import torch
import trimesh

from sdfnet.fit.adapt import anchor_points, adapt_decoder
from sdfnet.config import ExtractConfig, InferConfig, ScanConfig
from sdfnet.fit.constraints import build_constraints
from sdfnet.fit.latent import fit_latent, initial_code
from sdfnet.prior.model import TrainedModel, autocast_for
from sdfnet.pipelines.cloud import reconstruct_cloud
from sdfnet.sensing.scan import scan_mesh

VIEW = np.array([1.2, 1.0, 1.8])


def _observed_box():
    """A box no tiny-run shape is: the prior cannot fit it with a code alone."""
    box = trimesh.creation.box((0.9, 0.5, 0.6))
    box.apply_translation((0.0, -0.5, 0.0))
    cloud = scan_mesh(box, VIEW, ScanConfig(points=800))
    return box, cloud


def _fitted(tiny_run, cfg):
    model = TrainedModel.load(tiny_run, "cpu")
    _, cloud = _observed_box()
    cons = build_constraints(cloud, VIEW, cfg)
    code, _ = fit_latent(model.decoder, cons, initial_code(model.decoder, model.codes, cons, cfg), cfg)
    return model, cons, code


def test_anchors_lie_beyond_the_radius_from_every_constraint_row(tiny_run):
    cfg = InferConfig(iters=20, starts=2, clamp=0.1)
    model, cons, code = _fitted(tiny_run, cfg)
    pts, target = anchor_points(model.decoder, code, cons, cfg)
    from scipy.spatial import cKDTree

    assert len(pts) > 0
    assert cKDTree(cons.points).query(pts.numpy())[0].min() > cfg.adapt_radius
    assert target.abs().max() <= cfg.clamp  # clamped, like the loss they enter
    with torch.no_grad(), autocast_for(pts.device, cfg.precision):  # the fit's own precision
        direct = model.decoder(code.expand(len(pts), -1), pts).float().clamp(-cfg.clamp, cfg.clamp)
    assert torch.allclose(direct, target, atol=1e-6)


def test_adaptation_lowers_the_loss_moves_the_observed_side_and_keeps_the_run(tiny_run):
    cfg = InferConfig(iters=30, starts=2, clamp=0.1, adapt_iters=40, adapt_lr=1e-3)
    model, cons, code = _fitted(tiny_run, cfg)
    before = [p.detach().clone() for p in model.decoder.parameters()]
    adapted, stats = adapt_decoder(model.decoder, code, cons, cfg)
    assert all(torch.equal(a, b) for a, b in zip(before, model.decoder.parameters()))  # a copy was tuned
    assert stats["loss_after"] < stats["loss_before"]
    assert stats["weight_change"] > 0 and stats["anchors"] > 0
    # the anchor holds the unobserved side: it moves far less than the observed surface
    assert stats["unobserved_drift"] < 0.5 * stats["surface_drift"]
    assert not any(p.requires_grad for p in adapted.parameters())


def test_no_anchor_lets_the_unobserved_side_drift_more(tiny_run):
    cfg = InferConfig(iters=30, starts=2, clamp=0.1, adapt_iters=40, adapt_lr=1e-3)
    model, cons, code = _fitted(tiny_run, cfg)
    held = adapt_decoder(model.decoder, code, cons, cfg)[1]
    free = adapt_decoder(model.decoder, code, cons, dataclasses.replace(cfg, adapt_anchor=0.0))[1]
    assert free["unobserved_drift"] > held["unobserved_drift"]


def test_reconstruct_reports_the_adaptation_only_when_it_ran(tiny_run):
    model = TrainedModel.load(tiny_run, "cpu")
    _, cloud = _observed_box()
    ext = ExtractConfig(resolution=24)
    _, off = reconstruct_cloud(model, cloud, VIEW, InferConfig(iters=10, starts=1, adapt_iters=0), ext)
    assert off["adapt"] is None and "adapt" not in off["seconds"]
    res, on = reconstruct_cloud(model, cloud, VIEW, InferConfig(iters=10, starts=1, adapt_iters=5), ext)
    assert on["adapt"]["iters"] == 5 and on["seconds"]["adapt"] > 0 and len(res.faces) > 0


def test_the_head_on_the_trunk_is_the_decoder_at_every_split(tiny_run):
    dec = TrainedModel.load(tiny_run, "cpu").decoder
    z = torch.randn(50, dec.cfg.latent_dim) * 0.1
    xyz = torch.rand(50, 3) * 2 - 1
    with torch.no_grad():
        whole = dec(z, xyz)
        for first in range(len(dec.linears) + 1):  # the skip layer (2) on either side of the split
            assert torch.equal(dec.head(*dec.trunk(z, xyz, first), first), whole), first


def test_head_adaptation_moves_only_the_last_layers_and_still_fits(tiny_run):
    cfg = InferConfig(iters=30, starts=2, clamp=0.1, adapt_iters=40, adapt_lr=1e-3, adapt_layers=2)
    model, cons, code = _fitted(tiny_run, cfg)
    adapted, stats = adapt_decoder(model.decoder, code, cons, cfg)
    first = len(model.decoder.linears) + 1 - 2
    assert stats["layers"] == 2 and stats["loss_after"] < stats["loss_before"]
    for i, (lin, orig) in enumerate(zip(adapted.linears, model.decoder.linears)):
        same = torch.equal(lin.weight, orig.weight)
        assert same == (i < first), i  # the trunk is frozen, the head moved
    assert not torch.equal(adapted.out.weight, model.decoder.out.weight)
    every = adapt_decoder(model.decoder, code, cons, dataclasses.replace(cfg, adapt_layers=0))[1]
    assert every["layers"] == len(model.decoder.linears) + 1 and every["loss_after"] < every["loss_before"]
