"""Unknown pose: the same held-out captures reconstructed in the model's frame and moved into a frame of their own.

    python -m tools.bench.pose RUN_DIR DATASET [--shapes 18] [--out tools/results/pose/latest] [--seed 0]
                               [--methods given-cloud,auto-cloud,given-depth,auto-depth,auto-camera]
                               [--set key=value ...] [--gallery SHAPE_ID] [--device auto]

Per held-out shape (``sdfnet.bench.sweep.pick_shapes``), from the standard bench's view
(``sdfnet.bench.sweep.viewpoints(1)``), the object is moved by a random yaw, a shift of up to 2 units
along the floor, a scale in [0.5, 2] (log-uniform) and a floor height in [-1, 1]; the camera moves
with it, so every capture sees the object as before:

  given-cloud   (a) a 3000-point cloud scan in the model's frame, ``reconstruct_cloud``
  auto-cloud    (b) the same cloud and viewpoint moved; ``reconstruct_posed`` with up = +y and
                    the floor's height given
  given-depth   (a) a depth capture with the floor in view, extrinsic into the model's frame,
                    ``reconstruct_capture``
  auto-depth    (b) the moved object's capture, extrinsic into the room (+y up, the origin
                    nowhere near it): ``reconstruct_capture(pose="auto")`` finds floor and object
  auto-camera   (c) the same capture with an intrinsic-only camera file: reconstructed in the
                    camera's frame, up and floor from the plane alone

F@1 % (ConvONet's, longest edge: scale-free) and Chamfer-L1 (longest edges) against the truth in
the row's frame; for posed rows the rotation error (the angle of the fitted model -> capture
rotation against the true one: yaw, plus any tilt of up), reported where the fit calls the yaw
identifiable, the scale error of the pose (metres per canonical unit: in the canonical frame the
code holds proportions only), the size error (the mesh's bounding-box diagonal against the
truth's: what a user measures) and the height interval the view leaves open (its hi / lo, from
``fit.pose.scale_interval``). By default each object stands at its real size in metres (its
entry's ``metres_per_unit``); ``--drawn-scale`` draws the scale as before. Writes OUT.md / OUT.csv.
"""

from __future__ import annotations

import csv
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from sdfnet.bench.sweep import pick_shapes, viewpoints
from sdfnet.config import BenchConfig, CaptureConfig, ExtractConfig, InferConfig, ScanConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.eval.metrics import bbox_scales, evaluate_meshes
from sdfnet.frame import FLOOR_Y
from sdfnet.io import load_mesh
from sdfnet.sensing.scan import scan_depth, scan_mesh
from tools.bench.provenance import titled
from tools.bench.real import apply_sets
from tools.bench._args import heldout_parser

SHIFT_MAX, SCALE_RANGE, FLOOR_RANGE = 2.0, (0.5, 2.0), (-1.0, 1.0)
"""The issue's moves: a shift of up to 2 units, a scale in [0.5, 2]; the floor anywhere near the origin."""

METHODS = ("given-cloud", "auto-cloud", "given-depth", "auto-depth", "auto-camera")


def rotation_error_deg(fitted: np.ndarray, true: np.ndarray) -> float:
    """Angle (degrees) between the rotations of two 4x4 similarity transforms."""
    ra = fitted[:3, :3] / np.cbrt(np.linalg.det(fitted[:3, :3]))
    rb = true[:3, :3] / np.cbrt(np.linalg.det(true[:3, :3]))
    return float(np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1.0, 1.0))))


def moved(rng, real_size: float | None = None):
    """A random move of an object and its camera: ``(Pose, floor height)``, drawn from ``rng`` in a
    fixed order (``tools.experiments.diag_pose`` redraws the same moves from the same seed). The
    scale is the shape's ``real_size`` (metres per canonical unit) where given, else drawn."""
    from sdfnet.fit.pose import Pose

    yaw = rng.uniform(0, 2 * np.pi)
    scale = float(np.exp(rng.uniform(*np.log(SCALE_RANGE))))
    scale = scale if real_size is None else float(real_size)
    floor = rng.uniform(*FLOOR_RANGE)
    xz = rng.uniform(-SHIFT_MAX, SHIFT_MAX, 2)
    return Pose(yaw, np.array([xz[0], floor - FLOOR_Y * scale, xz[1]]), scale), floor


