"""Pictures: pyvista windows or off-screen PNG renders (headless through EGL), the exact
distance used to colour errors, and the training-loss plot. Every PNG is written atomically."""

from __future__ import annotations

import csv
import dataclasses
import os
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.io import atomic_path

PALETTE = ("#d9c28f", "#8fb3d9", "#a3d98f", "#d98fb8")
"""Colours of meshes without scalars, by grid column (+ mesh index): muted, so the red scan
points and the viridis error colours stand out against them."""
CLOUD_COLOR = "#c0392b"


def has_display() -> bool:
    """Whether a window can open: macOS and Windows always have a desktop; elsewhere X's $DISPLAY."""
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY"))


def require_display() -> None:
    """One-line error, before any work, where an interactive window cannot open."""
    if not has_display():
        raise SdfnetError("no display to open a viewer window on ($DISPLAY is unset): "
                          "pass --screenshot OUT.png to render to a file instead")


def import_pyvista(off_screen: bool):
    """pyvista, set up for off-screen rendering when asked (the one place that does so)."""
    if off_screen and not has_display() and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ:
        # no X server: ask VTK for an EGL context straight away (it otherwise tries X and warns)
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
    try:
        import pyvista as pv
    except ImportError as e:  # pragma: no cover
        raise SdfnetError("pyvista is required for viewing: pip install pyvista") from e
    return pv


def polydata(vertices: np.ndarray, faces: np.ndarray | None = None):
    """A ``pyvista.PolyData`` from ``vertices (v, 3)`` and triangles ``faces (f, 3)`` (none: points)."""
    import pyvista as pv

    v = np.asarray(vertices, dtype=np.float64)
    if faces is None or len(faces) == 0:
        return pv.PolyData(v)
    f = np.asarray(faces, dtype=np.int64)
    return pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())


def set_frame_camera(plotter) -> None:
    """Look at the scene from the front-right, above, with +y (the dataset frame's up) up."""
    plotter.camera_position = [(2.2, 1.5, 2.8), (0.0, -0.2, 0.0), (0.0, 1.0, 0.0)]
    plotter.reset_camera()


@dataclasses.dataclass
class Panel:
    """One view: meshes ``(vertices (v,3), faces (f,3))`` with optional per-vertex scalars
    ``(v,)`` and colours (a missing or None entry takes the palette's), clouds ``(n,3)`` and a title."""
    meshes: list = dataclasses.field(default_factory=list)
    scalars: list = dataclasses.field(default_factory=list)
    clouds: list = dataclasses.field(default_factory=list)
    title: str = ""
    scalar_title: str = "error"
    clim: tuple[float, float] | None = None
    colors: list = dataclasses.field(default_factory=list)


def _as_grid(panels: Sequence[Panel] | Sequence[Sequence[Panel]]) -> list[list[Panel]]:
    if all(isinstance(p, Panel) for p in panels):
        return [list(panels)]
    return [list(row) for row in panels] or [[]]


def _draw_panel(plotter, panel: Panel, column: int) -> None:
    for i, (v, f) in enumerate(panel.meshes):
        sc = panel.scalars[i] if i < len(panel.scalars) else None
        color = panel.colors[i] if i < len(panel.colors) and panel.colors[i] else PALETTE[(i + column) % len(PALETTE)]
        # split_sharp_edges: smooth shading on curved parts without smearing the creases of CSG solids
        if sc is not None:
            # panels sharing a scalar_title share one bar (pyvista keys bars by title)
            plotter.add_mesh(polydata(v, f), scalars=np.asarray(sc), cmap="viridis", smooth_shading=True,
                             split_sharp_edges=True, clim=panel.clim,
                             scalar_bar_args={"title": panel.scalar_title, "color": "black", "n_labels": 3,
                                              "fmt": "%.2g", "position_x": 0.45, "width": 0.45})
        else:
            plotter.add_mesh(polydata(v, f), color=color, smooth_shading=True, split_sharp_edges=True)
    for c in panel.clouds:
        plotter.add_points(np.asarray(c, dtype=np.float64), color=CLOUD_COLOR, point_size=4,
                           render_points_as_spheres=True)
    if panel.title:
        plotter.add_text(panel.title, font_size=10, color="black")


