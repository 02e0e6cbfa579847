import csv
import dataclasses
import os

import numpy as np
import pytest
import torch

from sdfnet.config import ModelConfig, TrainConfig
from sdfnet.data.dataset import SampleSet, load_samples
from sdfnet.errors import SdfnetError
from sdfnet.config import PRESETS
from sdfnet.prior.model import Decoder, LatentField
from sdfnet.prior.model import TrainedModel, load_checkpoint
from sdfnet.prior.train import train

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
        train(s, tmp_path, TINY, TrainConfig(epochs=5, lr_decoder=1.0, lr_codes=1.0, grad_clip=0, device="cpu"),
              progress=False)


def test_foreign_and_truncated_checkpoints_are_user_errors(tmp_path, tiny_run):
    torch.save({"hello": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(SdfnetError, match="not an sdfnet checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    data = (tiny_run / "checkpoints" / "latest.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(SdfnetError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")


def test_eikonal_sum_is_zero_for_a_distance_and_counts_every_sample():
    from sdfnet.prior.train import _eikonal_sum

    x = torch.randn(2 * 10, 3, dtype=torch.float64, requires_grad=True)
    exact = x.norm(dim=-1) - 0.5  # a true distance: |grad| = 1
    assert _eikonal_sum(exact, x).item() == pytest.approx(0.0, abs=1e-12)
    doubled = 2 * exact  # |grad| = 2: (2 - 1)^2 per sample, 20 samples
    assert _eikonal_sum(doubled, x).item() == pytest.approx(20.0, rel=1e-12)


def _grad_norm_error(run, samples) -> float:
    dec, codes = _dc(TrainedModel.load(run, 'cpu'))
    x = torch.from_numpy(samples.points[:, :2000]).float().reshape(-1, 3).requires_grad_(True)
    (g,) = torch.autograd.grad(dec(codes.repeat_interleave(2000, 0), x).sum(), x)
    return (g.norm(dim=-1) - 1).abs().mean().item()


def test_eikonal_term_pulls_the_gradient_norm_toward_one(tiny_dataset, tmp_path):
    samples = load_samples(tiny_dataset)
    # measured on the canonical tiny set: 300 epochs, 0.60 plain against 0.50 at weight 0.01 (at
    # 0.1 the tiny decoder's gradients still overshoot at this length: 0.79)
    cfg = TrainConfig(epochs=300, scenes_per_batch=2, samples_per_scene=256, device="cpu", lr_milestones=())
    train(samples, tmp_path / "plain", TINY, cfg, progress=False)
    r = train(samples, tmp_path / "eik", TINY, dataclasses.replace(cfg, eikonal=0.01), progress=False)
    assert np.isfinite(r["final_loss"])
    plain, eik = _grad_norm_error(tmp_path / "plain", samples), _grad_norm_error(tmp_path / "eik", samples)
    assert eik < 0.9 * plain, (eik, plain)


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
            "--scenes-per-batch", "2", "--samples-per-scene", "256", "--threads", "1", "--no-encoder"]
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


# --- the run folder: refusals, --force, the lock, resume checks ---------------------------------

QUICK = TrainConfig(epochs=2, scenes_per_batch=2, samples_per_scene=64, device="cpu", checkpoint_every=1)


def _snapshot(run) -> dict:
    """Every file of a run with its bytes and mtime (the lock file aside: whoever tries the folder
    takes the lock and records itself in it)."""
    return {p.relative_to(run): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(run.rglob("*")) if p.is_file() and p.name != ".lock"}


def test_training_into_a_finished_run_is_refused_and_leaves_it_untouched(tiny_run, tiny_dataset):
    before = _snapshot(tiny_run)
    with pytest.raises(SdfnetError) as e:
        train(load_samples(tiny_dataset), tiny_run, TINY, QUICK, progress=False)
    assert str(e.value) == (f"{tiny_run} already holds a trained run (epoch 40); "
                            f"pass --resume to continue it or --force to replace it")
    assert _snapshot(tiny_run) == before


def test_force_replaces_the_run(tiny_run, tiny_dataset, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    with pytest.raises(SdfnetError, match="not both"):
        train(load_samples(tiny_dataset), run, TINY, QUICK, resume=True, force=True, progress=False)
    r = train(load_samples(tiny_dataset), run, TINY, QUICK, force=True, progress=False)
    assert r["epochs"] == 2 and load_checkpoint(run)["epoch"] == 2
    assert [int(x["epoch"]) for x in csv.DictReader((run / "log.csv").open())] == [1, 2]  # no row of the old run
    fresh = tmp_path / "fresh"
    train(load_samples(tiny_dataset), fresh, TINY, QUICK, progress=False)
    assert torch.equal(load_checkpoint(fresh)["codes"], load_checkpoint(run)["codes"])  # nothing carried over


def test_a_second_training_into_a_busy_folder_is_refused_and_a_killed_one_leaves_no_lock(tiny_dataset, tmp_path):
    import signal
    import socket
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "sdfnet", "train", str(tiny_dataset), "--out", str(run),
                             "--epochs", "100000", "--device", "cpu", "--latent-dim", "8", "--hidden", "64",
                             "--layers", "3", "--skip", "2", "--scenes-per-batch", "2", "--samples-per-scene", "64",
                             "--checkpoint-every", "1", "--threads", "1", "--no-encoder"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while f'"pid": {proc.pid},' not in ((run / ".lock").read_text() if (run / ".lock").exists() else ""):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        with pytest.raises(SdfnetError) as e:
            train(load_samples(tiny_dataset), run, TINY, QUICK, resume=True, progress=False)
        assert str(e.value) == (f"{run} is in use by another training (pid {proc.pid} on {socket.gethostname()}); "
                                f"wait for it or choose another --out")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # the OS dropped the dead process's lock: resuming needs no clean-up
    ckpt = run / "checkpoints" / "latest.pt"
    done = torch.load(ckpt, weights_only=True)["epoch"] if ckpt.is_file() else 0
    train(load_samples(tiny_dataset), run, TINY, dataclasses.replace(QUICK, epochs=max(1, done)), resume=True,
          progress=False)
    assert f'"pid": {os.getpid()},' in (run / ".lock").read_text()


def test_resume_onto_other_samples_is_refused_naming_both(tiny_run, tiny_dataset):
    samples = load_samples(tiny_dataset)
    other = SampleSet(samples.ids, samples.points.copy(), samples.sdf.copy(), samples.families)
    other.sdf[0, 0] += 1e-3
    other = SampleSet(other.ids, other.points, other.sdf, other.families)  # as many shapes, other data
    old = load_checkpoint(tiny_run)["dataset_id"]
    assert old == samples.dataset_id != other.dataset_id
    before = _snapshot(tiny_run)
    with pytest.raises(SdfnetError) as e:
        train(other, tiny_run, TINY, QUICK, resume=True, progress=False)
    n = len(samples.ids)
    assert str(e.value) == (f"{tiny_run / 'checkpoints' / 'latest.pt'}: cannot resume on other samples: trained on "
                            f"dataset {old[:12]} ({n} shapes), given dataset {other.dataset_id[:12]} ({n} shapes)")
    assert _snapshot(tiny_run) == before


@pytest.mark.parametrize("model, fields", [
    (dataclasses.replace(TINY, hidden=32), "the checkpoint has hidden=64, given hidden=32"),
    (PRESETS["wide"], ("the checkpoint has hidden=64, latent_dim=8, layers=3, skip=[2], "
                       "given hidden=512, latent_dim=64, layers=6, skip=[3]")),
])
def test_resume_with_another_model_config_is_refused_naming_the_fields(tiny_run, tiny_dataset, model, fields):
    before = _snapshot(tiny_run)
    with pytest.raises(SdfnetError) as e:
        train(load_samples(tiny_dataset), tiny_run, model, QUICK, resume=True, progress=False)
    assert str(e.value) == f"{tiny_run / 'checkpoints' / 'latest.pt'}: cannot resume with another model config: {fields}"
    assert _snapshot(tiny_run) == before


@pytest.mark.parametrize("damage, message", [
    ("config", ("decoder weights do not fit the recorded model config (size mismatch for linears.0.weight: "
                "copying a param with shape torch.Size([64, 23]) from checkpoint, the shape in current model is "
                "torch.Size([32, 23]).)")),
    ("decoder", "checkpoint lacks decoder"),
    ("optimizer", "cannot resume: the checkpoint lacks optimizer"),
])
def test_resuming_a_damaged_checkpoint_is_a_one_line_error(tiny_run, tiny_dataset, tmp_path, damage, message):
    import json
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    ckpt = run / "checkpoints" / "latest.pt"
    state = torch.load(ckpt, weights_only=True)
    model = TINY
    if damage == "config":  # the recorded config no longer describes the weights
        model = dataclasses.replace(TINY, hidden=32)
        state["model_config"] = json.dumps(dataclasses.asdict(model))
    else:
        del state[damage]
    torch.save(state, ckpt)
    before = _snapshot(run)
    with pytest.raises(SdfnetError) as e:
        train(load_samples(tiny_dataset), run, model, QUICK, resume=True, progress=False)
    assert str(e.value) == f"{ckpt}: {message}"
    assert _snapshot(run) == before


def _bad_request(tiny_dataset, what):
    """(samples, model, cfg, kw) of a request with one mistake."""
    s, model, cfg, kw = load_samples(tiny_dataset), TINY, QUICK, {}
    if what == "precision":  # TrainConfig refuses it when built: set after, as a caller may
        cfg = dataclasses.replace(QUICK)
        cfg.precision = "fp8"
    elif what == "device":  # a valid name, not here
        if torch.cuda.is_available():
            pytest.skip("this machine has a CUDA GPU")
        cfg = dataclasses.replace(QUICK, device="cuda")
    elif what == "model":
        model = dataclasses.replace(TINY, hidden=16)  # narrower than the decoder's input
    elif what == "no shapes":
        s = SampleSet([], np.zeros((0, 10, 3), np.float32), np.zeros((0, 10), np.float32))
    elif what == "no samples":
        s = SampleSet(s.ids, s.points[:, :0], s.sdf[:, :0])
    elif what == "shapes":
        s = SampleSet(s.ids, s.points, s.sdf[:, :-1])
    elif what == "non-finite":
        s.points[1, 3, 0] = np.inf
    elif what == "resume and force":
        kw = dict(resume=True, force=True)
    return s, model, cfg, kw


@pytest.mark.parametrize("what, message", [
    ("precision", "unknown precision 'fp8'"), ("device", "device 'cuda' requested but torch sees no CUDA GPU"),
    ("model", "bad model config: hidden=16"), ("no shapes", r"no training samples \(0 shapes x 10 samples\)"),
    ("no samples", r"no training samples \(4 shapes x 0 samples\)"), ("shapes", "bad training samples"),
    ("non-finite", "non-finite training sample"), ("resume and force", "not both"),
])
def test_bad_requests_fail_before_anything_is_written(tiny_dataset, tmp_path, what, message):
    samples, model, cfg, kw = _bad_request(tiny_dataset, what)
    with pytest.raises(SdfnetError, match=message) as e:
        train(samples, tmp_path / "parent" / "run", model, cfg, progress=False, **kw)
    assert "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == []  # not even the run folder


def test_step_is_one_adam_step_on_the_clamped_l1_loss():
    """``step`` alone, as tools/bench/train.py calls it: the returned error is the batch's clamped
    L1 sum, and exactly the decoder and the batch's codes moved."""
    from sdfnet.prior.train import step

    torch.manual_seed(0)
    dec, codes = Decoder(TINY), torch.nn.Embedding(5, TINY.latent_dim)
    opt = torch.optim.Adam([*dec.parameters(), codes.weight], lr=1e-3)
    cfg = TrainConfig(samples_per_scene=7, precision="fp32")
    scene, xyz, target = torch.tensor([1, 3]), torch.rand(14, 3), torch.rand(14) * 0.3 - 0.15
    with torch.no_grad():
        pred = dec(codes(scene).repeat_interleave(7, 0), xyz)
    err = (pred.clamp(-0.1, 0.1) - target.clamp(-0.1, 0.1)).abs().sum().item()
    before = codes.weight.detach().clone()
    stats = step(dec, codes, opt, scene, xyz, target, cfg)
    assert stats["err"] == pytest.approx(err, rel=1e-6)
    assert stats["loss"] == pytest.approx(err / 14 + 1e-4 * before[[1, 3]].pow(2).sum().item() / 2, rel=1e-6)
    moved = (codes.weight.detach() != before).any(1).tolist()
    assert moved == [False, True, False, True, False]


def test_curriculum_stages_follow_the_run_and_the_clamp():
    from sdfnet.prior.train import curriculum_stage

    cfg = TrainConfig(epochs=2000, clamp=0.1, curriculum=True)
    # Curriculum DeepSDF's schedule at its own 2000 epochs and clamp 0.1
    got = [curriculum_stage(e, cfg) for e in (0, 199, 200, 599, 600, 999, 1000, 1999)]
    want = [(0.025, 0.0), (0.025, 0.0), (0.01, 0.1), (0.01, 0.1), (0.0025, 0.2), (0.0025, 0.2), (0.0, 0.5), (0.0, 0.5)]
    for (t, h), (wt, wh) in zip(got, want):
        assert t == pytest.approx(wt, rel=1e-12) and h == wh
    half = dataclasses.replace(cfg, epochs=1000, clamp=0.05)  # shares of the run and of the clamp
    assert curriculum_stage(100, half) == pytest.approx((0.005, 0.1))
    assert curriculum_stage(1999, dataclasses.replace(cfg, curriculum=False)) == (0.0, 0.0)


def test_curriculum_loss_ignores_errors_within_the_tolerance_and_weighs_hard_samples():
    from sdfnet.prior.train import data_loss_sum

    target = torch.tensor([0.05, 0.05, -0.05, 0.05, 0.3])
    pred = torch.tensor([0.06, 0.04, -0.02, -0.05, 0.2])  # over, under (hard), under (hard), across (hard), both clamped
    loss, err = data_loss_sum(pred, target, 0.1)
    assert err.item() == pytest.approx(0.01 + 0.01 + 0.03 + 0.10 + 0.0, abs=1e-7)
    assert loss.item() == pytest.approx(err.item(), abs=0)
    loss, err = data_loss_sum(pred, target, 0.1, tolerance=0.02, hard_weight=0.5)
    # within 0.02: the first two cost nothing; the others lose 0.02 and, being hard, weigh 1.5
    assert loss.item() == pytest.approx(1.5 * (0.01 + 0.08), abs=1e-7)
    assert err.item() == pytest.approx(0.15, abs=1e-7)  # the logged error stays the plain clamped L1


def test_curriculum_training_is_finite_logs_the_plain_error_and_changes_the_fit(tiny_dataset, tmp_path):
    samples = load_samples(tiny_dataset)
    cfg = TrainConfig(epochs=40, scenes_per_batch=2, samples_per_scene=256, device="cpu", precision="fp32")
    plain = train(samples, tmp_path / "plain", TINY, cfg, progress=False)
    cur = train(samples, tmp_path / "cur", TINY, dataclasses.replace(cfg, curriculum=True), progress=False)
    assert np.isfinite(cur["final_loss"]) and cur["final_loss"] != plain["final_loss"]
    # the log holds the clamped L1 error itself: the same scale as the plain run's
    assert 0.2 < cur["final_loss"] / plain["final_loss"] < 5
    import json

    assert json.loads((tmp_path / "cur" / "config.json").read_text())["train"]["curriculum"] is True


def test_local_codes_are_read_by_exact_trilinear_interpolation():
    """A grid holding a linear function of its cell centres reads back that function anywhere in
    the cube (trilinear interpolation is exact on linear functions), and the nearest border value
    outside it; the gradient reaches both the local codes and the points."""
    cfg = ModelConfig(latent_dim=8 + 4 * 3 ** 3, hidden=32, layers=2, skip=(1,), local_grid=3, local_features=4)
    dec = Decoder(cfg)
    ax = torch.linspace(-1, 1, 3, dtype=torch.float64)
    x, y, z = torch.meshgrid(ax, ax, ax, indexing="ij")
    grid = torch.stack([x, y, z, 2 * x - y + 0.5 * z], -1).reshape(-1)
    p = torch.rand(500, 3, dtype=torch.float64) * 2 - 1
    want = torch.stack([p[:, 0], p[:, 1], p[:, 2], 2 * p[:, 0] - p[:, 1] + 0.5 * p[:, 2]], -1)
    assert torch.allclose(dec.read_local(grid.expand(500, -1), p), want, atol=1e-12)
    outside = torch.tensor([[3.0, -2.0, 0.25]], dtype=torch.float64)
    assert torch.allclose(dec.read_local(grid[None], outside), torch.tensor([[1.0, -1.0, 0.25, 3.125]],
                                                                             dtype=torch.float64), atol=1e-12)
    code = torch.zeros(1, cfg.latent_dim, requires_grad=True)
    q = torch.zeros(1, 3, requires_grad=True)
    dec(code, q).sum().backward()
    assert code.grad[0, 8:].abs().sum() > 0 and q.grad is not None


def test_a_hybrid_decoder_trains_reloads_and_keeps_its_global_part_first(tiny_dataset, tmp_path):
    cfg = ModelConfig(latent_dim=8 + 2 * 2 ** 3, hidden=64, layers=3, skip=(2,), local_grid=2, local_features=2)
    r = train(load_samples(tiny_dataset), tmp_path, cfg,
              TrainConfig(epochs=30, scenes_per_batch=4, samples_per_scene=256, device="cpu"), progress=False)
    rows = list(csv.DictReader((tmp_path / "log.csv").open()))
    assert np.isfinite(r["final_loss"]) and float(rows[-1]["loss"]) < 0.7 * float(rows[0]["loss"])
    model = TrainedModel.load(tmp_path / "checkpoints" / "latest.pt", "cpu")
    assert model.model_cfg.local_grid == 2 and model.codes.shape[1] == 24
    assert model.decoder.global_dim == 8 and model.decoder.in_dim == 8 + 3 + 6 * cfg.fourier + 2


@pytest.mark.parametrize("grid, latent, message", [(1, 72, "at least 2"), (4, 512, "no global code")])
def test_a_local_grid_that_cannot_work_is_refused_in_one_line(grid, latent, message):
    with pytest.raises(SdfnetError, match=message):
        ModelConfig(latent_dim=latent, local_grid=grid, local_features=8)


def test_resume_of_a_checkpoint_older_than_a_model_field_takes_that_fields_default(tiny_dataset, tmp_path):
    """A run written before ``local_grid`` existed resumes: the field's default (no local grid) is
    what that code did."""
    import json

    samples = load_samples(tiny_dataset)
    cfg = TrainConfig(epochs=2, scenes_per_batch=2, samples_per_scene=256, device="cpu", checkpoint_every=1)
    train(samples, tmp_path, TINY, cfg, progress=False)
    ckpt = tmp_path / "checkpoints" / "latest.pt"
    state = torch.load(ckpt, weights_only=True)
    old = {k: v for k, v in json.loads(state["model_config"]).items() if k not in ("local_grid", "local_features")}
    torch.save({**state, "model_config": json.dumps(old)}, ckpt)
    assert train(samples, tmp_path, TINY, dataclasses.replace(cfg, epochs=3), resume=True, progress=False)["epochs"] == 3
    with pytest.raises(SdfnetError, match="local_grid=0, given .*local_grid=2"):
        train(samples, tmp_path, dataclasses.replace(TINY, latent_dim=8 + 8 * 8, local_grid=2),
              dataclasses.replace(cfg, epochs=4), resume=True, progress=False)
