"""End-to-end functions the CLI verbs wrap: reconstruct a cloud with a trained run, and the demo.

Imports every stage; only the CLI and the benchmark import it.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.io import MESH_SUFFIXES, check_outputs, check_suffix, versions, write_mesh
from sdfnet.pipelines.budget import check_budget, plan_budget
from sdfnet.pipelines.capture import load_input, reconstruct_capture
from sdfnet.pipelines.cloud import reconstruct_cloud
from sdfnet.pipelines.posed import check_pose, reconstruct_posed
from sdfnet.prior.model import TrainedModel
from sdfnet.runtime import adapt_cpu_threads
from sdfnet.sensing.scan import read_viewpoint, sidecar_path


WORLD_UP = np.array([0.0, 1.0, 0.0])
"""A cloud's up where none is given: +y, as in the world frames of Open3D, trimesh and glTF (and
of ``sdfnet generate``'s metric meshes). A camera frame (y down) needs ``--up 0,-1,0``."""


def reconstruct(run_dir: str | Path, cloud_path: str | Path, out: str | Path,
                viewpoint: np.ndarray | None = None, infer_cfg: InferConfig = InferConfig(),
                extract_cfg: ExtractConfig = ExtractConfig(), device: str = "auto",
                log: Callable[[str], None] | None = None, budget: float | None = None,
                column_normals: bool = False, progress: Callable[[int, int, float], None] | None = None,
                camera: str | Path | None = None, capture_cfg: CaptureConfig = CaptureConfig(),
                pose: str = "auto", up: np.ndarray | None = None, floor: float | None = None,
                warn: Callable[[str], None] | None = None) -> dict:
    """Fit a fresh latent code with the frozen decoder of ``run_dir`` to the observation at
    ``cloud_path`` and write the extracted mesh to ``out`` (format from the extension).

    The observation is a point cloud, or a depth capture (``is_capture``: a 16-bit ``.png`` or a
    float ``.npy``) with its Open3D camera file (``camera``, default ``CAP.json`` beside it).
    A cloud's viewpoint comes from ``viewpoint`` or, if None, from the scan's side-car file;
    without one only the surface constraints are used (weaker: nothing says which side is empty).
    ``pose = "auto"`` (default): the input is in a frame of its own, in ``infer_cfg.units``, the
    object standing on a floor normal to ``up`` (default +y; a capture: its extrinsic's world +y,
    or its image's up) at height ``floor`` along it (a cloud: default its lowest point; a capture:
    its support plane): ``reconstruct_posed``, the mesh written in the input's frame, the
    report's ``pose`` holding the transform and the size. ``pose = "given"``: the input lies in
    the model's canonical frame (a capture: its extrinsic's world), and so does the mesh.
    With ``budget`` (seconds) iterations and resolution are chosen by ``plan_budget``.
    ``column_normals``: columns 4-6 of a text/NPY cloud are normals. ``log(line)`` gets the
    budget and per-stage lines, ``warn(line)`` the warnings (default: ``log``). Returns a report: settings,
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
    check_pose(pose)
    kind, obs, extra = load_input(cloud_path, Path(camera) if camera else None, capture_cfg, column_normals, notes)
    posed, up = _frame_flags(cloud_path, kind, extra, pose, up, floor, viewpoint)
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
    report.update(_input_report(info, kind, camera or sidecar_path(cloud_path), capture_cfg))
    for w in report["warnings"] if (warn or log) else ():
        (warn or log)(f"warning: {w}")
    if log:
        log("  ".join(f"{k} {v:.2f}s" for k, v in seconds.items()))
    return report


def _frame_flags(cloud_path: Path, kind: str, extra, pose: str, up: np.ndarray | None, floor: float | None,
                 viewpoint: np.ndarray | None) -> tuple[bool, np.ndarray | None]:
    """Whether ``reconstruct`` fits a pose (``--pose auto``, or a capture whose camera file has no
    extrinsic) and the up it fits it under (a cloud's default: +y); refuses the flags that do not
    apply to the input, naming it."""
    posed = pose == "auto" or (kind == "capture" and extra.extrinsic is None)
    if pose == "auto" and kind == "cloud" and up is None:
        up = WORLD_UP
    if not posed and (up is not None or floor is not None):
        raise SdfnetError("--up and --floor only apply with --pose auto (or a camera file without an extrinsic)")
    if kind == "capture" and floor is not None:
        raise SdfnetError(f"{cloud_path}: a depth capture's floor is the support plane found in it; drop --floor")
    if kind == "capture" and viewpoint is not None:
        raise SdfnetError(f"{cloud_path}: a depth capture's viewpoint is its camera's position; drop --viewpoint")
    return posed, up


def _input_report(info: dict, kind: str, camera: str | Path, capture_cfg: CaptureConfig) -> dict:
    """The report's entries of a posed input (``pose``) and of a capture (its camera file, the
    capture settings, the support plane, the pixel counts and the empty rays)."""
    report = {"pose": info["pose"]} if "pose" in info else {}
    if kind == "capture":
        report.update(camera=str(camera), capture=dataclasses.asdict(capture_cfg), plane=info["plane"],
                      pixels=info["pixels"], empty_rays=info["empty_rays"])
    return report


def _fit_report(info: dict, res) -> dict:
    """The JSON-ready part of a report that describes the fit and the mesh."""
    return {"infer": dataclasses.asdict(info["infer"]),
            **{k: info[k] for k in ("points_in", "points_used", "iters_run", "final_loss", "constraints", "warnings",
                                    "adapt")},
            "decoder_queries": res.queries, "dense_queries": res.dense_queries,
            "vertices": len(res.vertices), "faces": len(res.faces)}