def render_panels(panels: Sequence[Panel] | Sequence[Sequence[Panel]], screenshot: str | Path | None = None,
                  panel_size: tuple[int, int] = (600, 500), camera: list | None = None) -> None:
    """Panels with linked cameras, in a window or off-screen to a PNG (atomic).

    ``panels`` is one row of panels, or a grid: a sequence of rows (short rows end blank). Each
    panel is ``panel_size`` pixels. ``camera`` is a pyvista camera position for every panel
    (default: ``set_frame_camera``). Without ``screenshot`` and without a display: one-line error.
    """
    grid = _as_grid(panels)
    if screenshot is None:
        require_display()
    elif Path(screenshot).suffix.lower() != ".png":
        raise SdfnetError(f"{screenshot}: screenshots are PNG files")
    pv = import_pyvista(off_screen=screenshot is not None)
    rows, cols = len(grid), max(1, max(len(r) for r in grid))
    plotter = pv.Plotter(off_screen=screenshot is not None, shape=(rows, cols),
                         window_size=[panel_size[0] * cols, panel_size[1] * rows], border=False)
    try:
        plotter.set_background("white")
        for r, row in enumerate(grid):
            for c, panel in enumerate(row):
                plotter.subplot(r, c)
                _draw_panel(plotter, panel, c)
                if camera is None:
                    set_frame_camera(plotter)
                else:
                    plotter.camera_position = camera
        if rows * cols > 1:
            plotter.link_views()
        if screenshot is None:
            plotter.show()
            return
        with atomic_path(screenshot) as tmp:
            plotter.screenshot(str(tmp))
    finally:
        plotter.close()


def render(meshes: Sequence[tuple[np.ndarray, np.ndarray]] = (), clouds: Sequence[np.ndarray] = (),
           screenshot: str | Path | None = None, scalars: Sequence[np.ndarray | None] | None = None,
           window_size=(800, 600), titles: Sequence[str] | None = None) -> None:
    """Show meshes ``(vertices (v,3), faces (f,3))`` and clouds ``(n,3)`` in one pyvista scene.

    With ``screenshot`` the scene renders off-screen to that PNG (written atomically); otherwise
    an interactive window opens. ``scalars`` colours each mesh per vertex (e.g. error).
    """
    render_panels([Panel(list(meshes), list(scalars or []), list(clouds), " | ".join(titles or []))],
                  screenshot, window_size)


def distance_to(mesh, points: np.ndarray) -> np.ndarray:
    """Exact unsigned distance ``(n,)`` from ``points (n, 3)`` to a trimesh (libigl AABB tree)."""
    from sdfnet.geometry.distance import MeshSDF

    return np.abs(MeshSDF(mesh.vertices, mesh.faces, "winding")(points))


def _is_cloud_file(path: Path) -> bool:
    if path.suffix.lower() in (".xyz", ".npy", ".npz", ".txt"):
        return True
    if path.suffix.lower() == ".ply" and path.is_file():
        import trimesh

        try:
            return not isinstance(trimesh.load(path, process=False), trimesh.Trimesh)
        except Exception:
            return False
    return False


OBJECT_COLOURS = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
                  "#9c755f", "#bab0ac")
"""A scene's objects, one colour each in turn (Tableau 10)."""


def scene_panel(path: str | Path, clouds: Sequence[np.ndarray] = (), title: str | None = None) -> Panel:
    """One panel of a scene file's objects (``scenes.read_scene``: a generated ``scene.json`` or
    a reconstruction's ``objects.json``), each mesh in its own colour, titled ``title`` (default:
    the folder's name) with their families."""
    from sdfnet.io import load_mesh
    from sdfnet.data.scenes import read_scene

    path = Path(path)
    doc = read_scene(path)
    meshes = [load_mesh(path.parent / o["mesh"]) for o in doc["objects"]]
    fams = [str(o.get("family", "?")) for o in doc["objects"]]
    name = path.parent.name if title is None else title
    return Panel([(m.vertices, m.faces) for m in meshes], [], list(clouds),
                 f"{name}: {len(meshes)} objects ({', '.join(fams)})" if meshes else f"{name}: no objects",
                 colors=[OBJECT_COLOURS[k % len(OBJECT_COLOURS)] for k in range(len(meshes))])


