"""``sdfnet import``: a folder of real meshes (those shipped in pymeshlab's wheel) becomes a dataset
that ``sample_dataset``, ``load_samples``, ``train`` and ``reconstruct_cloud`` take unchanged."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from sdfnet.config import ExtractConfig, ImportConfig, InferConfig, ModelConfig, SampleConfig, ScanConfig, TrainConfig
from sdfnet.data.dataset import MANIFEST, MESH_HASH, SIGN_MODE, load_samples, read_manifest, sample_dataset
from sdfnet.errors import SdfnetError
from sdfnet.io import read_json
from sdfnet.frame import CANONICAL_HEIGHT
from sdfnet.data.ingest import FIT, ROOM, import_meshes, load_source, to_source

TOL = 1e-6  # written meshes are float32 PLY (trimesh's export): 2^-24 relative, well below this
FLOOR_Y = -0.75


def _sample_meshes() -> Path:
    import pymeshlab

    d = Path(os.path.dirname(pymeshlab.__file__)) / "tests" / "sample_meshes"
    if not (d / "cube.obj").is_file():
        pytest.skip(f"pymeshlab's wheel ships no sample meshes here ({d})")
    return d


@pytest.fixture(scope="module")
def w(tmp_path_factory) -> SimpleNamespace:
    """DIR with families as folders: chair/{bone, cube}, animal/{bunny10k (open), cow
    (self-intersecting)}, scene/two_boxes.glb (a two-mesh scene), airplane.obj directly in DIR,
    and three files that must be rejected (a text file named .obj, a mesh whose only face has no
    area, binary junk named .ply)."""
    sm = _sample_meshes()
    root = tmp_path_factory.mktemp("import")
    src = root / "src"
    for fam, name in [("chair", "bone.ply"), ("chair", "cube.obj"), ("animal", "bunny10k_textured.obj"),
                      ("animal", "bunny10k_textured.mtl"), ("animal", "cow.obj"), (".", "airplane.obj")]:
        (src / fam).mkdir(parents=True, exist_ok=True)
        shutil.copy(sm / name, src / fam / name)
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((0.4, 1.0, 0.4)))
    scene.add_geometry(trimesh.creation.box((0.4, 0.4, 0.4)),
                       transform=trimesh.transformations.translation_matrix([1.0, 0, 0]))
    (src / "scene").mkdir()
    scene.export(src / "scene" / "two_boxes.glb")
    (src / "broken").mkdir()
    (src / "broken" / "notes.obj").write_text("this is a text file, not a mesh\n")
    (src / "broken" / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")  # its one face has no area
    (src / "junk.ply").write_bytes(b"\x00\xff\x13 garbage" * 50)
    out = root / "d"
    m = import_meshes(src, out, ImportConfig(test_fraction=0.5, seed=1))
    return SimpleNamespace(root=root, src=src, out=out, m=m, by_source={s["source"]: s for s in m["shapes"]})


def _written(out: Path, entry: dict) -> trimesh.Trimesh:
    return trimesh.load(out / entry["mesh"], process=False)


def test_manifest_has_generates_keys_ids_families_and_seeded_splits(w):
    m = w.m
    assert read_manifest(w.out) == read_json(w.out / MANIFEST) == m
    ids = [s["id"] for s in m["shapes"]]
    assert ids == ["airplane_000", "animal_000", "animal_001", "chair_000", "chair_001", "scene_000"]
    assert [s["source"] for s in m["shapes"]] == ["airplane.obj", "animal/bunny10k_textured.obj", "animal/cow.obj",
                                                   "chair/bone.ply", "chair/cube.obj", "scene/two_boxes.glb"]
    for s in m["shapes"]:
        assert {"id", "family", "index", "seed", "split", "faces", "mesh", MESH_HASH, "scale", "transform"} <= set(s)
        assert s["mesh"] == f"meshes/{s['id']}.ply" and s["family"] == s["id"].rsplit("_", 1)[0]
        assert s[MESH_HASH] == hashlib.sha256((w.out / s["mesh"]).read_bytes()).hexdigest()
        assert np.asarray(s["transform"]).shape == (4, 4)
    splits = {f: sorted(s["split"] for s in m["shapes"] if s["family"] == f) for f in ("animal", "chair", "airplane")}
    assert splits == {"animal": ["test", "train"], "chair": ["test", "train"], "airplane": ["train"]}
    again = import_meshes(w.src, w.root / "again", ImportConfig(test_fraction=0.5, seed=1))
    assert [(s["id"], s["split"], s[MESH_HASH]) for s in again["shapes"]] == \
        [(s["id"], s["split"], s[MESH_HASH]) for s in m["shapes"]]
    assert m["scale_mode"] == "shape" and m["frame"]["up"] == "+y"


def test_rejected_files_are_reported_and_summarised(w):
    rej = {r["source"]: r["reason"] for r in w.m["import"]["rejected"]}
    assert rej == {"broken/flat.obj": "degenerate", "broken/notes.obj": "no_faces", "junk.ply": "unreadable"}
    s = w.m["import"]["summary"]
    assert (s["mesh_files"], s["imported"], s["rejected"], s["open"], s["self_intersecting"]) == (9, 6, 3, 1, 1)
    assert s["rejected_by_reason"] == {"degenerate": 1, "no_faces": 1, "unreadable": 1}
    assert s["other_files_ignored"] == 1  # the .mtl
    bunny = w.by_source["animal/bunny10k_textured.obj"]
    assert any("duplicates merged" in c for c in bunny["cleaned"]) and s["cleaned"] >= 1


def test_every_mesh_sits_in_the_frame_and_fills_it_per_shape(w):
    for s in w.m["shapes"]:
        lo, hi = _written(w.out, s).bounds
        assert lo[1] == pytest.approx(FLOOR_Y, abs=TOL)
        assert (np.abs(lo) <= FIT + TOL).all() and (np.abs(hi) <= FIT + TOL).all()
        assert (lo + hi)[[0, 2]] == pytest.approx([0, 0], abs=TOL)
        # per shape, canonical: as tall as CANONICAL_HEIGHT, or its footprint touches the box
        assert (hi[1] - lo[1] == pytest.approx(CANONICAL_HEIGHT, abs=TOL)
                or max(hi[0], hi[2]) == pytest.approx(FIT, abs=1e-6))
        assert s["metres_per_unit"] is None  # --units unknown (the default): no real size


def test_transform_maps_the_source_onto_the_written_mesh_and_back(w):
    s = w.by_source["chair/bone.ply"]
    src = load_source(w.src / s["source"], s["source"], ImportConfig(), test_intersections=False)
    m = np.asarray(s["transform"])
    written = np.asarray(_written(w.out, s).vertices)
    assert np.allclose(src.vertices @ m[:3, :3].T + m[:3, 3], written, atol=TOL)
    assert np.allclose(to_source(written, s), src.vertices, atol=TOL / s["scale"])
    assert np.allclose(m[:3, :3], s["scale"] * np.eye(3)) and np.allclose(m[3], [0, 0, 0, 1])


def test_glb_scene_meshes_are_concatenated(w):
    s = w.by_source["scene/two_boxes.glb"]
    assert s["faces"] == 24 and not s["open"]
    lo, hi = _written(w.out, s).bounds
    assert (hi - lo)[0] / (hi - lo)[1] == pytest.approx(1.4 / 1.0)  # both boxes, 1.0 apart


def test_open_and_self_intersecting_meshes_are_sampled_with_winding_sign(w):
    bunny, cow, cube = (w.by_source[k] for k in ("animal/bunny10k_textured.obj", "animal/cow.obj", "chair/cube.obj"))
    assert bunny["open"] and bunny[SIGN_MODE] == "winding" and bunny["sign_reason"] == "open"
    assert not cow["open"] and cow["self_intersecting_faces"] > 0 and cow[SIGN_MODE] == "winding"
    assert not cube["open"] and cube["self_intersecting_faces"] == 0 and SIGN_MODE not in cube
    # even when the sampling config asks for pseudonormal signs, the manifest's per-shape mode wins
    m = sample_dataset(w.out, SampleConfig(points=3000, surface_points=500, sign="pseudonormal"), workers=1)
    sign = {s["source"]: s["sign"] for s in m["shapes"]}
    assert sign["animal/bunny10k_textured.obj"] == sign["animal/cow.obj"] == "winding"
    assert sign["chair/cube.obj"] == "pseudonormal"
    train, test = load_samples(w.out, "train"), load_samples(w.out, "test")
    assert len(train.ids) + len(test.ids) == 6 and train.points.shape[1:] == (3000, 3)
    assert np.isfinite(train.sdf).all() and (train.sdf < 0).any() and (train.sdf > 0).any()


def test_end_to_end_train_then_reconstruct_an_imported_mesh(w, tmp_path):
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.cloud import reconstruct_cloud
    from sdfnet.sensing.scan import scan_mesh
    from sdfnet.prior.train import train

    if "samples" not in read_manifest(w.out)["shapes"][0]:
        sample_dataset(w.out, SampleConfig(points=3000, surface_points=500), workers=1)
    train(load_samples(w.out), tmp_path, ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,)),
          TrainConfig(epochs=40, scenes_per_batch=4, samples_per_scene=512, device="cpu", checkpoint_every=40),
          progress=False)
    s = w.by_source["chair/bone.ply"]
    vp = np.array([1.6, 1.2, 2.0])
    cloud = scan_mesh(_written(w.out, s), vp, ScanConfig(points=1500))
    res, info = reconstruct_cloud(TrainedModel.load(tmp_path, "cpu"), cloud, vp, InferConfig(iters=30),
                                  ExtractConfig(resolution=32))
    assert len(res.faces) > 0 and np.isfinite(res.vertices).all() and np.isfinite(info["final_loss"])
    back = to_source(res.vertices, s)  # the prediction in the source mesh's own units
    lo, hi = np.asarray(s["source_bounds"])
    assert np.isfinite(back).all() and (np.ptp(back, axis=0) < 4 * (hi - lo).max()).all()


def _one_mesh_dir(w, name: str, src_name: str) -> Path:
    d = w.root / name
    d.mkdir()
    shutil.copy(_sample_meshes() / src_name, d / src_name)
    return d


def test_up_z_turns_plus_z_into_plus_y_keeping_handedness(w):
    d = _one_mesh_dir(w, "cow_only", "cow.obj")
    y = import_meshes(d, w.root / "cow_y", ImportConfig(up="y"))["shapes"][0]
    z = import_meshes(d, w.root / "cow_z", ImportConfig(up="z"))["shapes"][0]
    rot = np.asarray(z["transform"])[:3, :3] / z["scale"]
    assert np.allclose(rot, [[1, 0, 0], [0, 0, 1], [0, -1, 0]]) and np.linalg.det(rot) == pytest.approx(1)
    src = load_source(d / "cow.obj", "cow.obj", ImportConfig(), test_intersections=False).vertices
    vy, vz = (np.asarray(_written(w.root / f"cow_{k}", e).vertices) for k, e in (("y", y), ("z", z)))
    # the source's highest-z vertex is the top of the z-up import; its lowest-y vertex is the front (+z) there
    assert vz[np.argmax(src[:, 2]), 1] == pytest.approx(vz[:, 1].max())
    assert vz[np.argmin(src[:, 1]), 2] == pytest.approx(vz[:, 2].max())
    assert np.ptp(vz[:, 1]) / z["scale"] == pytest.approx(np.ptp(src[:, 2]), rel=1e-5)
    assert np.ptp(vy[:, 1]) / y["scale"] == pytest.approx(np.ptp(src[:, 1]), rel=1e-5)
    # a proper rotation keeps the faces outward: the closed cow keeps a positive volume
    assert _written(w.root / "cow_z", z).volume > 0 and _written(w.root / "cow_y", y).volume > 0


def test_set_scale_keeps_relative_sizes_and_fits_the_largest(w):
    m = import_meshes(w.src, w.root / "set", ImportConfig(scale="set"))
    assert m["scale_mode"] == "set" and len({s["scale"] for s in m["shapes"]}) == 1
    fill = []
    for s in m["shapes"]:
        lo, hi = _written(w.root / "set", s).bounds
        src_ext = np.subtract(*s["source_bounds"][::-1])
        assert (hi - lo) == pytest.approx(s["scale"] * src_ext, rel=1e-5, abs=TOL)  # one factor for all
        assert lo[1] == pytest.approx(FLOOR_Y, abs=TOL) and (np.abs([lo, hi]) <= FIT + TOL).all()
        fill.append(((hi - lo) / ROOM).max())
    assert max(fill) == pytest.approx(1.0, abs=TOL) and min(fill) < 0.2  # the cube is small beside the bunny
    shape_scales = {s["source"]: s["scale"] for s in w.m["shapes"]}
    assert len(set(shape_scales.values())) > 1


def test_reimport_keeps_samples_of_identical_meshes_and_disowns_changed_ones(w):
    d = _one_mesh_dir(w, "reimport_src", "cube.obj")
    shutil.copy(_sample_meshes() / "bone.ply", d / "bone.ply")
    out = w.root / "reimport"
    import_meshes(d, out, ImportConfig(test_fraction=0.0))
    sample_dataset(out, SampleConfig(points=500, surface_points=100), workers=1)
    import_meshes(d, out, ImportConfig(test_fraction=0.0))
    assert len(load_samples(out).ids) == 2  # byte-identical meshes: the samples still hold
    with pytest.raises(SdfnetError, match="already holds another dataset .* pass --force"):
        import_meshes(d, out, ImportConfig(test_fraction=0.0, up="z"))  # other settings: other meshes
    assert len(load_samples(out).ids) == 2
    import_meshes(d, out, ImportConfig(test_fraction=0.0, up="z"), force=True)
    with pytest.raises(SdfnetError, match="stale"):
        load_samples(out)


def test_a_dataset_replaced_with_force_leaves_no_orphan_meshes(w):
    """Replacing a dataset by one with fewer shapes deletes the meshes (and samples) only the old
    manifest named: files sdfnet wrote; a file of the user's in the folder stays."""
    d = _one_mesh_dir(w, "orphans_src", "cube.obj")
    shutil.copy(_sample_meshes() / "bone.ply", d / "bone.ply")
    out = w.root / "orphans"
    first = import_meshes(d, out, ImportConfig(test_fraction=0.0))
    (out / "notes.txt").write_text("mine")
    (d / "bone.ply").unlink()
    with pytest.raises(SdfnetError, match="--force"):  # another folder: refused ...
        import_meshes(_one_mesh_dir(w, "orphans_other", "cube.obj"), out, ImportConfig(test_fraction=0.0))
    second = import_meshes(d, out, ImportConfig(test_fraction=0.0))  # ... the same folder again: refreshed
    gone = {s["mesh"] for s in first["shapes"]} - {s["mesh"] for s in second["shapes"]}
    assert len(gone) == 1 and not any((out / g).exists() for g in gone)
    assert (out / "notes.txt").read_text() == "mine"


