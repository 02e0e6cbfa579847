"""Question: does the encoder generalise better when it also learns the decoder's own shapes between the training codes?
Answer (2026-12-16, commit 3c7573e): no. Retrained on the standard run's training views plus 600
decoded in-family code mixtures (13 min), the encoder's proposal alone scored median F@1 % 0.405
on 24 held-out shapes, against 0.426 without the mixtures
(tools/results/encoder/archive/2026-12-16_mixed-codes-encoder.md).

A copy of a run whose encoder is retrained (``EncoderConfig`` defaults, code loss) on the training
shapes' views plus views of meshes decoded from in-family code mixtures, whose codes are known
exactly; then ``python -m tools.bench.encoder`` on the copy tells whether its proposal alone does
better on held-out shapes.

    python -m tools.experiments.encoder_mixed_codes RUN_DIR DATASET_DIR --out RUN_COPY [--mixtures 600]
    python -m tools.bench.encoder RUN_COPY DATASET_DIR --shapes 24 \\
        --rows "proposal+0:init=proposal,iters=0,adapt_iters=0" "default:" \\
        --out tools/results/encoder_mixed_codes/latest

A mixture is ``(1 - a) z_i + a z_j`` for two training shapes of one family, ``a`` uniform in
``MIX_RANGE``, meshed at ``MIX_RESOLUTION``. This tool writes only the run's copy (``--out``); the
result is the bench's markdown.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from sdfnet.prior import encoder as amortised
from sdfnet.config import EncoderConfig, ExtractConfig, ScanConfig
from sdfnet.data.dataset import load_samples
from sdfnet.errors import SdfnetError
from sdfnet.geometry.extract import extract_mesh
from sdfnet.prior.model import LatentField, TrainedModel, encoder_inputs, load_checkpoint, save_checkpoint
from sdfnet.sensing.scan import scan_mesh
from sdfnet.frame import FRAME_BOUNDS
from tools.bench._args import heldout_parser

MIX_RANGE = (0.2, 0.8)
"""Mixing weights: away from either end, so a mixture is a shape between two training shapes."""

MIX_RESOLUTION = 64
"""Grid of the decoded meshes: the encoder sees 512 points of a view, far coarser than a cell."""


def mixtures(model: TrainedModel, count: int, rng: np.random.Generator) -> tuple[torch.Tensor, list[trimesh.Trimesh]]:
    """``count`` in-family code mixtures ``(count, d)`` and their decoded meshes."""
    fam = np.array(model.families)
    codes, meshes = [], []
    while len(codes) < count:
        i = int(rng.integers(len(fam)))
        j = int(rng.choice(np.nonzero(fam == fam[i])[0]))
        if i == j:
            continue
        a = rng.uniform(*MIX_RANGE)
        z = (1 - a) * model.codes[i] + a * model.codes[j]
        try:
            r = extract_mesh(LatentField(model.decoder, z, precision="auto"), FRAME_BOUNDS,
                             ExtractConfig(resolution=MIX_RESOLUTION))
        except SdfnetError:  # a mixture with no surface in the frame: draw another
            continue
        codes.append(z)
        meshes.append(trimesh.Trimesh(r.vertices, r.faces, process=False))
    return torch.stack(codes), meshes


def mesh_views(meshes: list[trimesh.Trimesh], cfg: EncoderConfig, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray]:
    """``prior.encoder.scan_views`` for meshes in memory: ``(points (s, v, p, 3), eyes (s, v, 3))``."""
    pts = np.zeros((len(meshes), cfg.views, cfg.points, 3), np.float32)
    eyes = np.zeros((len(meshes), cfg.views, 3), np.float32)
    for k, mesh in enumerate(meshes):
        for v, eye in enumerate(amortised.training_viewpoints(cfg.views, rng)):
            seen = scan_mesh(mesh, eye, ScanConfig(points=cfg.points, seed=int(rng.integers(2**31))))
            pts[k, v], eyes[k, v] = encoder_inputs(seen, None, cfg.points, rng)[0], eye
    return pts, eyes


def main(argv: list[str] | None = None) -> int:
    ap = heldout_parser("python -m tools.experiments.encoder_mixed_codes", "Retrain a run's encoder on its training "
                        "views plus decoded in-family code mixtures, in a copy of the run.", shapes=None)
    ap.add_argument("--out", required=True, help="the run's copy, with the retrained encoder")
    ap.add_argument("--mixtures", type=int, default=600, choices=range(1, 10_001), metavar="[1, 10000]")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        print(f"{out}: already exists", file=sys.stderr)
        return 2
    shutil.copytree(args.run, out)
    model = TrainedModel.load(out, "cpu")
    cfg, rng, t0 = EncoderConfig(), np.random.default_rng(args.seed), time.perf_counter()
    codes, meshes = mixtures(model, args.mixtures, rng)
    samples = load_samples(Path(args.dataset))
    views, eyes = amortised.scan_views(samples.meshes, cfg, model.train_cfg.seed)
    mv, me = mesh_views(meshes, cfg, rng)
    print(f"{len(meshes)} mixtures meshed and scanned with the training views in {time.perf_counter() - t0:.0f} s")
    model.codes = torch.cat([model.codes, codes])  # the code loss's targets: training codes, then mixtures
    encoder, losses = amortised.fit_encoder(model, samples, torch.from_numpy(np.concatenate([views, mv])),
                                             torch.from_numpy(np.concatenate([eyes, me])), cfg, torch.device("cpu"),
                                             progress=False)
    state = {k: v for k, v in load_checkpoint(out).items() if k != "path"}
    state["encoder"] = {k: t.cpu() for k, t in encoder.state_dict().items()}
    save_checkpoint(out / "checkpoints" / "latest.pt", state)
    print(f"encoder trained: final loss {np.mean(losses[-100:]):.3f}, {time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
