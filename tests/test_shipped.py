"""The prior shipped inside the package (issue 30): ``sdfnet reconstruct INPUT`` with no run,
``sdfnet models``, the card's SHA-256 checked before anything loads, and the issue's hard cases."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from sdfnet.config import ScanConfig
from sdfnet.errors import SdfnetError
from sdfnet.prior import shipped
from sdfnet.sensing.capture import camera_json, write_depth
from sdfnet.sensing.scan import scan_depth

ROOM_SHIFT = np.array([1.5, 0.4, -2.0])
"""Where the test's object stands in its room (metres): nowhere near the origin."""

QUICK = ["--pose-iters", "60", "--pose-batch", "1024", "--starts", "2", "--adapt-iters", "0", "--resolution", "32"]
"""A short fit: these tests are about which prior runs, not how well."""


def _room_capture(tiny_dataset, tmp_path, split: str = "test"):
    """A depth capture (16-bit PNG and its Open3D camera file) of a generated shape at its real
    size, standing in a room far from the origin, and the shape's manifest entry."""
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh

    shape = [s for s in read_manifest(tiny_dataset)["shapes"] if s["split"] == split][0]
    gt = load_mesh(tiny_dataset / shape["metric_mesh"])
    gt.apply_translation(ROOM_SHIFT)
    eye = np.array([1.6, 1.3, 2.1]) * shape["height_m"] + ROOM_SHIFT
    depth, cam = scan_depth(gt, eye, ScanConfig(floor=True, width=96, height=72))
    path = tmp_path / "room.png"
    write_depth(path, depth)
    (tmp_path / "room.json").write_text(json.dumps(camera_json(cam)))
    return path, shape, gt


def _weights_copy(tmp_path):
    root = tmp_path / "weights"
    shutil.copytree(shipped.WEIGHTS / shipped.DEFAULT_PRIOR, root / shipped.DEFAULT_PRIOR)
    return root


def test_the_shipped_card_matches_its_checkpoint_and_the_package_stays_small():
    """The card's SHA-256 and size are the checkpoint's; the package's data stays far under the
    issue's 50 MB."""
    card = shipped.read_card(shipped.DEFAULT_PRIOR)
    path = shipped.verified_checkpoint()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == card["sha256"]
    assert path.stat().st_size == card["bytes"]
    assert sum(p.stat().st_size for p in shipped.WEIGHTS.rglob("*") if p.is_file()) < 50e6
    from sdfnet.prior.model import TrainedModel

    model = TrainedModel.shipped(device="cpu")
    assert model.epoch == card["epochs"] and sorted(set(model.families)) == sorted(card["families"])
    assert model.encoder is not None and model.heights is not None


def test_reconstruct_a_capture_with_no_run_uses_the_shipped_prior(tiny_dataset, tmp_path):
    """``sdfnet reconstruct CAP.png --out m.ply``: one positional, no training. The report names
    the shipped prior and its SHA-256; the mesh lands in the room around the object at about its
    height (the view shows the top and the floor: the fitted scale is pinned to 7 %, the scale
    profile's step, plus a marching-cubes cell of 1/32 of the grid)."""
    from conftest import run_cli
    from sdfnet.io import load_mesh

    cap, shape, gt = _room_capture(tiny_dataset, tmp_path)
    out = tmp_path / "m.ply"
    p = run_cli("reconstruct", cap, "--out", out, "--json", *QUICK)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    card = shipped.read_card(shipped.DEFAULT_PRIOR)
    assert rep["prior"] == {"source": "shipped", "name": "standard", "version": card["version"],
                            "sha256": card["sha256"], "path": str(shipped.verified_checkpoint())}
    mesh = load_mesh(out)
    lo, hi = gt.bounds
    assert ((mesh.vertices.mean(0) > lo - 0.25 * (hi - lo)) & (mesh.vertices.mean(0) < hi + 0.25 * (hi - lo))).all()
    height = float(np.ptp(mesh.vertices[:, 1]))
    assert height == pytest.approx(shape["height_m"], rel=0.07 + 2 / 32), (height, shape["height_m"])


