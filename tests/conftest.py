"""Shared fixtures: a tiny real dataset, sampled with libigl, and a tiny trained run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# The suite must not depend on what else the machine runs: beside other work the auto thread policy
# (sdfnet.runtime) would train the fixtures on fewer threads, which sum in another order and fit
# other codes. test_runtime drives the policy itself on a scripted run queue.
os.environ.setdefault("SDFNET_THREADS", "torch")

if not os.environ.get("DISPLAY"):  # headless: VTK's EGL window, no X server needed
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    from sdfnet.config import SampleConfig
    from sdfnet.config import Recipe
    from sdfnet.data.dataset import generate_dataset, sample_dataset

    out = tmp_path_factory.mktemp("data")
    recipe = Recipe(families={"chair": 3, "mug": 3}, seed=3, test_fraction=0.34, segments=24,
                    sampling=SampleConfig(points=4000, surface_points=2000))
    generate_dataset(recipe, out)
    sample_dataset(out, workers=1)
    return out


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset, tmp_path_factory) -> Path:
    from sdfnet.config import ModelConfig, TrainConfig
    from sdfnet.data.dataset import load_samples
    from sdfnet.prior.train import train

    out = tmp_path_factory.mktemp("run")
    train(load_samples(tiny_dataset), out, ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,)),
          TrainConfig(epochs=40, scenes_per_batch=4, samples_per_scene=512, device="cpu", checkpoint_every=20),
          progress=False)
    return out


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m sdfnet ARGS`` and capture its output."""
    return subprocess.run([sys.executable, "-m", "sdfnet", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def assert_user_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit 2, one line on stderr starting ``sdfnet: error:``, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("sdfnet: error:"), proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def png_is_not_blank(path: Path) -> bool:
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return img.std() > 5 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20
