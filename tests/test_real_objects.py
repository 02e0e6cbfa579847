"""tools/bench/real_objects.py: the hand-written chair (watertight, its product's proportions), the
dataset-frame placement (sdfnet import's), the orientation turns, the download's failure line and
the cache's checks. No network: package-sourced objects are tested only when the cache has them."""

from __future__ import annotations

import json
import subprocess
import zipfile

import numpy as np
import pytest
import trimesh

from sdfnet.data import ingest
from sdfnet.frame import CANONICAL_HEIGHT, FLOOR_Y, SHAPE_FIT
from tools.bench import real_objects as ro

TOL = 1e-9


def _spec(name: str):
    return next(s for s in ro.SPECS if s.name == name)


def _in_frame(mesh: trimesh.Trimesh, family: str) -> None:
    lo, hi = mesh.bounds
    assert abs(lo[1] - FLOOR_Y) < 1e-6  # standing on the floor
    assert abs(lo[0] + hi[0]) < 1e-6 and abs(lo[2] + hi[2]) < 1e-6  # centred on the y axis
    assert np.abs(mesh.vertices).max() <= SHAPE_FIT + 1e-6
    ext = hi - lo
    # at the family's typical size, unless that would not fit the canonical frame (then canonical)
    assert (np.isclose(np.linalg.norm(ext), ro.family_diagonal(family), rtol=1e-6)
            or np.isclose(ext[1], CANONICAL_HEIGHT, atol=1e-6) or np.isclose(hi[[0, 2]].max(), SHAPE_FIT, atol=1e-6))


def test_every_family_has_two_objects_and_names_are_unique():
    names = [s.name for s in ro.SPECS]
    assert len(names) == len(set(names))
    for fam in ro.FAMILIES:
        assert sum(s.family == fam for s in ro.SPECS) >= 2, fam
    for s in ro.SPECS:
        assert (s.build is None) == bool(s.parts), s.name
        for p in s.parts:
            assert p.package in ro.PACKAGES and len(p.sha256) == 64


def test_ladderback_chair_is_one_watertight_solid_with_the_products_proportions():
    v, f = ro.ladderback_chair()
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert len(trimesh.graph.connected_components(m.edges, min_len=1)) == 1
    d = ro.LADDERBACK
    ext = m.bounds[1] - m.bounds[0]  # z up, x width, y depth (cm)
    assert np.allclose(ext, [d["width"], d["depth"], d["height"]], atol=1e-6)
    assert np.isclose(ext[2] / ext[0], 90 / 42) and np.isclose(ext[1] / ext[0], 49 / 42)
    assert np.isclose(m.bounds[0, 2], 0.0)
    front = v[:, 1] > 0  # the front half rises only to the seat: the seat height
    assert np.isclose(v[front, 2].max(), d["seat_height"])
    seat_top = np.isclose(v[:, 2], d["seat_height"])
    assert np.isclose(np.ptp(v[seat_top, 1]), d["seat_depth"])
    assert np.isclose(np.ptp(v[seat_top, 0]), d["seat_width"])


def test_hand_written_chair_in_the_dataset_frame(tmp_path):
    o = ro.make_object(_spec("ladderback_chair"), tmp_path, log=lambda s: None)
    m, s = o["mesh"], o["source"]
    _in_frame(m, "chair")
    assert m.is_watertight and s["watertight"] and s["components"] == 1 and s["iou_meaningful"]
    ext = m.bounds[1] - m.bounds[0]  # +y up now: x width, y height, z depth
    assert np.isclose(ext[1] / ext[0], 90 / 42, rtol=1e-6) and np.isclose(ext[2] / ext[0], 49 / 42, rtol=1e-6)
    top = m.vertices[:, 1] > 0.5 * (m.bounds[0, 1] + m.bounds[1, 1])  # above the seat: the back
    assert m.vertices[top, 2].mean() > 0  # the back at +z, as the chair family builds it
    assert s["kind"] == "hand-written" and "STEFAN" in s["product"]


