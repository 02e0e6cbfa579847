import csv
import dataclasses

import numpy as np
import pytest
import torch

from sdfnet.config import ModelConfig, TrainConfig
from sdfnet.data import load_samples
from sdfnet.errors import SdfnetError
from sdfnet.model import PRESETS, Decoder, LatentField
from sdfnet.model import TrainedModel, load_checkpoint
from sdfnet.train import train

TINY = ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,))


def _dc(m):
    return m.decoder, m.codes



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
    dec, codes = _dc(TrainedModel.from_state(state))
    dec2, codes2 = _dc(TrainedModel.load(tiny_run / "checkpoints" / "latest.pt", 'cpu'))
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


def test_eikonal_sum_is_zero_for_a_distance_and_counts_the_chosen_samples():
    from sdfnet.train import _eikonal_sum

    x = torch.randn(2 * 10, 3, dtype=torch.float64, requires_grad=True)
    exact = x.norm(dim=-1) - 0.5  # a true distance: |grad| = 1
    assert _eikonal_sum(exact, x, 10, 4).item() == pytest.approx(0.0, abs=1e-12)
    doubled = 2 * exact  # |grad| = 2: (2 - 1)^2 per sample, 2 scenes x 4 samples
    assert _eikonal_sum(doubled, x, 10, 4).item() == pytest.approx(8.0, rel=1e-12)


def _grad_norm_error(run, samples) -> float:
    dec, codes = _dc(TrainedModel.load(run, 'cpu'))
    x = torch.from_numpy(samples.points[:, :2000]).float().reshape(-1, 3).requires_grad_(True)
    (g,) = torch.autograd.grad(dec(codes.repeat_interleave(2000, 0), x).sum(), x)
    return (g.norm(dim=-1) - 1).abs().mean().item()


def test_eikonal_term_pulls_the_gradient_norm_toward_one(tiny_dataset, tmp_path):
    samples = load_samples(tiny_dataset)
    cfg = TrainConfig(epochs=100, scenes_per_batch=2, samples_per_scene=256, device="cpu", lr_milestones=())
    train(samples, tmp_path / "plain", TINY, cfg, progress=False)
    r = train(samples, tmp_path / "eik", TINY, dataclasses.replace(cfg, eikonal=0.1), progress=False)
    assert np.isfinite(r["final_loss"])
    plain, eik = _grad_norm_error(tmp_path / "plain", samples), _grad_norm_error(tmp_path / "eik", samples)
    assert eik < 0.8 * plain, (eik, plain)


def test_sigkill_at_any_moment_resumes_to_the_uninterrupted_result(tiny_dataset, tmp_path):
    """Kill a CLI run with SIGKILL at random moments (mid-epoch and mid-checkpoint-write alike),
    resume each time: every checkpoint left behind loads, and the finished run equals one that
    was never interrupted."""
    import signal
    import subprocess
    import sys
    import time

    epochs, every = 300, 2
    args = ["train", str(tiny_dataset), "--epochs", str(epochs), "--checkpoint-every", str(every),
            "--device", "cpu", "--latent-dim", "8", "--hidden", "64", "--layers", "3", "--skip", "2",
            "--scenes-per-batch", "2", "--samples-per-scene", "256", "--threads", "1"]
    cmd = [sys.executable, "-m", "sdfnet"]
    subprocess.run([*cmd, *args, "--out", str(tmp_path / "full")], check=True, capture_output=True, timeout=300)
    run, ckpt = tmp_path / "killed", tmp_path / "killed" / "checkpoints" / "latest.pt"
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(4):
        before = ckpt.stat().st_ino if ckpt.exists() else None
        proc = subprocess.Popen([*cmd, *args, "--out", str(run), "--resume"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while (not ckpt.exists() or ckpt.stat().st_ino == before) and proc.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.002)  # until this process has renamed a checkpoint of its own
        time.sleep(rng.uniform(0.0, 0.05))  # then somewhere in the next epochs or writes
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL, "the run ended before the kill: make it longer"
        seen.append(load_checkpoint(run)["epoch"])  # loads after every kill: never torn
    assert all(e % every == 0 for e in seen) and seen == sorted(seen) and seen[-1] < epochs, seen
    subprocess.run([*cmd, *args, "--out", str(run), "--resume"], check=True, capture_output=True, timeout=300)
    assert not list(ckpt.parent.glob(".*.tmp-*"))
    a, b = load_checkpoint(tmp_path / "full"), load_checkpoint(run)
    assert b["epoch"] == epochs
    assert torch.allclose(a["codes"], b["codes"], atol=1e-5)
    for k in a["decoder"]:
        assert torch.allclose(a["decoder"][k], b["decoder"][k], atol=1e-5), k
    rows = list(csv.DictReader((run / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == list(range(1, epochs + 1))
