"""Unknown pose: the same held-out scans reconstructed in the model's frame and moved into a frame of their own.

    python tools/bench_pose.py RUN_DIR DATASET [--shapes 18] [--out tools/results/bench_pose] [--seed 0]

Per held-out shape (``sdfnet.bench.pick_shapes``), one cloud scan from the standard bench's view
(3000 points, ``sdfnet.bench.viewpoints``):

  (a) given   the cloud in the model's frame, ``reconstruct_cloud`` (the pose is known)
  (b) auto    the cloud and its viewpoint moved by a random yaw, a shift of up to 2 units along
              the floor and a scale in [0.5, 2] (log-uniform), floor height random in [-1, 1];
              ``reconstruct_posed`` with up = +y and the floor's height given, scored against
              the truth moved the same way

F@1 % (ConvONet's, longest edge: scale-free) and Chamfer-L1 (longest edges) per row; for (b) the
yaw error where the fit reports the yaw identifiable, and the scale error. Writes OUT.md / OUT.csv.
The third row of the issue, (c) a depth capture with an intrinsic-only camera, needs the capture
path in its own frame and is not built yet.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdfnet.bench import pick_shapes, viewpoints  # noqa: E402
from sdfnet.config import BenchConfig, ExtractConfig, InferConfig, ScanConfig  # noqa: E402
from sdfnet.data import read_manifest  # noqa: E402
from sdfnet.files import load_mesh  # noqa: E402
from sdfnet.metrics import evaluate_meshes  # noqa: E402
from sdfnet.scan import scan_mesh  # noqa: E402
from sdfnet.shapes import FLOOR_Y  # noqa: E402

SHIFT_MAX, SCALE_RANGE, FLOOR_RANGE = 2.0, (0.5, 2.0), (-1.0, 1.0)
"""The issue's moves: a shift of up to 2 units, a scale in [0.5, 2]; the floor anywhere near the origin."""


def _angle_error(a_deg: float, b_deg: float) -> float:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


def run_shape(model, shape, root: Path, heights, rng, infer_cfg, extract_cfg) -> list[dict]:
    import trimesh

    from sdfnet.pipeline import reconstruct_cloud, reconstruct_posed
    from sdfnet.pose import Pose

    gt = load_mesh(root / shape["mesh"])
    vp = viewpoints(1)[0]
    cloud = scan_mesh(gt, vp, ScanConfig(points=BenchConfig.scan_points, seed=BenchConfig.seed))
    yaw = rng.uniform(0, 2 * np.pi)
    scale = float(np.exp(rng.uniform(*np.log(SCALE_RANGE))))
    floor = rng.uniform(*FLOOR_RANGE)
    xz = rng.uniform(-SHIFT_MAX, SHIFT_MAX, 2)
    true = Pose(yaw, np.array([xz[0], floor - FLOOR_Y * scale, xz[1]]), scale)
    moved_gt = trimesh.Trimesh(true.to_capture(gt.vertices), gt.faces, process=False)
    rows = []
    for method in ("given", "auto"):
        t0 = time.perf_counter()
        if method == "given":
            res, info = reconstruct_cloud(model, cloud, vp, infer_cfg, extract_cfg, name=shape["id"])
            truth = gt
        else:
            res, info = reconstruct_posed(model, true.to_capture(cloud), true.to_capture(vp[None])[0],
                                          np.array([0.0, 1.0, 0.0]), infer_cfg, extract_cfg, floor=floor,
                                          name=shape["id"], heights=heights)
            truth = moved_gt
        seconds = time.perf_counter() - t0
        m = evaluate_meshes(trimesh.Trimesh(res.vertices, res.faces, process=False), truth)
        row = {"shape": shape["id"], "family": shape["family"], "method": method, "fscore@0.01": m["fscore@0.01"],
               "chamfer_l1": m["chamfer_l1"], "seconds": seconds, "yaw_true_deg": np.degrees(yaw),
               "scale_true": scale, "yaw_deg": "", "yaw_error_deg": "", "scale_error": "", "yaw_identifiable": ""}
        if method == "auto":
            p = info["pose"]
            row.update(scale_error=abs(p["scale"] / scale - 1), yaw_identifiable=p["yaw_identifiable"])
            if p["yaw_deg"] is not None:
                row.update(yaw_deg=p["yaw_deg"], yaw_error_deg=_angle_error(p["yaw_deg"], np.degrees(yaw)))
        rows.append(row)
    return rows


