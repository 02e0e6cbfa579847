"""End-to-end functions the CLI verbs wrap: reconstruct a cloud with a trained run, and the demo.

Imports every stage; only the CLI and the benchmark import it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sdfnet.config import ENCODER_INITS, CaptureConfig, DemoConfig, ExtractConfig, InferConfig
from sdfnet.adapt import adapt_decoder
from sdfnet.capture import Camera, read_camera, read_depth, up_rotation
from sdfnet.errors import SdfnetError
from sdfnet.extract import extract_mesh
from sdfnet.files import MESH_SUFFIXES, check_outputs, check_suffix, load_cloud, load_mesh, versions, write_json, write_mesh
from sdfnet.evidence import EmptyRays, object_mask, observe, other_objects_warning
from sdfnet.segment import observe_posed
from sdfnet.infer import Constraints, build_constraints, check_viewpoint, fit_latent, initial_code, prepare_cloud
from sdfnet.model import Decoder, LatentField, TrainedModel, autocast_for
from sdfnet.runtime import adapt_cpu_threads
from sdfnet.scan import read_viewpoint, sidecar_path
from sdfnet.shapes import FRAME_BOUNDS


def deepsdf_protocol() -> tuple[InferConfig, ExtractConfig]:
    """DeepSDF's reconstruct.py: 800 Adam iterations x 8000 samples, lr 5e-3 dropped x0.1 at 400,
    code init N(0, 0.01^2), no early stop; dense 256^3 grid."""
    return (InferConfig(iters=800, lr=5e-3, lr_drop_at=0.5, batch=8000, init="random", patience=0),
            ExtractConfig(resolution=256, method="dense"))


# The --budget cost model (each constant measured on the 2-core dev machine; rerun
# `sdfnet bench` and refit them if the pipeline's stages change):
BUDGET_FIXED_S = 0.3
"""Model load, viewpoint checks and best-code search: 0.2-0.35 s whatever the cloud."""
BUDGET_PER_CONSTRAINT_S = 2e-5
"""Normal estimation (pymeshlab, k = 10) and the free-space KD-tree: ~0.24 s per 12 k constraints."""
SPARSE_COARSE_DIVISOR = 8
"""Sparse extraction spends about (R / 8)^3 queries on its coarse levels on our families ..."""
SPARSE_SURFACE_FACTOR = 12
"""... plus about 12 R^2 near the surface (bench_reconstruct: 1.9 % of 256^3 = 12.2 x 256^2)."""
MARCHING_CUBES_S_PER_POINT = 4e-8
"""scikit-image marching cubes: 0.5 s for 256^3 points on a sphere field (ANCHORS.md), ~3e-8 s each."""
BUDGET_SAFETY = 0.85
"""Plan for 85 % of the budget: timings measured on the spot vary by ~10 % between runs."""
ITERS_FULL, RESOLUTION_FULL = 300, 128
"""Where more stops paying: in `sdfnet bench` error fell 2.4x from 50 to 300 iterations but
barely moved from resolution 64 to 128, so iterations weigh twice as much in the score."""
PLAN_ITERS = (50, 100, 150, 200, 300, 400, 600, 800)
PLAN_RESOLUTIONS = (48, 64, 96, 128, 160, 192, 256)


def plan_cost(iters: int, resolution: int, seconds_per_iter: float, seconds_per_query: float,
              n_constraints: int) -> float:
    """Predicted seconds of a reconstruction with this many iterations and this sparse grid."""
    R = resolution
    queries = (R / SPARSE_COARSE_DIVISOR) ** 3 + SPARSE_SURFACE_FACTOR * R * R
    return (BUDGET_FIXED_S + n_constraints * BUDGET_PER_CONSTRAINT_S + iters * seconds_per_iter
            + queries * seconds_per_query + MARCHING_CUBES_S_PER_POINT * R ** 3)


def choose_plan(budget_s: float, seconds_per_iter: float, seconds_per_query: float,
                n_constraints: int = 12_000) -> tuple[int, int, float, bool]:
    """``(iters, resolution, predicted seconds, fits)``: the best-scoring setting whose predicted
    cost is within ``BUDGET_SAFETY`` of the budget, or the cheapest one (``fits`` False)."""
    best, choice = -1.0, None
    for iters in PLAN_ITERS:
        for R in PLAN_RESOLUTIONS:
            cost = plan_cost(iters, R, seconds_per_iter, seconds_per_query, n_constraints)
            score = 2 * min(iters / ITERS_FULL, 1) + min(R / RESOLUTION_FULL, 1) + 1e-4 * (iters + R)
            if cost <= BUDGET_SAFETY * budget_s and score > best:
                best, choice = score, (iters, R, cost)
    if choice is None:
        iters, R = PLAN_ITERS[0], PLAN_RESOLUTIONS[0]
        return iters, R, plan_cost(iters, R, seconds_per_iter, seconds_per_query, n_constraints), False
    return (*choice, True)


def measure_speeds(decoder: Decoder, infer_cfg: InferConfig,
                   clock: Callable[[], float] = time.perf_counter) -> tuple[float, float]:
    """``(seconds per optimisation step, seconds per extraction query)`` of this decoder here:
    one step = forward + backward to the code of ``infer_cfg.batch`` points (after two warm-up
    steps), in eval mode; leaves no gradients on the decoder."""
    device = next(decoder.parameters()).device
    decoder.eval()
    z = torch.zeros(1, decoder.cfg.latent_dim, device=device, requires_grad=True)
    x = torch.rand(infer_cfg.batch, 3, device=device)
    autocast = autocast_for(device, infer_cfg.precision)
    for _ in range(3):  # warm-up, then time the last
        t0 = clock()
        with autocast:
            y = decoder(z.expand(len(x), -1), x).float()
        torch.autograd.grad(y.sum(), z)  # the fit differentiates the code only, as here
        t_iter = clock() - t0
    with torch.no_grad():
        xq = torch.rand(1 << 15, 3, device=device)
        t0 = clock()
        decoder(z.detach().expand(len(xq), -1), xq)
        t_query = (clock() - t0) / len(xq)
    return t_iter, t_query


def check_budget(budget_s: float) -> None:
    """Refuse (one line) a budget that is not a positive, finite number of seconds."""
    if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
        raise SdfnetError(f"--budget must be a positive number of seconds, got {budget_s!r}")


def plan_budget(decoder: Decoder, budget_s: float, infer_cfg: InferConfig, extract_cfg: ExtractConfig,
                n_constraints: int = 12_000, clock: Callable[[], float] = time.perf_counter
                ) -> tuple[InferConfig, ExtractConfig, dict]:
    """Choose iterations and resolution that fit ``budget_s`` seconds, from speeds measured now
    (``measure_speeds``) and the cost model above (``choose_plan``). The plan's ``warning`` is
    set when even the cheapest setting is predicted to overrun ``BUDGET_SAFETY`` of the budget."""
    check_budget(budget_s)
    t_iter, t_query = measure_speeds(decoder, infer_cfg, clock)
    iters, R, cost, fits = choose_plan(budget_s, t_iter, t_query, n_constraints)
    plan = {"budget_s": budget_s, "iters": iters, "resolution": R, "predicted_s": cost,
            "seconds_per_iter": t_iter, "seconds_per_query": t_query, "warning": None}
    if not fits:
        plan["warning"] = (f"--budget {budget_s:g} s leaves no room for even the cheapest setting ({iters} "
                           f"iterations, resolution {R}: about {cost:.1f} s here, planned within "
                           f"{BUDGET_SAFETY:.0%} of the budget); running that")
    return (dataclasses.replace(infer_cfg, iters=iters),
            dataclasses.replace(extract_cfg, resolution=R, method="sparse"), plan)


FRAME_WARN_FRACTION = 0.01
"""Warn when more than 1 % of a cloud lies outside the frame cube: a scan of a shape of the
training families never does (every shape lies within 0.92 of the centre), so such a cloud is
probably in another frame or scale."""
FRAME_REFUSE_FRACTION, FRAME_REFUSE_MARGIN = 0.5, 0.5
"""Refuse when over half of the cloud lies more than 0.5 beyond the cube: nothing the model
knows can explain it."""


def check_frame(cloud: np.ndarray, name: str = "cloud") -> list[str]:
    """Warnings (or a one-line refusal) for a cloud ``(n, 3)`` that does not sit in the dataset
    frame the model was trained in (``FRAME_BOUNDS``: the cube [-1, 1]^3, +y up)."""
    lo, hi = FRAME_BOUNDS
    far = ((cloud < lo - FRAME_REFUSE_MARGIN) | (cloud > hi + FRAME_REFUSE_MARGIN)).any(1).mean()
    if far > FRAME_REFUSE_FRACTION:
        raise SdfnetError(f"{name}: {far:.0%} of the points lie far outside the dataset frame "
                          f"{FRAME_BOUNDS.tolist()}; reconstruct expects clouds in the frame the model was trained in")
    outside = ((cloud < lo) | (cloud > hi)).any(1).mean()
    if outside > FRAME_WARN_FRACTION:
        return [f"{outside:.0%} of the points lie outside the dataset frame cube [-1, 1]^3, where no training "
                f"shape reaches: is the cloud in the dataset frame (+y up, floor at y = -0.75)?"]
    return []


def resolve_init(cfg: InferConfig, model: TrainedModel) -> InferConfig:
    """``cfg`` with ``init = "auto"`` made ``encoder`` when the run has one, else ``best``;
    ``encoder`` for a run without one is a one-line error."""
    if cfg.init == "auto":
        return dataclasses.replace(cfg, init="encoder" if model.encoder is not None else "best")
    if cfg.init in ENCODER_INITS:
        model.require_encoder()
    return cfg


def _fit(model: TrainedModel, cloud: np.ndarray, viewpoint: np.ndarray | None, normals: np.ndarray | None,
         cfg: InferConfig, progress=None, empty: EmptyRays | None = None) -> tuple[torch.Tensor, dict, dict, Constraints]:
    """Constraints, initial code (``cfg.init`` from ``model.start_codes(cfg.family)`` and, with
    ``encoder``, the encoder's proposal) and latent fit: ``(code, fit stats, seconds of the
    constraints and of the start, constraints)``."""
    t0 = time.perf_counter()
    start_codes, families = model.start_codes(cfg.family)
    cons = build_constraints(cloud, viewpoint, cfg, normals, empty)
    t1 = time.perf_counter()
    proposal = model.propose([cloud], [viewpoint], cfg.seed) if cfg.init in ENCODER_INITS else None
    init = initial_code(model.decoder, start_codes, cons, cfg, families, proposal)
    seconds = {"constraints": t1 - t0, "start": time.perf_counter() - t1}
    code, fit = fit_latent(model.decoder, cons, init, cfg, progress)
    return code, fit, seconds, cons


def adapted_mesh(decoder: Decoder, code: torch.Tensor, cons: Constraints, infer_cfg: InferConfig,
                 extract_cfg: ExtractConfig, seconds: dict) -> tuple:
    """The last two stages of every fit: the decoder adapted to ``cons`` (model frame and units;
    ``infer_cfg.adapt_iters`` steps, none at 0) and the mesh of ``code`` extracted from it at the
    fit's precision over the frame. Adds ``adapt`` and ``extract`` to ``seconds``. Returns
    ``(ExtractResult (model frame), adaptation stats or None)``."""
    adapted = None
    if infer_cfg.adapt_iters > 0:
        decoder, adapted = adapt_decoder(decoder, code, cons, infer_cfg)
        seconds["adapt"] = adapted["seconds"]
    adapt_cpu_threads(infer_cfg.threads)
    res = extract_mesh(LatentField(decoder, code, precision=infer_cfg.precision), FRAME_BOUNDS, extract_cfg)
    seconds["extract"] = res.seconds
    return res, adapted


def reconstruct_cloud(model: TrainedModel, cloud: np.ndarray, viewpoint: np.ndarray | None,
                      infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                      normals: np.ndarray | None = None, name: str = "cloud",
                      progress: Callable[[int, int, float], None] | None = None,
                      empty: EmptyRays | None = None):
    """Fit a code of ``model`` to ``cloud (n, 3)`` (dataset frame; optional ``normals (n, 3)``)
    and extract its mesh. The loss clamp is always the one the model was trained with (whatever
    ``infer_cfg.clamp`` says). ``progress(iteration, iters, loss)`` follows the optimisation;
    ``empty``: rays a depth capture proves empty (``evidence.observe``).

    Returns ``(ExtractResult, info)`` where info holds per-stage seconds, iterations, loss,
    warnings and the settings used. Raises SdfnetError for unusable clouds or an empty result.
    """
    decoder = model.decoder
    infer_cfg = resolve_init(dataclasses.replace(infer_cfg, clamp=model.clamp), model)
    n_in = len(cloud)
    cloud, normals = prepare_cloud(cloud, infer_cfg, name, normals)
    warnings = check_frame(cloud, name)
    if viewpoint is None:
        warnings.append("no viewpoint given or recorded: fitting surface points only (weaker; pass --viewpoint)")
    else:
        viewpoint = check_viewpoint(cloud, viewpoint, name)
    code, fit, seconds, cons = _fit(model, cloud, viewpoint, normals, infer_cfg, progress, empty)
    seconds["optimise"] = fit["seconds"]
    lo, hi = FRAME_BOUNDS
    if viewpoint is not None and ((viewpoint >= lo) & (viewpoint <= hi)).all() \
            and LatentField(decoder, code)(viewpoint[None])[0] < 0:
        # the fitted solid holds the camera: the view-based constraints were built from a wrong
        # viewpoint (a camera cannot see a surface from inside a solid); refit on the points alone
        warnings.append(f"viewpoint {viewpoint.tolist()} lies inside the fitted shape, so it cannot be where "
                        f"the scan was taken: refitted on surface points only")
        code, fit, again, cons = _fit(model, cloud, None, None, infer_cfg, progress)
        for stage, t in [*again.items(), ("optimise", fit["seconds"])]:
            seconds[stage] += t
    res, adapted = adapted_mesh(decoder, code, cons, infer_cfg, extract_cfg, seconds)
    info = {"points_in": n_in, "points_used": len(cloud), "iters_run": fit["iters"],
            "final_loss": fit["final_loss"], "constraints": fit["constraints"], "seconds": seconds,
            "warnings": warnings, "code": code.cpu().numpy(), "infer": infer_cfg, "adapt": adapted}
    return res, info


SHIFT_BEHIND = 0.25
"""The first guess of an object's centre lies this far (model units: the posed fit works on the
cloud divided by its scale guess) behind the centroid of its visible points, away from the
camera: one view sees the near half of an object about 0.5-1.5 units deep. Not measured."""


@dataclasses.dataclass
class _PosedFrame:
    """A capture turned so up is +y and divided by ``unit`` (the training codes' median
    height-matched scale: near the model's units whatever the capture's, so eta, the clamp and the
    step sizes keep their meaning): ``points (n, 3)``, ``viewpoint (3,) | None``, ``floor`` height,
    ``empty`` rays, each code's ``scales (c,)`` in these units, the ``turn (3, 3)``."""
    points: np.ndarray
    viewpoint: np.ndarray | None
    floor: float
    empty: EmptyRays | None
    scales: np.ndarray
    turn: np.ndarray
    unit: float

    def place(self, pose):
        """``pose`` (model -> this frame, up = identity) as the model -> input-frame ``Pose``."""
        from sdfnet.pose import Pose

        return Pose(pose.yaw, pose.shift * self.unit, pose.scale * self.unit, self.turn)


