"""Real objects from one view: ours (cloud, depth and user paths) against screened Poisson.

    python -m tools.bench.real RUN_DIR [--views 1] [--out tools/results/real/latest] [--gallery]
                               [--objects N] [--only NAME,...] [--methods M,...] [--seed 0]
                               [--set key=value ...] [--family-hint] [--cache DIR]

The objects are ``tools/bench/real_objects.py``'s: CAD, artist and scanned meshes of the six families
shipped inside PyPI packages (plus one hand-written chair), never trained on, in the dataset
frame as ``sdfnet import`` places them. Per object and viewpoint (``sdfnet.bench.sweep.viewpoints``):

  ours cloud   ``scan_mesh`` with the standard bench's cloud settings (3000 points, seed = view
               index), reconstructed by ``reconstruct_cloud``
  ours depth   a ``scan_depth`` capture (160x120, as tools/bench/capture.py), ``reconstruct_capture``
  poisson      screened Poisson (``baselines.reconstruct_classical``) on the same cloud as ours cloud
  user depth   the user path: no oracle frame. The object stands at a real size in metres chosen
               from its family alone (``real_objects.metric_size``: its family's median real
               height), moved into a room as ``tools/bench/pose.py`` moves held-out shapes
               (``pose.moved``: random yaw, place along the floor, floor height; seed ``--seed``,
               object, view), its camera the viewpoint moved alike; a ``scan_depth`` capture with
               the floor in view (160x120), ``reconstruct_capture(pose="auto")``: floor, object,
               yaw, place and size all found from the capture
  poisson user screened Poisson on the user-depth capture's object points (``segment.observe_posed``:
               the points above the floor it finds, the camera as viewpoint), the same moved truth

The canonical rows (ours cloud, ours depth, poisson) score in the placed frame, the user rows in
the room against the moved truth (F@1 % and Chamfer are relative to the truth's bbox: comparable).
User rows also report the size error (the mesh's bbox diagonal against the truth's: what a user
measures), the fitted height in metres and how far that size sits in the run's size prior
(``info["pose"]["size"]["prior_z"]``, where the run keeps sizes).

Scores (``sdfnet.eval.metrics``): the literature's F@1 % of the ground truth's longest bbox edge
(``fscore@0.01``), Chamfer-L1 (in longest edges) and IoU from ``evaluate_meshes``, and beside them
F@1 % of the bbox **diagonal** (the same threshold as a fraction of the longest edge, one set of samples).
Writes OUT.md (per object, medians, ratios ours / Poisson and user depth / poisson user, targets
met or missed) and OUT.csv; with --gallery OUT_gallery.png, one row per object: truth | each row run
(user rows mapped back into the placed frame by the true move, to share the truth's panel).
``--methods`` runs a subset (``--methods "user depth,poisson user"``: the user path alone).

``--set key=value`` overrides any ``InferConfig`` field (``extract.key=value``: ``ExtractConfig``),
converted to the type of the field's default (``--set adapt_iters=50``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from sdfnet.bench.sweep import pick_shapes, viewpoints
from sdfnet.config import BenchConfig, CaptureConfig, ExtractConfig, InferConfig, ScanConfig
from sdfnet.errors import SdfnetError
from sdfnet.eval.baselines import reconstruct_classical
from sdfnet.eval.metrics import bbox_scales, evaluate_meshes
from sdfnet.sensing.scan import scan_depth, scan_mesh
from tools.bench import real_objects
from tools.bench.provenance import titled

METHODS = ("ours cloud", "ours depth", "poisson", "user depth", "poisson user")
USER_METHODS = ("user depth", "poisson user")
"""The rows in a room frame (the object at a metric size, moved; ``pose="auto"``)."""
OURS = ("ours cloud", "ours depth", "user depth")
POISSON_OF = {"ours cloud": "poisson", "ours depth": "poisson", "user depth": "poisson user"}
"""The Poisson row each of our rows is compared with (user depth: Poisson on the same capture's points)."""
COLUMNS = ("object", "family", "view", "method", "f1_longest", "f1_diagonal", "chamfer_l1", "iou", "seconds",
           "points", "faces", "error", "size_error", "height_m", "true_height_m", "prior_z")
TARGET_F1_DIAGONAL = 0.6
"""Target: median F@1 % of the diagonal at least this, for each of our paths."""
TARGET_OVER_POISSON = 1.5
"""Target: our median F@1 % (diagonal) at least this many times Poisson's."""


# ---------------------------------------------------------------------------------------------
# --set key=value
# ---------------------------------------------------------------------------------------------

def convert(text: str, default, flag: str):
    """``text`` as the type of ``default`` (bool: true/false/1/0/yes/no; tuple: comma-separated,
    as its first element's type); a one-line SdfnetError when it is not one."""
    if isinstance(default, bool):
        t = text.strip().lower()
        if t in ("1", "true", "yes", "on"):
            return True
        if t in ("0", "false", "no", "off"):
            return False
        raise SdfnetError(f"--set {flag}: expected true or false, got {text!r}")
    if isinstance(default, tuple):
        elem = default[0] if default else 0
        return tuple(convert(x, elem, flag) for x in text.split(",") if x.strip())
    for kind in (int, float):
        if isinstance(default, kind):
            try:
                return kind(text)
            except ValueError:
                raise SdfnetError(f"--set {flag}: expected {'an integer' if kind is int else 'a number'}, "
                                  f"got {text!r}") from None
    return text


def apply_sets(pairs: list[str], infer_cfg: InferConfig, extract_cfg: ExtractConfig
               ) -> tuple[InferConfig, ExtractConfig, dict]:
    """``key=value`` pairs applied with ``dataclasses.replace`` (the configs check themselves):
    ``key`` an ``InferConfig`` field, ``extract.key`` an ``ExtractConfig`` one. Returns both configs
    and the overrides as parsed."""
    changes: dict[str, dict] = {"infer": {}, "extract": {}}
    cfgs = {"infer": infer_cfg, "extract": extract_cfg}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise SdfnetError(f"--set {pair!r}: expected key=value")
        which, name = ("extract", key.strip()[8:]) if key.strip().startswith("extract.") else ("infer", key.strip())
        fields = {f.name for f in dataclasses.fields(cfgs[which])}
        if name not in fields:
            raise SdfnetError(f"--set {key}: {type(cfgs[which]).__name__} has no field {name!r} "
                              f"(fields: {', '.join(sorted(fields))})")
        changes[which][name] = convert(value, getattr(cfgs[which], name), key)
    return (dataclasses.replace(infer_cfg, **changes["infer"]),
            dataclasses.replace(extract_cfg, **changes["extract"]), changes)


# ---------------------------------------------------------------------------------------------
# Scoring and one object
# ---------------------------------------------------------------------------------------------

def scores(pred, gt) -> dict:
    """``evaluate_meshes``'s F@1 % (longest edge), Chamfer-L1 and IoU, and F@1 % of the diagonal
    (the same absolute threshold as a fraction of the longest edge), all on one set of samples."""
    longest, diagonal = bbox_scales(gt)
    at_diagonal = 0.01 * diagonal / longest
    m = evaluate_meshes(pred, gt, thresholds=(0.01, at_diagonal))
    return {"f1_longest": m["fscore@0.01"], "f1_diagonal": m[f"fscore@{at_diagonal:g}"],
            "chamfer_l1": m["chamfer_l1"], "iou": m["iou"]}


def _trimesh(v, f):
    import trimesh

    return trimesh.Trimesh(v, f, process=False) if len(f) else None


def user_move(obj: dict, view: int, viewpoint: np.ndarray, seed: int = 0):
    """The user path's room for ``obj`` seen from ``viewpoint`` (bench frame): ``(Pose, floor height,
    room viewpoint)``. ``tools.bench.pose.moved`` at the object's real size (``source["metres_per_unit"]``,
    ``real_objects.metric_size``), drawn from a generator seeded by (``seed``, object name, ``view``), so a
    subset of objects (``--objects``, ``--only``) sees the same moves; the camera moves with the object."""
    from tools.bench.pose import moved  # here: tools.bench.pose imports this module

    rng = np.random.default_rng([int(seed), zlib.crc32(obj["name"].encode()), int(view)])
    true, floor = moved(rng, obj["source"]["metres_per_unit"])
    return true, floor, true.to_capture(np.asarray(viewpoint, np.float64)[None])[0]


def run_object(model, obj: dict, view: int, viewpoint: np.ndarray, infer_cfg: InferConfig,
               extract_cfg: ExtractConfig, log=print, methods=METHODS, heights=None,
               seed: int = 0) -> tuple[list[dict], dict]:
    """Rows of ``methods`` (default all) on one object from one viewpoint, and their meshes (user
    rows' mapped back into the placed frame by the true move, beside the truth there). ``heights``:
    the start codes' heights for the posed fit (``pipelines.posed.start_heights``; None: probed per
    call); ``seed``: the user rows' moves (``user_move``)."""
    import trimesh

    from sdfnet.pipelines.capture import reconstruct_capture
    from sdfnet.pipelines.cloud import reconstruct_cloud

    gt, name = obj["mesh"], obj["name"]
    cloud = scan_mesh(gt, viewpoint, ScanConfig(points=BenchConfig.scan_points, seed=BenchConfig.seed + view))
    depth, cam = scan_depth(gt, viewpoint, ScanConfig())
    runs = {
        "ours cloud": lambda: _ours(reconstruct_cloud(model, cloud, viewpoint, infer_cfg, extract_cfg, name=name)),
        "ours depth": lambda: _ours(reconstruct_capture(model, depth, cam, CaptureConfig(), infer_cfg, extract_cfg,
                                                        name)),
        "poisson": lambda: (_trimesh(*reconstruct_classical(cloud, viewpoint, "poisson")[:2]), len(cloud)),
    }
    truths = dict.fromkeys(runs, gt)
    extras: dict[str, dict] = {}
    true = None
    if set(USER_METHODS) & set(methods):
        true, _, room = user_move(obj, view, viewpoint, seed)
        moved_gt = trimesh.Trimesh(true.to_capture(gt.vertices), gt.faces, process=False)
        user_depth, user_cam = scan_depth(moved_gt, room, ScanConfig(floor=True, seed=BenchConfig.seed + view))
        truth_height = float(np.ptp(moved_gt.vertices[:, 1]))

        def user_depth_run():
            res, info = reconstruct_capture(model, user_depth, user_cam, CaptureConfig(), infer_cfg, extract_cfg,
                                            name, pose="auto", heights=heights)
            size = info["pose"]["size"]
            extras["user depth"] = {"height_m": size["height_m"], "prior_z": size.get("prior_z", "")}
            return _trimesh(res.vertices, res.faces), info["points_used"]

        def poisson_user_run():
            from sdfnet.sensing.segment import observe_posed

            obs = observe_posed(user_depth, user_cam, CaptureConfig(), name=name)
            v, f = reconstruct_classical(obs.points, obs.viewpoint, "poisson")[:2]
            return _trimesh(v, f), len(obs.points)

        runs.update({"user depth": user_depth_run, "poisson user": poisson_user_run})
        truths.update({"user depth": moved_gt, "poisson user": moved_gt})
    rows, meshes = [], {"gt": gt, "points": cloud}
    for method, fn in runs.items():
        if method not in methods:
            continue
        t0 = time.perf_counter()
        error = ""
        try:
            pred, points = fn()
        except Exception as e:  # a failed reconstruction is a result (worst scores), not a crash
            pred, points, error = None, 0, f"{type(e).__name__}: {e}".splitlines()[0]
            log(f"    {name} {method} failed: {error}")
        seconds = time.perf_counter() - t0
        truth = truths[method]
        row = {"object": name, "family": obj["family"], "view": view, "method": method, **scores(pred, truth),
               "seconds": seconds, "points": points, "faces": 0 if pred is None else len(pred.faces),
               "error": error, "size_error": "", "height_m": "", "true_height_m": "", "prior_z": ""}
        if method in USER_METHODS:
            row.update(true_height_m=truth_height, **extras.get(method, {}),
                       size_error=1.0 if pred is None else abs(bbox_scales(pred)[1] / bbox_scales(truth)[1] - 1))
            if pred is not None:  # into the placed frame, beside the truth there (the gallery)
                pred = trimesh.Trimesh(true.to_model(pred.vertices), pred.faces, process=False)
        meshes[method] = pred
        rows.append(row)
    return rows, meshes


def _ours(result) -> tuple:
    res, info = result
    return _trimesh(res.vertices, res.faces), info["points_used"]


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------

def _median(rows, method, key, family=None) -> float:
    v = [r[key] for r in rows if r["method"] == method and (family is None or r["family"] == family)
         and r.get(key, "") != ""]
    return float(np.median(v)) if v else float("nan")


def _present(rows: list[dict], methods=METHODS) -> list[str]:
    """Those of ``methods`` that ``rows`` hold (``--methods`` runs a subset)."""
    return [m for m in methods if any(r["method"] == m for r in rows)]


def per_object_table(rows: list[dict]) -> str:
    out = ["| object | family | view | method | F@1 % longest | F@1 % diagonal | CD-L1 | IoU | s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fail = " (failed)" if r["error"] else ""
        out.append(f"| {r['object']} | {r['family']} | {r['view']} | {r['method']}{fail} | {r['f1_longest']:.3f} | "
                   f"{r['f1_diagonal']:.3f} | {r['chamfer_l1']:.4f} | {r['iou']:.3f} | {r['seconds']:.1f} |")
    return "\n".join(out)


def medians_table(rows: list[dict]) -> str:
    keys = ("f1_longest", "f1_diagonal", "chamfer_l1", "iou", "seconds")
    out = ["| method | F@1 % longest | F@1 % diagonal | CD-L1 | IoU | s |", "|---|---|---|---|---|---|"]
    for m in _present(rows):
        v = [_median(rows, m, k) for k in keys]
        out.append(f"| {m} | {v[0]:.3f} | {v[1]:.3f} | {v[2]:.4f} | {v[3]:.3f} | {v[4]:.1f} |")
    for m in _present(rows, OURS):
        p = POISSON_OF[m]
        if not _present(rows, (p,)):
            continue
        ratio = [_ratio(_median(rows, m, k), _median(rows, p, k)) for k in keys]
        out.append(f"| {m} / {p} | {ratio[0]:.2f}x | {ratio[1]:.2f}x | {ratio[2]:.2f}x | {ratio[3]:.2f}x | "
                   f"{ratio[4]:.2f}x |")
    return "\n".join(out)


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("inf") if a > 0 else float("nan")


def _cell(v, fmt: str) -> str:
    return "" if v == "" or not np.isfinite(float(v)) else format(float(v), fmt)


def user_table(rows: list[dict]) -> str:
    """Per object and view, the user rows' F@1 % (diagonal), size error (bbox diagonal of the mesh
    against the moved truth's), fitted and true height (m) and the fit's ``prior_z``; then medians."""
    users = [r for r in rows if r["method"] in USER_METHODS]
    if not users:
        return ""
    out = ["| object | family | view | method | F@1 % diagonal | size error | height m (fitted) | height m (true) | "
           "prior z |", "|---|---|---|---|---|---|---|---|---|"]
    for r in users:
        fail = " (failed)" if r["error"] else ""
        out.append(f"| {r['object']} | {r['family']} | {r['view']} | {r['method']}{fail} | {r['f1_diagonal']:.3f} | "
                   f"{100 * float(r['size_error']):.1f} % | {_cell(r['height_m'], '.3f')} | "
                   f"{_cell(r['true_height_m'], '.3f')} | {_cell(r['prior_z'], '+.2f')} |")
    for m in _present(rows, USER_METHODS):
        z = [abs(float(r["prior_z"])) for r in users if r["method"] == m and r["prior_z"] != ""]
        out.append(f"| **median** | | | {m} | {_median(rows, m, 'f1_diagonal'):.3f} | "
                   f"{100 * _median(rows, m, 'size_error'):.1f} % | {_cell(_median(rows, m, 'height_m'), '.3f')} | "
                   f"{_median(rows, m, 'true_height_m'):.3f} | {'' if not z else f'abs {np.median(z):.2f}'} |")
    return "\n".join(out)


def family_table(rows: list[dict]) -> str:
    fams = list(dict.fromkeys(r["family"] for r in rows))
    out = ["| method | " + " | ".join(fams) + " |", "|---|" + "---|" * len(fams)]
    for m in _present(rows):
        out.append(f"| {m} | " + " | ".join(f"{_median(rows, m, 'f1_diagonal', f):.3f}" for f in fams) + " |")
    return "\n".join(out)


def targets(rows: list[dict]) -> list[tuple[str, str, bool]]:
    """``(target, measured, met)`` for each of our paths (user depth: against Poisson on the same
    capture's points, poisson user; no per-object Chamfer target there)."""
    out = []
    for m in _present(rows, OURS):
        p = POISSON_OF[m]
        poisson = {(r["object"], r["view"]): r for r in rows if r["method"] == p}
        p_med = _median(rows, p, "f1_diagonal")
        med = _median(rows, m, "f1_diagonal")
        out.append((f"{m}: median F@1 % (diagonal) >= {TARGET_F1_DIAGONAL}", f"{med:.3f}", med >= TARGET_F1_DIAGONAL))
        if not poisson:
            continue
        ratio = med / p_med if p_med > 0 else float("inf")
        same = " on the same points (poisson user)" if m == "user depth" else ""
        out.append((f"{m}: median F@1 % (diagonal) >= {TARGET_OVER_POISSON}x Poisson's{same}",
                    f"{ratio:.2f}x ({med:.3f} vs {p_med:.3f})", ratio >= TARGET_OVER_POISSON))
        if m == "user depth":
            continue
        ours = [r for r in rows if r["method"] == m]
        worse = [r["object"] for r in ours if r["chamfer_l1"] >= poisson[(r["object"], r["view"])]["chamfer_l1"]]
        out.append((f"{m}: Chamfer-L1 below Poisson's on every object",
                    f"{len(ours) - len(worse)}/{len(ours)} below" + (f" (not: {', '.join(worse)})" if worse else ""),
                    not worse))
    return out


def sources_table(objects: list[dict]) -> str:
    out = ["| object | family | source | faces | watertight | parts | user rows: height m (metres per unit) |",
           "|---|---|---|---|---|---|---|"]
    for o in objects:
        s = o["source"]
        where = ("hand-written (" + s["product"] + ")" if s["kind"] == "hand-written" else
                 ", ".join(f"{p['name']} {p['version']}" for p in s["packages"]))
        out.append(f"| {o['name']} | {o['family']} | {where} | {s['faces']} | {'yes' if s['watertight'] else 'no'} | "
                   f"{s['components']} | {s['height_m']:.3f} ({s['metres_per_unit']:.4f}) |")
    return "\n".join(out)


def write_report(out: Path, rows: list[dict], objects: list[dict], header: str) -> str:
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        w.writeheader()
        w.writerows(rows)
    goals = "\n".join(f"- {'met' if ok else 'missed'}: {t} (measured {v})" for t, v, ok in targets(rows))
    user = user_table(rows)
    user = (f"## User path: size per object\n\nThe object at its family's median real height, moved into a room "
            f"(random yaw, place, floor); size error: the mesh's bbox diagonal against the moved truth's; prior z: "
            f"the fitted size in the run's size prior of the family (standard deviations of log size).\n\n{user}\n\n"
            if user else "")
    text = titled(f"# Real objects from one view\n\n{header}\n\n## Per object\n\n{per_object_table(rows)}\n\n"
            f"## Medians over objects, and ours / Poisson\n\n{medians_table(rows)}\n\n"
            f"Per family, median F@1 % (diagonal):\n\n{family_table(rows)}\n\n{user}## Targets\n\n{goals}\n\n"
            f"## Objects\n\n{sources_table(objects)}\n\n"
            f"Provenance (package, version, path in the archive, SHA-256, licence, assembly, transform): "
            f"`python -m tools.bench.real_objects --out DIR` writes it to DIR/sources.json.\n")
    out.with_suffix(".md").write_text(text)
    return text


def render_gallery(path: Path, entries: list[tuple[dict, dict, list[dict]]]) -> None:
    """One row per object: the truth with the cloud, then each method coloured by its distance to
    the truth (``sdfnet.bench.report.ERROR_CLIM``), F@1 % (diagonal) in the titles."""
    from sdfnet.bench.report import ERROR_CLIM, GALLERY_PANEL
    from sdfnet.viz import Panel, distance_to, render_panels

    grid = []
    for obj, meshes, rows in entries:
        gt = meshes["gt"]
        row = [Panel(meshes=[(gt.vertices, gt.faces)], clouds=[meshes["points"]], title=f"{obj['name']}: truth")]
        for r in rows:
            mesh = meshes[r["method"]]
            if mesh is None:
                row.append(Panel(title=f"{r['method']}: failed"))
                continue
            row.append(Panel(meshes=[(mesh.vertices, mesh.faces)], scalars=[distance_to(gt, mesh.vertices)],
                             title=f"{r['method']}: F@1%d {r['f1_diagonal']:.2f}", clim=ERROR_CLIM))
        grid.append(row)
    render_panels(grid, path, panel_size=GALLERY_PANEL)


def _size_note(row: dict) -> str:
    if row["size_error"] == "" or row["method"] != "user depth":
        return ""
    z = "" if row["prior_z"] == "" else f" z {float(row['prior_z']):+.2f}"
    h = "" if row["height_m"] == "" else f" h {float(row['height_m']):.3f}/{float(row['true_height_m']):.3f}m"
    return f" size {100 * float(row['size_error']):.1f}%{h}{z}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.real", description=__doc__.splitlines()[0])
    ap.add_argument("run", help="trained run folder (read only)")
    ap.add_argument("--views", type=int, default=1, help="viewpoints per object (sdfnet.bench.sweep.viewpoints)")
    ap.add_argument("--out", default="tools/results/real/latest", help="writes OUT.md, OUT.csv (+ OUT_gallery.png)")
    ap.add_argument("--gallery", action="store_true", help="also render OUT_gallery.png (first view)")
    ap.add_argument("--objects", type=int, default=0, help="only N objects, spread over the families (0 = all)")
    ap.add_argument("--only", default="", help="comma-separated object names (real_objects.SPECS; default: all)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an InferConfig field (extract.KEY: an ExtractConfig field); repeatable")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of: " + ", ".join(METHODS)
                    + " (the user path alone: --methods 'user depth,poisson user')")
    ap.add_argument("--seed", type=int, default=0, help="seed of the user rows' moves (with the object and view)")
    ap.add_argument("--family-hint", action="store_true",
                    help="tell each reconstruction the object's family (InferConfig.family): starts from its codes only")
    ap.add_argument("--cache", type=Path, default=real_objects.DEFAULT_CACHE, help="real_objects' download cache")
    ap.add_argument("--device", default="auto")
    a = ap.parse_args(argv)
    try:
        if a.views < 1:
            raise SdfnetError(f"--views must be at least 1, got {a.views}")
        methods = [m.strip() for m in a.methods.split(",") if m.strip()]
        if not methods or set(methods) - set(METHODS):
            raise SdfnetError(f"--methods: choose among {', '.join(METHODS)}, got {a.methods!r}")
        infer_cfg, extract_cfg, changes = apply_sets(a.set, InferConfig(), ExtractConfig())
        from sdfnet.prior.model import TrainedModel

        model = TrainedModel.load(a.run, a.device)  # refuse a bad run before any download
        chosen = [{"name": s.name, "family": s.family} for s in real_objects.SPECS]
        only = [n.strip() for n in a.only.split(",") if n.strip()]
        unknown = sorted(set(only) - {c["name"] for c in chosen})
        if unknown:
            raise SdfnetError(f"--only: unknown real objects: {', '.join(unknown)} "
                              f"(known: {', '.join(c['name'] for c in chosen)})")
        if only:
            chosen = [c for c in chosen if c["name"] in only]
        if a.objects:
            chosen = pick_shapes(chosen, a.objects)
        objects = real_objects.fetch(a.cache, [c["name"] for c in chosen])
    except SdfnetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    views = viewpoints(a.views)
    rows, gallery = [], []
    t_all = time.perf_counter()
    heights: dict[str, np.ndarray] = {}  # the posed fit's start heights, per family hint ("": none)
    for k, obj in enumerate(objects):
        for vi, vp in enumerate(views):
            cfg = dataclasses.replace(infer_cfg, family=obj["family"]) if a.family_hint else infer_cfg
            if set(USER_METHODS) & set(methods) and cfg.family not in heights:
                from sdfnet.pipelines.posed import start_heights

                heights[cfg.family] = start_heights(model, cfg.family)
            r, meshes = run_object(model, obj, vi, vp, cfg, extract_cfg, methods=methods,
                                   heights=heights.get(cfg.family), seed=a.seed)
            rows += r
            print(f"[{k + 1}/{len(objects)}] {obj['name']:<26} view {vi}  " + "  ".join(
                f"{x['method']}: F1d {x['f1_diagonal']:.3f} F1 {x['f1_longest']:.3f} CD {x['chamfer_l1']:.4f} "
                f"IoU {x['iou']:.3f} {x['seconds']:.1f}s" + _size_note(x) for x in r), flush=True)
            if a.gallery and vi == 0:
                gallery.append((obj, meshes, r))
    from tools.bench.pose import FLOOR_RANGE, SHIFT_MAX  # here: tools.bench.pose imports this module

    cmd = " ".join(["python -m tools.bench.real", *(argv if argv is not None else sys.argv[1:])])
    overrides = ", ".join(f"{k}={v}" for d in changes.values() for k, v in d.items()) or "none"
    settings = ", ".join(f"{k} {v}" for k, v in dataclasses.asdict(infer_cfg).items())
    if a.family_hint:
        settings += " (family: each object's own, --family-hint)"
    header = (f"`{cmd}`: {len(objects)} real objects (tools/bench/real_objects.py), {a.views} view(s) "
              f"{[np.round(v, 3).tolist() for v in views]}; run `{a.run}` (epoch "
              f"{getattr(model, 'epoch', '?')}); cloud scan {BenchConfig.scan_points} points (seed = view), depth "
              f"capture {ScanConfig.width}x{ScanConfig.height}; --set: {overrides}; extraction "
              f"resolution {extract_cfg.resolution}; {os.cpu_count()} CPU cores (shared: the seconds are "
              f"indicative); {time.perf_counter() - t_all:.0f} s in all. F@1 % longest: ConvONet's (1 % of the "
              f"truth's longest bbox edge); F@1 % diagonal: 1 % of its bbox diagonal; CD-L1 in longest edges; IoU "
              f"by winding number." + (
                  f" User rows (user depth, poisson user): each object at its family's median real height "
                  f"(real_objects.family_height_m), moved by tools.bench.pose.moved (seed {a.seed}, object, view: yaw, "
                  f"up to {SHIFT_MAX:g} m along the floor, floor height in {list(FLOOR_RANGE)} m), a "
                  f"{ScanConfig.width}x{ScanConfig.height} depth capture with the floor in view, reconstruct_capture("
                  f"pose='auto'); scored in the room against the moved truth."
                  if set(USER_METHODS) & set(methods) else "") + f"\n\nInferConfig as run: {settings}.")
    text = write_report(out, rows, objects, header)
    print(text)
    if a.gallery and gallery:
        render_gallery(out.parent / f"{out.name}_gallery.png", gallery)
        print(out.parent / f"{out.name}_gallery.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
