"""Bench results into files: every scored reconstruction (results.csv), their summary
(report.md, bench_config.json), speed against error (pareto.png) and a picture of a few
reconstructions beside their inputs and ground truth (gallery.png).

A result row is a dict: shape, family, viewpoint (-1: none), method, setting, every metric of
``METRICS``, seconds, and optionally queries (decoder queries) and chosen (a budget's setting).
"""

from __future__ import annotations

import csv
import dataclasses
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from sdfnet.config import BenchConfig
from sdfnet.io import atomic_path, versions, write_json

if TYPE_CHECKING:
    import trimesh

METRICS = ("chamfer_l1", "chamfer_l2", "fscore@0.01", "fscore@0.02", "normal_consistency", "iou", "hausdorff_90")
COLUMNS = ("shape", "family", "viewpoint", "method", "setting", *METRICS, "seconds", "queries", "chosen")
"""results.csv's columns, in order (a row without queries or chosen leaves them blank)."""

ERROR_CLIM = (0.0, 0.05)
"""Colour scale of the gallery's error, in frame units: 0.05 is 2.5 % of the frame's width, past
which a surface is plainly wrong; saturating there keeps the errors that matter distinguishable."""
GALLERY_PANEL = (250, 250)
"""Pixels per gallery panel: four columns make a 1000 px wide picture, large enough to see a chair's arms."""


def _nanmedian(values) -> float:
    with warnings.catch_warnings():  # a method that failed everywhere has no time: NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmedian(np.asarray(values, float)))


def summarise(rows: list[dict]) -> list[dict]:
    """One entry per (method, setting), in first-seen order: ``n``, the median and the IQR
    (``<metric>_iqr``) of every metric, and the median seconds (ignoring failures' NaN)."""
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["method"], r["setting"]), []).append(r)
    out = []
    for (method, setting), rs in groups.items():
        e = {"method": method, "setting": setting, "n": len(rs), "seconds": _nanmedian([r["seconds"] for r in rs])}
        for k in METRICS:
            v = np.array([r[k] for r in rs], float)
            e[k] = float(np.median(v))
            e[k + "_iqr"] = float(np.subtract(*np.percentile(v, [75, 25])))
        out.append(e)
    return out


def pareto_front(entries: list[dict], x: str = "seconds", y: str = "chamfer_l1") -> list[dict]:
    """The entries no other entry beats on both ``x`` and ``y`` (lower is better), by ``x``."""
    front, best = [], float("inf")
    for e in sorted(entries, key=lambda e: (e[x], e[y])):
        if e[y] < best:
            front.append(e)
            best = e[y]
    return front


def write_results(out: Path, rows: list[dict], cfg: BenchConfig, run: Path) -> None:
    """``out/results.csv``, ``report.md``, ``bench_config.json`` and ``pareto.png``."""
    write_csv(out / "results.csv", rows)
    summ = summarise(rows)
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(markdown_report(rows, summ, cfg, run))
    write_json(out / "bench_config.json", {"config": dataclasses.asdict(cfg), "run": str(run), "versions": versions()})
    plot_pareto(out / "pareto.png", summ)