def _posed_frame(cloud: np.ndarray, viewpoint: np.ndarray | None, up: np.ndarray, floor: float | None,
                 heights: np.ndarray, empty: EmptyRays | None, name: str) -> _PosedFrame:
    """The ``_PosedFrame`` of ``cloud (n, 3)`` standing on a floor normal to ``up`` at height
    ``floor`` along it (None: its lowest point); ``heights (c,)``: the start codes' heights."""
    turn = up_rotation(up)
    pts = cloud @ turn.T
    vp = None if viewpoint is None else turn @ check_viewpoint(cloud, viewpoint, name)
    floor_y = float(pts[:, 1].min()) if floor is None else float(floor)
    tall = float(pts[:, 1].max()) - floor_y
    if not tall > 0:
        raise SdfnetError(f"{name}: no point lies above the floor (y = {floor_y:g} along up {np.round(up, 3).tolist()})")
    scales = tall / heights
    unit = float(np.median(scales))
    if empty is not None:
        empty = EmptyRays(turn @ empty.origin / unit, empty.directions @ turn.T, empty.near / unit, empty.far / unit)
    return _PosedFrame(pts / unit, None if vp is None else vp / unit, floor_y / unit, empty, scales / unit, turn, unit)


POOR_FIT_RESIDUAL = 0.02
"""A posed fit whose field lies farther than this (model units, median over the observed surface
points) from the points it was fitted to is reported as poor: an object lying on its side, of a
family the run never saw, or two objects fitted as one. The 54 posed fits of tools/bench_pose.py
(18 held-out shapes, 3 inputs) stayed at or under 0.0019 (median 0.0004), a two-box shape lying
on its side gave 3.2: gross misfits only (a table fitted 1.4x too big is not one)."""


