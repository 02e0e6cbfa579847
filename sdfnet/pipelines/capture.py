"""Depth captures: route an input file to the cloud or the capture path, and reconstruct a capture
from every pixel's evidence.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.io import load_cloud, read_json
from sdfnet.pipelines.cloud import reconstruct_cloud
from sdfnet.pipelines.posed import check_pose, reconstruct_posed
from sdfnet.prior.model import TrainedModel
from sdfnet.sensing.capture import DEFAULT_DEPTH_SCALE, Camera, camera_from_json, read_depth, recorded_depth_scale
from sdfnet.sensing.evidence import observe
from sdfnet.sensing.scan import sidecar_path
from sdfnet.sensing.segment import observe_posed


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
    check_pose(pose)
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
    doc = read_json(cam_path)  # read once: the camera, and the depth scale sdfnet recorded in it
    camera = camera_from_json(doc, cam_path)
    scale = capture_cfg.depth_scale or recorded_depth_scale(doc) or DEFAULT_DEPTH_SCALE
    return "capture", read_depth(input_path, scale), camera
