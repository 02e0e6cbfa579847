"""Views: pyvista windows, or off-screen renders to PNG (headless through EGL or OSMesa)."""

from __future__ import annotations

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


def render(meshes: Sequence[tuple[np.ndarray, np.ndarray]] = (), clouds: Sequence[np.ndarray] = (),
           screenshot: str | Path | None = None, scalars: Sequence[np.ndarray | None] | None = None,
           window_size=(800, 600), titles: Sequence[str] | None = None) -> None:
    """Show meshes ``(vertices (v,3), faces (f,3))`` and clouds ``(n,3)`` in one pyvista scene.

    With ``screenshot`` the scene renders off-screen to that PNG (written atomically); otherwise
    an interactive window opens. ``scalars`` colours each mesh per vertex (e.g. error).
    """
    pv = _pyvista(off_screen=screenshot is not None)
    plotter = pv.Plotter(off_screen=screenshot is not None, window_size=list(window_size))
    plotter.set_background("white")
    colors = ["#d9c28f", "#8fb3d9", "#a3d98f", "#d98fb8"]
    for i, (v, f) in enumerate(meshes):
        pd = _polydata(pv, v, f)
        sc = None if scalars is None else scalars[i]
        if sc is not None:
            plotter.add_mesh(pd, scalars=np.asarray(sc), cmap="viridis", smooth_shading=True,
                             scalar_bar_args={"title": "error"})
        else:
            plotter.add_mesh(pd, color=colors[i % len(colors)], smooth_shading=True)
    for c in clouds:
        plotter.add_points(np.asarray(c, dtype=np.float64), color="#c0392b", point_size=4,
                           render_points_as_spheres=True)
    if titles:
        plotter.add_text(" | ".join(titles), font_size=10, color="black")
    set_frame_camera(plotter)
    if screenshot is None:
        plotter.show()
        return
    screenshot = Path(screenshot)
    if screenshot.suffix.lower() != ".png":
        raise SdfnetError(f"{screenshot}: screenshots are PNG files")
    with atomic_path(screenshot) as tmp:
        plotter.screenshot(str(tmp))
    plotter.close()


def view_files(mesh_path: str | Path, clouds: Sequence[str | Path] = (), screenshot: str | Path | None = None) -> None:
    """``render`` for files: one mesh file and any number of point-cloud files."""
    from sdfnet.files import load_cloud, load_mesh

    mesh = load_mesh(mesh_path)
    pts = [load_cloud(c)[0] for c in clouds]
    render([(mesh.vertices, mesh.faces)], pts, screenshot=screenshot, titles=[Path(mesh_path).name])