def start_heights(model: TrainedModel, family: str = "") -> np.ndarray:
    """``(c,)`` heights of ``model.start_codes(family)``'s shapes: stored at training, or, for a
    run trained before they were, probed from the codes' fields (``pose.code_heights``, a second
    or more)."""
    from sdfnet.pose import code_heights

    heights = model.start_heights(family)
    return code_heights(model.decoder, model.start_codes(family)[0], model.clamp) if heights is None else heights


def _check_pose(pose: str) -> None:
    if pose not in ("given", "auto"):
        raise SdfnetError(f"--pose must be given or auto, got {pose!r}")


def _start_centre(frame: _PosedFrame) -> np.ndarray:
    """``(2,)`` first guess of the object's xz centre: its points' centroid, ``SHIFT_BEHIND``
    farther from the camera."""
    centre = frame.points[:, [0, 2]].mean(0)
    if frame.viewpoint is not None:
        away = centre - frame.viewpoint[[0, 2]]
        centre = centre + SHIFT_BEHIND * away / max(np.linalg.norm(away), 1e-12)
    return centre


def _pose_search_starts(model: TrainedModel, cons: Constraints, frame: _PosedFrame, cfg: InferConfig) -> tuple:
    """The posed fit's starts on ``cons`` (``frame``'s units): every start code scored at the
    footprint's yaws (``pose.pose_starts``, ``SEARCH_STARTS x cfg.starts`` kept) and, with an
    encoder init, the encoder's proposals (``pose.proposal_starts``)."""
    from sdfnet.pose import SEARCH_STARTS, join_starts, pose_starts, proposal_starts, yaw_hypotheses

    codes, families = model.start_codes(cfg.family)
    yaws, centre = yaw_hypotheses(frame.points), _start_centre(frame)
    starts = pose_starts(model.decoder, codes, cons, frame.floor, yaws, centre, frame.scales, cfg, families,
                         SEARCH_STARTS * cfg.starts)
    if cfg.init in ENCODER_INITS:
        starts = join_starts(starts, proposal_starts(model.propose, model.decoder, cons, frame.points, frame.viewpoint,
                                                     frame.floor, yaws, centre, frame.scales, cfg))
    return starts


