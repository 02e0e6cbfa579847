"""Compare training settings on a sampled dataset: train each, then reconstruct held-out shapes
from one-view scans and print loss, time and F-scores side by side.

    python tools/tune_train.py DATASET_DIR --epochs 150 --set lr_decoder=5e-4 --set fourier=4 ...
Each --set (comma-separated key=value list) is one configuration; the first run is the baseline.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sdfnet.config import ExtractConfig, ScanConfig, train_configs
from sdfnet.data import load_samples, read_manifest
from sdfnet.files import load_mesh, write_cloud, write_json
from sdfnet.metrics import evaluate_meshes
from sdfnet.pipeline import reconstruct
from sdfnet.scan import scan_mesh, sidecar_path
from sdfnet.train import train


def parse_set(s: str, preset: str = "small"):
    """``key=value,...`` (values in TOML syntax, e.g. ``hidden=512,skip=[2],lr_codes=1e-3``) on top
    of the preset and TrainConfig defaults, through the same merge as ``sdfnet train``."""
    import tomllib

    overrides = {}
    for kv in filter(None, s.split(",")):
        k, _, v = kv.partition("=")
        overrides.update(tomllib.loads(f"{k.strip()} = {v.strip()}"))
    return train_configs(preset, None, overrides)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--set", action="append", default=None)
    ap.add_argument("--tests", type=int, default=4)
    ap.add_argument("--out", default="/tmp/tune")
    args = ap.parse_args()
    samples = load_samples(args.dataset)
    tests = [s for s in read_manifest(args.dataset)["shapes"] if s["split"] == "test"][: args.tests]
    out = Path(args.out)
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
            reconstruct(run, cloud, out / f"rec{k}_{sh['id']}.ply", extract_cfg=ExtractConfig(resolution=96))
            m = evaluate_meshes(load_mesh(out / f"rec{k}_{sh['id']}.ply"), gt)
            f1.append(m["fscore@0.01"]); f2.append(m["fscore@0.02"]); cd.append(m["chamfer_l1"])
        print(f"[{s or 'baseline'}] loss {r['final_loss']:.4f} train {tt:.0f}s | F1 {np.median(f1):.3f} "
              f"F2 {np.median(f2):.3f} CD {np.median(cd):.4f} | F2 per shape {np.round(f2, 2).tolist()}", flush=True)


if __name__ == "__main__":
    main()
