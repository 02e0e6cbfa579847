import csv
import shutil

from conftest import png_is_not_blank

from sdfnet.bench import METRICS, bench, pareto_front, summarise
from sdfnet.config import BenchConfig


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


def test_summary_is_median_and_iqr():
    rows = [{"method": "m", "setting": "s", "seconds": float(i), **{k: float(i) for k in METRICS}} for i in range(5)]
    (s,) = summarise(rows)
    assert s["chamfer_l1"] == 2.0 and s["chamfer_l1_iqr"] == 2.0 and s["seconds"] == 2.0 and s["n"] == 5


def test_pareto_front_keeps_only_undominated_settings():
    pts = [dict(name=n, seconds=t, chamfer_l1=e) for n, t, e in
           [("a", 1.0, 0.03), ("b", 2.0, 0.01), ("c", 3.0, 0.02), ("d", 1.5, 0.03), ("e", 4.0, 0.005)]]
    assert [p["name"] for p in pareto_front(pts)] == ["a", "b", "e"]  # c and d are beaten by b and a
