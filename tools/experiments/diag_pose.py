"""Question: where does `--pose auto` lose accuracy: in its pose search, or in its objective?
Answer (2026-12-16, commit 0918029): both, about equally. On 18 held-out shapes (the standard
run with its encoder) the searched pose scores median F@1 % 0.573, against 0.844 for the true pose
then the unposed fit (oracle-refit) and 0.791 for the joint fit started at the true pose
(oracle-joint); the search's loss is below the true pose's on 9 of 18 (there the objective is at
fault), and a perfect search alone would reach a median of 0.712 at most (the search ceiling,
commit 994bb93: 0.87x of the pose-given row; tools/results/diag_pose/archive/2026-12-16_drawn-scale.md).
At real sizes (2026-12-24, the 8 worst captures of the pose bench, ``--only``): the size is found
(scale error 0.0 %) but the place is 1-6 % of the object off, and the true pose has the lower
loss on 6 of 8: the search's fault. Results: tools/results/diag_pose/latest.md.

Where `--pose auto` loses accuracy: its own fit against fits that are handed the true pose.

    python -m tools.experiments.diag_pose RUN_DIR DATASET [--shapes 18] [--seed 0] [--only ID,ID] [--drawn-scale]

The same held-out shapes and moves as ``tools/bench/pose.py``'s auto-depth row (room extrinsic,
the floor in view), each reconstructed three ways from the same constraints (up-turned capture
frame, ``pipelines.posed.posed_frame``):

  auto          the posed search and joint fit (``pipelines.posed.pose_search_starts``,
                ``fit.pose.fit_pose`` with the family size prior), as ``reconstruct --pose auto``
                runs its first round (the second, ``fit.pose.second_round``, is not run: what is
                diagnosed is the search it mends)
  oracle-refit  the true pose, then the unposed default fit in the model's frame
                (``fit.latent.initial_code`` and ``fit.latent.fit_latent``: what the pose-given row runs)
  oracle-joint  the true pose, with oracle-refit's code, as the single start of ``fit_pose``

Each row is then adapted and extracted as ``reconstruct_posed`` does (``pipelines.cloud.adapted_mesh``).
Printed per shape: F@1 % (ConvONet's), the pose's scale and yaw errors, its shift error (share
of the object's diagonal) and its constraint loss in capture units on 16384 shared rows (``fit.pose.shared_losses``). A lower
loss at a wrong pose than at the true one is a fault of the objective; a higher one, of the
search. The last line bounds what a better search alone could reach: auto's F@1 % where its
loss is lower, the better of auto's and oracle-refit's elsewhere. A developer's probe: it reaches into
``sdfnet.pipelines``' inner helpers on purpose. Prints its rows on stdout, the provenance line first.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
from tools.bench._args import heldout_parser

VARIANTS = ("auto", "oracle-refit", "oracle-joint")


def _params(code, pose) -> tuple:
    """One start of ``pose.fit_pose``: ``code (d,)`` at ``pose`` (up = identity)."""
    import torch

    def as_t(x):
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=code.device)

    return code[None].detach(), as_t([pose.yaw]), as_t([pose.shift[[0, 2]]]), as_t([np.log(pose.scale)])


def _fit(model, obs, heights, true, variant: str):
    """``(vertices (capture frame), faces, placed Pose (capture frame), loss)`` of one variant."""
    from sdfnet.fit import pose as po
    from sdfnet.pipelines import cloud, posed
    from sdfnet.config import ENCODER_INITS, ExtractConfig, InferConfig
    from sdfnet.fit.constraints import constraint_tensors, build_constraints, prepare_cloud
    from sdfnet.fit.latent import fit_latent, initial_code

    cfg = cloud.resolve_init(dataclasses.replace(InferConfig(), clamp=model.clamp), model)
    decoder, (codes, families) = model.decoder, model.start_codes(cfg.family)
    points, _ = prepare_cloud(obs.points, cfg, "capture")  # not `cloud`: that is the pipelines module
    frame = posed.posed_frame(points, obs.viewpoint, obs.up, obs.floor, heights, obs.empty, "capture")
    cons = build_constraints(frame.points, frame.viewpoint, cfg, empty=frame.empty)
    if variant == "auto":
        starts = posed.pose_search_starts(model, cons, frame, cfg)
        prior_of = posed.size_prior_of(model, frame.unit * posed.INPUT_METRES[cfg.units])
        code, pose, _ = po.fit_pose(decoder, cons, frame.floor, starts, 1.0, po.posed_fit_config(cfg),
                                    prior_of=prior_of)
    else:
        m = true.matrix()  # model -> room; the up-turned frame is turn @ room / unit
        pose = po.Pose(true.yaw, frame.turn @ m[:3, 3] / frame.unit, true.scale / frame.unit)
        inv = np.linalg.inv(pose.matrix())
        model_cons = po.to_model_constraints(cons, pose)
        eye = inv[:3, :3] @ frame.viewpoint + inv[:3, 3]
        proposal = model.propose([frame.points @ inv[:3, :3].T + inv[:3, 3]], [eye], cfg.seed) \
            if cfg.init in ENCODER_INITS else None
        code, _ = fit_latent(decoder, model_cons, initial_code(decoder, codes, model_cons, cfg, families, proposal), cfg)
        if variant == "oracle-joint":
            code, pose, _ = po.fit_pose(decoder, cons, frame.floor, _params(code, pose), 1.0,
                                        dataclasses.replace(po.posed_fit_config(cfg), starts=1))
    loss = float(po.shared_losses(decoder, list(_params(code, pose)), *constraint_tensors(cons, code.device), 16384, frame.floor,
                                   po.capture_cfg(cfg, 1.0), cfg.seed + 5)[0])
    res, _ = cloud.adapted_mesh(decoder, code, po.to_model_constraints(cons, pose), cfg, ExtractConfig(), {})
    placed = frame.place(pose)
    return placed.to_capture(res.vertices), res.faces, placed, loss


def main(argv: list[str] | None = None) -> int:
    ap = heldout_parser("python -m tools.experiments.diag_pose", "Where `--pose auto` loses accuracy: its own fit "
                        "against fits that are handed the true pose.")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random moves (tools.bench.pose's)")
    ap.add_argument("--only", default="", help="comma-separated shape ids of the picked shapes to run ('': all)")
    ap.add_argument("--drawn-scale", action="store_true", help="as tools.bench.pose: a drawn scale, not the real size")
    a = ap.parse_args(argv)
    import trimesh

    from sdfnet.bench.sweep import pick_shapes, viewpoints
    from sdfnet.config import BenchConfig, CaptureConfig, ScanConfig
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh
    from sdfnet.eval.metrics import evaluate_meshes
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.posed import start_heights
    from sdfnet.sensing.scan import scan_depth
    from sdfnet.sensing.segment import observe_posed
    from tools.bench.pose import moved
    from tools.bench.provenance import header

    model = TrainedModel.load(a.run, "auto")
    root = Path(a.dataset)
    shapes = pick_shapes([s for s in read_manifest(root)["shapes"] if s["split"] == "test"], a.shapes)
    heights, rng = start_heights(model), np.random.default_rng(a.seed)
    rows = {v: [] for v in VARIANTS}
    print(header(), flush=True)
    only = set(filter(None, a.only.split(",")))
    for shape in shapes:
        # drawn in tools.bench.pose's order, so the moves are its moves
        true, _ = moved(rng, None if a.drawn_scale else shape.get("metres_per_unit"))
        if only and shape["id"] not in only:
            continue
        gt = load_mesh(root / shape["mesh"])
        moved_gt = trimesh.Trimesh(true.to_capture(gt.vertices), gt.faces, process=False)
        depth, cam = scan_depth(moved_gt, true.to_capture(viewpoints(1)[0][None])[0],
                                ScanConfig(floor=True, seed=BenchConfig.seed))
        obs = observe_posed(depth, cam, CaptureConfig(), None, shape["id"])
        diagonal = float(np.linalg.norm(moved_gt.extents))
        line = [f"{shape['id']:<12}"]
        for variant in VARIANTS:
            v, f, placed, loss = _fit(model, obs, heights, true, variant)
            score = evaluate_meshes(trimesh.Trimesh(v, f, process=False), moved_gt)["fscore@0.01"]
            yaw = np.degrees((placed.yaw - true.yaw + np.pi) % (2 * np.pi) - np.pi)
            shift = np.linalg.norm(placed.to_capture(np.zeros((1, 3)))[0] - true.to_capture(np.zeros((1, 3)))[0])
            rows[variant].append((score, abs(placed.scale / true.scale - 1), loss))
            line.append(f"{variant} F {score:.3f} scale {100 * (placed.scale / true.scale - 1):+.0f}% yaw {yaw:+.0f} "
                        f"shift {100 * shift / diagonal:.0f}% loss {1e3 * loss:.3f}e-3")
        print("  ".join(line), flush=True)
    for variant, r in rows.items():
        arr = np.array(r)
        print(f"{variant:<13} median F@1 % {np.median(arr[:, 0]):.3f}  scale error {100 * np.median(arr[:, 1]):.1f} %")
    auto, joint = np.array(rows["auto"]), np.array(rows["oracle-joint"])
    objective = auto[:, 2] < joint[:, 2]
    print(f"auto's loss below the true pose's (oracle-joint): {int(objective.sum())} of {len(auto)}")
    # a perfect search reaches the true pose wherever that pose has the lower loss; where the
    # objective prefers auto's pose, auto's fit stands
    refit = np.array(rows["oracle-refit"])
    ceiling = np.where(objective, auto[:, 0], np.maximum(auto[:, 0], refit[:, 0]))
    print(f"search ceiling (auto where its loss is lower, else the better of auto and oracle-refit): "
          f"median F@1 % {np.median(ceiling):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