def reconstruct_posed(model: TrainedModel, cloud: np.ndarray, viewpoint: np.ndarray | None, up: np.ndarray,
                      infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                      floor: float | None = None, name: str = "cloud", heights: np.ndarray | None = None,
                      empty: EmptyRays | None = None, split_objects: bool = True,
                      progress: Callable[[int, int, float], None] | None = None):
    """``reconstruct_cloud`` for a cloud in its own frame and units (``--pose auto``): the
    object stands on a floor whose normal is ``up (3,)``, at any yaw, place and size. Turns the
    cloud so up is +y, takes the floor height ``floor`` (along ``up``; None: the lowest point),
    scores every training code at the footprint's yaws and at the scale that makes it as tall as
    the cloud (``pose.pose_starts``), fits pose and code together (``pose.fit_pose``), adapts the
    decoder in the model's frame, and extracts the mesh, written back in the cloud's frame.
    ``empty``: a depth capture's empty rays, in the cloud's frame. ``split_objects``: keep only
    the largest object in view (``evidence.object_mask``, with a warning naming the others);
    False when the caller has (``observe_posed``). ``progress(iteration, iters, loss)`` follows the
    posed fit.

    Returns ``(ExtractResult (capture frame), info)``; ``info["pose"]`` holds the 4x4 model ->
    capture ``transform``, ``scale``, ``yaw_deg`` (None where the fitted shape is turned into
    itself by a yaw: a round body), ``up``, ``floor`` and the per-start losses. ``heights``: the
    start codes' heights (default: the run's, stored at training; for older runs
    ``pose.code_heights`` probes them, a second or more per call)."""
    from sdfnet.pose import fit_pose, posed_fit_config, second_round, to_model_constraints

    t0 = time.perf_counter()
    decoder, (codes, families) = model.decoder, model.start_codes(infer_cfg.family)
    infer_cfg = resolve_init(dataclasses.replace(infer_cfg, clamp=model.clamp), model)
    n_in = len(cloud)
    cloud, _ = prepare_cloud(cloud, infer_cfg, name)
    warnings = []
    if split_objects:
        keep, others = object_mask(cloud)
        warnings, cloud = other_objects_warning(int(keep.sum()), others), cloud[keep]
    heights = start_heights(model, infer_cfg.family) if heights is None else heights
    frame = _posed_frame(cloud, viewpoint, up, floor, heights, empty, name)
    cons = build_constraints(frame.points, frame.viewpoint, infer_cfg, empty=frame.empty)
    starts = _pose_search_starts(model, cons, frame, infer_cfg)
    t_start = time.perf_counter() - t0
    code, pose, fit = fit_pose(decoder, cons, frame.floor, starts, 1.0, posed_fit_config(infer_cfg), progress)
    model_cons = to_model_constraints(cons, pose)
    seconds = {"constraints_and_starts": t_start, "optimise": fit["seconds"]}
    if infer_cfg.pose_refit_iters > 0:
        t1 = time.perf_counter()
        code, pose, refit = second_round(decoder, codes, cons, frame.floor, code, pose, frame.scales, infer_cfg,
                                         infer_cfg.pose_refit_iters, families)
        fit["refit"] = {"kept_first_round": refit["kept_first_round"], "final_loss": refit["final_loss"]}
        fit["final_loss"] = refit["final_loss"]
        model_cons = to_model_constraints(cons, pose)
        seconds["refit"] = time.perf_counter() - t1
    res, adapted = adapted_mesh(decoder, code, model_cons, infer_cfg, extract_cfg, seconds)
    placed = frame.place(pose)
    res = dataclasses.replace(res, vertices=placed.to_capture(res.vertices))
    info = {"points_in": n_in, "points_used": len(cloud), "iters_run": fit["iters"], "final_loss": fit["final_loss"],
            "constraints": len(cons.points), "seconds": seconds, "code": code.cpu().numpy(), "infer": infer_cfg,
            "adapt": adapted, "warnings": warnings + ([] if viewpoint is not None else
            ["no viewpoint given or recorded: fitting surface points only (weaker; pass --viewpoint)"]),
            "pose": _pose_report(model.decoder, code, model_cons.points[:len(cloud)], model.clamp, placed, pose, up,
                                 frame.floor * frame.unit, fit)}
    if info["pose"]["surface_residual"] > POOR_FIT_RESIDUAL:
        info["warnings"].append(f"the fitted shape fits poorly (median distance to the observed points "
                                f"{info['pose']['surface_residual']:.3f} model units, over {POOR_FIT_RESIDUAL:g}): is the "
                                f"object lying on its side, or of a family the run was not trained on?")
    return res, info


