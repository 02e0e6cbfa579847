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
from sdfnet.files import atomic_path, versions, write_json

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
             "each. Median (IQR) over shapes x views, ConvONet's protocol (sdfnet/metrics.py): Chamfer-L1 and H90 in "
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
