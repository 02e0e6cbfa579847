"""Question: which model and training settings (Fourier features, width, learning rates, ...) fit held-out shapes best?
Answer (2026-12-14, commit 59fcbc8): no printed comparison was kept in tools/results; the one
tuning result on record from the days this tool was used is Fourier features: two frequencies per
axis cut the demo's training loss 3x and lifted held-out F@1 % from 0.44 to 0.74 (the commit's
``ModelConfig.fourier`` docstring), so ``fourier`` is 2 by default since.

Compare training settings on a sampled dataset: train each, then reconstruct held-out shapes
from one-view scans and print loss, time and F-scores side by side.

    python -m tools.experiments.tune_train DATASET_DIR --epochs 150 --set lr_decoder=5e-4 --set fourier=4 ...

Each --set (comma-separated key=value list) is one configuration; the first run is the baseline.
``--out`` (default /tmp/tune) is a scratch folder for the trained runs, scans and meshes, not a
result; the result is the printed lines, the provenance line first.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from sdfnet.config import ExtractConfig, ScanConfig, train_configs
from sdfnet.data.dataset import load_samples, read_manifest
from sdfnet.io import load_mesh, write_cloud, write_json
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.pipelines.reconstruct import reconstruct
from sdfnet.sensing.scan import scan_mesh, sidecar_path
from sdfnet.prior.train import train
from tools.bench.provenance import header


def parse_set(s: str, preset: str = "small"):
    """``key=value,...`` (values in TOML syntax, e.g. ``hidden=512,skip=[2],lr_codes=1e-3``) on top
    of the preset and TrainConfig defaults, through the same merge as ``sdfnet train``."""
    import tomllib

    overrides = {}
    for kv in filter(None, s.split(",")):
        k, _, v = kv.partition("=")
        overrides.update(tomllib.loads(f"{k.strip()} = {v.strip()}"))
    return train_configs(preset, None, overrides)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.experiments.tune_train",
                                 description="Compare training settings on a sampled dataset.")
    ap.add_argument("dataset")
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--set", action="append", default=None, help="one configuration: key=value,... (repeatable)")
    ap.add_argument("--tests", type=int, default=4, help="held-out shapes reconstructed per configuration")
    ap.add_argument("--out", default="/tmp/tune", help="scratch folder for the runs, scans and meshes")
    args = ap.parse_args(argv)
    samples = load_samples(args.dataset)
    tests = [s for s in read_manifest(args.dataset)["shapes"] if s["split"] == "test"][: args.tests]
    out = Path(args.out)
    print(header(), flush=True)
    for k, s in enumerate(args.set or [""]):
        model, tr = parse_set(f"epochs={args.epochs},{s}")
        run = out / f"run{k}"
        t0 = time.perf_counter()
        r = train(samples, run, model, tr, progress=False, force=True)
        tt = time.perf_counter() - t0
        f1, f2, cd = [], [], []
        for sh in tests:
            gt = load_mesh(Path(args.dataset) / sh["mesh"])
            vp = np.array([1.6, 1.2, 2.0])
            cloud = out / f"{sh['id']}.ply"
            write_cloud(cloud, scan_mesh(gt, vp, ScanConfig()))
            write_json(sidecar_path(cloud), {"viewpoint": vp.tolist()})
            reconstruct(run, cloud, out / f"rec{k}_{sh['id']}.ply", extract_cfg=ExtractConfig(resolution=96), pose="given")
            m = evaluate_meshes(load_mesh(out / f"rec{k}_{sh['id']}.ply"), gt)
            f1.append(m["fscore@0.01"])
            f2.append(m["fscore@0.02"])
            cd.append(m["chamfer_l1"])
        print(f"[{s or 'baseline'}] loss {r['final_loss']:.4f} train {tt:.0f}s | F1 {np.median(f1):.3f} "
              f"F2 {np.median(f2):.3f} CD {np.median(cd):.4f} | F2 per shape {np.round(f2, 2).tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