def view_files(paths: Sequence[str | Path], compare: str | Path | None = None,
               screenshot: str | Path | None = None) -> None:
    """View mesh and point-cloud files: every mesh in its own panel (side by side, linked
    cameras), every cloud overlaid on each. A scene (a ``reconstruct --scene`` folder or its
    ``objects.json``, a generated ``scene.json``) is one panel, its objects coloured apart. With
    ``compare`` each mesh is coloured by its distance to that ground-truth mesh (shared colour
    scale) and the ground truth is shown last. Without ``screenshot`` a window opens, which
    needs a display (one-line error otherwise)."""
    from sdfnet.io import load_cloud, load_mesh
    from sdfnet.data.scenes import scene_file

    if screenshot is None:
        require_display()  # before loading anything: nothing could be shown
    paths = [Path(p) for p in paths]
    scenes = [scene_file(p) for p in paths]
    if any(scenes):
        if compare is not None:
            raise SdfnetError("--compare colours one mesh by its error; a scene's objects are coloured apart: "
                              "use sdfnet evaluate --scene for its errors")
        clouds = [load_cloud(p)[0] for p, s in zip(paths, scenes) if s is None and _is_cloud_file(p)]
        panels = []
        for p, s in zip(paths, scenes):
            if s is not None:
                panels.append(scene_panel(s, clouds))
            elif not _is_cloud_file(p):
                m = load_mesh(p)
                panels.append(Panel([(m.vertices, m.faces)], [], clouds, p.name))
        return render_panels(panels, screenshot)
    clouds = [load_cloud(p)[0] for p in paths if _is_cloud_file(p)]
    meshes = [(p, load_mesh(p)) for p in paths if not _is_cloud_file(p)]
    if not meshes and compare is None:
        return render_panels([Panel(clouds=clouds, title=", ".join(p.name for p in paths))], screenshot)
    panels = []
    gt = load_mesh(compare) if compare is not None else None
    errors = [distance_to(gt, m.vertices) for _, m in meshes] if gt is not None else []
    clim = (0.0, float(max(np.percentile(e, 99) for e in errors)) or 1e-9) if errors else None
    for i, (p, m) in enumerate(meshes):
        title = p.name if gt is None else f"{p.name}: mean error {errors[i].mean():.4g}"
        panels.append(Panel([(m.vertices, m.faces)], [errors[i]] if errors else [], clouds, title,
                            "distance to ground truth", clim))
    if gt is not None:
        panels.append(Panel([(gt.vertices, gt.faces)], [], clouds, f"{Path(compare).name} (ground truth)"))
    render_panels(panels, screenshot)


def save_figure(fig, path: str | Path, dpi: int = 100) -> Path:
    """Write a matplotlib ``Figure`` to a PNG, atomically (one-line error for another suffix)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise SdfnetError(f"{path}: plots are PNG files")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def read_loss_log(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``epochs (n,) int`` and ``loss (n,) float`` from a training ``log.csv``; one-line error
    naming the file if it is missing, empty, not text or lacks numeric epoch/loss columns."""
    path = Path(path)
    if not path.is_file():
        raise SdfnetError(f"{path}: no such file (is {path.parent} a training run?)")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows, fields = list(reader), reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error) as e:
        raise SdfnetError(f"{path}: not a CSV training log ({type(e).__name__})") from None
    if not fields:
        raise SdfnetError(f"{path}: empty (no epochs logged yet)")
    missing = [c for c in ("epoch", "loss") if c not in fields]
    if missing:
        raise SdfnetError(f"{path}: no {' or '.join(missing)} column (not a training log?)")
    if not rows:
        raise SdfnetError(f"{path}: no epochs logged yet")
    epochs, losses = [], []
    for line, r in enumerate(rows, start=2):  # line 1 is the header
        try:
            epochs.append(int(r["epoch"]))
            losses.append(float(r["loss"]))
        except (TypeError, ValueError):
            got = ", ".join(repr(str(r[k])[:20]) for k in ("epoch", "loss"))  # a short quote, one line
            raise SdfnetError(f"{path}: line {line}: epoch and loss must be numbers, got {got}") from None
    return np.array(epochs), np.array(losses)


def plot_loss(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Plot a run's training loss (``RUN/log.csv``) against epoch, log-y, to a PNG (default
    ``RUN/loss.png``). Returns the PNG's path; one-line error for a missing or garbled log."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, nothing left open

    out = Path(out) if out is not None else Path(run_dir) / "loss.png"
    if out.suffix.lower() != ".png":
        raise SdfnetError(f"{out}: plots are PNG files")
    epochs, losses = read_loss_log(Path(run_dir) / "log.csv")
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.plot(epochs, losses)
    ax.set(xlabel="epoch", ylabel="clamped L1 loss", yscale="log", title=str(run_dir))
    return save_figure(fig, out)
