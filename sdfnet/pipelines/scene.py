"""The object-level map of a scene capture: one code and one pose per object, nothing for the
space between (``sdfnet reconstruct --scene``), and its evaluation against a generated scene
(``sdfnet evaluate --scene``).

A scene-sized dense field spends its queries on empty air; here work grows with the objects and
their surfaces: ``segment.observe_scene`` finds the objects, ``pipelines.posed.reconstruct_posed`` fits
each (pose and code, its own evidence), and each mesh is extracted on a grid over its own frame
only. Output layout (``write_scene_map``), in the capture's frame::

    DIR/scene.ply          every object's mesh in one file
    DIR/objects/<k>.ply    object k
    DIR/objects.json       {"objects": [{"mesh", "transform" (4x4 row-major model -> capture),
                           "scale", "family", "points", "loss", ...}], settings, seconds, versions}
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sdfnet.config import CaptureConfig, EvalConfig, ExtractConfig, InferConfig, SceneConfig
from sdfnet.data.scenes import OBJECTS_DIR, OBJECTS_FILE, SCENE_MESH, read_scene, scene_file
from sdfnet.errors import SdfnetError
from sdfnet.eval.metrics import evaluate_meshes
from sdfnet.geometry.meshes import concatenate_meshes
from sdfnet.io import check_outputs, current_umask, load_mesh, resolved, versions, write_json, write_mesh
from sdfnet.pipelines.capture import load_input
from sdfnet.pipelines.cloud import resolve_init
from sdfnet.pipelines.posed import reconstruct_posed, start_heights
from sdfnet.prior.model import TrainedModel
from sdfnet.runtime import adapt_cpu_threads
from sdfnet.sensing.capture import Camera
from sdfnet.sensing.scan import sidecar_path
from sdfnet.sensing.segment import observe_scene


def nearest_family(model: TrainedModel, code: torch.Tensor) -> str:
    """The family of the training shape whose code is nearest ``code (d,)``."""
    return model.families[int((model.codes - code).pow(2).sum(1).argmin())]


def _dense_scene_queries(results: list, infos: list, resolution: int) -> dict:
    """What a dense grid over the map's bounding box (every object's mesh) would query at the
    cell of the finest object grid (its model frame's 2 units over ``resolution`` cells, times
    its scale: the detail the map keeps of its smallest object, everywhere) and at the coarsest's,
    with those cells (capture units)."""
    verts = [r.vertices for r in results if len(r.vertices)]
    if not verts:
        return {"finest": 0, "coarsest": 0, "finest_cell": 0.0, "coarsest_cell": 0.0}
    v = np.concatenate(verts)
    cells = [2.0 / (resolution - 1) * info["pose"]["scale"] for info in infos]
    count = lambda cell: int(np.prod(np.ceil((v.max(0) - v.min(0)) / cell) + 1))
    return {"finest": count(min(cells)), "coarsest": count(max(cells)), "finest_cell": min(cells),
            "coarsest_cell": max(cells)}


def _object_entry(obs, res, info: dict) -> dict:
    """``objects.json``'s entry of one fitted object (its ``Observation``, ``ExtractResult`` and
    ``reconstruct_posed`` info)."""
    return {"points": len(obs.points), "base": obs.floor, "family": info["family"],
            "transform": info["pose"]["transform"], "scale": info["pose"]["scale"],
            "yaw_deg": info["pose"]["yaw_deg"], "loss": info["final_loss"],
            "surface_residual": info["pose"]["surface_residual"], "queries": res.queries,
            "fit_rows": info["infer"].pose_iters * info["infer"].pose_batch, "seconds": info["seconds"],
            "warnings": info["warnings"]}


def reconstruct_scene(model: TrainedModel, depth: np.ndarray, camera: Camera, capture_cfg: CaptureConfig = CaptureConfig(),
                      infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                      scene_cfg: SceneConfig = SceneConfig(), up: np.ndarray | None = None, name: str = "capture",
                      progress: Callable[[int, int, str], None] | None = None) -> tuple[list, dict]:
    """Every object of the depth capture ``depth (h, w)`` (seen by ``camera``; its world, or the
    camera's frame without an extrinsic) reconstructed with its own pose and code, largest first,
    at most ``scene_cfg.max_objects`` (the rest named in a warning); an object whose fit fails (no
    surface on its grid) is left out with a warning that names it. Returns ``(results, info)``:
    one ``ExtractResult`` per object (capture frame) and ``info`` with ``objects`` (per object:
    transform, scale, family, points, loss, seconds, queries, warnings), ``failed``, the
    segmentation's counts, the queries against a dense scene grid, and seconds per stage.
    ``progress(k, n, what)`` after each object."""
    t0 = time.perf_counter()
    infer_cfg = resolve_init(infer_cfg, model)
    scene = observe_scene(depth, camera, capture_cfg, up, name)
    warnings, found = list(scene.warnings), scene.objects
    if len(found) > scene_cfg.max_objects:
        warnings.append(f"{len(found)} objects found: reconstructing the {scene_cfg.max_objects} largest "
                        f"(--max-objects); {len(found) - scene_cfg.max_objects} with "
                        f"{sum(len(o.points) for o in found[scene_cfg.max_objects:])} points left out")
        found = found[:scene_cfg.max_objects]
    if not found:
        warnings.append(f"{name}: nothing stands on the floor: the map has no objects")
    heights = start_heights(model, infer_cfg.family)
    seconds = {"observe": time.perf_counter() - t0, "objects": 0.0}
    results, objects, infos, failed = [], [], [], []
    for k, obs in enumerate(found):
        t1 = time.perf_counter()
        try:
            res, info = reconstruct_posed(model, obs.points, obs.viewpoint, obs.up, infer_cfg, extract_cfg, obs.floor,
                                          f"{name} object {k}", heights, obs.empty, split_objects=False)
        except SdfnetError as e:
            warnings.append(f"object {k} ({len(obs.points)} points at base {obs.floor:.3g}) left out: {e}")
            failed.append({"points": len(obs.points), "base": obs.floor, "error": str(e)})
            continue
        finally:
            seconds["objects"] += time.perf_counter() - t1
        info["seconds"]["total"] = time.perf_counter() - t1
        info["family"] = nearest_family(model, torch.as_tensor(info["code"], device=model.codes.device))
        results.append(res)
        infos.append(info)
        objects.append(_object_entry(obs, res, info))
        if progress:
            progress(k + 1, len(found), info["family"])
    dense = _dense_scene_queries(results, infos, extract_cfg.resolution)
    queries = sum(r.queries for r in results)
    seconds["total"] = time.perf_counter() - t0
    info = {"objects": objects, "failed": failed, "pixels": scene.counts, "plane": scene.plane,
            "up": scene.up.tolist(), "floor": scene.floor, "queries": queries, "dense_scene_queries": dense,
            "query_ratio": queries / dense["finest"] if dense["finest"] else None,
            "query_ratio_coarsest": queries / dense["coarsest"] if dense["coarsest"] else None,
            "fit_rows": sum(o["fit_rows"] for o in objects), "seconds": seconds, "warnings": warnings,
            "infer": infer_cfg}
    return results, info


MAP_FORMAT = "sdfnet-objects/1"


def not_map_parts(out: Path) -> list[str]:
    """What the map folder ``out`` holds besides a map's own parts (``objects.json``,
    ``scene.ply``, ``objects/<k>.ply``): files a new map must not delete with the old one."""
    strays = sorted(p.name for p in out.iterdir() if p.name not in (OBJECTS_FILE, SCENE_MESH, OBJECTS_DIR))
    objects = out / OBJECTS_DIR
    if objects.is_dir() and not objects.is_symlink():
        strays += sorted(f"{OBJECTS_DIR}/{p.name}" for p in objects.iterdir()
                         if not (p.suffix == ".ply" and p.stem.isdigit() and p.is_file()))
    elif objects.exists() or objects.is_symlink():
        strays.append(OBJECTS_DIR)
    return strays


def check_map_folder(out: Path, inputs=()) -> None:
    """Refuse (one line) a map folder ``out`` that holds something other than a map (a map
    replaces the folder whole), or that holds one of ``inputs`` (it would go with it)."""
    out = Path(out)
    if not out.exists():
        return
    mine = out.is_dir() and (out / OBJECTS_FILE).is_file()
    if mine:
        try:
            mine = json.loads((out / OBJECTS_FILE).read_text()).get("format") == MAP_FORMAT
        except (ValueError, UnicodeDecodeError, AttributeError, OSError):
            mine = False
    if not (mine or (out.is_dir() and not any(out.iterdir()))):
        raise SdfnetError(f"{out}: exists and is not a scene map (no {OBJECTS_FILE} of format {MAP_FORMAT}); "
                          f"pick a new folder")
    strays = not_map_parts(out) if mine else []
    if strays:
        more = f" (and {len(strays) - 1} more)" if len(strays) > 1 else ""
        raise SdfnetError(f"{out}: holds {strays[0]}{more}, which is not part of a scene map: replacing the map "
                          f"would delete it; move it out or pick another folder")
    here = resolved(out)
    for p in inputs:
        if p is not None and here in (resolved(p), *resolved(p).parents):
            raise SdfnetError(f"{out}: holds the input {p}, which replacing the map would delete; pick another folder")


def _swap_in(tmp: Path, out: Path) -> None:
    """Rename the finished folder ``tmp`` onto ``out``; an old map there is moved aside first and
    put back if the rename fails."""
    if not out.exists():
        tmp.rename(out)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    aside.rmdir()
    out.rename(aside)
    try:
        tmp.rename(out)
    except BaseException:
        aside.rename(out)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def write_scene_map(out: str | Path, results: list, info: dict, extra: dict | None = None) -> dict:
    """Write the map (module docstring's layout) into the folder ``out``, all or nothing: built
    in a temporary sibling folder, then renamed over ``out`` (an old map there is replaced; on a
    failure it stays). Returns the ``objects.json`` dict."""
    out = Path(out)
    check_map_folder(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / OBJECTS_DIR).mkdir()
        objects = []
        for k, (res, obj) in enumerate(zip(results, info["objects"])):
            write_mesh(tmp / OBJECTS_DIR / f"{k}.ply", res.vertices, res.faces)
            objects.append({"id": k, "mesh": f"{OBJECTS_DIR}/{k}.ply", **obj})
        if results:
            write_mesh(tmp / SCENE_MESH, *concatenate_meshes(results))
        doc = {"format": MAP_FORMAT, "mesh": SCENE_MESH if results else None, "objects": objects,
               **{k: v for k, v in info.items() if k != "objects"}, **(extra or {}), "versions": versions()}
        doc["infer"] = dataclasses.asdict(doc["infer"]) if dataclasses.is_dataclass(doc["infer"]) else doc["infer"]
        write_json(tmp / OBJECTS_FILE, doc)
        os.chmod(tmp, 0o777 & ~current_umask())
        _swap_in(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return doc


def reconstruct_scene_file(run_dir: str | Path, capture_path: str | Path, out: str | Path,
                           infer_cfg: InferConfig = InferConfig(), extract_cfg: ExtractConfig = ExtractConfig(),
                           capture_cfg: CaptureConfig = CaptureConfig(), scene_cfg: SceneConfig = SceneConfig(),
                           camera: str | Path | None = None, up: np.ndarray | None = None, device: str = "auto",
                           progress: Callable[[int, int, str], None] | None = None) -> dict:
    """``reconstruct_scene`` of the depth capture file ``capture_path`` (a 16-bit ``.png`` or a
    float ``.npy``, with its Open3D camera file ``camera``, default ``CAP.json`` beside it) with
    the run ``run_dir``, written to the folder ``out`` (``write_scene_map``); returns the
    ``objects.json`` dict (settings, seconds, queries)."""
    t0 = time.perf_counter()
    capture_path = Path(capture_path)
    inputs = [capture_path, sidecar_path(capture_path), run_dir] + ([camera] if camera else [])
    check_outputs([Path(out) / OBJECTS_FILE], inputs)
    check_map_folder(Path(out), inputs)
    kind, depth, cam = load_input(capture_path, Path(camera) if camera else None, capture_cfg, False, [])
    if kind != "capture":
        raise SdfnetError(f"{capture_path}: --scene takes a depth capture (a .png, or a .npy with its camera file), "
                          f"not a point cloud")
    threads = adapt_cpu_threads(infer_cfg.threads)
    model = TrainedModel.load(run_dir, device)
    load_s = time.perf_counter() - t0
    results, info = reconstruct_scene(model, depth, cam, capture_cfg, infer_cfg, extract_cfg, scene_cfg, up,
                                      str(capture_path), progress)
    info["seconds"] = {"load": load_s, **info["seconds"]}
    t1 = time.perf_counter()
    extra = {"run": str(run_dir), "capture": str(capture_path), "camera": str(camera or sidecar_path(capture_path)),
             "capture_config": dataclasses.asdict(capture_cfg), "extract": dataclasses.asdict(extract_cfg),
             "scene": dataclasses.asdict(scene_cfg), "device": str(model.device), "threads": threads}
    doc = write_scene_map(out, results, info, extra)
    doc["seconds"]["write"] = time.perf_counter() - t1
    doc["seconds"]["total"] = time.perf_counter() - t0
    return doc


MATCH_DISTANCE = 0.5
"""A predicted object matches a true one when their centres (bounding-box centres) lie within
half the true object's longest side; farther, the true one is missed and the predicted invented."""


def _centre(vertices: np.ndarray) -> np.ndarray:
    return (vertices.min(0) + vertices.max(0)) / 2


def evaluate_scene(pred: str | Path, truth: str | Path, cfg: EvalConfig = EvalConfig()) -> dict:
    """A scene map (``pred``: its folder or ``objects.json``) against a generated scene (``truth``:
    its ``scene.json``), both in the same frame (the capture's extrinsic world = the scene's):
    predicted and true objects matched by centre distance (``scipy.optimize.linear_sum_assignment``;
    a pair counts within ``MATCH_DISTANCE``), each match's metrics (``metrics.evaluate_meshes``,
    lengths in the true object's longest edge), the objects missed and invented, and the whole
    scene's Chamfer-L1 and F-scores (lengths in the true scene's longest edge)."""
    from scipy.optimize import linear_sum_assignment

    pred, truth = Path(pred), Path(truth)
    pred_file, truth_file = (scene_file(p) or (p if p.suffix.lower() == ".json" and p.is_file() else None)
                             for p in (pred, truth))
    if pred_file is None:
        raise SdfnetError(f"{pred}: not a scene map (a `reconstruct --scene` folder or its {OBJECTS_FILE}); "
                          f"without --scene, evaluate compares two meshes")
    if truth_file is None:
        raise SdfnetError(f"{truth}: not a scene (a generated scene's scene.json, or a scene map); without "
                          f"--scene, evaluate compares two meshes")
    p_doc, t_doc = read_scene(pred_file), read_scene(truth_file)
    p_meshes = [load_mesh(pred_file.parent / o["mesh"]) for o in p_doc["objects"]]
    t_meshes = [load_mesh(truth_file.parent / o["mesh"]) for o in t_doc["objects"]]
    p_c = np.array([_centre(m.vertices) for m in p_meshes]).reshape(-1, 3)
    t_c = np.array([_centre(m.vertices) for m in t_meshes]).reshape(-1, 3)
    t_size = np.array([float((m.vertices.max(0) - m.vertices.min(0)).max()) for m in t_meshes])
    dist = np.linalg.norm(p_c[:, None] - t_c[None], axis=2) if len(p_c) and len(t_c) else np.zeros((len(p_c), len(t_c)))
    reach = MATCH_DISTANCE * np.maximum(t_size, 1e-12)
    # cost in units of each true object's reach, pairs beyond it barred: the assignment then
    # maximises the matches that count before it minimises their distances
    cost = np.where(dist <= reach, dist / reach, len(t_c) + 1.0)
    rows, cols = linear_sum_assignment(cost) if cost.size else (np.zeros(0, int), np.zeros(0, int))
    ok = dist[rows, cols] <= reach[cols]
    matches = []
    for i, j in zip(rows[ok], cols[ok]):
        m = evaluate_meshes(p_meshes[i], t_meshes[j], n=cfg.samples, seed=cfg.seed, iou=False)
        matches.append({"pred": int(i), "true": int(j), "family": t_doc["objects"][j].get("family"),
                        "pred_family": p_doc["objects"][i].get("family"),
                        "centre_error": float(dist[i, j]), **m})
    matched_p, matched_t = {m["pred"] for m in matches}, {m["true"] for m in matches}
    out = {"objects_true": len(t_meshes), "objects_pred": len(p_meshes), "matched": len(matches),
           "missed": [j for j in range(len(t_meshes)) if j not in matched_t],
           "invented": [i for i in range(len(p_meshes)) if i not in matched_p], "matches": matches}
    scene_mesh = t_doc.get("mesh")
    if scene_mesh and p_doc.get("mesh"):
        out["scene"] = evaluate_meshes(load_mesh(pred_file.parent / p_doc["mesh"]),
                                       load_mesh(Path(truth).parent / scene_mesh), n=cfg.samples, seed=cfg.seed,
                                       iou=False)
    return out
