"""Every bad input is refused up front: exit 2, one line ``sdfnet: error: ...`` naming the
problem, no traceback, and no file created or changed. Table-driven, through the real CLI entry
point (``sdfnet.cli.main``, in-process for speed; a few cases also as real subprocesses)."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from conftest import assert_user_error, run_cli


@pytest.fixture(scope="module")
def w(tiny_dataset, tiny_run, tmp_path_factory) -> SimpleNamespace:
    """A folder of inputs, good and bad, that the cases below point at."""
    root = tmp_path_factory.mktemp("bad_inputs")
    mesh = root / "mesh.ply"
    trimesh.creation.icosphere(2, radius=0.5).export(mesh)
    cloud = root / "cloud.ply"
    from sdfnet.sensing.scan import scan_file

    scan_file(mesh, (1.5, 1.0, 2.0), cloud)
    from sdfnet.config import ScanConfig

    capture = root / "cap.png"
    scan_file(mesh, (1.5, 1.0, 2.0), capture, ScanConfig(width=32, height=24))
    (root / "user.json").write_text('{"mine": "a file sdfnet did not write"}\n')
    (root / "map").mkdir()  # what a scene map looks like to evaluate
    (root / "map" / "objects.json").write_text('{"format": "sdfnet-scene-map/1", "objects": []}\n')
    (root / "flat").mkdir()  # a single triangle and a quad: planes, no inside
    (root / "flat" / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (root / "flat" / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nf 1 2 3\nf 1 3 4\n")
    (root / "src").mkdir()  # a folder of meshes to import
    shutil.copy(mesh, root / "src" / "ball.ply")
    (root / "loop").symlink_to(root / "loop2")  # a loop of symbolic links
    (root / "loop2").symlink_to(root / "loop")
    bomb = root / "bomb.png"  # a header that claims 100000 x 100000 16-bit pixels
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 16, 0, 0, 0, 0)
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    bomb.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))
    shutil.copy(root / "cap.json", root / "bomb.json")
    from PIL import Image

    Image.new("L", (32, 24), 128).save(root / "photo.png", format="JPEG")  # a JPEG named .png
    shutil.copy(root / "cap.json", root / "photo.json")
    run = root / "run"
    shutil.copytree(tiny_run, run)
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    wrong = root / "wrong_cfg.pt"
    torch.save({**state, "model_config": json.dumps({**json.loads(state["model_config"]), "hidden": 17})}, wrong)
    no_decoder = root / "no_decoder.pt"
    torch.save({k: v for k, v in state.items() if k != "decoder"}, no_decoder)
    bad_vp = root / "badvp.xyz"
    np.savetxt(bad_vp, trimesh.creation.icosphere(2, radius=0.5).vertices[:200])
    (root / "badvp.json").write_text(json.dumps({"viewpoint": "1,2,3"}))
    nan = root / "nan.xyz"
    nan.write_text("0 0 0\nnan 0 1\n0.1 0.2 0.3\n")
    binary = root / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    two = root / "two.toml"
    two.write_text('[train]\nepochs = "two"\n')
    modell = root / "modell.toml"
    modell.write_text("[modell]\nhidden = 32\n")
    top = root / "topkey.toml"
    top.write_text("[families]\nchair = 2\n[samplin]\npoints = 10\n")
    garbage = root / "garbage_run"
    garbage.mkdir()
    (garbage / "log.csv").write_bytes(b"\x00\xff\x13garbage\nnot,a,log\n")
    a_file = root / "a_file"
    a_file.write_text("not a folder")
    return SimpleNamespace(root=root, data=tiny_dataset, run=run, mesh=mesh, cloud=cloud, capture=capture,
                           loop=root / "loop",
                           wrong=wrong,
                           no_decoder=no_decoder, bad_vp=bad_vp, nan=nan, binary=binary, two=two,
                           modell=modell, top=top, garbage=garbage, a_file=a_file, new=root / "new")


# (id, argv given the inputs, a word the one-line message must contain)
CASES = [
    ("generate-count-0", lambda w: ["generate", "--families", "chair", "--count", "0", "--out", w.new], "--count"),
    ("generate-test-fraction", lambda w: ["generate", "--families", "chair", "--test-fraction", "1.5", "--out", w.new],
     "--test-fraction"),
    ("generate-segments-huge", lambda w: ["generate", "--families", "chair", "--segments", "1000000", "--out", w.new],
     "--segments"),
    ("generate-unknown-family", lambda w: ["generate", "--families", "sofa", "--out", w.new], "sofa"),
    ("generate-binary-recipe", lambda w: ["generate", w.binary, "--out", w.new], "binary.toml"),
    ("generate-unknown-table", lambda w: ["generate", w.top, "--out", w.new], "samplin"),
    ("generate-over-another-dataset", lambda w: ["generate", "--families", "chair", "--count", "1", "--out", w.data],
     "--force"),
    ("import-only-flat-meshes", lambda w: ["import", w.root / "flat", "--out", w.new], "flat"),
    ("import-over-a-generated-dataset", lambda w: ["import", w.root / "src", "--out", w.data], "--force"),
    ("generate-out-under-file", lambda w: ["generate", "--families", "chair", "--count", "1", "--out",
                                           w.a_file / "d"], "a_file"),
    ("sample-points-negative", lambda w: ["sample", w.data, "--points", "-1"], "--points"),
    ("sample-near-fraction", lambda w: ["sample", w.data, "--near-fraction", "2"], "--near-fraction"),
    ("sample-workers-negative", lambda w: ["sample", w.data, "--workers", "-3"], "--workers"),
    ("sample-shard", lambda w: ["sample", w.data, "--shard", "3/2"], "shard"),
    ("sample-out-is-input", lambda w: ["sample", w.mesh, "--out", w.mesh], "overwrite"),
    ("train-epochs-negative", lambda w: ["train", w.data, "--out", w.new, "--epochs", "-1"], "--epochs"),
    ("train-epochs-0", lambda w: ["train", w.data, "--out", w.new, "--epochs", "0"], "--epochs"),
    ("train-scenes-0", lambda w: ["train", w.data, "--out", w.new, "--scenes-per-batch", "0"], "--scenes-per-batch"),
    ("train-checkpoint-every-0", lambda w: ["train", w.data, "--out", w.new, "--checkpoint-every", "0"],
     "--checkpoint-every"),
    ("train-precision-fp8", lambda w: ["train", w.data, "--out", w.new, "--precision", "fp8"], "fp8"),
    ("train-toml-string-epochs", lambda w: ["train", w.data, "--out", w.new, "--config", w.two], "epochs"),
    ("train-toml-unknown-table", lambda w: ["train", w.data, "--out", w.new, "--config", w.modell], "modell"),
    ("train-binary-toml", lambda w: ["train", w.data, "--out", w.new, "--config", w.binary], "binary.toml"),
    ("train-same-dataset-twice", lambda w: ["train", w.data, w.data, "--out", w.new, "--epochs", "1"],
     "give each dataset once"),
    ("train-unknown-preset", lambda w: ["train", w.data, "--out", w.new, "--preset", "huge"], "huge"),
    ("train-over-a-trained-run", lambda w: ["train", w.data, "--out", w.run, "--epochs", "1"], "--resume"),
    ("train-resume-fewer-epochs", lambda w: ["train", w.data, "--out", w.run, "--resume", "--epochs", "1"],
     "has trained 40 epochs"),
    ("train-resume-other-width", lambda w: ["train", w.data, "--out", w.run, "--resume", "--hidden", "48"],
     "hidden=64, given hidden=48"),
    ("scan-points-0", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.new / "s.ply", "--points", "0"],
     "--points"),
    ("scan-out-is-input", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.mesh], "overwrite"),
    ("scan-two-numbers", lambda w: ["scan", w.mesh, "--viewpoint", "1,2", "--out", w.new / "s.ply"], "X,Y,Z"),
    ("scan-out-under-file", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.a_file / "s.ply"],
     "a_file"),
    # a side-car never replaces a file the scan did not write, and a refused scan writes none
    ("scan-sidecar-of-another-cloud", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.root / "cloud.png"],
     "side-car of cloud.ply"),
    ("scan-sidecar-of-a-capture", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.root / "cap.xyz"],
     "side-car of cap.png"),
    ("scan-sidecar-is-a-users-json", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.root / "user.ply"],
     "not a side-car sdfnet wrote"),
    ("scan-viewpoint-a-million-away", lambda w: ["scan", w.mesh, "--viewpoint", "1e6,0,0", "--out", w.capture,
                                                 "--width", "32", "--height", "24"], "16-bit"),
    ("scan-depth-past-16-bits", lambda w: ["scan", w.mesh, "--viewpoint", "1.5,1,2", "--out", w.capture,
                                           "--width", "32", "--height", "24", "--depth-scale", "100000"],
     "--depth-scale"),
    ("reconstruct-normals-k-0", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply", "--normals-k", "0"],
     "--normals-k"),
    ("reconstruct-normals-k-neg", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                             "--normals-k", "-3"], "--normals-k"),
    ("reconstruct-lr-negative", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply", "--lr", "-1"],
     "--lr"),
    ("reconstruct-max-points-0", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                            "--max-points", "0"], "--max-points"),
    ("reconstruct-resolution-5000", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                               "--resolution", "5000"], "--resolution"),
    ("reconstruct-resolution-0", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                            "--resolution", "0"], "--resolution"),
    ("reconstruct-iters-negative", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                              "--iters", "-1"], "--iters"),
    ("reconstruct-batch-0", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply", "--batch", "0"],
     "--batch"),
    ("reconstruct-budget-0", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply", "--budget", "0"],
     "--budget"),
    ("reconstruct-out-is-input", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.cloud], "overwrite"),
    ("reconstruct-viewpoint-string", lambda w: ["reconstruct", w.run, w.bad_vp, "--out", w.new / "r.ply"],
     "viewpoint"),
    ("reconstruct-wrong-model-config", lambda w: ["reconstruct", w.wrong, w.cloud, "--out", w.new / "r.ply"],
     "wrong_cfg.pt"),
    ("reconstruct-no-decoder", lambda w: ["reconstruct", w.no_decoder, w.cloud, "--out", w.new / "r.ply"],
     "decoder"),
    ("reconstruct-no-run", lambda w: ["reconstruct", w.root / "nosuch", w.cloud, "--out", w.new / "r.ply"],
     "nosuch"),
    ("reconstruct-nan-cloud", lambda w: ["reconstruct", w.run, w.nan, "--out", w.new / "r.ply"], "NaN"),
    ("reconstruct-bad-suffix", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.xyz"], "r.xyz"),
    ("reconstruct-png-header-of-10-gigapixels", lambda w: ["reconstruct", w.run, w.root / "bomb.png", "--out",
                                                            w.new / "r.ply"], "bomb.png"),
    ("reconstruct-jpeg-named-png", lambda w: ["reconstruct", w.run, w.root / "photo.png", "--out", w.new / "r.ply"],
     "JPEG"),
    ("reconstruct-pose-auto-floor-far-below", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                                         "--pose", "auto", "--up", "0,1,0", "--floor", "-100"],
     "--floor"),
    ("reconstruct-pose-auto-floor-through-the-object", lambda w: ["reconstruct", w.run, w.cloud, "--out",
                                                                   w.new / "r.ply", "--pose", "auto", "--up", "0,1,0",
                                                                   "--floor", "0"], "lie below --floor"),
    ("reconstruct-pose-auto-up-upside-down", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.new / "r.ply",
                                                        "--pose", "auto", "--up", "0,-1,0"], "upside down"),
    ("reconstruct-run-symlink-loop", lambda w: ["reconstruct", w.loop, w.cloud, "--out", w.new / "r.ply"],
     "loop of symbolic links"),
    ("reconstruct-out-symlink-loop", lambda w: ["reconstruct", w.run, w.cloud, "--out", w.loop],
     "loop of symbolic links"),
    ("reconstruct-scene-out-symlink-loop", lambda w: ["reconstruct", w.run, w.capture, "--scene", "--out", w.loop],
     "loop of symbolic links"),
    ("scan-out-symlink-loop", lambda w: ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", w.loop],
     "loop of symbolic links"),
    ("view-symlink-loop", lambda w: ["view", w.loop, "--screenshot", w.new / "v.png"], "loop of symbolic links"),
    ("evaluate-samples-0", lambda w: ["evaluate", w.mesh, w.mesh, "--samples", "0"], "--samples"),
    ("evaluate-samples-huge", lambda w: ["evaluate", w.mesh, w.mesh, "--samples", "100000000000"], "--samples"),
    ("evaluate-folder-as-mesh", lambda w: ["evaluate", w.root / "src", w.mesh], "a folder, not a mesh file"),
    ("evaluate-scene-without-flag", lambda w: ["evaluate", w.root / "map", w.mesh], "evaluate --scene"),
    ("evaluate-scene-given-a-mesh", lambda w: ["evaluate", "--scene", w.mesh, w.mesh], "not a scene map"),
    ("view-screenshot-is-input", lambda w: ["view", w.mesh, "--screenshot", w.mesh], "overwrite"),
    ("demo-viewpoint-two", lambda w: ["demo", "--out", w.new, "--viewpoint", "1,2"], "--viewpoint"),
    ("demo-epochs-0", lambda w: ["demo", "--out", w.new, "--epochs", "0"], "--epochs"),
    ("bench-no-run", lambda w: ["bench", "--out", w.new, "--run", w.root / "nosuch"], "nosuch"),
    ("bench-budget-negative", lambda w: ["bench", "--out", w.new, "--budget", "-1"], "--budget"),
    ("plot-garbage-log", lambda w: ["plot", w.garbage], "log.csv"),
    ("plot-no-run", lambda w: ["plot", w.root / "nosuch"], "nosuch"),
]


def _snapshot(*roots: Path) -> dict:
    """Every file and folder under ``roots`` with its size and mtime (folders: existence only,
    since probing a folder for writability touches its mtime; a run's ``.lock``: its content, as
    whoever takes the lock records its pid there and a refused command must put back what it found)."""
    def state(p: Path):
        if p.name == ".lock" and p.is_file():
            return p.read_bytes()
        return (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else "exists"
    return {p: state(p) for r in roots for p in Path(r).rglob("*")}


def _main(argv: list, capsys) -> tuple[int, str]:
    from sdfnet.cli import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_in_one_line_leaving_nothing(w, argv, needle, capsys, monkeypatch):
    monkeypatch.chdir(w.root)
    before = _snapshot(w.root, w.data)
    rc, err = _main(argv(w), capsys)
    # what a terminal shows: a progress bar cleared with \r leaves only what follows it
    lines = [seen for ln in err.split("\n") if (seen := ln.rsplit("\r", 1)[-1]).strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("sdfnet: error:"), err
    assert needle in lines[0], (needle, lines[0])
    assert _snapshot(w.root, w.data) == before, "files were created or changed"


def test_segfault_and_negative_number_cases_as_real_processes(w):
    """The cases that used to crash the interpreter (pymeshlab with k = 0) or confuse argparse
    (a value starting with '-'), through the installed console script's module."""
    out = w.new / "r.ply"
    assert_user_error(run_cli("reconstruct", w.run, w.cloud, "--out", out, "--normals-k", "0"), "--normals-k")
    p = run_cli("scan", w.mesh, "--viewpoint", "-1.5,-1,-1.8", "--out", w.root / "neg.ply", "--points", "50")
    assert p.returncode == 0, p.stderr
    assert json.loads((w.root / "neg.json").read_text())["viewpoint"] == [-1.5, -1.0, -1.8]
    assert not out.exists()