def run_shape(model, shape, root: Path, heights, rng, infer_cfg, extract_cfg, methods=METHODS,
              real_size: bool = True) -> tuple[list[dict], dict]:
    import trimesh

    from sdfnet.pipelines.capture import reconstruct_capture
    from sdfnet.pipelines.cloud import reconstruct_cloud
    from sdfnet.pipelines.posed import reconstruct_posed

    gt = load_mesh(root / shape["mesh"])
    vp = viewpoints(1)[0]
    true, floor = moved(rng, shape.get("metres_per_unit") if real_size else None)
    moved_gt = trimesh.Trimesh(true.to_capture(gt.vertices), gt.faces, process=False)
    depth_cfg = ScanConfig(floor=True, seed=BenchConfig.seed)
    cloud = scan_mesh(gt, vp, ScanConfig(points=BenchConfig.scan_points, seed=BenchConfig.seed))
    room = true.to_capture(vp[None])[0]
    captures = {}
    if {"given-depth"} & set(methods):
        captures["model"] = scan_depth(gt, vp, depth_cfg)
    if {"auto-depth", "auto-camera"} & set(methods):
        captures["room"] = scan_depth(moved_gt, room, depth_cfg)
    up, cap_cfg = np.array([0.0, 1.0, 0.0]), CaptureConfig()
    rows, meshes = [], {}
    for method in methods:
        t0 = time.perf_counter()
        to_frame = np.eye(4)  # row frame -> the frame the truth is scored in
        if method == "given-cloud":
            res, info = reconstruct_cloud(model, cloud, vp, infer_cfg, extract_cfg, name=shape["id"])
        elif method == "auto-cloud":
            res, info = reconstruct_posed(model, true.to_capture(cloud), room, up, infer_cfg, extract_cfg, floor=floor,
                                          name=shape["id"], heights=heights)
        elif method == "given-depth":
            res, info = reconstruct_capture(model, *captures["model"], cap_cfg, infer_cfg, extract_cfg, shape["id"])
        else:
            depth, cam = captures["room"]
            if method == "auto-camera":
                to_frame, cam = cam.extrinsic, dataclasses.replace(cam, extrinsic=None)
            res, info = reconstruct_capture(model, depth, cam, cap_cfg, infer_cfg, extract_cfg, shape["id"],
                                            pose="auto", heights=heights)
        seconds = time.perf_counter() - t0
        posed = method.startswith("auto")
        truth_pose = to_frame @ true.matrix() if posed else np.eye(4)
        truth_v = gt.vertices @ truth_pose[:3, :3].T + truth_pose[:3, 3]
        truth = trimesh.Trimesh(truth_v, gt.faces, process=False)
        pred = trimesh.Trimesh(res.vertices, res.faces, process=False)
        m = evaluate_meshes(pred, truth)
        meshes[method] = (pred, truth, to_frame)
        row = {"shape": shape["id"], "family": shape["family"], "method": method, "fscore@0.01": m["fscore@0.01"],
               "chamfer_l1": m["chamfer_l1"], "seconds": seconds, "yaw_true_deg": np.degrees(true.yaw),
               "scale_true": true.scale, "rotation_error_deg": "", "scale_error": "", "size_error": "",
               "yaw_identifiable": "", "surface_residual": "", "kept_first_round": "", "height_m": "",
               "height_interval": "", "prior_z": "", "place_error": "",
               "stages": " ".join(f"{k}={v:.2f}" for k, v in info.get("seconds", {}).items() if isinstance(v, float))}
        if posed:
            p = info["pose"]
            row.update(scale_error=abs(p["scale"] / true.scale - 1), yaw_identifiable=p["yaw_identifiable"],
                       surface_residual=p["surface_residual"], kept_first_round=p.get("refit", {}).get("kept_first_round", ""),
                       size_error=abs(bbox_scales(pred)[1] / bbox_scales(truth)[1] - 1) if len(res.vertices) else 1.0)
            fitted = np.array(p["transform"])
            # where the model's origin (the footprint's centre on the floor) lands, off the truth's, in model units
            row.update(place_error=float(np.linalg.norm(fitted[:3, 3] - truth_pose[:3, 3])) / true.scale)
            size = p["size"]
            row.update(height_m=size["height_m"], prior_z=size.get("prior_z", ""),
                       height_interval=size["height_interval_m"][1] / max(size["height_interval_m"][0], 1e-12))
            if p["yaw_identifiable"]:
                row.update(rotation_error_deg=rotation_error_deg(np.array(p["transform"]), truth_pose))
        rows.append(row)
    if "room" in captures:
        depth, cam = captures["room"]
        meshes["room_points"] = cam.back_project(depth, np.isfinite(depth))
    return rows, meshes