def _pose_report(decoder: Decoder, code: torch.Tensor, surface: np.ndarray, clamp: float, placed, pose, up: np.ndarray,
                 floor: float, fit: dict) -> dict:
    """``info["pose"]``: the placed pose (model -> capture), the yaw where it is identifiable
    (``pose.yaw_identifiable`` on the fit's ``surface`` points, model frame), the fitted field's
    median |sdf| on those points (``surface_residual``, model units), up, floor, losses. The
    ``decoder`` is the run's own, not the adapted copy: adaptation bends the field onto these
    very points, which would hide a poor fit of the prior."""
    from sdfnet.pose import yaw_identifiable

    sub = surface[::max(1, len(surface) // 2000)]
    identifiable = yaw_identifiable(decoder, code, sub, clamp)
    with torch.no_grad():
        pts = torch.as_tensor(sub, dtype=torch.float32, device=code.device)
        residual = float(decoder(code.expand(len(pts), -1), pts).float().abs().median())
    return {"transform": placed.matrix().tolist(), "scale": placed.scale, "surface_residual": residual,
            "yaw_deg": float(np.degrees(pose.yaw)) if identifiable else None, "yaw_identifiable": identifiable,
            "up": [float(x) for x in np.asarray(up) / np.linalg.norm(up)], "floor": floor,
            "start_losses": fit["losses"], "kept_start": fit["kept_start"], **({"refit": fit["refit"]} if "refit" in fit else {})}


def reconstruct_capture(model: TrainedModel, depth: np.ndarray, camera: Camera,
                        capture_cfg: CaptureConfig = CaptureConfig(), infer_cfg: InferConfig = InferConfig(),
                        extract_cfg: ExtractConfig = ExtractConfig(), name: str = "capture",
                        progress: Callable[[int, int, float], None] | None = None, pose: str = "given",
                        up: np.ndarray | None = None, heights: np.ndarray | None = None):
    """``reconstruct_cloud`` on a depth capture ``depth (h, w)`` (units, NaN = no return) seen by
    ``camera`` (extrinsic into the dataset frame): the object's pixels as the cloud, the camera
    centre as the viewpoint, and every empty ray as evidence (``evidence.observe``). With ``pose
    = "auto"`` (implied by a camera without an extrinsic) the capture is in a frame of its own:
    ``segment.observe_posed`` finds up and the floor (``up`` overrides the guess) and the
    object, and ``reconstruct_posed`` fits its pose (``heights`` as there); the mesh comes back in
    the extrinsic's world, or the camera's frame. ``progress(iteration, iters, loss)`` follows
    the fit, posed or not. Returns ``(ExtractResult, info)``; info adds
    ``plane`` (the support plane or None) and ``pixels`` (counts per kind)."""
    t0 = time.perf_counter()
    _check_pose(pose)
    if pose == "auto" or camera.extrinsic is None:
        obs = observe_posed(depth, camera, capture_cfg, up, name)
        t_obs = time.perf_counter() - t0
        res, info = reconstruct_posed(model, obs.points, obs.viewpoint, obs.up, infer_cfg, extract_cfg, obs.floor,
                                      name, heights, obs.empty, split_objects=False, progress=progress)
    else:
        obs = observe(depth, camera, capture_cfg, name)
        t_obs = time.perf_counter() - t0
        res, info = reconstruct_cloud(model, obs.points, obs.viewpoint, infer_cfg, extract_cfg, name=name,
                                      progress=progress, empty=obs.empty)
    info["seconds"] = {"observe": t_obs, **info["seconds"]}
    info["warnings"] = obs.warnings + info["warnings"]
    info.update(plane=obs.plane, pixels=obs.counts, empty_rays=0 if obs.empty is None else len(obs.empty.near))
    return res, info


def is_capture(path: str | Path, camera_path: str | Path | None = None) -> bool:
    """Whether ``path`` is a depth capture: a ``.png``, or a ``.npy`` with a camera file (given,
    or an Open3D camera JSON beside it); other files are point clouds."""
    path = Path(path)
    if path.suffix.lower() == ".png":
        return True
    if path.suffix.lower() != ".npy":
        return False
    if camera_path is not None:
        return True
    side = sidecar_path(path)
    if not side.is_file():
        return False
    try:
        meta = json.loads(side.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        return False
    return isinstance(meta, dict) and ("intrinsic" in meta or "intrinsic_matrix" in meta)


def load_input(input_path: Path, camera_path: Path | None, capture_cfg: CaptureConfig, column_normals: bool,
                notes: list[str]):
    """``("capture", depth, camera)`` or ``("cloud", cloud, normals)`` from the input file."""
    if not is_capture(input_path, camera_path):
        return ("cloud", *load_cloud(input_path, column_normals, notes))
    cam_path = camera_path or sidecar_path(input_path)
    if not Path(cam_path).is_file():
        raise SdfnetError(f"{input_path}: no camera file: pass --camera CAM.json (Open3D's PinholeCameraParameters) "
                          f"or put {Path(cam_path).name} beside the image")
    camera = read_camera(cam_path)
    return "capture", read_depth(input_path, capture_cfg.depth_scale), camera


def reconstruct(run_dir: str | Path, cloud_path: str | Path, out: str | Path,
                viewpoint: np.ndarray | None = None, infer_cfg: InferConfig = InferConfig(),
                extract_cfg: ExtractConfig = ExtractConfig(), device: str = "auto",
                log: Callable[[str], None] | None = None, budget: float | None = None,
                column_normals: bool = False, progress: Callable[[int, int, float], None] | None = None,
                camera: str | Path | None = None, capture_cfg: CaptureConfig = CaptureConfig(),
                pose: str = "given", up: np.ndarray | None = None, floor: float | None = None) -> dict:
    """Fit a fresh latent code with the frozen decoder of ``run_dir`` to the observation at
    ``cloud_path`` and write the extracted mesh to ``out`` (format from the extension).

    The observation is a point cloud in the dataset frame, or a depth capture (``is_capture``:
    a 16-bit ``.png`` or a float ``.npy``) with its Open3D camera file (``camera``, default
    ``CAP.json`` beside it), whose world frame is the dataset frame; the mesh is written in it.
    A cloud's viewpoint comes from ``viewpoint`` or, if None, from the scan's side-car file;
    without one only the surface constraints are used (weaker: nothing says which side is empty).
    ``pose = "auto"``: the cloud is in its own frame and units, standing on a floor normal to
    ``up`` (at height ``floor`` along it, default its lowest point): ``reconstruct_posed``; the
    mesh is written in the cloud's frame and the report's ``pose`` holds the transform. A
    capture with ``pose = "auto"``, or whose camera file has no extrinsic, is reconstructed in
    its own world (or camera) frame, up and floor from its support plane (``up``: the guess).
    With ``budget`` (seconds) iterations and resolution are chosen by ``plan_budget``.
    ``column_normals``: columns 4-6 of a text/NPY cloud are normals. Returns a report: settings,
    per-stage seconds, decoder queries, iterations, loss and warnings (and, for a capture, the
    support plane and the pixel counts).
    """
    t_total = time.perf_counter()
    if budget is not None:
        check_budget(budget)
    cloud_path = Path(cloud_path)
    check_outputs([out], [cloud_path, sidecar_path(cloud_path), run_dir] + ([camera] if camera else []))
    check_suffix(out, MESH_SUFFIXES, "mesh")
    notes: list[str] = []
    _check_pose(pose)
    kind, obs, extra = load_input(cloud_path, Path(camera) if camera else None, capture_cfg, column_normals, notes)
    posed = pose == "auto" or (kind == "capture" and extra.extrinsic is None)
    if not posed and (up is not None or floor is not None):
        raise SdfnetError("--up and --floor only apply with --pose auto (or a camera file without an extrinsic)")
    if kind == "capture" and floor is not None:
        raise SdfnetError(f"{cloud_path}: a depth capture's floor is the support plane found in it; drop --floor")
    if pose == "auto" and kind == "cloud" and up is None:
        raise SdfnetError(f"{cloud_path}: --pose auto needs the up direction: pass --up X,Y,Z, the floor's normal in "
                          f"the cloud's frame (0,1,0 for +y up; 0,-1,0 for a camera frame with y down)")
    if kind == "capture" and viewpoint is not None:
        raise SdfnetError(f"{cloud_path}: a depth capture's viewpoint is its camera's position; drop --viewpoint")
    threads = adapt_cpu_threads(infer_cfg.threads)
    if kind == "cloud" and viewpoint is None:
        viewpoint = read_viewpoint(cloud_path)
    model = TrainedModel.load(run_dir, device)
    plan = None
    if budget is not None:
        infer_cfg, extract_cfg, plan = plan_budget(model.decoder, budget, infer_cfg, extract_cfg)
        notes += [plan["warning"]] if plan["warning"] else []
        if log:
            log(f"budget {budget:g} s: chose {plan['iters']} iterations, resolution {plan['resolution']}")
    load_s = time.perf_counter() - t_total
    if kind == "capture":
        res, info = reconstruct_capture(model, obs, extra, capture_cfg, infer_cfg, extract_cfg, str(cloud_path), progress,
                                        "auto" if posed else "given", up)
        viewpoint = extra.centre() if extra.extrinsic is not None else np.zeros(3)
    elif posed:
        res, info = reconstruct_posed(model, obs, viewpoint, np.asarray(up, dtype=np.float64), infer_cfg, extract_cfg,
                                      floor, str(cloud_path), progress=progress)
    else:
        res, info = reconstruct_cloud(model, obs, viewpoint, infer_cfg, extract_cfg, extra, str(cloud_path), progress)
    t0 = time.perf_counter()
    write_mesh(out, res.vertices, res.faces)
    seconds = {"load": load_s, **info["seconds"], "write": time.perf_counter() - t0}
    seconds["total"] = time.perf_counter() - t_total
    report = {"run": str(run_dir), "cloud": str(cloud_path), "out": str(out), "input": kind,
              "viewpoint": None if viewpoint is None else [float(x) for x in viewpoint],
              "extract": dataclasses.asdict(extract_cfg), **_fit_report(info, res), "seconds": seconds,
              "device": str(model.device), "threads": threads, "budget_plan": plan, "versions": versions()}
    report["warnings"] = notes + report["warnings"]
    if "pose" in info:
        report["pose"] = info["pose"]
    if kind == "capture":
        report.update(camera=str(camera or sidecar_path(cloud_path)), capture=dataclasses.asdict(capture_cfg),
                      plane=info["plane"], pixels=info["pixels"], empty_rays=info["empty_rays"])
    if log:
        for w in report["warnings"]:
            log(f"warning: {w}")
        log("  ".join(f"{k} {v:.2f}s" for k, v in seconds.items()))
    return report


def _fit_report(info: dict, res) -> dict:
    """The JSON-ready part of a report that describes the fit and the mesh."""
    return {"infer": dataclasses.asdict(info["infer"]),
            **{k: info[k] for k in ("points_in", "points_used", "iters_run", "final_loss", "constraints", "warnings",
                                    "adapt")},
            "decoder_queries": res.queries, "dense_queries": res.dense_queries,
            "vertices": len(res.vertices), "faces": len(res.faces)}


def recipe_path(name_or_path: str) -> Path:
    """``demo`` -> ``datasets/demo.toml`` (of the working directory or the source tree); a
    ``.toml`` path is returned as is."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        return p
    for root in (Path.cwd(), Path(__file__).resolve().parent.parent):
        if (root / "datasets" / f"{name_or_path}.toml").is_file():
            return root / "datasets" / f"{name_or_path}.toml"
    raise SdfnetError(f"unknown recipe '{name_or_path}' (give a path to a .toml file)")


def demo(out: str | Path, cfg: DemoConfig = DemoConfig(), log: Callable[[str], None] = print) -> dict:
    """generate → sample → train → scan a held-out shape → reconstruct → evaluate → render.

    Writes ``out/data/``, ``out/run/``, ``out/reconstruction.ply``, ``out/reconstruction.png``,
    ``out/scan.ply`` (+ ``scan.json``) and ``out/summary.json``. Returns the summary.
    """
    from sdfnet.data import generate_dataset, load_recipe, load_samples, sample_dataset
    from sdfnet.metrics import evaluate_meshes
    from sdfnet.config import PRESETS
    from sdfnet.config import ScanConfig
    from sdfnet.scan import scan_file
    from sdfnet.config import TrainConfig
    from sdfnet.train import train
    from sdfnet.viz import distance_to, render

    out = Path(out)
    timings = {}
    t0 = time.perf_counter()
    recipe = load_recipe(recipe_path(cfg.recipe))
    recipe = dataclasses.replace(recipe, seed=recipe.seed + cfg.seed)
    log(f"[1/6] generating {sum(recipe.families.values())} shapes ({', '.join(recipe.families)})")
    generate_dataset(recipe, out / "data")
    timings["generate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log("[2/6] sampling signed distances (libigl)")
    manifest = sample_dataset(out / "data")
    timings["sample"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log(f"[3/6] training the auto-decoder for {cfg.epochs} epochs")
    samples = load_samples(out / "data", "train")
    # the demo rebuilds its whole folder: a run left by an earlier demo there is replaced
    train(samples, out / "run", PRESETS["small"], TrainConfig(epochs=cfg.epochs, seed=cfg.seed, device=cfg.device),
          extra={"dataset": str(out / "data")}, force=True)
    timings["train"] = time.perf_counter() - t0
    test = [s for s in manifest["shapes"] if s["split"] == "test"]
    target = test[0]
    gt_path = out / "data" / target["mesh"]
    log(f"[4/6] scanning held-out shape {target['id']} from {list(cfg.viewpoint)}")
    t0 = time.perf_counter()
    scan_file(gt_path, np.array(cfg.viewpoint), out / "scan.ply", ScanConfig(points=cfg.scan_points, seed=cfg.seed))
    timings["scan"] = time.perf_counter() - t0
    log("[5/6] reconstructing from the partial scan")
    rep = reconstruct(out / "run", out / "scan.ply", out / "reconstruction.ply",
                      extract_cfg=ExtractConfig(resolution=cfg.resolution),
                      device=cfg.device, log=lambda s: log("      " + s))
    timings["reconstruct"] = rep["seconds"]["total"]
    log("[6/6] scoring against the ground truth and rendering")
    t0 = time.perf_counter()
    pred, gt = load_mesh(out / "reconstruction.ply"), load_mesh(gt_path)
    scores = evaluate_meshes(pred, gt)
    err = distance_to(gt, pred.vertices)
    render([(pred.vertices, pred.faces)], [load_cloud(out / "scan.ply")[0]], screenshot=out / "reconstruction.png",
           scalars=[err], titles=[f"{target['id']}: reconstruction (colour = error) + scan"])
    timings["evaluate"] = time.perf_counter() - t0
    summary = {"shape": target["id"], "family": target["family"], "scores": scores,
               "timings_s": timings, "reconstruct": rep, "config": dataclasses.asdict(cfg),
               "versions": versions(), "files": {k: str(out / v) for k, v in {
                   "dataset": "data", "run": "run", "scan": "scan.ply", "mesh": "reconstruction.ply",
                   "png": "reconstruction.png"}.items()}}
    write_json(out / "summary.json", summary)
    log(f"done: {target['id']}  chamfer-L1 {scores['chamfer_l1']:.4f}  F@1% {scores['fscore@0.01']:.3f}  "
        f"F@2% {scores['fscore@0.02']:.3f}  NC {scores['normal_consistency']:.3f}  "
        f"({sum(timings.values()):.0f} s)  -> {out / 'summary.json'}")
    return summary