def write_csv(path: Path, rows: list[dict]) -> None:
    """One line per result row, ``COLUMNS`` in order, floats to 6 significant digits."""
    with atomic_path(path) as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, COLUMNS, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def markdown_report(rows: list[dict], summ: list[dict], cfg: BenchConfig, run: Path) -> str:
    """report.md: the summary table, ratios to screened Poisson and our settings' Pareto front."""
    held_out = len({r["shape"] for r in rows if r["method"] != "oracle"})
    lines = ["# sdfnet bench", "",
             f"Run `{run}`, {held_out} held-out shapes x {cfg.viewpoints} view(s), {cfg.scan_points} scan points "
             "each. Median (IQR) over shapes x views, ConvONet's protocol (sdfnet/eval/metrics.py): Chamfer-L1 and H90 in "
             "the ground truth's longest edge, F@1%/2% of it, IoU in its 1.1x cube; Chamfer-L2 (DeepSDF's sum) in "
             "frame units² (the frame cube is 2 wide). Oracle "
             "rows are training shapes meshed from their own code (the prior's error alone).", "",
             "| method | setting | n | Chamfer-L1 | Chamfer-L2 ×10³ | F@1% | F@2% | NC | IoU | H90 | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summ:
        def c(k, scale=1.0, fmt="{:.3f}"):
            return f"{fmt.format(s[k] * scale)} ({fmt.format(s[k + '_iqr'] * scale)})"
        lines.append(f"| {s['method']} | {s['setting']} | {s['n']} | {c('chamfer_l1', fmt='{:.4f}')} | "
                     f"{c('chamfer_l2', 1e3, '{:.2f}')} | {c('fscore@0.01')} | {c('fscore@0.02')} | "
                     f"{c('normal_consistency')} | {c('iou')} | {c('hausdorff_90')} | {s['seconds']:.2f} |")
    poisson = next((s for s in summ if s["method"] == "poisson"), None)
    if poisson:
        lines += ["", "Ratios to screened Poisson (median Chamfer-L1):", ""]
        lines += [f"- {s['method']} {s['setting']}: {s['chamfer_l1'] / poisson['chamfer_l1']:.2f}x"
                  for s in summ if s["method"].startswith("ours") or s["method"] == "deepsdf"]
    front = pareto_front([s for s in summ if s["method"] in ("ours", "ours-best", "ours-budget")])
    if front:
        lines += ["", "Pareto front of our settings (no other is both faster and more accurate):", ""]
        lines += [f"- {s['method']} {s['setting']}: {s['seconds']:.2f} s, Chamfer-L1 {s['chamfer_l1']:.4f}, "
                  f"F@1% {s['fscore@0.01']:.3f}" for s in front]
    lines += ["", f"Versions: {versions()}", ""]
    return "\n".join(lines)


def plot_pareto(path: Path, summ: list[dict]) -> None:
    """Median Chamfer-L1 against median seconds, log-x: a curve for our sweep, points for the rest."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, nothing left open

    from sdfnet.viz import save_figure

    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    # the default starts, and (a run with an encoder) the best training codes'
    for method, colour in (("ours", "C0"), ("ours-best", "C7")):
        sweep = sorted((s for s in summ if s["method"] == method), key=lambda s: s["seconds"])
        if not sweep:
            continue
        front = pareto_front(sweep)
        ax.plot([s["seconds"] for s in sweep], [s["chamfer_l1"] for s in sweep], "o", color=colour, alpha=0.35,
                label=f"{method} (sweep)")
        ax.plot([s["seconds"] for s in front], [s["chamfer_l1"] for s in front], "o-", color=colour,
                label=f"{method}: Pareto front")
        for s in front:
            ax.annotate(s["setting"], (s["seconds"], s["chamfer_l1"]), fontsize=7, alpha=0.8,
                        xytext=(3, 3), textcoords="offset points")
    markers = {"ours-budget": "*", "poisson": "s", "ball_pivoting": "^", "deepsdf": "D", "oracle": "x"}
    for s in summ:
        if s["method"] in markers:
            ax.plot(s["seconds"], s["chamfer_l1"], markers[s["method"]], ms=9, label=f"{s['method']} {s['setting']}")
    ax.set(xscale="log", xlabel="median seconds per shape (2-core CPU)", ylabel="median Chamfer-L1",
           title="speed against error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


@dataclasses.dataclass
class GalleryRow:
    """One gallery row: a scan ``cloud (n, 3)``, our mesh and Poisson's (trimesh; None where
    the method failed) and the ground-truth trimesh."""
    shape_id: str
    cloud: np.ndarray
    ours: trimesh.Trimesh | None
    poisson: trimesh.Trimesh | None
    gt: trimesh.Trimesh


def _mesh_panel(title: str, mesh: trimesh.Trimesh | None, error_to: trimesh.Trimesh | None = None):
    from sdfnet.viz import Panel, distance_to

    if mesh is None or len(mesh.faces) == 0:
        return Panel(title=f"{title}: failed")
    if error_to is None:
        return Panel([(mesh.vertices, mesh.faces)], title=title)
    return Panel([(mesh.vertices, mesh.faces)], [distance_to(error_to, mesh.vertices)], title=title,
                 scalar_title="error", clim=ERROR_CLIM)


def render_gallery(path: Path, items: Sequence[GalleryRow]) -> None:
    """A PNG grid, one row per item: input scan, ours (coloured by its exact distance to the
    ground truth), screened Poisson, ground truth. Nothing is written for no items."""
    if not items:
        return
    from sdfnet.viz import Panel, render_panels

    grid = [[Panel(clouds=[it.cloud], title=f"{it.shape_id}: scan"), _mesh_panel("ours", it.ours, it.gt),
             _mesh_panel("Poisson", it.poisson), _mesh_panel("ground truth", it.gt)] for it in items]
    render_panels(grid, path, panel_size=GALLERY_PANEL)


# ---------------------------------------------------------------------------- the scene section

RECALL_POINTS = 200
"""Issue 15's bar: recall is counted over the objects with at least 200 visible points."""

