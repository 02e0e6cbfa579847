"""Reconstruction benchmark: our default against the DeepSDF protocol, and sparse against dense
extraction, on held-out shapes scanned from one viewpoint.

    python -m tools.bench.reconstruct RUN_DIR DATASET_DIR [--shapes 3]

Prints (markdown on stdout, the provenance line first), in one run: time and error of (a) our
default (InferConfig / ExtractConfig defaults) on ``--shapes`` held-out shapes (round-robin over
the families), with each fitted code's sparse 256^3 query fraction, (b) the full DeepSDF protocol
(800 iterations x 8000 samples, lr 5e-3, dense 256^3) on the first, and the speed-up; then sparse
vs dense extraction at 256^3 for the first shape's fitted code: decoder queries, seconds, and the
largest vertex difference.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from sdfnet.bench.sweep import pick_shapes
from sdfnet.config import ExtractConfig, InferConfig, ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.geometry.extract import extract_mesh
from sdfnet.io import load_mesh
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.prior.model import TrainedModel
from sdfnet.pipelines.cloud import deepsdf_protocol, reconstruct_cloud
from sdfnet.sensing.scan import scan_mesh
from sdfnet.frame import FRAME_BOUNDS
from tools.bench.provenance import header
from tools.bench._args import heldout_parser


def main(argv: list[str] | None = None) -> int:
    ap = heldout_parser("python -m tools.bench.reconstruct", __doc__.splitlines()[0], 3)
    ap.add_argument("--viewpoint", default="1.6,1.2,2.0")
    args = ap.parse_args(argv)
    vp = np.array([float(x) for x in args.viewpoint.split(",")])
    model = TrainedModel.load(args.run, "cpu")
    tests = pick_shapes([s for s in read_manifest(args.dataset)["shapes"] if s["split"] == "test"], args.shapes)
    rows, first_code, ratios = [], None, []
    for k, shape in enumerate(tests):
        gt = load_mesh(Path(args.dataset) / shape["mesh"])
        cloud = scan_mesh(gt, vp, ScanConfig())
        t0 = time.perf_counter()
        res, info = reconstruct_cloud(model, cloud, vp, InferConfig(), ExtractConfig())
        sec = time.perf_counter() - t0
        m = evaluate_meshes(trimesh.Trimesh(res.vertices, res.faces), gt, iou=False)
        rows.append(("ours (default)", shape["id"], sec, m["chamfer_l1"], m["fscore@0.01"], res.queries))
        r256 = extract_mesh(model.field(torch.as_tensor(info["code"])), FRAME_BOUNDS, ExtractConfig(resolution=256))
        ratios.append(r256.queries / r256.dense_queries)
        if k == 0:
            first_code, first_sparse = info["code"], r256
            di, de = deepsdf_protocol()
            t0 = time.perf_counter()
            res, _ = reconstruct_cloud(model, cloud, vp, di, de)
            dsec = time.perf_counter() - t0
            m = evaluate_meshes(trimesh.Trimesh(res.vertices, res.faces), gt, iou=False)
            rows.append(("DeepSDF protocol", shape["id"], dsec, m["chamfer_l1"], m["fscore@0.01"], res.queries))
        print(f"  {shape['id']} done", flush=True)
    print(f"\n{header()}")
    print("\n| method | shape | seconds | Chamfer-L1 | F@1% | extraction queries |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.4f} | {r[4]:.3f} | {r[5]:,} |")
    ours = [r for r in rows if r[0].startswith("ours")]
    print(f"\nours, median over {len(ours)} shapes: {np.median([r[2] for r in ours]):.2f} s, Chamfer-L1 "
          f"{np.median([r[3] for r in ours]):.4f}, F@1% {np.median([r[4] for r in ours]):.3f}; sparse 256^3 "
          f"queries / dense: median {np.median(ratios):.2%}, max {max(ratios):.2%}")
    ours0 = ours[0]
    deep = next(r for r in rows if r[0].startswith("DeepSDF"))
    print(f"\nspeed-up on {deep[1]}: {deep[2] / ours0[2]:.1f}x; Chamfer-L1 ours / DeepSDF protocol = "
          f"{ours0[3] / deep[3]:.2f}")
    field = model.field(torch.as_tensor(first_code))
    d = extract_mesh(field, FRAME_BOUNDS, ExtractConfig(resolution=256, method="dense"))
    s = first_sparse  # the same code, grid and clean-up: compare the meshes the default writes
    same = d.faces.shape == s.faces.shape and np.array_equal(d.faces, s.faces)
    diff = np.abs(d.vertices - s.vertices).max() if same else float("nan")
    print(f"\nextraction at 256^3 of {tests[0]['id']}'s fitted code: dense {d.queries:,} queries {d.seconds:.1f} s; "
          f"sparse {s.queries:,} queries ({s.queries / d.queries:.2%}) {s.seconds:.2f} s; "
          f"{d.seconds / s.seconds:.1f}x less time; same faces: {same}; max vertex difference {diff:.2e} "
          f"(diagonal {np.linalg.norm(FRAME_BOUNDS[1] - FRAME_BOUNDS[0]):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
