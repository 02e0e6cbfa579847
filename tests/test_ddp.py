"""Data-parallel training: ``torchrun --nproc_per_node=2 -m sdfnet train`` (gloo, CPU) follows the
same trajectory as one process at the same global batch, also across a resume."""

import csv
import dataclasses
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from sdfnet.config import TrainConfig
from sdfnet.data.dataset import load_samples
from sdfnet.config import PRESETS
from sdfnet.prior.model import LatentField
from sdfnet.prior.model import TrainedModel, load_checkpoint
from sdfnet.prior.train import train

pytestmark = pytest.mark.skipif(not torch.distributed.is_available() or not torch.distributed.is_gloo_available(),
                                reason="torch.distributed with gloo is not available")

# 4 training shapes, 3 scenes a batch: batches of 3 and 1 scenes, so the shares are uneven and
# one rank's share of the last batch is empty. No lr milestones: they depend on the run length.
MODEL = dict(latent_dim=8, hidden=64, layers=3, skip=(2,))
TRAIN = dict(scenes_per_batch=3, samples_per_scene=256, device="cpu", threads=1, precision="fp32", checkpoint_every=100,
             lr_milestones=())

# Tolerances. The runs differ only in the order of float32 sums: each rank sums its share of
# the samples, then the all-reduce adds the two partial sums (~1e-7 relative per gradient
# entry; the RNG draws, the clipping and the Adam steps are otherwise the same). Adam divides by
# sqrt(v) + 1e-8, so a relative gradient error d moves an update by about lr * d: over 12 steps
# at lr <= 5e-3 that is ~1e-8 in any weight or code, hence ~1e-8 in the outputs. Measured here:
# outputs and codes differ by <= 2.3e-8, losses only by the 6-digit rounding of log.csv
# (<= 3e-6 relative). The bounds below leave margins of ~4000x and ~30x and still catch real
# bugs: skipping the gradient all-reduce, or averaging gradients where the loss shares need a
# sum, moved the epoch losses by up to 4 % and 3 % in the same setting.
RTOL_LOSS = 1e-4
ATOL_SDF = 1e-4  # frame units; 0.1 % of the clamp band


def _dc(m):
    return m.decoder, m.codes



def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _flags(d: dict) -> list[str]:
    out = []
    for k, v in d.items():
        out += [f"--{k.replace('_', '-')}", ",".join(map(str, v)) if isinstance(v, tuple) else str(v)]
    return out


def _torchrun(dataset, run, epochs: int, *extra: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MASTER_ADDR": "127.0.0.1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
           f"--master_port={_free_port()}", "-m", "sdfnet", "train", str(dataset), "--out", str(run),
           "--epochs", str(epochs), "--no-encoder", *_flags(MODEL), *_flags(TRAIN), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((run / "config.json").read_text())["world_size"] == 2


def _losses(run) -> np.ndarray:
    return np.array([float(r["loss"]) for r in csv.DictReader((run / "log.csv").open())])


def test_two_rank_run_and_resume_match_one_process(tiny_dataset, tmp_path):
    _torchrun(tiny_dataset, tmp_path / "ddp", 3)
    _torchrun(tiny_dataset, tmp_path / "ddp", 6, "--resume")

    threads = torch.get_num_threads()
    try:
        model = dataclasses.replace(PRESETS["small"], **MODEL)
        train(load_samples(tiny_dataset), tmp_path / "one", model, TrainConfig(epochs=6, **TRAIN), progress=False)
    finally:
        torch.set_num_threads(threads)

    a, b = _losses(tmp_path / "one"), _losses(tmp_path / "ddp")
    assert len(a) == len(b) == 6 and a[-1] < a[0]
    np.testing.assert_allclose(b, a, rtol=RTOL_LOSS)

    sa, sb = load_checkpoint(tmp_path / "one"), load_checkpoint(tmp_path / "ddp")
    assert sb["epoch"] == 6
    dec_a, codes_a = _dc(TrainedModel.from_state(sa))
    dec_b, codes_b = _dc(TrainedModel.from_state(sb))
    torch.testing.assert_close(codes_b, codes_a, rtol=0, atol=ATOL_SDF)
    p = np.random.default_rng(0).uniform(-1, 1, (2000, 3))
    for k in range(len(codes_a)):
        np.testing.assert_allclose(LatentField(dec_b, codes_b[k])(p), LatentField(dec_a, codes_a[k])(p),
                                   rtol=0, atol=ATOL_SDF)
    # the same RNG stream: the resumed run continues the single run's batch draws
    assert torch.equal(sa["rng"], sb["rng"])


def test_a_busy_folder_stops_every_rank_with_the_same_message(tiny_dataset, tmp_path):
    """Only rank 0 takes the folder's lock: refused, it must stop rank 1 too, which would
    otherwise wait for it in the first collective until the process group's timeout. The ranks
    are started by hand, not by torchrun: torchrun would kill a waiting rank and hide that."""
    import fcntl

    from conftest import assert_user_error

    run = tmp_path / "busy"
    run.mkdir()
    fd = os.open(run / ".lock", os.O_RDWR | os.O_CREAT)
    try:  # this test process is the other training
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode())
        port = _free_port()
        ranks = [subprocess.Popen([sys.executable, "-m", "sdfnet", "train", str(tiny_dataset), "--out", str(run),
                                   "--epochs", "3", "--no-encoder", *_flags(MODEL), *_flags(TRAIN)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env={**os.environ, "OMP_NUM_THREADS": "1", "MASTER_ADDR": "127.0.0.1",
                                       "MASTER_PORT": str(port), "WORLD_SIZE": "2", "RANK": str(r),
                                       "LOCAL_RANK": str(r)})
                 for r in range(2)]
        try:
            done = [(p, *p.communicate(timeout=90)) for p in ranks]
        finally:
            for p in ranks:
                p.kill()
                p.wait()
    finally:
        os.close(fd)
    for p, stdout, stderr in done:
        assert_user_error(subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr),
                          f"{run} is in use by another training (pid {os.getpid()} on {socket.gethostname()}); "
                          f"wait for it or choose another --out")
    assert sorted(p.name for p in run.iterdir()) == [".lock"]