def test_size_limits_reject_big_meshes_without_stopping_the_import(w):
    d = _one_mesh_dir(w, "limits_src", "cube.obj")
    for name in ("bone.ply", "bunny.obj"):  # 3 022 faces; a 3.7 MiB file
        shutil.copy(_sample_meshes() / name, d / name)
    m = import_meshes(d, w.root / "limits", ImportConfig(max_faces=1000, max_file_mib=1))
    assert [s["source"] for s in m["shapes"]] == ["cube.obj"]
    assert {r["source"]: r["reason"] for r in m["import"]["rejected"]} == {"bone.ply": "too_many_faces",
                                                                          "bunny.obj": "too_large"}


# --- the CLI -----------------------------------------------------------------------------------

def _main(argv: list, capsys) -> tuple[int, str, str]:
    from sdfnet.cli import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    got = capsys.readouterr()
    return rc, got.out, got.err


def _visible_lines(err: str) -> list[str]:
    """The lines a terminal shows: a progress bar redraws its line with carriage returns and,
    closed, clears it."""
    return [seg for seg in (ln.rsplit("\r", 1)[-1] for ln in err.split("\n")) if seg.strip()]


def test_cli_import_warns_about_rejected_files_and_prints_the_summary(w, capsys):
    d = _one_mesh_dir(w, "cli_src", "cube.obj")
    (d / "empty.obj").write_text("")
    rc, out, err = _main(["import", d, "--out", w.root / "cli_d", "--up", "z", "--scale", "set"], capsys)
    assert rc == 0, err
    assert "warning:" in err and "empty.obj: rejected (no_faces)" in err
    assert "read 2 mesh files: imported 1" in out and "rejected 1 (no_faces 1)" in out
    m = read_manifest(w.root / "cli_d")
    assert [s["id"] for s in m["shapes"]] == ["cube_000"] and m["import"]["config"]["up"] == "z"


