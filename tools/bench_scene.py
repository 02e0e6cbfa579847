"""Scenes: the object-level map of one depth capture per scene, against the truth and against the
same objects captured alone.

    python tools/bench_scene.py RUN_DIR [--recipe datasets/scenes.toml] [--scenes 20] [--single 2]
                                [--width 640 --height 480] [--out tools/results/bench_scene]
                                [--gallery 0] [--device auto]

Per scene of the recipe (``sdfnet generate``'s scenes), one depth capture from the scene's own
viewpoint, floor in view, extrinsic into the scene's frame; ``objectmap.reconstruct_scene`` with the
defaults, then ``objectmap.evaluate_scene``. An object counts as visible with its number of
capture pixels within 5 mm of its mesh (nearer than to any other object). The targets (issue 15):
recall of the objects with >= 200 visible pixels, invented objects, per-object F@1 % against the
same object captured alone from the same viewpoint and reconstructed with ``--pose auto``
(``--single`` objects per scene, largest first: the pose issue's single-object posed result, side
by side), time per scene against (1 + 1.2 K) single-object reconstructions, and extraction queries
against a dense grid over the scene as fine as its finest object's. Writes OUT.md, OUT.csv and,
with ``--gallery K``, OUT_gallery.png (scene K: capture, map coloured by object, truth).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdfnet.config import CaptureConfig, EvalConfig, ExtractConfig, InferConfig, ScanConfig, SceneConfig  # noqa: E402
from sdfnet.files import load_mesh  # noqa: E402
from sdfnet.metrics import evaluate_meshes  # noqa: E402
from sdfnet.model import TrainedModel  # noqa: E402
from sdfnet.objectmap import evaluate_scene, reconstruct_scene, write_scene_map  # noqa: E402
from sdfnet.pipeline import reconstruct_capture  # noqa: E402
from sdfnet.scan import scan_depth  # noqa: E402
from sdfnet.scenes import generate_scenes, load_scene_recipe, read_scene  # noqa: E402

VISIBLE_DISTANCE = 0.005
"""A capture pixel belongs to the object whose mesh is nearest, within 5 mm (the scan is exact)."""
RECALL_POINTS = 200
"""The issue's bar: objects with at least 200 visible points must be found."""
EVAL_SAMPLES = 30_000
"""Surface samples per mesh for the metrics (ConvONet's 100 000 cost 4x the time; F@1 % moves by
under 0.01 at 30 000 on these meshes)."""


def visible_counts(points: np.ndarray, meshes: list) -> np.ndarray:
    """``(k,)`` capture points ``points (n, 3)`` on each of ``meshes`` (nearest, within
    ``VISIBLE_DISTANCE``)."""
    import igl

    if not meshes:
        return np.zeros(0, int)
    d = np.stack([np.abs(igl.signed_distance(points, np.asarray(m.vertices, float), np.asarray(m.faces, np.int64))[0])
                  for m in meshes], 1)
    near = d.min(1) < VISIBLE_DISTANCE
    return np.bincount(d.argmin(1)[near], minlength=len(meshes))


def single_object(model, mesh, viewpoint, scan_cfg, infer_cfg, extract_cfg) -> tuple[float, float]:
    """(F@1 %, seconds) of ``mesh`` captured alone from ``viewpoint`` and reconstructed posed."""
    import trimesh

    depth, cam = scan_depth(mesh, viewpoint, scan_cfg)
    t0 = time.perf_counter()
    res, _ = reconstruct_capture(model, depth, cam, CaptureConfig(), infer_cfg, extract_cfg, "single", pose="auto")
    seconds = time.perf_counter() - t0
    pred = trimesh.Trimesh(res.vertices, res.faces, process=False)
    return evaluate_meshes(pred, mesh, n=EVAL_SAMPLES, iou=False)["fscore@0.01"], seconds