def test_place_is_sdfnet_imports_placement():
    rng = np.random.default_rng(0)
    v = rng.uniform([-1, -0.5, 0], [1, 0.5, 4], size=(50, 3)) + [3.0, -2.0, 7.0]  # z up, off centre
    placed, transform, scale = ro.place(v, ro.orientation("z"))
    bounds = ingest.rotated_bounds(v, "z")
    assert np.isclose(scale, ingest.fit_scale(bounds))
    assert np.allclose(transform, ingest.frame_transform(bounds, scale, "z"), atol=TOL)
    assert np.allclose(placed, ingest.apply_transform(transform, v), atol=TOL)
    lo, hi = placed.min(0), placed.max(0)
    assert np.isclose(lo[1], FLOOR_Y) and np.isclose(hi[1], FLOOR_Y + CANONICAL_HEIGHT)  # canonical: the height
    assert np.isclose(lo[0], -hi[0]) and np.isclose(lo[2], -hi[2])
    assert np.abs(placed).max() <= SHAPE_FIT + TOL
    small, _, s_small = ro.place(v, ro.orientation("z"), diagonal=1.0)  # a family's typical size
    assert np.isclose(np.linalg.norm(np.ptp(small, axis=0)), 1.0) and s_small < scale
    assert np.isclose(small.min(0)[1], FLOOR_Y)
    big, _, s_big = ro.place(v, ro.orientation("z"), diagonal=10.0)  # too big for the room: fitted
    assert np.isclose(s_big, scale)


@pytest.mark.parametrize("up,axis", [("y", [0, 1, 0]), ("z", [0, 0, 1]), ("-y", [0, -1, 0]), ("-z", [0, 0, -1])])
def test_orientation_takes_the_up_axis_to_plus_y(up, axis):
    for yaw in (0.0, 90.0, -90.0, 180.0):
        r = ro.orientation(up, yaw)
        assert np.isclose(np.linalg.det(r), 1.0) and np.allclose(r @ r.T, np.eye(3))
        assert np.allclose(r @ np.array(axis, float), [0, 1, 0])
    assert np.allclose(ro.orientation("y", 90.0) @ [1.0, 0, 0], [0, 0, -1])  # right-handed about +y


def test_fb_mat_is_furniture_benchs_get_mat():
    m = ro.fb_mat([1.0, 2.0, 3.0], [0, np.pi / 2, 0])  # R = Rz Ry Rx
    assert np.allclose(m[:3, 3], [1, 2, 3]) and np.allclose(m[:3, :3] @ [1.0, 0, 0], [0, 0, -1])
    a = [0.3, -0.2, 0.9]
    rx, ry, rz = (ro.fb_mat([0, 0, 0], [a[0], 0, 0]), ro.fb_mat([0, 0, 0], [0, a[1], 0]),
                  ro.fb_mat([0, 0, 0], [0, 0, a[2]]))
    assert np.allclose(ro.fb_mat([0, 0, 0], a), rz @ ry @ rx)


def test_a_failed_download_is_one_line(tmp_path, monkeypatch):
    def offline(cmd, **kw):
        return subprocess.CompletedProcess(cmd, 1, "", "WARNING: Retrying ...\nERROR: Could not find a version "
                                           "that satisfies the requirement pybullet==3.2.7 (from versions: none)\n")
    monkeypatch.setattr(ro.subprocess, "run", offline)
    with pytest.raises(ro.FetchError) as e:
        ro.part_file(_spec("pybullet_mug").parts[0], tmp_path, log=lambda s: None)
    msg = str(e.value)
    assert "\n" not in msg and "pybullet==3.2.7" in msg and "Could not find a version" in msg


