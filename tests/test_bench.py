import csv
import math
import shutil

import pytest
from conftest import png_is_not_blank

import sdfnet.bench.sweep
from sdfnet.bench.sweep import bench
from sdfnet.config import BenchConfig
from sdfnet.errors import SdfnetError
from sdfnet.bench.report import METRICS, markdown_report, pareto_front, summarise

TINY_RECIPE = 'name = "tiny"\nsegments = 12\n[families]\nmug = 2\n[sampling]\npoints = 500\nsurface_points = 200\n'


def test_bench_writes_report_pareto_csv_and_gallery(tiny_dataset, tiny_run, tmp_path):
    shutil.copytree(tiny_dataset, tmp_path / "data")
    cfg = BenchConfig(shapes=1, viewpoints=1, scan_points=400, iters=(5, 10), resolutions=(24,), budget=3.0,
                      deepsdf_shapes=0, oracle_shapes=1)
    rows = bench(tmp_path, cfg, run=tiny_run, log=lambda s: None)
    methods = {r["method"] for r in rows}
    assert {"ours", "ours-budget", "poisson", "ball_pivoting", "oracle"} <= methods
    with (tmp_path / "results.csv").open() as f:
        got = list(csv.DictReader(f))
    assert len(got) == len(rows)
    assert {"shape", "method", "setting", "seconds", *METRICS} <= set(got[0])
    report = (tmp_path / "report.md").read_text()
    assert "| ours | it10-r24 |" in report and "poisson" in report
    assert png_is_not_blank(tmp_path / "pareto.png") and png_is_not_blank(tmp_path / "gallery.png")


def _row(method, setting, value, seconds):
    return {"shape": "mug_000", "family": "mug", "viewpoint": 0, "method": method, "setting": setting, "seconds": seconds, **{k: float(value) for k in METRICS}}


def test_summary_is_median_and_iqr():
    rows = [{"method": "m", "setting": "s", "seconds": float(i), **{k: float(i) for k in METRICS}} for i in range(5)]
    (s,) = summarise(rows)
    assert s["chamfer_l1"] == 2.0 and s["chamfer_l1_iqr"] == 2.0 and s["seconds"] == 2.0 and s["n"] == 5


def test_report_functions_on_hand_made_rows():
    # two settings of ours, interleaved as bench writes them, and a baseline that failed once (NaN seconds)
    rows = [_row("ours", "fast", v, t) for v, t in [(1, 1.0), (2, 1.2), (3, 0.8), (4, 1.0), (10, 9.0)]]
    rows += [_row("ours", "slow", v, 5.0) for v in (0.5, 0.7)]
    rows += [_row("poisson", "default", 2.0, t) for t in (2.0, float("nan"), 4.0)]
    summ = summarise(rows)
    assert [(s["method"], s["setting"], s["n"]) for s in summ] == [("ours", "fast", 5), ("ours", "slow", 2),
                                                                   ("poisson", "default", 3)]
    fast, slow, poisson = summ
    # fast: values 1 2 3 4 10 -> median 3, quartiles 2 and 4 (linear interpolation) -> IQR 2
    assert fast["chamfer_l1"] == 3.0 and fast["chamfer_l1_iqr"] == 2.0 and fast["seconds"] == 1.0
    assert slow["iou"] == pytest.approx(0.6) and slow["iou_iqr"] == pytest.approx(0.1)
    assert poisson["seconds"] == 3.0 and not math.isnan(poisson["chamfer_l1"])
    # ours fast (1 s, 3.0) and slow (5 s, 0.6) trade off; poisson (3 s, 2.0) sits between them
    assert [s["setting"] for s in pareto_front(summ)] == ["fast", "default", "slow"]
    assert [s["setting"] for s in pareto_front([slow, dict(fast, seconds=6.0)])] == ["slow"]  # slower and worse
    text = markdown_report(rows, summ, BenchConfig(viewpoints=1), "RUN")
    assert "| ours | fast | 5 | 3.0000 (2.0000) |" in text
    assert "- ours slow: 0.30x" in text  # ratio of median Chamfer-L1 to Poisson's
    assert "- ours fast: 1.00 s, Chamfer-L1 3.0000" in text and "- ours slow: 5.00 s" in text