def render_gallery(path: Path, depth, cam, map_dir: Path, truth_json: Path) -> None:
    from sdfnet.viz import Panel, render_panels

    pts = cam.back_project(depth, np.isfinite(depth))
    pred, truth = read_scene(map_dir / "objects.json"), read_scene(truth_json)
    pm = [load_mesh(map_dir / o["mesh"]) for o in pred["objects"]]
    tm = [load_mesh(truth_json.parent / o["mesh"]) for o in truth["objects"]]
    lo = np.concatenate([m.vertices for m in tm]).min(0)
    hi = np.concatenate([m.vertices for m in tm]).max(0)
    pts = pts[(pts[:, 1] > 0.01) & (pts >= lo - 0.2).all(1) & (pts <= hi + 0.2).all(1)]
    centre, eye = (lo + hi) / 2, cam.centre()
    camera = [tuple(centre + 1.1 * (eye - centre)), tuple(centre), (0.0, 1.0, 0.0)]
    row = [Panel(clouds=[pts], title="capture (above the floor)"),
           Panel(meshes=[(m.vertices, m.faces) for m in pm], title=f"map: {len(pm)} objects"),
           Panel(meshes=[(m.vertices, m.faces) for m in tm], title=f"truth: {len(tm)} objects")]
    render_panels([row], path, camera=camera)


def run_scene(model, scene_json: Path, work: Path, scan_cfg, infer_cfg, extract_cfg, singles: int) -> dict:
    doc = read_scene(scene_json)
    meshes = [load_mesh(scene_json.parent / o["mesh"]) for o in doc["objects"]]
    depth, cam = scan_depth(load_mesh(scene_json.parent / doc["mesh"]), doc["viewpoint"], scan_cfg)
    visible = visible_counts(cam.back_project(depth, np.isfinite(depth)), meshes)
    t0 = time.perf_counter()
    results, info = reconstruct_scene(model, depth, cam, CaptureConfig(), infer_cfg, extract_cfg, SceneConfig(),
                                      name=doc["id"])
    seconds = time.perf_counter() - t0
    map_dir = work / doc["id"]
    write_scene_map(map_dir, results, info)
    ev = evaluate_scene(map_dir, scene_json, EvalConfig(samples=EVAL_SAMPLES))
    by_true = {m["true"]: m for m in ev["matches"]}
    single = {}
    for j in np.argsort(-visible)[:singles]:
        if visible[j] >= RECALL_POINTS:
            single[int(j)] = single_object(model, meshes[j], doc["viewpoint"], scan_cfg, infer_cfg, extract_cfg)
    objects = [{"scene": doc["id"], "object": j, "family": o["family"], "on_top": o["on"] is not None,
                "visible": int(visible[j]), "found": j in by_true,
                "fscore@0.01": by_true[j]["fscore@0.01"] if j in by_true else float("nan"),
                "chamfer_l1": by_true[j]["chamfer_l1"] if j in by_true else float("nan"),
                "fitted_family": by_true[j]["pred_family"] if j in by_true else "",
                "single_fscore@0.01": single.get(j, (np.nan, np.nan))[0],
                "single_seconds": single.get(j, (np.nan, np.nan))[1]}
               for j, o in enumerate(doc["objects"])]
    return {"id": doc["id"], "k": len(meshes), "seconds": seconds, "found": len(results),
            "invented": len(ev["invented"]), "queries": info["queries"],
            "query_ratio": info["query_ratio"], "query_ratio_coarsest": info["query_ratio_coarsest"],
            "scene_fscore@0.01": ev.get("scene", {}).get("fscore@0.01", float("nan")),
            "scene_chamfer_l1": ev.get("scene", {}).get("chamfer_l1", float("nan")),
            "objects": objects, "depth": depth, "cam": cam, "map": map_dir}