def render_gallery(path: Path, shape_id: str, meshes: dict) -> None:
    """One PNG row in the camera's own frame (the intrinsic-only row, auto-camera): the moved
    object's capture (floor included), the mesh fitted there coloured by its exact distance to
    the truth, and the truth, seen from beside the capture's camera (OpenCV axes: y down)."""
    from sdfnet.viz import Panel, distance_to, render_panels

    pred, truth, to_camera = meshes["auto-camera"]
    pts = meshes["room_points"] @ to_camera[:3, :3].T + to_camera[:3, 3]
    size = float(np.linalg.norm(truth.extents))
    centre = truth.bounds.mean(0)
    camera = [tuple(centre + np.array([0.8, -0.6, -1.6]) * size), tuple(centre), (0.0, -1.0, 0.0)]
    row = [Panel(clouds=[pts[np.linalg.norm(pts - centre, axis=1) < size]], title=f"{shape_id} moved: capture (camera frame)"),
           Panel(meshes=[(pred.vertices, pred.faces)], scalars=[distance_to(truth, pred.vertices)],
                 title="--pose auto, intrinsic-only camera", clim=(0.0, 0.02 * size)),
           Panel(meshes=[(truth.vertices, truth.faces)], title="truth (camera frame)")]
    render_panels([row], path, camera=camera)


def _med(rows, method, key, family=None):
    v = [r[key] for r in rows if r["method"] == method and (family is None or r["family"] == family)
         and r[key] != ""]
    return float(np.median(v)) if v else float("nan")