def test_the_cache_extracts_once_and_checks_the_hash(tmp_path, monkeypatch):
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    (tmp_path / "dl").mkdir()
    with zipfile.ZipFile(tmp_path / "dl" / "pybullet-3.2.7-cp311-cp311-manylinux2014_x86_64.whl", "w") as z:
        z.writestr("pybullet_data/objects/mug.obj", data)
    monkeypatch.setattr(ro.subprocess, "run", lambda *a, **k: pytest.fail("no download expected"))
    good = ro.Part("pybullet", "pybullet_data/objects/mug.obj", ro._sha256(data))
    path = ro.part_file(good, tmp_path)
    assert path.read_bytes() == data and path.is_relative_to(tmp_path / "files")
    (tmp_path / "dl").joinpath("pybullet-3.2.7-cp311-cp311-manylinux2014_x86_64.whl").unlink()
    assert ro.part_file(good, tmp_path) == path  # from the cache: the archive is no longer needed
    bad = ro.Part("pybullet", "pybullet_data/objects/other.obj", "0" * 64)
    with zipfile.ZipFile(tmp_path / "dl" / "pybullet-3.2.7-x.whl", "w") as z:
        z.writestr("pybullet_data/objects/other.obj", data)
    with pytest.raises(ro.FetchError, match="SHA-256"):
        ro.part_file(bad, tmp_path)


def test_cli_writes_meshes_and_sources(tmp_path):
    out = tmp_path / "out"
    assert ro.main(["--out", str(out), "--cache", str(tmp_path / "cache"), "--only", "ladderback_chair"]) == 0
    src = json.loads((out / "sources.json").read_text())
    (o,) = src["objects"]
    assert o["name"] == "ladderback_chair" and o["mesh"] == "chair/ladderback_chair.ply"
    m = trimesh.load(out / o["mesh"], process=False)
    assert len(m.faces) == o["faces"] and m.is_watertight
    assert ro.main(["--out", str(out), "--only", "no_such_object"]) == 1


def test_package_objects_from_the_cache():
    """The two smallest package objects, when a cache holds them (CI has none: skipped)."""
    specs = [_spec("pybullet_mug"), _spec("libero_office_book_shelf")]
    have = [s for s in specs if ro.cached(s)]
    if not have:
        pytest.skip(f"no real-object cache at {ro.DEFAULT_CACHE} (python -m tools.bench.real_objects --out DIR makes one)")
    for s in have:
        o = ro.make_object(s, ro.DEFAULT_CACHE, log=lambda s: None)
        _in_frame(o["mesh"], s.family)
        assert o["source"]["files"][0]["sha256"] == s.parts[0].sha256
        if s.family == "mug":  # the handle is the part farthest from the y axis: at +x
            v = o["mesh"].vertices
            far = v[np.argmax(np.hypot(v[:, 0], v[:, 2]))]
            assert far[0] > 0 and abs(far[0]) > 3 * abs(far[2])


def test_bench_real_set_overrides_take_the_fields_types():
    """tools.bench.real's ``--set key=value``: InferConfig (``extract.``: ExtractConfig) fields,
    converted to each default's type, checked by the configs; unknown keys refused in one line."""
    from sdfnet.config import ExtractConfig, InferConfig
    from sdfnet.errors import SdfnetError

    from tools.bench import real as br
    infer, extract, changes = br.apply_sets(["iters=40", "lr=0.005", "init=mean", "extract.resolution=96"],
                                            InferConfig(), ExtractConfig())
    assert (infer.iters, infer.lr, infer.init, extract.resolution) == (40, 0.005, "mean", 96)
    assert changes == {"infer": {"iters": 40, "lr": 0.005, "init": "mean"}, "extract": {"resolution": 96}}
    assert br.convert("false", True, "x") is False and br.convert("1,2", (0,), "x") == (1, 2)
    for bad in ("no_such_field=1", "iters=abc", "iters", "iters=-1"):
        with pytest.raises(SdfnetError) as e:
            br.apply_sets([bad], InferConfig(), ExtractConfig())
        assert "\n" not in str(e.value)
