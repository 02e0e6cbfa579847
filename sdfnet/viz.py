"""Views: pyvista windows, or off-screen renders to PNG (headless through EGL or OSMesa)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.files import atomic_path


def _pyvista(off_screen: bool):
    if off_screen and not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ:
        # no X server: ask VTK for an EGL context straight away (it otherwise tries X and warns)
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
    try:
        import pyvista as pv
    except ImportError as e:  # pragma: no cover
        raise SdfnetError("pyvista is required for viewing: pip install pyvista") from e
    return pv


def _polydata(pv, vertices: np.ndarray, faces: np.ndarray | None):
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
    """One view: meshes ``(vertices (v,3), faces (f,3))`` with optional per-vertex scalars, clouds
    ``(n,3)`` and a title."""
    meshes: list = dataclasses.field(default_factory=list)
    scalars: list = dataclasses.field(default_factory=list)
    clouds: list = dataclasses.field(default_factory=list)
    title: str = ""
    scalar_title: str = "error"
    clim: tuple[float, float] | None = None


def render_panels(panels: Sequence[Panel], screenshot: str | Path | None = None,
                  panel_size=(600, 500)) -> None:
    """Panels side by side with linked cameras, in a window or off-screen to a PNG (atomic)."""
    if screenshot is not None and Path(screenshot).suffix.lower() != ".png":
        raise SdfnetError(f"{screenshot}: screenshots are PNG files")
    pv = _pyvista(off_screen=screenshot is not None)
    n = max(len(panels), 1)
    plotter = pv.Plotter(off_screen=screenshot is not None, shape=(1, n),
                         window_size=[panel_size[0] * n, panel_size[1]], border=False)
    colors = ["#d9c28f", "#8fb3d9", "#a3d98f", "#d98fb8"]
    for k, panel in enumerate(panels):
        plotter.subplot(0, k)
        plotter.set_background("white")
        for i, (v, f) in enumerate(panel.meshes):
            pd = _polydata(pv, v, f)
            sc = panel.scalars[i] if i < len(panel.scalars) else None
            if sc is not None:
                plotter.add_mesh(pd, scalars=np.asarray(sc), cmap="viridis", smooth_shading=True, clim=panel.clim,
                                 scalar_bar_args={"title": panel.scalar_title, "color": "black", "n_labels": 3,
                                                  "fmt": "%.3f"})
            else:
                plotter.add_mesh(pd, color=colors[(i + k) % len(colors)], smooth_shading=True)
        for c in panel.clouds:
            plotter.add_points(np.asarray(c, dtype=np.float64), color="#c0392b", point_size=4,
                               render_points_as_spheres=True)
        if panel.title:
            plotter.add_text(panel.title, font_size=10, color="black")
        set_frame_camera(plotter)
    if n > 1:
        plotter.link_views()
    if screenshot is None:
        plotter.show()
        return
    with atomic_path(screenshot) as tmp:
        plotter.screenshot(str(tmp))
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
    from sdfnet.sampling import MeshSDF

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


def view_files(paths: Sequence[str | Path], compare: str | Path | None = None,
               screenshot: str | Path | None = None) -> None:
    """View mesh and point-cloud files: every mesh in its own panel (side by side, linked
    cameras), every cloud overlaid on each. With ``compare`` each mesh is coloured by its
    distance to that ground-truth mesh (shared colour scale) and the ground truth is shown last."""
    from sdfnet.files import load_cloud, load_mesh

    paths = [Path(p) for p in paths]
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