TIME_PER_OBJECT = 1.2
"""Issue 15's time bar: a scene of K objects within (1 + 1.2 K) single-object posed fits (one
for finding the objects and the floor, 1.2 per object for its fit and its share of the rest)."""

SCENE_COLUMNS = ("scene", "object", "family", "on_top", "visible", "found", "fscore@0.01", "chamfer_l1",
                 "fitted_family", "single_fscore@0.01", "single_seconds")
"""scenes.csv's columns: one row per true object."""


def _median(values) -> float:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def scene_targets(scenes: list[dict]) -> dict:
    """Issue 15's figures over ``scenes`` (``bench.sweep.bench_scene``'s dicts): recall, invented,
    per-object F@1 % in the scene and alone (the same objects), time per scene against
    (1 + 1.2 K) single-object posed reconstructions, queries against the dense scene grid."""
    objs = [o for s in scenes for o in s["objects"]]
    big = [o for o in objs if o["visible"] >= RECALL_POINTS]
    paired = [o for o in objs if o["found"] and np.isfinite(o["single_fscore@0.01"])]
    k, t_scene = _median([s["k"] for s in scenes]), _median([s["seconds"] for s in scenes])
    t_single = _median([o["single_seconds"] for o in objs])
    f_scene, f_single = _median([o["fscore@0.01"] for o in paired]), _median([o["single_fscore@0.01"] for o in paired])
    return {"recall": float(np.mean([o["found"] for o in big])) if big else float("nan"),
            "recall_found": sum(o["found"] for o in big), "recall_of": len(big),
            "invented": sum(s["invented"] for s in scenes), "pairs": len(paired), "f_scene": f_scene,
            "f_single": f_single, "f_ratio": f_scene / f_single if f_single > 0 else float("nan"), "k": k,
            "t_scene": t_scene, "t_single": t_single,
            "time_ratio": t_scene / ((1 + TIME_PER_OBJECT * k) * t_single) if t_single > 0 else float("nan"),
            "query_ratio": _median([s["query_ratio"] for s in scenes]),
            "query_ratio_coarsest": _median([s["query_ratio_coarsest"] for s in scenes]),
            "f_found": _median([o["fscore@0.01"] for o in objs if o["found"]]),
            "found": sum(o["found"] for o in objs),
            "scene_f": _median([s["scene_fscore@0.01"] for s in scenes]),
            "scene_cd": _median([s["scene_chamfer_l1"] for s in scenes])}


