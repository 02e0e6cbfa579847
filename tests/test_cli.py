"""The CLI contract, through real subprocesses."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import assert_user_error, png_is_not_blank, run_cli

VERBS = ["families", "models", "generate", "sample", "train", "scan", "reconstruct", "evaluate", "view", "demo", "plot", "bench",
         "import"]


@pytest.mark.parametrize("verb", VERBS)
def test_every_verb_has_help(verb):
    p = run_cli(verb, "--help")
    assert p.returncode == 0 and "usage: sdfnet " + verb in p.stdout


def test_families_lists_parameters_and_ranges():
    p = run_cli("families")
    assert p.returncode == 0
    for name in ("chair", "table", "mug", "lamp", "bottle", "shelf", "seat_height", "[0.5, 0.75]", "{4, pedestal}"):
        assert name in p.stdout


def test_output_into_a_closed_pipe_exits_quietly():
    """``sdfnet families | head -0``: the reader is gone before the first write; the verb stops
    with status 0 and says nothing (BrokenPipeError is an OSError: it must not read as a user
    error, nor surface at the interpreter's exit flush)."""
    proc = subprocess.Popen([sys.executable, "-m", "sdfnet", "families"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before the interpreter has even started: every write meets a closed pipe
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0 and err == "", err


def test_whole_chain_through_the_cli(tmp_path):
    d, run = tmp_path / "data", tmp_path / "run"
    assert run_cli("generate", "--families", "chair,mug", "--count", "3", "--seed", "2", "--segments", "24",
                   "--out", d).returncode == 0
    man = json.loads((d / "dataset.json").read_text())
    assert {s["split"] for s in man["shapes"]} == {"train", "test"} and man["frame"]["up"] == "+y"
    assert run_cli("sample", d, "--points", "3000", "--surface-points", "1000", "--workers", "2").returncode == 0
    cfg = tmp_path / "train.toml"
    cfg.write_text("[model]\nlatent_dim = 8\nhidden = 48\nlayers = 3\nskip = [2]\n[train]\nscenes_per_batch = 4\n")
    p = run_cli("train", d, "--out", run, "--config", cfg, "--epochs", "5", "--samples-per-scene", "256",
                "--device", "cpu", "--no-encoder")
    assert p.returncode == 0, p.stderr
    assert (run / "log.csv").read_text().splitlines()[0] == "epoch,loss,seconds,samples_per_s"
    conf = json.loads((run / "config.json").read_text())
    assert conf["model"]["hidden"] == 48 and conf["train"]["epochs"] == 5 and "torch" in conf["versions"]
    # --resume without the TOML continues the run with its recorded model (not the default preset)
    p = run_cli("train", d, "--out", run, "--resume", "--epochs", "7", "--no-encoder")
    assert p.returncode == 0, p.stderr
    conf = json.loads((run / "config.json").read_text())
    assert conf["model"]["hidden"] == 48 and conf["train"]["epochs"] == 7 and conf["train"]["samples_per_scene"] == 256
    test_mesh = d / next(s["mesh"] for s in man["shapes"] if s["split"] == "test")
    cloud = tmp_path / "scan.ply"
    assert run_cli("scan", test_mesh, "--viewpoint", "1.5,1,2", "--out", cloud, "--points", "800").returncode == 0
    assert json.loads((tmp_path / "scan.json").read_text())["viewpoint"] == [1.5, 1.0, 2.0]
    rec = tmp_path / "rec.obj"
    p = run_cli("reconstruct", run, cloud, "--out", rec, "--pose", "given", "--iters", "20", "--resolution", "24", "--json")
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    assert rep["viewpoint"] == [1.5, 1.0, 2.0] and set(rep["seconds"]) >= {"optimise", "extract", "total"}
    assert rec.is_file()
    p = run_cli("evaluate", rec, test_mesh, "--json", "--samples", "3000")
    scores = json.loads(p.stdout)
    assert 0 <= scores["fscore@0.02"] <= 1 and np.isfinite(scores["chamfer_l1"])
    assert run_cli("plot", run).returncode == 0 and png_is_not_blank(run / "loss.png")
    single = tmp_path / "one.npz"
    assert run_cli("sample", test_mesh, "--out", single, "--points", "500").returncode == 0
    with np.load(single) as z:
        assert z["points"].dtype == np.float32 and z["sdf"].shape == (500,)


def test_view_screenshot_writes_a_non_blank_png(tmp_path):
    import trimesh

    mesh = tmp_path / "s.ply"
    trimesh.creation.icosphere(3).export(mesh)
    out = tmp_path / "v.png"
    p = run_cli("view", mesh, "--screenshot", out)
    assert p.returncode == 0, p.stderr
    assert png_is_not_blank(out)


def test_bad_inputs_are_one_line_errors(tmp_path, tiny_run):
    missing = tmp_path / "nope.ply"
    assert_user_error(run_cli("evaluate", missing, missing), "nope.ply", "no such file")
    assert_user_error(run_cli("sample", missing, "--out", tmp_path / "x.npz"), "nope.ply")
    broken = tmp_path / "broken.ply"
    broken.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    assert_user_error(run_cli("sample", broken, "--out", tmp_path / "x.npz"), "broken.ply")
    assert not (tmp_path / "x.npz").exists()
    empty = tmp_path / "empty.xyz"
    empty.write_text("")
    out = tmp_path / "r.ply"
    assert_user_error(run_cli("reconstruct", tiny_run, empty, "--out", out), "empty.xyz", "empty")
    nan = tmp_path / "nan.xyz"
    nan.write_text("0 0 0\nnan 0 1\n0.1 0.2 0.3\n")
    assert_user_error(run_cli("reconstruct", tiny_run, nan, "--out", out), "nan.xyz", "NaN")
    assert not out.exists()
    good = tmp_path / "good.xyz"
    good.write_text("0 0 0\n0.1 0 0\n0 0.1 0\n0 0 0.1\n")
    assert_user_error(run_cli("reconstruct", tmp_path, good, "--out", out), "checkpoint")
    assert_user_error(run_cli("scan", missing, "--viewpoint", "1,2", "--out", out), "X,Y,Z")
    assert_user_error(run_cli("train", tmp_path, "--out", tmp_path / "run"), "dataset.json")
    assert_user_error(run_cli("generate", "--families", "sofa", "--out", tmp_path / "d"), "sofa")
    assert_user_error(run_cli("reconstruct", tiny_run, nan, "--out", out, "--device", "tpu"), "tpu")
    assert list(tmp_path.glob("*.tmp*")) == [] and list(tmp_path.glob(".*tmp*")) == []


def test_view_compare_side_by_side_with_error_colours(tmp_path):
    import trimesh

    gt, pred, cloud = tmp_path / "gt.ply", tmp_path / "pred.obj", tmp_path / "c.xyz"
    trimesh.creation.icosphere(3, radius=0.5).export(gt)
    trimesh.creation.icosphere(3, radius=0.55).export(pred)
    np.savetxt(cloud, trimesh.creation.icosphere(2, radius=0.5).vertices)
    out = tmp_path / "cmp.png"
    p = run_cli("view", pred, cloud, "--compare", gt, "--screenshot", out)
    assert p.returncode == 0, p.stderr
    assert png_is_not_blank(out)
    from PIL import Image

    w, h = Image.open(out).size
    assert w >= 2 * h  # two panels side by side: prediction and ground truth


def test_view_distance_is_exact_for_spheres():
    import trimesh

    from sdfnet.viz import distance_to

    d = distance_to(trimesh.creation.icosphere(5, radius=0.5), trimesh.creation.icosphere(2, radius=0.6).vertices)
    assert np.allclose(d, 0.1, atol=2e-4)  # faceting error of the 5-subdivision sphere


def test_train_mixes_several_datasets_into_one_run(tiny_dataset, tmp_path):
    """Generated families plus a user's own meshes: one code per shape of every dataset, ids
    prefixed by their folder's name where they clash (numbered when the names clash too)."""
    from sdfnet.config import Recipe, SampleConfig
    from sdfnet.data.dataset import generate_dataset, read_manifest, sample_dataset

    other = tmp_path / "mine" / tiny_dataset.name  # another dataset in a folder of the same name
    generate_dataset(Recipe(families={"chair": 2}, seed=9, test_fraction=0.0, segments=16,
                            sampling=SampleConfig(points=2000, surface_points=500)), other)
    sample_dataset(other, workers=1)
    run = tmp_path / "run"
    cfg = tmp_path / "train.toml"
    cfg.write_text("[model]\nlatent_dim = 8\nhidden = 32\nlayers = 3\nskip = [2]\n[train]\nscenes_per_batch = 4\n")
    p = run_cli("train", tiny_dataset, other, "--out", run, "--config", cfg, "--epochs", "2",
                "--samples-per-scene", "64", "--device", "cpu", "--no-encoder")
    assert p.returncode == 0, p.stderr
    conf = json.loads((run / "config.json").read_text())
    n = sum(s["split"] == "train" for s in read_manifest(tiny_dataset)["shapes"])
    name, ids = tiny_dataset.name, conf["shapes"]
    assert len(ids) == len(set(ids)) == n + 2 and ids[0].startswith(f"{name}0/") and ids[-1] == f"{name}1/chair_001"
    assert conf["dataset"] == [str(tiny_dataset.resolve()), str(other.resolve())]


def test_recipe_names_resolve_from_any_folder(tmp_path, monkeypatch):
    """``--recipe demo`` names ``datasets/demo.toml`` of the checkout, whatever the working folder
    (DeepSDF's habit to avoid: scripts that only work from one folder)."""
    from pathlib import Path

    from sdfnet.pipelines.demo import recipe_path

    monkeypatch.chdir(tmp_path)
    assert recipe_path("demo") == Path(__file__).resolve().parents[1] / "datasets" / "demo.toml"


def test_reconstruct_warnings_go_to_stderr_and_the_result_to_stdout(tiny_run, tmp_path):
    """Every verb sends its warnings to stderr, as ``import`` does: a cloud without a viewpoint
    warns there, while stdout keeps the stage times and the line saying what was written."""
    cloud = tmp_path / "bare.xyz"  # no side-car: no viewpoint
    np.savetxt(cloud, np.random.default_rng(0).normal(scale=0.3, size=(400, 3)))
    p = run_cli("reconstruct", tiny_run, cloud, "--out", tmp_path / "r.ply", "--pose", "given", "--iters", "5", "--adapt-iters", "0",
                "--resolution", "16")
    assert p.returncode == 0, p.stderr
    assert "warning: no viewpoint" in p.stderr and "warning:" not in p.stdout, (p.stdout, p.stderr)
    assert "wrote" in p.stdout and "total" in p.stdout
