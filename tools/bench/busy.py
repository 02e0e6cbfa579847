"""Speed on a busy machine: a reconstruction and a training epoch, alone and beside one or two
other trainings, under several CPU threading policies (about 5 minutes on 2 cores).

    python -m tools.bench.busy                    # markdown table on stdout
    python -m tools.bench.busy --out tools/results/busy/latest.md

Every measurement runs in a fresh process (OpenMP reads its wait policy when torch loads), and
the background trainings run under the same policy as the measured process: that is the real
situation, several sdfnet processes with the same defaults. Policies:

- ``torch``: torch's own defaults (one intra-op thread per core, libgomp's spinning waits): what
  sdfnet did before it chose its own.
- ``passive``: as many threads, but ``OMP_WAIT_POLICY=PASSIVE`` (idle threads sleep at once).
- ``one``: one intra-op thread.
- ``spin=N``: ``GOMP_SPINCOUNT=N`` (libgomp spins N times before a waiting thread sleeps).
- ``sdfnet``: whatever sdfnet's runtime picks by itself (``sdfnet.runtime``).

Results: ``tools/results/busy/latest.md``.

Run it on an otherwise idle machine: it makes its own load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tools.bench.provenance import titled

ROOT = Path(__file__).resolve().parents[2]
"""The repository root: the children run ``python -m tools.bench.busy`` there."""
POLICIES = ("torch", "passive", "one", "sdfnet")
LOADS = (0, 1, 2)
SETTLE_S = 4.0
"""Seconds the background trainings get to import torch and reach their loop before timing."""


def policy_env(policy: str) -> dict[str, str]:
    """The environment a process of ``policy`` starts with (before torch is imported)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "SDFNET_THREADS")}
    env["PYTHONPATH"] = str(ROOT)
    if policy == "torch":
        env["SDFNET_THREADS"] = "torch"  # sdfnet.runtime leaves torch and OpenMP alone
    elif policy == "passive":
        env.update(SDFNET_THREADS="torch", OMP_WAIT_POLICY="PASSIVE")
    elif policy == "one":
        env.update(SDFNET_THREADS="torch", OMP_NUM_THREADS="1")
    elif policy.startswith("spin="):  # libgomp spins this many times before it sleeps
        env.update(SDFNET_THREADS="torch", GOMP_SPINCOUNT=policy.split("=")[1])
    return env


# --- what a child process runs -----------------------------------------------------------------

def synthetic_samples(shapes: int = 48, per_shape: int = 20_000):
    import numpy as np

    from sdfnet.data.dataset import SampleSet

    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (shapes, per_shape, 3)).astype(np.float32)
    sdf = (np.linalg.norm(pts, axis=-1) - rng.uniform(0.3, 0.8, (shapes, 1))).astype(np.float32)
    return SampleSet([f"s_{i:03d}" for i in range(shapes)], pts, sdf)


def child(work: str, workdir: Path, epochs: int) -> None:
    """Run one workload and print its seconds as JSON (``forever``: train until killed)."""
    from sdfnet.config import PRESETS, ExtractConfig, InferConfig, TrainConfig
    from sdfnet.prior.train import train

    if work == "reconstruct":
        from sdfnet.pipelines.reconstruct import reconstruct

        t0 = time.perf_counter()
        reconstruct(workdir / "run", workdir / "scan.ply", workdir / f"rec-{os.getpid()}.ply",
                    infer_cfg=InferConfig(iters=100, patience=0), extract_cfg=ExtractConfig(resolution=96),
                    device="cpu", pose="given")
        print(json.dumps({"seconds": time.perf_counter() - t0}))
        return
    samples = synthetic_samples()
    out = Path(tempfile.mkdtemp(prefix="busy-", dir=workdir))
    n = 10**7 if work == "forever" else epochs
    train(samples, out, PRESETS["small"], TrainConfig(epochs=n, device="cpu", checkpoint_every=10**6),
          progress=False)
    rows = (out / "log.csv").read_text().splitlines()[1:]
    per_epoch = [float(r.split(",")[2]) for r in rows[1:]]  # the first epoch warms up
    print(json.dumps({"seconds": statistics.median(per_epoch)}))


# --- the driver ----------------------------------------------------------------------------------

def prepare(workdir: Path) -> None:
    """A small trained run and a scan of a held-out shape to reconstruct (not timed)."""
    from sdfnet.config import PRESETS, Recipe, SampleConfig, TrainConfig
    from sdfnet.data.dataset import generate_dataset, load_samples, read_manifest, sample_dataset
    from sdfnet.sensing.scan import scan_file
    from sdfnet.prior.train import train

    data = workdir / "data"
    generate_dataset(Recipe(families={"chair": 4, "mug": 4}, segments=24,
                            sampling=SampleConfig(points=8000, surface_points=2000)), data)
    sample_dataset(data, workers=1)
    train(load_samples(data), workdir / "run", PRESETS["small"], TrainConfig(epochs=30, device="cpu"),
          progress=False)
    test = next(s for s in read_manifest(data)["shapes"] if s["split"] == "test")
    scan_file(data / test["mesh"], (1.6, 1.2, 2.0), workdir / "scan.ply")


def measure(work: str, policy: str, load: int, workdir: Path, epochs: int) -> float:
    """Seconds of ``work`` under ``policy`` beside ``load`` background trainings."""
    env = policy_env(policy)
    cmd = [sys.executable, "-m", "tools.bench.busy", "--child", "--workdir", str(workdir), "--epochs", str(epochs)]
    background = [subprocess.Popen(cmd + ["--work", "forever"], env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL) for _ in range(load)]
    try:
        if background:
            time.sleep(SETTLE_S)
        p = subprocess.run(cmd + ["--work", work], env=env, cwd=ROOT, capture_output=True, text=True, timeout=1800)
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        return json.loads(p.stdout.strip().splitlines()[-1])["seconds"]
    finally:
        for b in background:
            b.kill()
            b.wait()


def table(results: dict, policies=POLICIES) -> str:
    lines = ["| policy | reconstruct alone | beside 1 | beside 2 | epoch alone | beside 1 | beside 2 |",
             "|---|---|---|---|---|---|---|"]
    for policy in policies:
        cells = []
        for work in ("reconstruct", "epoch"):
            alone = results.get((work, policy, 0))
            for load in LOADS:
                t = results.get((work, policy, load))
                if t is None:
                    cells.append("–")
                elif load == 0:
                    cells.append(f"{t:.3g} s")
                else:
                    cells.append(f"{t:.3g} s ({t / alone:.1f}x)")
        lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int | None:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.busy", description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the markdown table to this file (e.g. tools/results/busy/latest.md)")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--loads", default="0,1,2", help="numbers of background trainings")
    ap.add_argument("--epochs", type=int, default=12, help="epochs per timed training (median per epoch)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", help=argparse.SUPPRESS)
    ap.add_argument("--workdir", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args.work, Path(args.workdir), args.epochs)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        prepare(workdir)
        for policy in args.policies.split(","):
            for work in ("reconstruct", "epoch"):
                for load in map(int, args.loads.split(",")):
                    results[(work, policy, load)] = t = measure(work, policy, load, workdir, args.epochs)
                    print(f"{policy:8s} {work:11s} beside {load}: {t:.3f} s", file=sys.stderr, flush=True)
    text = titled(f"cores: {os.cpu_count()}, load average before: {os.getloadavg()[0]:.2f}\n\n"
                  f"{table(results, args.policies.split(','))}\n")
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
