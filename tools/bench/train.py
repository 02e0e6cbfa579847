"""Training throughput against this machine's matmul roofline, in one run (about 1-2 minutes).

    python -m tools.bench.train                 # markdown tables on stdout (provenance line first)
    python -m tools.bench.train --threads 1 --compile

1. Roofline: median GFLOP/s of torch's 8192x512 @ 512x512 matmul, fp32 and bf16.
2. The real loop: ``sdfnet.prior.train.train`` on synthetic in-memory samples (16 shapes x 20 000
   random points/sdf) with the 'small' and 'deepsdf' presets at TrainConfig's batch, fp32 at
   each thread count, then bf16 autocast at the faster one; samples/s is the median over the
   epochs after the first. Achieved FLOP/s counts 6 x parameters per sample (forward 2,
   backward 4), as a fraction of the matmul roofline of the same precision and thread count.
3. Data loading: one batch's gather (index draw + row gather of points/sdf, as the trainer does
   it with ``sdfnet.prior.train.gather_samples``, and the former advanced indexing in brackets) as a fraction of the loop's step time.
4. Variants on a harness that runs the trainer's own step (``sdfnet.prior.train.step``: forward,
   clamped L1 + code prior, backward, clip, Adam) on batches gathered as the trainer does:
   batch layout and size, fused Adam, bf16 autocast, the cost of dropout and weight norm,
   torch.compile (--compile). Each variant alternates step by step with its baseline (this
   machine is shared, so load drifts); read the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sdfnet.config import PRESETS, ModelConfig, TrainConfig
from sdfnet.data.dataset import SampleSet
from sdfnet.prior.model import Decoder, autocast_for
from sdfnet.prior.train import gather_samples, step, train
from tools.bench.provenance import header

SHAPES, PER_SHAPE = 16, 20_000


def synthetic_samples(seed: int = 0) -> SampleSet:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (SHAPES, PER_SHAPE, 3)).astype(np.float32)
    sdf = (np.linalg.norm(pts, axis=-1) - rng.uniform(0.3, 0.8, (SHAPES, 1))).astype(np.float32)
    return SampleSet([f"s{i:02d}" for i in range(SHAPES)], pts, sdf)


def median_time(fn, reps: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def matmul_gflops(dtype: torch.dtype, reps: int = 9) -> float:
    a, b = torch.randn(8192, 512, dtype=dtype), torch.randn(512, 512, dtype=dtype)
    return 2 * 8192 * 512 * 512 / median_time(lambda: a @ b, reps, warmup=2) / 1e9


def n_params(cfg: ModelConfig) -> int:
    return sum(p.numel() for p in Decoder(cfg).parameters())


def loop_samples_per_s(samples: SampleSet, model: ModelConfig, cfg: TrainConfig) -> float:
    """The real training loop: median samples/s of the epochs after the first."""
    with tempfile.TemporaryDirectory() as tmp:
        train(samples, tmp, model, cfg, progress=False)
        import csv

        rows = list(csv.DictReader((Path(tmp) / "log.csv").open()))
    return statistics.median(float(r["samples_per_s"]) for r in rows[1:])


class Step:
    """The trainer's own step (``sdfnet.prior.train.step``) on a batch drawn and gathered as the trainer
    does, for variants the loop has no switch for."""

    def __init__(self, samples: SampleSet, model: ModelConfig, B: int, M: int, bf16: bool = False,
                 compile: bool = False, fused: bool = False):
        torch.manual_seed(0)
        # TrainConfig's loss, prior, clip and lrs; the code prior at full weight (past its warm-up)
        self.cfg = TrainConfig(samples_per_scene=M, precision="bf16" if bf16 else "fp32")
        self.n_per = samples.sdf.shape[1]
        self.table = torch.cat([torch.from_numpy(samples.points), torch.from_numpy(samples.sdf)[..., None]],
                               -1).reshape(-1, 4)
        self.decoder = Decoder(model).train()
        self.fwd = torch.compile(self.decoder) if compile else self.decoder
        self.codes = torch.nn.Embedding(len(samples.ids), model.latent_dim)
        torch.nn.init.normal_(self.codes.weight, 0.0, self.cfg.code_init_std)
        self.opt = torch.optim.Adam([{"params": self.decoder.parameters(), "lr": self.cfg.lr_decoder},
                                     {"params": self.codes.parameters(), "lr": self.cfg.lr_codes}],
                                    fused=fused or None)
        self.autocast = autocast_for(torch.device("cpu"), self.cfg.precision)
        self.B, self.M = B, M
        self.gen = torch.Generator().manual_seed(0)

    def __call__(self) -> None:
        scene = torch.randperm(len(self.codes.weight), generator=self.gen)[:self.B]
        idx = torch.randint(self.n_per, (self.B, self.M), generator=self.gen)
        xyz, target = gather_samples(self.table, scene, idx, self.n_per)
        step(self.fwd, self.codes, self.opt, scene, xyz, target, self.cfg, autocast=self.autocast)


def alternate(a: Step, b: Step, reps: int) -> tuple[float, float]:
    """Samples/s of ``a`` and ``b``, timed in alternation. The best of ``reps`` steps each: load
    from other processes only ever adds time, so the minimum is the least disturbed estimate."""
    a(), b()
    ta, tb = [], []
    for _ in range(reps):
        for fn, ts in ((a, ta), (b, tb)):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return a.B * a.M / min(ta), b.B * b.M / min(tb)


def gather_times(samples: SampleSet, B: int, M: int) -> tuple[float, float]:
    """Seconds per batch: the trainer's gather, and the former advanced indexing."""
    n_per = samples.sdf.shape[1]
    table = torch.cat([torch.from_numpy(samples.points), torch.from_numpy(samples.sdf)[..., None]], -1).reshape(-1, 4)
    points, sdf = torch.from_numpy(samples.points), torch.from_numpy(samples.sdf)
    gen = torch.Generator().manual_seed(0)
    scene = torch.randperm(len(samples.ids), generator=gen)[:B]

    def new():
        gather_samples(table, scene, torch.randint(n_per, (B, M), generator=gen), n_per)

    def old():
        idx = torch.randint(n_per, (B, M), generator=gen)
        points[scene[:, None], idx].reshape(-1, 3), sdf[scene[:, None], idx].reshape(-1)

    return median_time(new, 25, 3), median_time(old, 25, 3)