def _read_only_bind(src: Path, dst: Path) -> bool:
    dst.mkdir()
    ok = subprocess.run(["mount", "--bind", "-o", "ro", str(src), str(dst)], capture_output=True).returncode == 0
    if ok and os.access(dst, os.W_OK):  # root may write through a bind whose ro flag did not apply
        try:
            (dst / ".probe").write_text("x")
            (dst / ".probe").unlink()
            ok = False
        except OSError:
            pass
    return ok


def test_read_only_output_folder_for_every_writing_verb(w, tmp_path, capsys):
    """A read-only folder (a read-only bind mount: as root, chmod cannot show it)."""
    src, ro = tmp_path / "src", tmp_path / "ro"
    src.mkdir()
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(w.mesh, meshes / "ball.ply")
    if not _read_only_bind(src, ro):
        pytest.skip("cannot make a read-only bind mount here (needs root and mount)")
    try:
        cases = [["generate", "--families", "chair", "--count", "1", "--segments", "12", "--out", ro / "d"],
                 ["sample", w.mesh, "--out", ro / "s.npz", "--points", "100", "--surface-points", "100"],
                 ["scan", w.mesh, "--viewpoint", "1,1,2", "--out", ro / "s.ply", "--points", "50"],
                 ["reconstruct", w.run, w.cloud, "--out", ro / "r.ply", "--iters", "2", "--resolution", "8"],
                 ["view", w.mesh, "--screenshot", ro / "v.png"],
                 ["plot", w.run, "--out", ro / "loss.png"],
                 ["train", w.data, "--out", ro / "run", "--epochs", "1"],
                 ["import", meshes, "--out", ro / "imported"]]
        for argv in cases:
            rc, err = _main(argv, capsys)
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert rc == 2 and len(lines) == 1 and lines[0].startswith("sdfnet: error:"), (argv[0], err)
            assert "Read-only" in lines[0] or "read-only" in lines[0], lines[0]
        assert list(src.iterdir()) == []
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)