def _med(rows, method, key, family=None):
    v = [r[key] for r in rows if r["method"] == method and (family is None or r["family"] == family)
         and r[key] != ""]
    return float(np.median(v)) if v else float("nan")


def summarise(rows: list[dict]) -> str:
    fams = list(dict.fromkeys(r["family"] for r in rows))
    out = ["| family | F@1 % (a) given | F@1 % (b) auto | (b)/(a) | s (a) | s (b) | (b)/(a) time | "
           "yaw error (b), identifiable | scale error (b) |", "|---|" + "---|" * 8]
    for f in fams + [None]:
        fa, fb = _med(rows, "given", "fscore@0.01", f), _med(rows, "auto", "fscore@0.01", f)
        ta, tb = _med(rows, "given", "seconds", f), _med(rows, "auto", "seconds", f)
        n_id = sum(1 for r in rows if r["method"] == "auto" and (f is None or r["family"] == f) and r["yaw_deg"] != "")
        out.append(f"| {f or '**all**'} | {fa:.3f} | {fb:.3f} | {fb / fa:.2f} | {ta:.1f} | {tb:.1f} | {tb / ta:.2f}x | "
                   f"{_med(rows, 'auto', 'yaw_error_deg', f):.1f} deg ({n_id}) | "
                   f"{100 * _med(rows, 'auto', 'scale_error', f):.1f} % |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("dataset")
    ap.add_argument("--shapes", type=int, default=18)
    ap.add_argument("--out", default="tools/results/bench_pose")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random moves")
    ap.add_argument("--device", default="auto")
    a = ap.parse_args(argv)
    from sdfnet.model import TrainedModel
    from sdfnet.pose import code_heights

    model = TrainedModel.load(a.run, a.device)
    root = Path(a.dataset)
    shapes = pick_shapes([s for s in read_manifest(root)["shapes"] if s["split"] == "test"], a.shapes)
    t0 = time.perf_counter()
    heights = code_heights(model.decoder, model.codes, model.clamp)
    t_heights = time.perf_counter() - t0
    rng = np.random.default_rng(a.seed)
    infer_cfg, extract_cfg = InferConfig(), ExtractConfig()
    rows = []
    for s in shapes:
        r = run_shape(model, s, root, heights, rng, infer_cfg, extract_cfg)
        rows += r
        b = r[1]
        print(f"{s['id']:<11} (a) F@1 {r[0]['fscore@0.01']:.3f} {r[0]['seconds']:.1f}s  (b) F@1 {b['fscore@0.01']:.3f} "
              f"{b['seconds']:.1f}s  yaw err {b['yaw_error_deg'] if b['yaw_error_deg'] == '' else round(b['yaw_error_deg'], 1)}"
              f"  scale err {100 * b['scale_error']:.1f} %", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = summarise(rows)
    cmd = " ".join(["python tools/bench_pose.py", *(argv if argv is not None else sys.argv[1:])])
    out.with_suffix(".md").write_text(
        f"# Unknown pose: (a) the pose given against (b) `--pose auto`\n\n`{cmd}`: {len(shapes)} held-out shapes, one "
        f"cloud scan each ({BenchConfig.scan_points} points, view {np.round(viewpoints(1)[0], 3).tolist()}); (b) moves "
        f"cloud and truth by a random yaw, a shift of up to {SHIFT_MAX:g} along the floor, a scale in "
        f"{list(SCALE_RANGE)} and a floor height in {list(FLOOR_RANGE)}, up = +y and the floor height given. "
        f"Medians; F@1 % is ConvONet's (longest edge, scale-free); default settings; run `{a.run}` (epoch "
        f"{model.epoch}); the training codes' heights (`pose.code_heights`, computed once and shared by every (b) "
        f"row) took {t_heights:.1f} s. (c), an intrinsic-only depth capture, is not built yet.\n\n{table}\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