def test_pareto_front_keeps_only_undominated_settings():
    pts = [dict(name=n, seconds=t, chamfer_l1=e) for n, t, e in
           [("a", 1.0, 0.03), ("b", 2.0, 0.01), ("c", 3.0, 0.02), ("d", 1.5, 0.03), ("e", 4.0, 0.005)]]
    assert [p["name"] for p in pareto_front(pts)] == ["a", "b", "e"]  # c and d are beaten by b and a


def _fail_if_called(*args, **kwargs):
    raise AssertionError("bench started work before validating its inputs")


def test_bench_refuses_a_missing_run_before_generating(tmp_path, monkeypatch):
    monkeypatch.setattr(sdfnet.bench.sweep, "generate_dataset", _fail_if_called)
    with pytest.raises(SdfnetError, match="nosuch"):
        bench(tmp_path / "out", BenchConfig(recipe="demo"), run=tmp_path / "nosuch", log=lambda s: None)
    assert not (tmp_path / "out" / "data").exists()


def test_bench_refuses_a_bad_recipe_and_a_stale_data_dir_before_generating(tmp_path, monkeypatch):
    monkeypatch.setattr(sdfnet.bench.sweep, "generate_dataset", _fail_if_called)
    with pytest.raises(SdfnetError, match="unknown recipe 'nosuch'"):
        bench(tmp_path / "out", BenchConfig(recipe="nosuch"), log=lambda s: None)
    (tmp_path / "stale" / "data" / "meshes").mkdir(parents=True)
    with pytest.raises(SdfnetError, match="not a sampled dataset"):
        bench(tmp_path / "stale", BenchConfig(recipe="demo"), log=lambda s: None)


def test_failed_sampling_leaves_no_half_built_data(tmp_path, monkeypatch):
    (tmp_path / "tiny.toml").write_text(TINY_RECIPE)
    generated = []

    def sample_then_fail(path, *args, **kwargs):
        generated.append(sorted(p.name for p in (path / "meshes").iterdir()))
        raise SdfnetError("sampling failed")

    monkeypatch.setattr(sdfnet.bench.sweep, "sample_dataset", sample_then_fail)
    with pytest.raises(SdfnetError, match="sampling failed"):
        bench(tmp_path / "out", BenchConfig(recipe=str(tmp_path / "tiny.toml")), log=lambda s: None)
    assert generated == [["mug_000.ply", "mug_001.ply"]]  # it got as far as the meshes
    assert list((tmp_path / "out").iterdir()) == []  # no data/, no temporary sibling


def test_bench_scene_section_writes_scenes_md_csv_json_and_gallery(tiny_dataset, tiny_run, tmp_path):
    """``sdfnet bench --scenes 1``: the scene section maps one 2-object scene, scores it against
    its truth and against its largest object alone, and writes scenes.md / .csv / .json and the
    gallery; every true object has a row whose visible-pixel count is positive."""
    import json

    shutil.copytree(tiny_dataset, tmp_path / "data")
    recipe = tmp_path / "two.toml"
    recipe.write_text("scenes = 1\nmin_objects = 2\nmax_objects = 2\nsegments = 12\nseed = 3\non_top = 0.0\n"
                      "[families]\nchair = 1\ncabinet = 1\n")
    cfg = BenchConfig(shapes=1, viewpoints=1, scan_points=400, iters=(5,), resolutions=(24,), budget=3.0,
                      deepsdf_shapes=0, oracle_shapes=0, scenes=1, scene_recipe=str(recipe), scene_singles=1)
    bench(tmp_path, cfg, run=tiny_run, log=lambda s: None)
    with (tmp_path / "scenes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(int(r["visible"]) > 0 for r in rows)
    assert sum(r["single_fscore@0.01"] not in ("", "nan") for r in rows) == 1
    md = (tmp_path / "scenes.md").read_text()
    assert "recall, objects with >= 200 visible points" in md and "| scene_000 | 2 |" in md
    meta = json.loads((tmp_path / "scenes.json").read_text())
    assert meta["recipe"]["min_objects"] == 2 and meta["run"] == str(tiny_run) and "torch" in meta["versions"]
    assert png_is_not_blank(tmp_path / "scenes_gallery.png")