def test_a_tampered_shipped_checkpoint_is_refused_in_one_line_and_nothing_runs(tiny_dataset, tmp_path, monkeypatch,
                                                                               capsys):
    """One changed byte: ``reconstruct`` stops before it reads the input (one line, exit 2, no
    mesh), ``sdfnet models`` says the prior is not usable (exit 1)."""
    from sdfnet.cli import main

    root = _weights_copy(tmp_path)
    ckpt = root / "standard" / "latest.pt"
    data = bytearray(ckpt.read_bytes())
    data[len(data) // 2] ^= 0xFF
    ckpt.write_bytes(bytes(data))
    monkeypatch.setattr(shipped, "WEIGHTS", root)
    out = tmp_path / "m.ply"
    assert main(["reconstruct", str(tmp_path / "absent.png"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not match its model card" in err[0] and str(ckpt) in err[0], err
    assert not out.exists()
    assert main(["models"]) == 1
    assert "NOT USABLE" in capsys.readouterr().out


def test_a_missing_or_unreadable_card_and_an_unknown_name_are_one_line_errors(tmp_path):
    root = _weights_copy(tmp_path)
    with pytest.raises(SdfnetError, match="no shipped prior named 'huge'.*shipped: standard"):
        shipped.resolve_prior(None, "huge", root)
    card = (root / "standard" / "card.json").read_text()
    (root / "standard" / "card.json").write_text("{not json")
    with pytest.raises(SdfnetError, match="not a readable model card"):
        shipped.verified_checkpoint("standard", root)
    (root / "standard" / "card.json").write_text(card)
    (root / "standard" / "latest.pt").unlink()
    with pytest.raises(SdfnetError, match="has no checkpoint"):
        shipped.verified_checkpoint("standard", root)


def test_a_run_and_a_shipped_prior_both_given_the_run_wins(tiny_run, tiny_dataset, tmp_path):
    """``reconstruct RUN INPUT --model standard``: the run is used, and ``--json`` says so."""
    from conftest import run_cli

    cap, _, _ = _room_capture(tiny_dataset, tmp_path)
    p = run_cli("reconstruct", tiny_run, cap, "--out", tmp_path / "m.ply", "--model", "standard", "--json", *QUICK)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    assert rep["prior"] == {"source": "run", "path": str(tiny_run), "ignored_shipped": "standard"}
    assert rep["run"] == str(tiny_run)


def test_models_lists_the_shipped_prior_with_no_network(monkeypatch, capsys):
    """Nothing is downloaded: with every socket refused, ``sdfnet models`` lists the prior, its
    checkpoint verified against its card."""
    import socket

    from sdfnet.cli import main

    def refuse(*a, **k):
        raise OSError("network refused by the test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    assert main(["models", "--json"]) == 0
    (card,) = json.loads(capsys.readouterr().out)
    assert card["name"] == "standard" and card["verified"] is True
    assert set(card["families"]) == {"chair", "table", "mug", "lamp", "bottle", "shelf", "stool", "cabinet"}


def test_resume_of_a_checkpoint_made_on_another_machine(tiny_dataset, tmp_path):
    """A run checked out elsewhere (another folder, the dataset at another path, the lock file of
    another host's training) resumes to what the uninterrupted run reaches: nothing in a
    checkpoint ties it to the folder or machine that wrote it."""
    import dataclasses
    import os

    import torch

    from sdfnet.config import ModelConfig, TrainConfig
    from sdfnet.data.dataset import load_samples
    from sdfnet.prior.model import load_checkpoint
    from sdfnet.prior.train import LOCK_FILE, train

    tiny = ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,))
    cfg = TrainConfig(epochs=4, scenes_per_batch=2, samples_per_scene=256, device="cpu", checkpoint_every=2,
                      lr_milestones=())
    full = train(load_samples(tiny_dataset), tmp_path / "full", tiny, cfg, progress=False)
    train(load_samples(tiny_dataset), tmp_path / "there" / "run", tiny, dataclasses.replace(cfg, epochs=2),
          progress=False)
    here = tmp_path / "here"
    shutil.copytree(tmp_path / "there" / "run", here / "run")
    shutil.copytree(tiny_dataset, here / "data")
    (here / "run" / LOCK_FILE).write_text(f"{os.getpid() + 1} another-host\n")
    resumed = train(load_samples(here / "data"), here / "run", tiny, cfg, resume=True, progress=False)
    assert load_checkpoint(here / "run")["epoch"] == 4
    assert torch.allclose(load_checkpoint(tmp_path / "full")["codes"], load_checkpoint(here / "run")["codes"], atol=1e-5)
    assert resumed["final_loss"] == pytest.approx(full["final_loss"], rel=1e-4)
