"""Reconstruct a point cloud given in the model's frame: constraints, starts, the code fit, the
decoder's adaptation and the extraction.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from sdfnet.config import ENCODER_INITS, ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.fit.adapt import adapt_decoder
from sdfnet.fit.constraints import Constraints, build_constraints, check_viewpoint, prepare_cloud
from sdfnet.fit.latent import fit_latent, initial_code
from sdfnet.frame import FRAME_BOUNDS
from sdfnet.geometry.extract import extract_mesh
from sdfnet.prior.model import Decoder, LatentField, TrainedModel
from sdfnet.runtime import adapt_cpu_threads
from sdfnet.sensing.evidence import EmptyRays

FRAME_REFUSE_FRACTION, FRAME_REFUSE_MARGIN = 0.5, 0.5
"""Refuse when over half of the cloud lies more than 0.5 beyond the cube: nothing the model
knows can explain it."""


def deepsdf_protocol() -> tuple[InferConfig, ExtractConfig]:
    """DeepSDF's reconstruct.py: 800 Adam iterations x 8000 samples, lr 5e-3 dropped x0.1 at 400,
    code init N(0, 0.01^2), no early stop; dense 256^3 grid."""
    return (InferConfig(iters=800, lr=5e-3, lr_drop_at=0.5, batch=8000, init="random", patience=0),
            ExtractConfig(resolution=256, method="dense"))


FRAME_WARN_FRACTION = 0.01
"""Warn when more than 1 % of a cloud lies outside the frame cube: a scan of a shape of the
training families never does (every shape lies within 0.92 of the centre), so such a cloud is
probably in another frame or scale."""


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
