"""Render one shape of every family (``sdfnet.shapes.FAMILIES``) into a small PNG grid.

    python -m tools.bench.gallery                 # -> tools/results/families/latest.png (900 x 600)
    python -m tools.bench.gallery --index 3 --out /tmp/g.png

Shapes are drawn in the shared dataset frame with one camera for all panels, so their sizes
compare directly (the floor is at y = FLOOR_Y, +y up). Off-screen: with no DISPLAY it uses EGL
(set up by ``sdfnet.viz``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sdfnet.frame import FLOOR_Y
from sdfnet.shapes import FAMILIES, make_shape, shape_seed
from sdfnet.viz import Panel, render_panels

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "tools" / "results" / "families" / "latest.png"

# One camera for every panel, looking at the frame centre from the open side (families put
# backs at +z), +y up.
CAMERA = [(2.2, 1.5, -2.9), (0.0, -0.1, 0.0), (0.0, 1.0, 0.0)]
FLOOR_HALF = 0.95
"""Half the side of the floor square: just inside the [-1, 1] frame, so it frames every family."""
COLORS = ["#dddddd", "#6f9fd8"]
"""Floor light grey, shape blue: the shape reads against both the floor and the white background."""


def floor() -> tuple[np.ndarray, np.ndarray]:
    """The floor square at ``y = FLOOR_Y`` as ``(vertices (4, 3), faces (2, 3))``, facing +y."""
    h = FLOOR_HALF
    v = np.array([[-h, FLOOR_Y, -h], [h, FLOOR_Y, -h], [h, FLOOR_Y, h], [-h, FLOOR_Y, h]])
    return v, np.array([[0, 2, 1], [0, 3, 2]])


def family_shapes(dataset_seed: int = 0, index: int = 0, segments: int = 48) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``family -> (vertices, faces)`` of shape ``index`` of every family, as a dataset draws it."""
    shapes = {}
    for name in FAMILIES:
        s = make_shape(name, shape_seed(dataset_seed, name, index), segments)
        shapes[name] = (s.vertices, s.faces)
    return shapes


def render(shapes: dict, out: Path, size: tuple[int, int] = (900, 600), cols: int = 3) -> Path:
    """Draw each ``name -> (vertices, faces)`` on the floor in its own panel of a grid, to a PNG
    of ``size`` pixels (off-screen, written atomically by ``sdfnet.viz.render_panels``)."""
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    panels = [Panel([floor(), (v, f)], title=f"{name} ({len(f)} faces)", colors=COLORS)
              for name, (v, f) in shapes.items()]
    grid = [panels[k:k + cols] for k in range(0, len(panels), cols)]
    render_panels(grid, out, panel_size=(size[0] // cols, size[1] // len(grid)), camera=CAMERA)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.gallery",
                                 description="Render one shape per family to a PNG grid.")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="PNG to write (default tools/results/families/latest.png)")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument("--index", type=int, default=0, help="shape index within each family (default 0)")
    ap.add_argument("--segments", type=int, default=48, help="circular segments (default 48, as recipes)")
    a = ap.parse_args(argv)
    print(render(family_shapes(a.seed, a.index, a.segments), a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