def summary(scenes: list[dict], args) -> str:
    objs = [o for s in scenes for o in s["objects"]]
    big = [o for o in objs if o["visible"] >= RECALL_POINTS]
    found = [o for o in objs if o["found"]]
    paired = [o for o in objs if o["found"] and np.isfinite(o["single_fscore@0.01"])]
    single_t = np.nanmedian([o["single_seconds"] for o in objs]) if any(np.isfinite(o["single_seconds"]) for o in objs) else np.nan
    k = np.median([s["k"] for s in scenes])
    t_scene = float(np.median([s["seconds"] for s in scenes]))
    f_scene = np.median([o["fscore@0.01"] for o in paired]) if paired else np.nan
    f_single = np.median([o["single_fscore@0.01"] for o in paired]) if paired else np.nan
    lines = [
        "# Scenes: the object-level map against the truth and against each object alone", "",
        f"`python tools/bench_scene.py {args.run} --recipe {args.recipe} --scenes {len(scenes)} --single {args.single} "
        f"--width {args.width} --height {args.height}`: one {args.width}x{args.height} depth capture per scene from "
        f"its own viewpoint (floor in view, extrinsic into the scene's frame), `reconstruct --scene` defaults, "
        f"F@1 % (ConvONet's, each true object's longest edge), {EVAL_SAMPLES} samples per mesh.", "",
        "| target | measured |", "|---|---|",
        f"| recall, objects with >= {RECALL_POINTS} visible points (>= 95 %) | "
        f"{100 * np.mean([o['found'] for o in big]):.1f} % ({sum(o['found'] for o in big)} of {len(big)}) |",
        f"| invented objects on {len(scenes)} scenes (0) | {sum(s['invented'] for s in scenes)} |",
        f"| per-object median F@1 % / the same objects alone, posed ({len(paired)} pairs; >= 0.85) | "
        f"{f_scene:.3f} / {f_single:.3f} = {f_scene / f_single:.2f} |",
        f"| median time per scene / (1 + 1.2 K) x the single-object posed reconstruction (<= 1) | "
        f"{t_scene:.1f} s / ((1 + 1.2 x {k:g}) x {single_t:.1f} s) = {t_scene / ((1 + 1.2 * k) * single_t):.2f} |",
        f"| extraction queries / dense scene grid at the finest object's cell (<= 2 %) | "
        f"median {100 * np.median([s['query_ratio'] for s in scenes if s['query_ratio']]):.3g} % "
        f"(at the coarsest object's cell: {100 * np.median([s['query_ratio_coarsest'] for s in scenes if s['query_ratio_coarsest']]):.3g} %) |",
        f"| all found objects: median F@1 % | {np.median([o['fscore@0.01'] for o in found]):.3f} ({len(found)} objects) |",
        f"| scene-level median F@1 % / Chamfer-L1 (the scene's longest edge) | "
        f"{np.nanmedian([s['scene_fscore@0.01'] for s in scenes]):.3f} / "
        f"{np.nanmedian([s['scene_chamfer_l1'] for s in scenes]):.4f} |", "",
        "| family | objects | visible (median) | found | F@1 % in the scene | F@1 % alone (n) |", "|---|---|---|---|---|---|"]
    for fam in sorted({o["family"] for o in objs}):
        fo = [o for o in objs if o["family"] == fam]
        fp = [o for o in fo if o["found"] and np.isfinite(o["single_fscore@0.01"])]
        ff = [o["fscore@0.01"] for o in fo if o["found"]]
        lines.append(f"| {fam} | {len(fo)} | {int(np.median([o['visible'] for o in fo]))} | "
                     f"{sum(o['found'] for o in fo)} | {np.median(ff) if ff else float('nan'):.3f} | "
                     f"{np.median([o['single_fscore@0.01'] for o in fp]) if fp else float('nan'):.3f} ({len(fp)}) |")
    lines += ["", "| scene | K | found | invented | s | queries | % of dense (finest / coarsest cell) | scene F@1 % |",
              "|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        lines.append(f"| {s['id']} | {s['k']} | {s['found']} | {s['invented']} | {s['seconds']:.1f} | {s['queries']} | "
                     f"{100 * (s['query_ratio'] or 0):.3g} / {100 * (s['query_ratio_coarsest'] or 0):.3g} | "
                     f"{s['scene_fscore@0.01']:.3f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--recipe", default="datasets/scenes.toml")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--single", type=int, default=2, help="objects per scene also reconstructed alone (largest first)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--out", default="tools/results/bench_scene")
    ap.add_argument("--gallery", type=int, default=-1, help="scene index drawn to OUT_gallery.png (-1: none)")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args()
    recipe = dataclasses.replace(load_scene_recipe(args.recipe), scenes=args.scenes)
    scan_cfg = ScanConfig(floor=True, width=args.width, height=args.height, seed=0)
    model = TrainedModel.load(args.run, args.device)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        manifest = generate_scenes(recipe, work / "set")
        scenes = []
        for entry in manifest["scenes"]:
            s = run_scene(model, work / "set" / entry["json"], work / "maps", scan_cfg, InferConfig(), ExtractConfig(),
                          args.single)
            print(f"{s['id']}: K {s['k']} found {s['found']} invented {s['invented']} {s['seconds']:.1f} s", flush=True)
            if len(scenes) == args.gallery:
                render_gallery(Path(f"{args.out}_gallery.png"), s["depth"], s["cam"], s["map"],
                               work / "set" / entry["json"])
            scenes.append(s)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = summary(scenes, args)
    out.with_suffix(".md").write_text(text)
    rows = [o for s in scenes for o in s["objects"]]
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(text)


if __name__ == "__main__":
    main()