def summarise(rows: list[dict]) -> str:
    """Per family and method: median F@1 %, its ratio to the method's pose-given row, seconds and
    their ratio, and for posed rows the rotation, scale and size errors."""
    fams = list(dict.fromkeys(r["family"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    base = {"auto-cloud": "given-cloud", "auto-depth": "given-depth", "auto-camera": "given-depth"}
    out = ["| family | row | F@1 % | F vs given | s | time vs given | rotation error, identifiable (n) | "
           "scale error | size error | place error | height interval hi/lo |", "|---|" + "---|" * 10]
    for f in fams + [None]:
        for meth in methods:
            fb, tb = _med(rows, meth, "fscore@0.01", f), _med(rows, meth, "seconds", f)
            ref = base.get(meth) if base.get(meth) in methods else None
            fa, ta = (_med(rows, ref, "fscore@0.01", f), _med(rows, ref, "seconds", f)) if ref else (0.0, 0.0)
            ratio = f"{fb / fa:.2f}" if fa > 0 else ""
            tratio = f"{tb / ta:.2f}x" if ta > 0 else ""
            errs = ""
            if meth.startswith("auto"):
                n_id = sum(1 for r in rows if r["method"] == meth and (f is None or r["family"] == f)
                           and r["rotation_error_deg"] != "")
                errs = (f"{_med(rows, meth, 'rotation_error_deg', f):.1f} deg ({n_id}) | "
                        f"{100 * _med(rows, meth, 'scale_error', f):.1f} % | {100 * _med(rows, meth, 'size_error', f):.1f} % | "
                        f"{_med(rows, meth, 'place_error', f):.3f} | "
                        f"{_med(rows, meth, 'height_interval', f):.2f}")
            else:
                errs = " | | | |"
            out.append(f"| {f or '**all**'} | {meth} | {fb:.3f} | {ratio} | {tb:.1f} | {tratio} | {errs} |")
    return "\n".join(out)


def _line(shape_id: str, rows: list[dict]) -> str:
    parts = [f"{shape_id:<11}"]
    for r in rows:
        err = "" if r["rotation_error_deg"] == "" else f" rot {r['rotation_error_deg']:.1f}"
        size = "" if r["size_error"] == "" else f" size {100 * r['size_error']:.0f}%"
        parts.append(f"{r['method']} {r['fscore@0.01']:.3f} {r['seconds']:.1f}s{err}{size}")
    return "  ".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = heldout_parser("python -m tools.bench.pose", __doc__.splitlines()[0], 18)
    ap.add_argument("--out", default="tools/results/pose/latest", help="writes OUT.md and OUT.csv (+ OUT_gallery.png)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random moves")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated, of {', '.join(METHODS)}")
    ap.add_argument("--gallery", default="", help="shape id whose posed meshes make OUT_gallery.png ('': none)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override an InferConfig field (extract.KEY: ExtractConfig), as tools.bench.real")
    ap.add_argument("--only", default="", help="comma-separated shape ids of the picked shapes to run, each with "
                    "the move it has in the full bench ('': all)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--drawn-scale", action="store_true",
                    help="move each object by a scale drawn from [0.5, 2] instead of its real size (metres)")
    a = ap.parse_args(argv)
    methods = tuple(m for m in a.methods.split(",") if m)
    if not methods or set(methods) - set(METHODS):
        ap.error(f"--methods takes {', '.join(METHODS)}")
    if a.gallery and "auto-camera" not in methods:
        ap.error("--gallery draws the auto-camera row: add it to --methods")
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.posed import start_heights

    model = TrainedModel.load(a.run, a.device)
    root = Path(a.dataset)
    shapes = pick_shapes([s for s in read_manifest(root)["shapes"] if s["split"] == "test"], a.shapes)
    t0 = time.perf_counter()
    infer_cfg, extract_cfg, changes = apply_sets(a.set, InferConfig(), ExtractConfig())
    heights = start_heights(model, infer_cfg.family)  # once for every posed row (a probe for old runs)
    t_heights = time.perf_counter() - t0
    heights_from = "stored in the checkpoint" if model.heights is not None else f"probed, {t_heights:.1f} s"
    rng = np.random.default_rng(a.seed)
    rows = []
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    only = set(filter(None, a.only.split(",")))
    for s in shapes:
        if only and s["id"] not in only:
            moved(rng)  # the same moves for the shapes that run as in the full bench
            continue
        r, meshes = run_shape(model, s, root, heights, rng, infer_cfg, extract_cfg, methods, not a.drawn_scale)
        rows += r
        if s["id"] == a.gallery and "auto-camera" in meshes:
            render_gallery(out.parent / f"{out.name}_gallery.png", s["id"], meshes)
        print(_line(s["id"], r), flush=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = summarise(rows)
    cmd = " ".join(["python -m tools.bench.pose", *(argv if argv is not None else sys.argv[1:])])
    out.with_suffix(".md").write_text(titled(
        f"# Unknown pose: (a) the pose given against (b, c) `--pose auto`\n\n`{cmd}`: {len(shapes)} held-out shapes, "
        f"one view each ({np.round(viewpoints(1)[0], 3).tolist()}; clouds {BenchConfig.scan_points} points, depth "
        f"captures {ScanConfig.width}x{ScanConfig.height} with the floor in view). The posed rows move object and camera "
        f"by a random yaw, a shift of up to {SHIFT_MAX:g} along the floor, "
        f"{'a scale in ' + str(list(SCALE_RANGE)) if a.drawn_scale else 'to its real size (metres, the dataset' + chr(39) + 's metres_per_unit)'} "
        f"and a floor height in {list(FLOOR_RANGE)}: auto-cloud is told up = +y and the floor height; auto-depth has the room's "
        f"extrinsic (+y up) and finds the floor; auto-camera has an intrinsic-only camera and finds up and floor. "
        f"Medians; F@1 % is ConvONet's (longest edge, scale-free); 'F vs given' and 'time vs given' divide by the "
        f"pose-given row of the same input (auto-camera by given-depth); place error: how far the model's origin (the "
        f"footprint's centre on the floor) lands from the truth's, in model units; settings: "
        f"{'defaults' if not a.set else 'defaults but ' + ', '.join(a.set)}; run `{a.run}` (epoch "
        f"{model.epoch}); the training shapes' heights: {heights_from}.\n\n{table}\n"))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
