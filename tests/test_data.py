"""Samples stay tied to the meshes they were drawn from, through the real generate -> sample ->
load functions (real manifold3d meshes, real libigl distances, no mocks)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sdfnet.config import SampleConfig
from sdfnet.data.dataset import (
    MANIFEST,
    MESH_HASH,
    Recipe,
    _parse_ply,
    _read_mesh,
    generate_dataset,
    load_samples,
    read_manifest,
    sample_dataset,
)
from sdfnet.errors import SdfnetError
from sdfnet.io import load_mesh, read_json, write_json

SAMPLED = ("mesh_report", "sign", "samples", "points")


def _recipe(seed: int) -> Recipe:
    return Recipe(families={"mug": 2, "table": 1}, seed=seed, test_fraction=0.0, segments=24,
                  sampling=SampleConfig(points=2000, surface_points=300))


def _refusal(dataset: Path, *needles: str) -> str:
    with pytest.raises(SdfnetError) as e:
        load_samples(dataset, "all")
    msg = str(e.value)
    assert "\n" not in msg and f"run `sdfnet sample {dataset}`" in msg, msg
    for n in needles:
        assert n in msg, (n, msg)
    return msg


def test_regenerating_with_another_seed_refuses_stale_samples_until_resampled(tmp_path):
    generate_dataset(_recipe(seed=1), tmp_path)
    sample_dataset(tmp_path, workers=1)
    first = load_samples(tmp_path, "all")

    with pytest.raises(SdfnetError, match="already holds another dataset .* pass --force"):
        generate_dataset(_recipe(seed=2), tmp_path)  # another recipe: the meshes it would overwrite
    assert load_samples(tmp_path, "all").dataset_id == first.dataset_id
    m = generate_dataset(_recipe(seed=2), tmp_path, force=True)
    # the manifest holds each new mesh's hash and claims no samples: every mesh changed
    for s in m["shapes"]:
        assert s[MESH_HASH] == hashlib.sha256((tmp_path / s["mesh"]).read_bytes()).hexdigest()
        assert not any(f in s for f in SAMPLED)
    assert "sampling" not in m and read_manifest(tmp_path) == m
    _refusal(tmp_path, "stale", "mug_000.npz", "meshes/mug_000.ply")

    sample_dataset(tmp_path, workers=1)
    again = load_samples(tmp_path, "all")
    assert again.ids == first.ids and again.points.shape == first.points.shape
    assert again.dataset_id != first.dataset_id  # new meshes, new samples
    for s in read_manifest(tmp_path)["shapes"]:
        with np.load(tmp_path / s["samples"]) as z:
            assert str(z[MESH_HASH]) == s[MESH_HASH]


def test_regenerating_the_same_recipe_keeps_samples_that_still_hold(tmp_path):
    generate_dataset(_recipe(seed=1), tmp_path)
    sampled = sample_dataset(tmp_path, workers=1)
    first = load_samples(tmp_path, "all")
    m = generate_dataset(_recipe(seed=1), tmp_path)  # byte-identical meshes
    for before, now in zip(sampled["shapes"], m["shapes"]):
        assert now[MESH_HASH] == before[MESH_HASH] and all(now[f] == before[f] for f in SAMPLED)
    assert m["sampling"] == sampled["sampling"]
    assert load_samples(tmp_path, "all").dataset_id == first.dataset_id


def test_samples_or_manifest_without_a_hash_are_refused_and_resampling_fixes_them(tmp_path):
    generate_dataset(_recipe(seed=1), tmp_path)
    sample_dataset(tmp_path, workers=1)
    path = tmp_path / "samples" / "table_000.npz"
    with np.load(path) as z:
        untied = {k: z[k] for k in z.files if k != MESH_HASH}
    np.savez(path, **untied)  # as sampled before samples were tied to meshes
    _refusal(tmp_path, "table_000.npz", "no mesh hash")

    sample_dataset(tmp_path, workers=1)
    m = read_json(tmp_path / MANIFEST)
    for s in m["shapes"]:
        del s[MESH_HASH]  # a manifest from before hashes were recorded
    write_json(tmp_path / MANIFEST, m)
    _refusal(tmp_path, "records no hash")
    sample_dataset(tmp_path, workers=1)  # records the hash of the mesh it sampled
    assert len(load_samples(tmp_path, "all").ids) == 3


def test_sampling_refuses_a_mesh_changed_after_generate(tmp_path):
    generate_dataset(_recipe(seed=1), tmp_path)
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    (tmp_path / "meshes" / "mug_001.ply").write_bytes(trimesh.exchange.ply.export_ply(box))
    with pytest.raises(SdfnetError, match=r"mug_001\.ply: changed since `sdfnet generate`") as e:
        sample_dataset(tmp_path, workers=1)
    assert "\n" not in str(e.value)


def test_pool_and_serial_sampling_write_identical_samples(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    for d in (one, two):
        generate_dataset(_recipe(seed=4), d)
    sample_dataset(one, workers=1)
    sample_dataset(two, workers=2)
    for s in read_manifest(one)["shapes"]:
        with np.load(one / s["samples"]) as a, np.load(two / s["samples"]) as b:
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)


def test_dataset_mesh_reader_matches_trimesh_and_falls_back_for_other_layouts(tmp_path):
    generate_dataset(_recipe(seed=1), tmp_path)
    path = tmp_path / "meshes" / "mug_000.ply"
    ours, sha = _read_mesh(path)
    ref = load_mesh(path)
    assert sha == hashlib.sha256(path.read_bytes()).hexdigest()
    assert ours.vertices.dtype == np.float64 and ours.faces.dtype == np.int64
    assert np.array_equal(ours.vertices, ref.vertices) and np.array_equal(ours.faces, ref.faces)
    # another layout (ASCII) is not guessed at: trimesh reads it
    ascii_ply = tmp_path / "ascii.ply"
    ascii_ply.write_bytes(trimesh.exchange.ply.export_ply(ref, encoding="ascii"))
    assert _parse_ply(ascii_ply.read_bytes()) is None
    got, _ = _read_mesh(ascii_ply)
    assert np.array_equal(got.faces, ref.faces) and np.allclose(got.vertices, ref.vertices, rtol=0, atol=1e-6)
    # a truncated file is not silently read short
    assert _parse_ply(path.read_bytes()[:-5]) is None


def test_recipe_stretch_scales_each_shape_by_its_recorded_factors(tmp_path):
    import dataclasses

    plain = generate_dataset(_recipe(3), tmp_path / "plain")
    stretched = generate_dataset(dataclasses.replace(_recipe(3), stretch=0.2), tmp_path / "stretched")
    for a, b in zip(plain["shapes"], stretched["shapes"]):
        assert "stretch" not in a["params"]
        factors = np.array(b["params"]["stretch"])
        assert (np.abs(np.log(factors)) <= 0.2).all()
        assert {k: v for k, v in b["params"].items() if k != "stretch"} == a["params"]  # same draw, then scaled
        ext_a = np.ptp(load_mesh(tmp_path / "plain" / a["mesh"]).vertices, axis=0) * factors
        ext_b = np.ptp(load_mesh(tmp_path / "stretched" / b["mesh"]).vertices, axis=0)
        assert np.allclose(ext_b / ext_b[1], ext_a / ext_a[1], rtol=1e-5)  # the canonical frame scales all alike


def test_merged_sample_sets_keep_every_shape_and_prefix_clashing_ids():
    from sdfnet.data.dataset import SampleSet, merge_samples

    a = SampleSet(["chair_000", "mug_000"], np.zeros((2, 5, 3), np.float32), np.zeros((2, 5), np.float32))
    b = SampleSet(["chair_000"], np.ones((1, 7, 3), np.float32), np.ones((1, 7), np.float32), ["mine"])
    m = merge_samples([a, b], ["standard", "imported"])
    assert m.ids == ["standard/chair_000", "standard/mug_000", "imported/chair_000"]
    assert m.families == ["chair", "mug", "mine"] and m.points.shape == (3, 5, 3) and m.sdf[2].min() == 1
    assert merge_samples([a], ["x"]) is a
    c = SampleSet(["lamp_000"], np.zeros((1, 5, 3), np.float32), np.zeros((1, 5), np.float32))
    assert merge_samples([a, c], ["s", "t"]).ids == ["chair_000", "mug_000", "lamp_000"]  # no clash, no prefix
    twin = SampleSet(list(a.ids), a.points.copy(), a.sdf.copy())  # the same samples from another folder
    with pytest.raises(SdfnetError, match="same samples as standard; give each dataset once"):
        merge_samples([a, c, twin], ["standard", "t", "copy"])
