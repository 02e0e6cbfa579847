"""``--pose auto``: a cloud or capture in a frame of its own, placed into the model's frame by a
search over yaw, place and scale fitted jointly with the code.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import ENCODER_INITS, ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.fit.constraints import Constraints, build_constraints, check_viewpoint, prepare_cloud
from sdfnet.fit.pose import (
    SEARCH_STARTS,
    Pose,
    SizePriorOf,
    code_heights,
    fit_pose,
    join_starts,
    pose_starts,
    posed_fit_config,
    proposal_starts,
    representative_codes,
    scale_interval,
    second_round,
    to_model_constraints,
    yaw_hypotheses,
    yaw_identifiable,
)
from sdfnet.pipelines.cloud import adapted_mesh, resolve_init
from sdfnet.prior.model import Decoder, TrainedModel
from sdfnet.sensing.capture import up_rotation
from sdfnet.sensing.evidence import EmptyRays, object_mask, other_objects_warning

START_DEPTHS = (0.1, 0.4)
"""Where the object's centre may lie behind the centroid of its visible points, away from the
camera (model units: the posed fit works on the cloud divided by its scale guess): one view
sees the near half of an object about 0.5-1.5 units deep. ``start_centres`` spreads
``InferConfig.pose_depth_starts`` guesses over this range (one: its middle)."""


@dataclasses.dataclass
class PosedFrame:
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
        from sdfnet.fit.pose import Pose

        return Pose(pose.yaw, pose.shift * self.unit, pose.scale * self.unit, self.turn)


FLOOR_GAP_MAX = 2.0
"""A given floor may lie below the lowest observed point (a table seen from above shows its top,
not its feet) by at most this many times the cloud's bounding-box diagonal: farther, nothing the
view shows stands on it."""


FLOOR_BELOW_FRACTION, FLOOR_BELOW_SLACK = 0.05, 0.02
"""A floor (given, or a capture's plane) with more than 5 % of the cloud more than 2 % of its height below it is refused:
depth noise puts a few points a little under a true floor, never a twentieth of the object."""


VIEWPOINT_BELOW_FLOOR = 0.05
"""A viewpoint more than this fraction of the cloud's size below its floor is refused: a camera
sees an object standing on a floor from above the floor, so the up direction is upside down."""


def posed_frame(cloud: np.ndarray, viewpoint: np.ndarray | None, up: np.ndarray, floor: float | None,
                 heights: np.ndarray, empty: EmptyRays | None, name: str) -> PosedFrame:
    """The ``PosedFrame`` of ``cloud (n, 3)`` standing on a floor normal to ``up`` at height
    ``floor`` along it (None: its lowest point); ``heights (c,)``: the start codes' heights."""
    turn = up_rotation(up)
    pts = cloud @ turn.T
    vp = None if viewpoint is None else turn @ check_viewpoint(cloud, viewpoint, name)
    floor_y = float(pts[:, 1].min()) if floor is None else float(floor)
    tall = float(pts[:, 1].max()) - floor_y
    if not tall > 0:
        raise SdfnetError(f"{name}: no point lies above the floor (y = {floor_y:g} along up {np.round(up, 3).tolist()})")
    gap, extent = float(pts[:, 1].min()) - floor_y, float(np.linalg.norm(np.ptp(pts, axis=0)))
    if gap > FLOOR_GAP_MAX * extent:
        raise SdfnetError(f"{name}: the floor (y = {floor_y:g} along up) lies {gap:g} below the lowest point, "
                          f"{gap / extent:.3g}x the cloud's own size: nothing it shows could stand on it; give "
                          f"--floor of the floor it stands on (default: its lowest point)")
    below = float(np.mean(pts[:, 1] < floor_y - FLOOR_BELOW_SLACK * tall))
    if below > FLOOR_BELOW_FRACTION:
        raise SdfnetError(f"{name}: {below:.0%} of the points lie below --floor {floor_y:g} (along --up): the object "
                          f"would stand in the floor; give the floor it stands on (default: its lowest point), or "
                          f"check --up")
    if vp is not None and vp[1] < floor_y - VIEWPOINT_BELOW_FLOOR * extent:
        raise SdfnetError(f"{name}: the viewpoint lies {floor_y - vp[1]:g} below the floor along up "
                          f"{np.round(up, 3).tolist()}: no camera sees an object through the floor it stands on; is "
                          f"the up direction upside down?")
    scales = tall / heights
    unit = float(np.median(scales))
    if empty is not None:
        empty = EmptyRays(turn @ empty.origin / unit, empty.directions @ turn.T, empty.near / unit, empty.far / unit)
    return PosedFrame(pts / unit, None if vp is None else vp / unit, floor_y / unit, empty, scales / unit, turn, unit)


POOR_FIT_RESIDUAL = 0.02
"""A posed fit whose field lies farther than this (model units, median over the observed surface
points) from the points it was fitted to is reported as poor: an object lying on its side, of a
family the run never saw, or two objects fitted as one. The 54 posed fits of tools/bench/pose.py
(18 held-out shapes, 3 inputs) stayed at or under 0.0019 (median 0.0004), a two-box shape lying
on its side gave 3.2: gross misfits only (a table fitted 1.4x too big is not one)."""


def start_heights(model: TrainedModel, family: str = "") -> np.ndarray:
    """``(c,)`` heights of ``model.start_codes(family)``'s shapes: stored at training, or, for a
    run trained before they were, probed from the codes' fields (``pose.code_heights``, a second
    or more)."""

    heights = model.start_heights(family)
    return code_heights(model.decoder, model.start_codes(family)[0], model.clamp) if heights is None else heights


INPUT_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per unit of each ``--units`` choice of a posed input."""

SIZE_WARN_Z = 3.0
"""A fitted size more than three of its family's standard deviations (of log size) from the run's
training shapes' mean is reported in a warning: a toy chair, or a capture read in the wrong units."""


def size_prior_of(model: TrainedModel, metres_per_fit_unit: float) -> SizePriorOf | None:
    """Each start's size prior for ``fit_pose``: the log-normal of the family of its nearest
    training code (``TrainedModel.size_prior``), moved into the fit's units (``metres_per_fit_unit``
    metres each); None where the run keeps no size for any family (trained on unknown units)."""
    names = list(dict.fromkeys(model.families))
    priors = [model.size_prior(f) for f in names]
    if not any(priors):
        return None
    device = model.device
    shift = float(np.log(metres_per_fit_unit))
    mu = torch.tensor([p.mu - shift if p else 0.0 for p in priors], device=device)
    inv_var = torch.tensor([1.0 / p.sigma ** 2 if p else 0.0 for p in priors], device=device)
    family_of_code = torch.tensor([names.index(f) for f in model.families], device=device)

    def prior_of(codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fam = family_of_code[torch.cdist(codes.float(), model.codes.float()).argmin(1)]
        return mu[fam], inv_var[fam]

    return prior_of


def nearest_family(model: TrainedModel, code: torch.Tensor) -> str:
    """The family of the training code nearest ``code (d,)``."""
    return model.families[int((model.codes - code).norm(dim=1).argmin())]


def size_report(model: TrainedModel, code: torch.Tensor, scale_m: float, height_m: float,
                interval: tuple[float, float], scale: float, family: str = "") -> dict:
    """``info["pose"]["size"]``: the fitted real size (``scale_m`` metres per canonical unit, the
    mesh ``height_m`` tall), the ``interval`` of scales the view leaves open (fit units, around
    ``scale``) as heights in metres, and how it sits in the size prior of ``family`` (default:
    that of the training code nearest ``code``)."""
    family = family or nearest_family(model, code)
    lo, hi = (height_m * v / scale for v in interval)
    out = {"family": family, "metres_per_unit": scale_m, "height_m": height_m, "height_interval_m": [lo, hi]}
    prior = model.size_prior(family)
    if prior is not None:
        per_height = height_m / scale_m
        out["prior_height_m"] = [v * per_height for v in prior.interval()]
        out["prior_z"] = (float(np.log(scale_m)) - prior.mu) / prior.sigma
    return out


def size_warning(size: dict, capture: bool) -> list[str]:
    """A warning where the fitted size lies outside its family's prior (``SIZE_WARN_Z``)."""
    z = size.get("prior_z")
    if z is None or abs(z) <= SIZE_WARN_Z:
        return []
    lo, hi = size["prior_height_m"]
    hint = "--depth-scale (depth values per metre)" if capture else "--units"
    return [f"the object is {size['height_m']:.3g} m tall, far from the run's {size['family']}s ({lo:.2g}-{hi:.2g} m): "
            f"reconstructed at that size; if it is not, check the input's units ({hint})"]


def check_pose(pose: str) -> None:
    if pose not in ("given", "auto"):
        raise SdfnetError(f"--pose must be given or auto, got {pose!r}")


def start_centres(frame: PosedFrame, count: int = 1) -> np.ndarray:
    """``(count, 2)`` first guesses of the object's xz centre: its points' centroid moved farther
    from the camera by ``count`` depths spread evenly over ``START_DEPTHS`` (one: its middle);
    without a viewpoint, the centroid alone ``(1, 2)``."""
    centre = frame.points[:, [0, 2]].mean(0)
    if frame.viewpoint is None:
        return centre[None]
    away = centre - frame.viewpoint[[0, 2]]
    away = away / max(np.linalg.norm(away), 1e-12)
    depths = np.linspace(*START_DEPTHS, count) if count > 1 else np.array([np.mean(START_DEPTHS)])
    return centre[None] + depths[:, None] * away[None]


def search_codes(model: TrainedModel, cfg: InferConfig, heights: np.ndarray | None = None) -> tuple:
    """``(codes (c, d), families, heights (c,))``: the training codes the pose search scores
    (``model.start_codes(cfg.family)``, at most ``cfg.pose_start_codes`` of them:
    ``pose.representative_codes``) and their heights (``heights``, aligned with all of
    ``start_codes``; default ``start_heights``)."""
    codes, families = model.start_codes(cfg.family)
    heights = start_heights(model, cfg.family) if heights is None else np.asarray(heights)
    keep = representative_codes(codes, families, cfg.pose_start_codes, cfg.seed)
    if len(keep) == len(codes):
        return codes, families, heights
    return codes[torch.as_tensor(keep, device=codes.device)], [families[i] for i in keep], heights[keep]


def pose_search_starts(model: TrainedModel, cons: Constraints, frame: PosedFrame, cfg: InferConfig,
                       codes: tuple | None = None) -> tuple:
    """The posed fit's starts on ``cons`` (``frame``'s units): every start code (``codes``, a
    ``(codes, families)`` pair, default ``model.start_codes(cfg.family)``; their heights made
    ``frame.scales``) scored at the footprint's yaws and the guessed centres (``start_centres``;
    ``pose.pose_starts``, ``SEARCH_STARTS x cfg.starts`` kept) and, with an encoder init, the
    encoder's proposals (``pose.proposal_starts``)."""

    codes, families = model.start_codes(cfg.family) if codes is None else codes
    yaws, centres = yaw_hypotheses(frame.points), start_centres(frame, cfg.pose_depth_starts)
    starts = pose_starts(model.decoder, codes, cons, frame.floor, yaws, centres, frame.scales, cfg, families,
                         SEARCH_STARTS * cfg.starts)
    centre = centres[len(centres) // 2]
    if cfg.init in ENCODER_INITS:
        starts = join_starts(starts, proposal_starts(model.propose, model.decoder, cons, frame.points, frame.viewpoint,
                                                     frame.floor, yaws, centre, frame.scales, cfg))
    return starts


def fit_posed(decoder: Decoder, cons: Constraints, frame: PosedFrame, starts: tuple, codes: torch.Tensor, families: list | None,
              infer_cfg: InferConfig, prior_of: SizePriorOf | None = None,
              progress: Callable[[int, int, float], None] | None = None
              ) -> tuple[torch.Tensor, Pose, dict, tuple[float, float], dict]:
    """Pose, size and code fitted to the constraints ``cons`` of an upright ``frame``
    (``posed_frame``) from the scored ``starts``: the joint fit (``pose.fit_pose``), the second
    round on a grid of places when ``infer_cfg.pose_refit_iters`` > 0 (``pose.second_round``,
    over ``codes`` of ``families``), then the fitted scale's interval (``pose.scale_interval``).
    ``prior_of``: the family size prior (``size_prior_of``; None: none). Returns ``(code (d,),
    Pose, fit report, interval, seconds per stage)``."""
    code, pose, fit = fit_pose(decoder, cons, frame.floor, starts, 1.0, posed_fit_config(infer_cfg), progress,
                               prior_of)
    seconds = {"optimise": fit["seconds"]}
    if infer_cfg.pose_refit_iters > 0:
        t1 = time.perf_counter()
        code, pose, refit = second_round(decoder, codes, cons, frame.floor, code, pose, frame.scales, infer_cfg,
                                         infer_cfg.pose_refit_iters, families, prior_of)
        fit["refit"] = {"kept_first_round": refit["kept_first_round"], "final_loss": refit["final_loss"]}
        fit["final_loss"] = refit["final_loss"]
        seconds["refit"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    interval = scale_interval(decoder, code, pose, cons, frame.floor, infer_cfg)
    seconds["scale_interval"] = time.perf_counter() - t1
    return code, pose, fit, interval, seconds


def reconstruct_posed(model: TrainedModel, cloud: np.ndarray, viewpoint: np.ndarray | None, up: np.ndarray,
                      infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                      floor: float | None = None, name: str = "cloud", heights: np.ndarray | None = None,
                      empty: EmptyRays | None = None, split_objects: bool = True,
                      progress: Callable[[int, int, float], None] | None = None):
    """``reconstruct_cloud`` for a cloud in its own frame and units (``--pose auto``): the
    object stands on a floor whose normal is ``up (3,)``, at any yaw, place and size. Turns the
    cloud so up is +y, takes the floor height ``floor`` (along ``up``; None: the lowest point),
    scores every training code at the footprint's yaws and at the scale that makes it as tall as
    the cloud (``pose.pose_starts``), fits pose and code together (``fit_posed``), adapts the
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

    t0 = time.perf_counter()
    decoder = model.decoder
    infer_cfg = resolve_init(dataclasses.replace(infer_cfg, clamp=model.clamp), model)
    n_in = len(cloud)
    cloud, _ = prepare_cloud(cloud, infer_cfg, name)
    warnings = []
    if split_objects:
        keep, others = object_mask(cloud)
        warnings, cloud = other_objects_warning(int(keep.sum()), others), cloud[keep]
    codes, families, heights = search_codes(model, infer_cfg, heights)
    frame = posed_frame(cloud, viewpoint, up, floor, heights, empty, name)
    cons = build_constraints(frame.points, frame.viewpoint, infer_cfg, empty=frame.empty)
    starts = pose_search_starts(model, cons, frame, infer_cfg, (codes, families))
    metres = INPUT_METRES[infer_cfg.units]
    prior_of = size_prior_of(model, frame.unit * metres)
    t_start = time.perf_counter() - t0
    code, pose, fit, interval, fit_seconds = fit_posed(decoder, cons, frame, starts, codes, families, infer_cfg,
                                                       prior_of, progress)
    seconds = {"constraints_and_starts": t_start, **fit_seconds}
    model_cons = to_model_constraints(cons, pose)
    res, adapted = adapted_mesh(decoder, code, model_cons, infer_cfg, extract_cfg, seconds)
    placed = frame.place(pose)
    res = dataclasses.replace(res, vertices=placed.to_capture(res.vertices))
    height = float(np.ptp(res.vertices @ (np.asarray(up, dtype=np.float64) / np.linalg.norm(up)))) if len(res.vertices) else 0.0
    size = size_report(model, code, placed.scale * metres, height * metres, interval, pose.scale, infer_cfg.family)
    info = {"points_in": n_in, "points_used": len(cloud), "iters_run": fit["iters"], "final_loss": fit["final_loss"],
            "constraints": len(cons.points), "seconds": seconds, "code": code.cpu().numpy(), "infer": infer_cfg,
            "adapt": adapted, "warnings": warnings + ([] if viewpoint is not None else
            ["no viewpoint given or recorded: fitting surface points only (weaker; pass --viewpoint)"]),
            "pose": {**_pose_report(model.decoder, code, model_cons.points[:len(cloud)], model.clamp, placed, pose, up,
                                    frame.floor * frame.unit, fit), "size": size}}
    info["warnings"] += size_warning(size, empty is not None)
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

    sub = surface[::max(1, len(surface) // 2000)]
    identifiable = yaw_identifiable(decoder, code, sub, clamp)
    with torch.no_grad():
        pts = torch.as_tensor(sub, dtype=torch.float32, device=code.device)
        residual = float(decoder(code.expand(len(pts), -1), pts).float().abs().median())
    return {"transform": placed.matrix().tolist(), "scale": placed.scale, "surface_residual": residual,
            "yaw_deg": float(np.degrees(pose.yaw)) if identifiable else None, "yaw_identifiable": identifiable,
            "up": [float(x) for x in np.asarray(up) / np.linalg.norm(up)], "floor": floor,
            "start_losses": fit["losses"], "kept_start": fit["kept_start"], **({"refit": fit["refit"]} if "refit" in fit else {})}
