"""Render one shape of every family (``sdfnet.shapes.FAMILIES``) into a small PNG grid.

    python tools/gallery.py                 # -> tools/gallery.png (900 x 600)
    python tools/gallery.py --index 3 --out /tmp/g.png

Shapes are drawn in the shared dataset frame with one camera for all panels, so their sizes
compare directly (the floor is at y = FLOOR_Y, +y up). Off-screen: with no DISPLAY it uses EGL.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

if not os.environ.get("DISPLAY"):  # must be set before VTK is imported
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdfnet.shapes import FAMILIES, FLOOR_Y, make_shape, shape_seed  # noqa: E402

# One camera for every panel, looking at the frame centre from the open side (families put
# backs at +z), +y up.
CAMERA = [(2.2, 1.5, -2.9), (0.0, -0.1, 0.0), (0.0, 1.0, 0.0)]


def polydata(vertices: np.ndarray, faces: np.ndarray):
    """A ``pyvista.PolyData`` from ``vertices (v, 3)`` and triangle ``faces (f, 3)``."""
    import pyvista as pv

    cells = np.hstack([np.full((len(faces), 1), 3), np.asarray(faces, np.int64)]).ravel()
    return pv.PolyData(np.asarray(vertices, np.float64), cells)


def family_shapes(dataset_seed: int = 0, index: int = 0, segments: int = 48) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``family -> (vertices, faces)`` of shape ``index`` of every family, as a dataset draws it."""
    shapes = {}
    for name in FAMILIES:
        s = make_shape(name, shape_seed(dataset_seed, name, index), segments)
        shapes[name] = (s.vertices, s.faces)
    return shapes


def render(shapes: dict, out: Path, size: tuple[int, int] = (900, 600), cols: int = 3) -> Path:
    """Draw each ``name -> (vertices, faces)`` in its own panel of a grid and save a PNG."""
    import pyvista as pv

    rows = -(-len(shapes) // cols)
    pl = pv.Plotter(off_screen=True, shape=(rows, cols), window_size=list(size), border=False)
    floor = pv.Plane(center=(0, FLOOR_Y, 0), direction=(0, 1, 0), i_size=1.9, j_size=1.9)
    for k, (name, (v, f)) in enumerate(shapes.items()):
        pl.subplot(k // cols, k % cols)
        pl.set_background("white")
        pl.add_mesh(floor, color="#dddddd")
        pl.add_mesh(polydata(v, f), color="#6f9fd8", smooth_shading=False, specular=0.2)
        pl.add_text(f"{name} ({len(f)} faces)", font_size=9, color="black", position="upper_edge")
        pl.camera_position = CAMERA
    out.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(out))
    pl.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description="Render one shape per family to a PNG grid.")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("gallery.png"))
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument("--index", type=int, default=0, help="shape index within each family (default 0)")
    ap.add_argument("--segments", type=int, default=48, help="circular segments (default 48, as recipes)")
    a = ap.parse_args()
    print(render(family_shapes(a.seed, a.index, a.segments), a.out))


if __name__ == "__main__":
    main()