def scene_markdown(scenes: list[dict], command: str) -> str:
    """scenes.md: the targets, a row per family and a row per scene."""
    t = scene_targets(scenes)
    lines = [
        "# Scenes: the object-level map against the truth and against each object alone", "",
        f"`{command}`: one 640x480 depth capture per scene from its own viewpoint (floor in view, extrinsic into the "
        f"scene's frame), `reconstruct --scene` defaults; F@1 % is ConvONet's (each true object's longest edge).", "",
        "| target | measured |", "|---|---|",
        f"| recall, objects with >= {RECALL_POINTS} visible points (>= 95 %) | {100 * t['recall']:.1f} % "
        f"({t['recall_found']} of {t['recall_of']}) |",
        f"| invented objects on {len(scenes)} scenes (0) | {t['invented']} |",
        f"| per-object median F@1 %, in the scene / the same objects alone, posed ({t['pairs']} pairs; >= 0.85) | "
        f"{t['f_scene']:.3f} / {t['f_single']:.3f} = **{t['f_ratio']:.2f}** |",
        f"| median time per scene / (1 + 1.2 K) x a single-object posed reconstruction (<= 1) | "
        f"{t['t_scene']:.1f} s / ((1 + 1.2 x {t['k']:g}) x {t['t_single']:.1f} s) = **{t['time_ratio']:.2f}** |",
        f"| extraction queries / a dense grid over the scene as fine as its finest object's (<= 2 %) | "
        f"median **{100 * t['query_ratio']:.3g} %** (as fine as its coarsest object's: {100 * t['query_ratio_coarsest']:.3g} %) |",
        f"| every found object: median F@1 % | {t['f_found']:.3f} ({t['found']} objects) |",
        f"| the whole scene: median F@1 % / Chamfer-L1 (the scene's longest edge) | {t['scene_f']:.3f} / "
        f"{t['scene_cd']:.4f} |", "",
        "| family | objects | visible pixels (median) | found | F@1 % in the scene | F@1 % alone (n) |",
        "|---|---|---|---|---|---|"]
    objs = [o for s in scenes for o in s["objects"]]
    for fam in sorted({o["family"] for o in objs}):
        fo = [o for o in objs if o["family"] == fam]
        alone = [o["single_fscore@0.01"] for o in fo if o["found"] and np.isfinite(o["single_fscore@0.01"])]
        lines.append(f"| {fam} | {len(fo)} | {int(np.median([o['visible'] for o in fo]))} | "
                     f"{sum(o['found'] for o in fo)} | {_median([o['fscore@0.01'] for o in fo]):.3f} | "
                     f"{_median(alone):.3f} ({len(alone)}) |")
    lines += ["", "| scene | K | found | invented | s | extraction queries | % of the dense grid (finest / coarsest "
              "cell) | scene F@1 % |", "|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        lines.append(f"| {s['id']} | {s['k']} | {s['found']} | {s['invented']} | {s['seconds']:.1f} | {s['queries']} | "
                     f"{100 * (s['query_ratio'] or 0):.3g} / {100 * (s['query_ratio_coarsest'] or 0):.3g} | "
                     f"{s['scene_fscore@0.01']:.3f} |")
    return "\n".join(lines) + "\n"


def render_scene_gallery(path: Path, scene: dict) -> None:
    """One scene (``bench.sweep.bench_scene``'s dict): its capture above the floor, the map with its
    objects coloured apart, and the truth, from behind the capture's camera."""
    from sdfnet.io import load_mesh
    from sdfnet.data.scenes import OBJECTS_FILE, read_scene
    from sdfnet.viz import Panel, render_panels, scene_panel

    depth, cam = scene["capture"]
    pts = cam.back_project(depth, np.isfinite(depth))
    truth = read_scene(scene["truth"])
    if not truth["objects"]:
        return
    verts = np.concatenate([load_mesh(scene["truth"].parent / o["mesh"]).vertices for o in truth["objects"]])
    lo, hi = verts.min(0), verts.max(0)
    # the capture's points above the floor layer (1 cm) and near the objects (20 cm around their box)
    pts = pts[(pts[:, 1] > 0.01) & (pts >= lo - 0.2).all(1) & (pts <= hi + 0.2).all(1)]
    centre, eye = (lo + hi) / 2, cam.centre()
    camera = [tuple(centre + 1.1 * (eye - centre)), tuple(centre), (0.0, 1.0, 0.0)]  # just behind the capture's camera
    render_panels([[Panel(clouds=[pts], title="capture (above the floor)"),
                    scene_panel(scene["map"] / OBJECTS_FILE, title="map"), scene_panel(scene["truth"], title="truth")]],
                  path, camera=camera)


def write_scene_results(out: Path, scenes: list[dict], command: str, gallery_scene: int | None = None,
                        provenance: dict | None = None) -> None:
    """``OUT.md`` (``scene_markdown``), ``OUT.csv`` (``SCENE_COLUMNS``, a row per true object),
    ``OUT.json`` (the command, ``provenance``: recipe, run, and versions) and, with
    ``gallery_scene``, ``OUT_gallery.png`` of that scene."""
    out = Path(out)
    write_json(out.with_suffix(".json"), {"command": command, **(provenance or {}), "versions": versions(),
                                          "targets": scene_targets(scenes)})
    with atomic_path(out.with_suffix(".md")) as tmp:
        tmp.write_text(scene_markdown(scenes, command))
    with atomic_path(out.with_suffix(".csv")) as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, SCENE_COLUMNS, extrasaction="ignore")
            w.writeheader()
            for s in scenes:
                for o in s["objects"]:
                    w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in o.items()})
    if gallery_scene is not None and gallery_scene < len(scenes):
        render_scene_gallery(out.parent / f"{out.name}_gallery.png", scenes[gallery_scene])
