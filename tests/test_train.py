import csv
import dataclasses

import numpy as np
import pytest
import torch

from sdfnet.config import ModelConfig, TrainConfig
from sdfnet.data import load_samples
from sdfnet.errors import SdfnetError
from sdfnet.model import PRESETS, Decoder, LatentField
from sdfnet.train import decoder_from_checkpoint, load_checkpoint, train

TINY = ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,))


def test_deepsdf_preset_has_the_papers_size():
    n = sum(p.numel() for p in Decoder(PRESETS["deepsdf"]).parameters())
    assert abs(n - 1.84e6) / 1.84e6 < 0.01


def test_tiny_model_loss_falls(tiny_run):
    rows = list(csv.DictReader((tiny_run / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 41))
    first, last = float(rows[0]["loss"]), np.mean([float(r["loss"]) for r in rows[-5:]])
    assert last < 0.7 * first
    assert all(float(r["samples_per_s"]) > 0 for r in rows)


def test_checkpoint_reloads_to_identical_outputs(tiny_run, tiny_dataset):
    state = load_checkpoint(tiny_run)
    dec, codes = decoder_from_checkpoint(state)
    dec2, codes2 = decoder_from_checkpoint(load_checkpoint(tiny_run / "checkpoints" / "latest.pt"))
    p = np.random.default_rng(0).uniform(-1, 1, (1000, 3))
    a, b = LatentField(dec, codes[0])(p), LatentField(dec2, codes2[0])(p)
    assert np.array_equal(a, b)
    assert codes.shape == (len(load_samples(tiny_dataset).ids), 8)


def test_resume_continues_where_it_stopped(tiny_dataset, tmp_path):
    samples = load_samples(tiny_dataset)
    # no lr milestones: a schedule relative to the run length would differ between 3 and 6 epochs
    cfg = TrainConfig(epochs=6, scenes_per_batch=2, samples_per_scene=256, device="cpu", checkpoint_every=3,
                      lr_milestones=())
    full = train(samples, tmp_path / "full", TINY, cfg, progress=False)
    train(samples, tmp_path / "part", TINY, dataclasses.replace(cfg, epochs=3), progress=False)
    resumed = train(samples, tmp_path / "part", TINY, cfg, resume=True, progress=False)
    a = load_checkpoint(tmp_path / "full")
    b = load_checkpoint(tmp_path / "part")
    assert b["epoch"] == 6
    assert torch.allclose(a["codes"], b["codes"], atol=1e-5)
    assert resumed["final_loss"] == pytest.approx(full["final_loss"], rel=1e-4)


def test_poisoned_sample_stops_with_a_clear_message(tiny_dataset, tmp_path):
    s = load_samples(tiny_dataset)
    s.sdf[1, 17] = np.nan
    with pytest.raises(SdfnetError, match="non-finite training sample"):
        train(s, tmp_path, TINY, TrainConfig(epochs=1, device="cpu"), progress=False)


def test_divergence_names_epoch_and_batch(tiny_dataset, tmp_path):
    s = load_samples(tiny_dataset)
    s.points[0, :] *= 1e36  # finite samples whose activations overflow float32 once weights grow
    with pytest.raises(SdfnetError, match=r"non-finite loss at epoch \d+, batch \d+"):
        train(s, tmp_path, TINY, TrainConfig(epochs=5, lr_decoder=10.0, lr_codes=10.0, grad_clip=0, device="cpu"),
              progress=False)


def test_foreign_and_truncated_checkpoints_are_user_errors(tmp_path, tiny_run):
    torch.save({"hello": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(SdfnetError, match="not an sdfnet checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    data = (tiny_run / "checkpoints" / "latest.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(SdfnetError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")