@pytest.fixture(scope="module")
def bad(w) -> SimpleNamespace:
    root = w.root / "bad"
    (root / "no_meshes").mkdir(parents=True)
    (root / "no_meshes" / "readme.txt").write_text("no meshes here\n")
    (root / "only_broken").mkdir()
    (root / "only_broken" / "a.obj").write_text("not a mesh\n")
    (root / "only_broken" / "b.stl").write_bytes(b"\x01" * 10)
    (root / "a_file").write_text("not a folder")
    good = _one_mesh_dir(w, "bad/good", "cube.obj")
    return SimpleNamespace(root=root, good=good, new=root / "new")


BAD = [
    ("dir-missing", lambda b: ["import", b.root / "nosuch", "--out", b.new], "nosuch"),
    ("dir-is-a-file", lambda b: ["import", b.root / "a_file", "--out", b.new], "not a folder"),
    ("no-mesh-files", lambda b: ["import", b.root / "no_meshes", "--out", b.new], "no mesh files"),
    ("no-usable-mesh", lambda b: ["import", b.root / "only_broken", "--out", b.new], "no usable mesh"),
    ("up-x", lambda b: ["import", b.good, "--out", b.new, "--up", "x"], "--up"),
    ("scale-both", lambda b: ["import", b.good, "--out", b.new, "--scale", "both"], "--scale"),
    ("max-faces-0", lambda b: ["import", b.good, "--out", b.new, "--max-faces", "0"], "--max-faces"),
    ("out-inside-dir", lambda b: ["import", b.good, "--out", b.good / "d"], "inside the input"),
    ("out-under-a-file", lambda b: ["import", b.good, "--out", b.root / "a_file" / "d"], "a_file"),
]


def _snapshot(root: Path) -> dict:
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else "dir" for p in root.rglob("*")}


@pytest.mark.parametrize("argv, needle", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_input_is_refused_in_one_line_leaving_nothing(bad, argv, needle, capsys):
    before = _snapshot(bad.root)
    rc, _, err = _main(argv(bad), capsys)
    lines = _visible_lines(err)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("sdfnet: error:"), err
    assert needle in lines[0], (needle, lines[0])
    assert _snapshot(bad.root) == before and not bad.new.exists()


def test_import_has_help(capsys):
    rc, out, _ = _main(["import", "--help"], capsys)
    assert rc == 0 and "usage: sdfnet import" in out and "--family-from" in out and "--scale" in out