def with_precision(cfg: TrainConfig, precision: str) -> TrainConfig:
    """``cfg`` with the trainer's precision switch."""
    return dataclasses.replace(cfg, precision=precision)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.train", description=__doc__.split("\n")[0])
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts (default: 1,2)")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile (adds ~20-60 s of compilation)")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    t_start = time.perf_counter()
    samples = synthetic_samples()
    base = TrainConfig(device="cpu", epochs=4, checkpoint_every=10_000, lr_milestones=())
    B, M = base.scenes_per_batch, base.samples_per_scene
    flop = {name: 6 * n_params(cfg) for name, cfg in PRESETS.items()}

    print(f"{header()}\n")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} default threads, "
          f"{SHAPES} synthetic shapes x {PER_SHAPE} samples, TrainConfig batch {B} x {M}\n")
    roof = {}
    print("| threads | fp32 matmul GFLOP/s | bf16 matmul GFLOP/s |\n|---|---|---|")
    for t in threads:
        torch.set_num_threads(t)
        roof[t, "fp32"], roof[t, "bf16"] = matmul_gflops(torch.float32), matmul_gflops(torch.bfloat16)
        print(f"| {t} | {roof[t, 'fp32']:.0f} | {roof[t, 'bf16']:.0f} |")

    print("\nThe real loop, sdfnet.train.train (fraction of the matmul roofline of the same precision "
          "and thread count; data share = gather / step time)\n")
    print("| preset | precision | threads | params | MFLOP/sample | samples/s | GFLOP/s | of roofline "
          "| gather ms (old way) | data share |\n|---|---|---|---|---|---|---|---|---|---|")
    loop, g_new, g_old = {}, {}, {}
    for t in threads:
        torch.set_num_threads(t)
        g_new[t], g_old[t] = gather_times(samples, B, M)

    def loop_row(name: str, prec: str, t: int) -> None:
        torch.set_num_threads(t)
        cfg = with_precision(dataclasses.replace(base, threads=t), prec)
        sps = loop[name, prec, t] = loop_samples_per_s(samples, PRESETS[name], cfg)
        print(f"| {name} | {prec} | {t} | {flop[name] // 6 / 1e6:.2f} M | {flop[name] / 1e6:.1f} | {sps:,.0f} | "
              f"{sps * flop[name] / 1e9:.0f} | {sps * flop[name] / 1e9 / roof[t, prec]:.0%} | "
              f"{g_new[t] * 1e3:.2f} ({g_old[t] * 1e3:.2f}) | {g_new[t] * sps / (B * M):.2%} |")

    for name in ("small", "deepsdf"):
        for t in threads:
            loop_row(name, "fp32", t)
    t = max(threads, key=lambda k: loop["small", "fp32", k])  # the faster thread count here
    for name in ("small", "deepsdf"):
        loop_row(name, "bf16", t)

    torch.set_num_threads(t)
    print(f"\nVariants on the step harness ({t} thread{'s' if t > 1 else ''}): each is timed in alternation "
          f"with its baseline (best of several steps), so load from other processes cancels in the ratio\n")
    print("| preset | variant | samples/s | baseline samples/s | speed-up |\n|---|---|---|---|---|")
    variants = [
        ("small", f"layout {2 * B}x{M // 2}", dict(B=2 * B, M=M // 2)),
        ("small", f"layout {B // 2}x{2 * M}", dict(B=B // 2, M=2 * M)),
        ("small", f"batch {B}x{4 * M} (4x)", dict(M=4 * M)),
        ("small", f"batch {B}x{M // 4} (1/4)", dict(M=M // 4)),
        ("small", "Adam fused=True", dict(fused=True)),
        ("small", "bf16 autocast", dict(bf16=True)),
        ("deepsdf", "Adam fused=True", dict(fused=True)),
        ("deepsdf", "dropout 0 (preset: 0.2)", dict(model=dict(dropout=0.0))),
        ("deepsdf", "weight norm off", dict(model=dict(weight_norm=False))),
        ("deepsdf", "bf16 autocast", dict(bf16=True)),
        ("deepsdf", "bf16 autocast, dropout 0", dict(bf16=True, model=dict(dropout=0.0))),
    ]
    if args.compile:
        variants.insert(6, ("small", "torch.compile(decoder)", dict(compile=True)))
    for name, label, v in variants:
        v = dict(v)
        base_step = Step(samples, PRESETS[name], B, M)
        step = Step(samples, dataclasses.replace(PRESETS[name], **v.pop("model", {})), v.pop("B", B), v.pop("M", M), **v)
        t0 = time.perf_counter()
        step()  # warm-up (and compilation)
        extra = f" (compile {time.perf_counter() - t0:.0f} s)" if step.fwd is not step.decoder else ""
        base_sps, sps = alternate(base_step, step, reps=8 if name == "small" else 5)
        print(f"| {name} | {label}{extra} | {sps:,.0f} | {base_sps:,.0f} | {sps / base_sps:.2f}x |")
    print("\nchannels_last: irrelevant here (a memory format for 4-d conv tensors; the decoder is an MLP on (n, c) matrices).")
    print(f"total {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
