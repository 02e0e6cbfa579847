import sys

import numpy as np
import pytest
import trimesh
from conftest import png_is_not_blank
from PIL import Image

from sdfnet import viz
from sdfnet.errors import SdfnetError
from sdfnet.viz import Panel, plot_loss, render_panels, view_files

GOOD_LOG = "epoch,loss,seconds,samples_per_s\n0,0.5,0.1,1000\n1,0.2,0.1,1000\n2,0.08,0.1,1000\n"


def test_plot_loss_writes_a_png_beside_the_log(tmp_path):
    (tmp_path / "log.csv").write_text(GOOD_LOG)
    assert plot_loss(tmp_path) == tmp_path / "loss.png"
    assert png_is_not_blank(tmp_path / "loss.png")
    assert plot_loss(tmp_path, tmp_path / "elsewhere.png").is_file()
    assert not list(tmp_path.glob(".*tmp*"))  # atomic: no temporary file left behind


@pytest.mark.parametrize("content, needle", [
    (None, "no such file"),
    ("", "empty"),
    ("epoch,loss,seconds,samples_per_s\n", "no epochs logged"),
    ("epoch,loss\n0,0.5\n1,oops\n", "line 3"),
    ("epoch,loss\n0\n", "line 2"),  # a short row: no loss field at all
    ("epoch,seconds\n0,0.1\n", "no loss column"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", "not a CSV"),
    (b"\x00\x01\x02binary,junk\x00\n\x03\x04", "column"),  # decodes as text, but nothing a log has
])
def test_plot_loss_refuses_a_missing_or_garbled_log_in_one_line(tmp_path, content, needle):
    log = tmp_path / "log.csv"
    if isinstance(content, bytes):
        log.write_bytes(content)
    elif content is not None:
        log.write_text(content)
    with pytest.raises(SdfnetError) as e:
        plot_loss(tmp_path)
    msg = str(e.value)
    assert str(log) in msg and needle in msg and "\n" not in msg, msg
    assert not (tmp_path / "loss.png").exists()


def test_view_files_without_a_display_asks_for_a_screenshot(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(SdfnetError, match="--screenshot OUT.png") as e:
        view_files([tmp_path / "not_even_read.ply"])  # refused before any file is loaded
    assert "\n" not in str(e.value)
    monkeypatch.setenv("DISPLAY", ":0")
    assert viz.has_display()
    monkeypatch.delenv("DISPLAY")
    monkeypatch.setattr(sys, "platform", "darwin")
    assert viz.has_display()


def test_render_panels_grid_to_png(tmp_path):
    box, sphere = trimesh.creation.box((1, 1, 1)), trimesh.creation.icosphere(2, 0.6)
    cloud = sphere.sample(300)
    grid = [[Panel([(box.vertices, box.faces)], title="box"),
             Panel([(sphere.vertices, sphere.faces)], [np.linalg.norm(sphere.vertices, axis=1)], title="scalars")],
            [Panel(clouds=[cloud], title="cloud")]]  # a short row ends blank
    out = tmp_path / "grid.png"
    render_panels(grid, out, panel_size=(160, 120))
    assert png_is_not_blank(out)
    assert Image.open(out).size == (320, 240)  # 2 columns x 2 rows of panels
    with pytest.raises(SdfnetError, match="PNG"):
        render_panels(grid, tmp_path / "grid.jpg")
