"""Size lives in the pose: the canonical frame holds proportions, each shape's real size is data,
a run keeps a size prior per family, and a posed fit reports the size it found."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import trimesh

from sdfnet.config import ExtractConfig, ImportConfig, InferConfig, ModelConfig, Recipe, ScanConfig, TrainConfig
from sdfnet.data.dataset import generate_dataset, read_manifest
from sdfnet.data.ingest import import_meshes
from sdfnet.errors import SdfnetError
from sdfnet.frame import CANONICAL_HEIGHT, FLOOR_Y, canonical_scale, metric_transform
from sdfnet.io import load_mesh
from sdfnet.prior.model import SIZE_PRIOR_MIN_SIGMA, Decoder, TrainedModel
from sdfnet.shapes import FAMILIES, Range, family, make_shape

TINY = ModelConfig(latent_dim=8, hidden=64, layers=3, skip=(2,))


def test_generated_shapes_stand_at_their_real_size_in_metres(tmp_path):
    m = generate_dataset(Recipe(families={"chair": 2, "mug": 2}, seed=5, segments=16), tmp_path / "d")
    assert m["format"] == "sdfnet-dataset/2" and m["frame"]["height"] == CANONICAL_HEIGHT
    for s in m["shapes"]:
        canon, metric = load_mesh(tmp_path / "d" / s["mesh"]), load_mesh(tmp_path / "d" / s["metric_mesh"])
        lo, hi = metric.bounds
        r = family(s["family"]).height_m
        # float32 files: metres below 2 round by < 2.4e-7
        assert r.lo - 1e-6 <= hi[1] - lo[1] <= r.hi + 1e-6
        assert lo[1] == pytest.approx(0.0, abs=1e-6) and s["height_m"] == pytest.approx(hi[1] - lo[1], abs=1e-6)
        t = metric_transform(s["metres_per_unit"])
        np.testing.assert_allclose(canon.vertices @ t[:3, :3].T + t[:3, 3], metric.vertices, atol=1e-6)


def test_the_real_size_is_drawn_apart_from_the_proportions(monkeypatch):
    """Another size range leaves a shape's canonical mesh byte for byte and moves its size alone."""
    before = make_shape("mug", 7, segments=16)
    monkeypatch.setitem(FAMILIES, "mug", dataclasses.replace(FAMILIES["mug"], height_m=Range(1.0, 2.0)))
    after = make_shape("mug", 7, segments=16)
    assert after.vertices.tobytes() == before.vertices.tobytes() and after.params == before.params
    h = np.ptp(after.vertices[:, 1])
    assert 1.0 <= after.metres_per_unit * h <= 2.0 and before.metres_per_unit * h <= 0.12 + 1e-9
    # log-uniform from the same draw: the same place in the log range
    u = np.log(after.metres_per_unit * h) / np.log(2.0)
    assert np.log(before.metres_per_unit * h / 0.08) / np.log(0.12 / 0.08) == pytest.approx(u, abs=1e-9)


def test_a_wide_shape_is_fitted_by_its_footprint():
    """A box four times as wide as it is tall cannot be CANONICAL_HEIGHT tall inside the frame."""
    assert canonical_scale(np.array([[0, 0, 0], [4.0, 1.0, 1.0]])) * 4.0 == pytest.approx(2 * 0.92, rel=1e-5)
    assert canonical_scale(np.array([[0, 0, 0], [0.5, 2.0, 0.5]])) * 2.0 == pytest.approx(CANONICAL_HEIGHT)


def test_a_dataset_of_the_old_frame_is_refused_in_one_line(tmp_path):
    (tmp_path / "dataset.json").write_text(json.dumps({"format": "sdfnet-dataset/1", "shapes": []}))
    with pytest.raises(SdfnetError, match="older sdfnet.*generate or import it again"):
        read_manifest(tmp_path)


@pytest.mark.parametrize("units, height_m", [("mm", 0.1), ("cm", 1.0), ("m", 100.0), ("unknown", None)])
def test_import_records_each_shapes_real_size_in_the_units_given(tmp_path, units, height_m):
    src = tmp_path / "src" / "box"
    src.mkdir(parents=True)
    box = trimesh.creation.box((40.0, 100.0, 30.0))  # 100 units tall: its height sets the canonical scale
    box.apply_translation([7.0, 50.0, -3.0])
    box.export(src / "a.ply")
    m = import_meshes(tmp_path / "src", tmp_path / "out", ImportConfig(units=units))
    (entry,) = m["shapes"]
    canon = load_mesh(tmp_path / "out" / entry["mesh"])
    assert np.ptp(canon.vertices[:, 1]) == pytest.approx(CANONICAL_HEIGHT, abs=1e-6)
    assert canon.bounds[0, 1] == pytest.approx(FLOOR_Y, abs=1e-6)
    if height_m is None:
        assert entry["metres_per_unit"] is None
    else:
        assert entry["metres_per_unit"] * CANONICAL_HEIGHT == pytest.approx(height_m, rel=1e-9)


def _model(families: list[str], sizes: list[float]) -> TrainedModel:
    torch.manual_seed(0)
    codes = torch.randn(len(families), TINY.latent_dim)
    return TrainedModel(Decoder(TINY), codes, [f"{f}_{i}" for i, f in enumerate(families)], families, TINY,
                        TrainConfig(), sizes=np.asarray(sizes, dtype=np.float64))


def test_a_familys_size_prior_is_the_log_normal_of_its_known_sizes():
    m = _model(["chair", "chair", "chair", "mug", "mug", "lamp"], [0.8, 1.0, np.nan, 0.1, 0.1, 1.2])
    chair = m.size_prior("chair")
    logs = np.log([0.8, 1.0])
    assert chair.mu == pytest.approx(logs.mean()) and chair.sigma == pytest.approx(logs.std(ddof=1))
    assert chair.count == 2  # the unknown size is left out
    assert m.size_prior("mug").sigma == SIZE_PRIOR_MIN_SIGMA  # one size twice: the narrowest prior, not zero
    assert m.size_prior("lamp") is None  # one known size is no spread
    lo, hi = chair.interval()
    assert lo == pytest.approx(np.exp(chair.mu - 2 * chair.sigma)) and hi == pytest.approx(np.exp(chair.mu + 2 * chair.sigma))


def test_a_run_keeps_each_training_shapes_real_size(tiny_run, tiny_dataset):
    model = TrainedModel.load(tiny_run, "cpu")
    by_id = {s["id"]: s["metres_per_unit"] for s in read_manifest(tiny_dataset)["shapes"]}
    np.testing.assert_allclose(model.sizes, [by_id[i] for i in model.shape_ids], rtol=1e-12)
    assert model.size_prior("chair") is not None and model.size_prior("mug") is not None


def _scan_metric(tiny_dataset, family_name: str, height: float | None = None):
    """A cloud of a held-out metric mesh of ``family_name`` (rescaled to ``height`` metres tall
    when given), seen from 2.5 heights away and a metre up the diagonal, and its viewpoint."""
    from sdfnet.sensing.scan import scan_mesh

    entry = next(s for s in read_manifest(tiny_dataset)["shapes"] if s["family"] == family_name and s["split"] == "test")
    mesh = load_mesh(tiny_dataset / entry["metric_mesh"])
    if height is not None:
        mesh.apply_scale(height / np.ptp(mesh.vertices[:, 1]))
    h = float(np.ptp(mesh.vertices[:, 1]))
    eye = np.array([1.5 * h, 1.6 * h, 2.0 * h])
    return scan_mesh(mesh, eye, ScanConfig(points=1500, seed=0)), eye, h


FAST = InferConfig(pose_iters=120, adapt_iters=0, starts=2)
CHAIRS = dataclasses.replace(FAST, family="chair")  # the tiny run's codes alone cannot tell a small chair from a mug


def test_a_toy_chair_is_reconstructed_at_its_size_with_a_warning(tiny_run, tiny_dataset):
    """A 20 cm chair is outside the run's chairs (0.75-1.05 m): the fit keeps the size the view
    shows (its visible height fixes the scale in the canonical frame) and warns."""
    from sdfnet.pipelines.posed import reconstruct_posed

    model = TrainedModel.load(tiny_run, "cpu")
    cloud, eye, h = _scan_metric(tiny_dataset, "chair", 0.2)
    res, info = reconstruct_posed(model, cloud, eye, np.array([0.0, 1.0, 0.0]), CHAIRS, ExtractConfig(resolution=32),
                                  floor=0.0)
    size = info["pose"]["size"]
    lo, hi = size["height_interval_m"]
    assert lo <= size["height_m"] <= hi
    # the scale starts where a code is as tall as the view and stays within 1.5x of it (the tiny
    # run's mesh may carry floaters, so its height is not asserted)
    assert 0.2 / 1.5 / model.heights.max() <= size["metres_per_unit"] <= 0.2 * 1.5 / model.heights.min()
    assert abs(size["prior_z"]) > 3
    assert any("far from the run's" in w and "--units" in w for w in info["warnings"])


def test_a_chair_at_its_real_size_draws_no_size_warning(tiny_run, tiny_dataset):
    from sdfnet.pipelines.posed import reconstruct_posed

    model = TrainedModel.load(tiny_run, "cpu")
    cloud, eye, h = _scan_metric(tiny_dataset, "chair", float(np.exp(model.size_prior("chair").mu)))  # a typical chair
    _, info = reconstruct_posed(model, cloud, eye, np.array([0.0, 1.0, 0.0]), CHAIRS, ExtractConfig(resolution=32),
                                floor=0.0)
    size = info["pose"]["size"]
    assert size["family"] == "chair"
    assert not any("far from the run's" in w for w in info["warnings"]), info["warnings"]
    assert h / 1.5 / model.heights.max() <= size["metres_per_unit"] <= h * 1.5 / model.heights.min()


def test_a_cloud_in_millimetres_read_as_metres_warns_and_names_the_units_flag(tiny_run, tiny_dataset):
    """The same chair in millimetres (a 900 mm chair) read with --units m: 900 m tall, told."""
    from sdfnet.pipelines.posed import reconstruct_posed

    model = TrainedModel.load(tiny_run, "cpu")
    cloud, eye, h = _scan_metric(tiny_dataset, "chair")
    _, info = reconstruct_posed(model, cloud * 1000, eye * 1000, np.array([0.0, 1.0, 0.0]), CHAIRS,
                                ExtractConfig(resolution=32), floor=0.0)
    assert info["pose"]["size"]["metres_per_unit"] > 100 * h / model.heights.max() / 1.5
    assert any("far from the run's" in w and "--units" in w for w in info["warnings"])
    _, info_mm = reconstruct_posed(model, cloud * 1000, eye * 1000, np.array([0.0, 1.0, 0.0]),
                                   dataclasses.replace(CHAIRS, units="mm"), ExtractConfig(resolution=32), floor=0.0)
    # the same view read in mm: the scale the view shows, but for the prior's pull on the metre reading
    # (a thousand times off is about 60 sigmas: weight x 60^2 is near a good fit's loss)
    assert info_mm["pose"]["size"]["metres_per_unit"] == pytest.approx(info["pose"]["size"]["metres_per_unit"] / 1000,
                                                                         rel=0.15)
    assert not any("far from the run's" in w for w in info_mm["warnings"])


def test_a_set_of_unknown_units_gives_its_families_no_size_prior():
    """Imported with --units unknown: no prior, so the fit's scale is left to the view alone and
    no size warning can be raised for it."""
    from sdfnet.pipelines.posed import size_prior_of, size_report, size_warning

    m = _model(["mine", "mine", "mine"], [np.nan, np.nan, np.nan])
    assert m.size_prior("mine") is None and size_prior_of(m, 1.0) is None
    size = size_report(m, m.codes[0], 50.0, 50.0, (0.9, 1.1), 1.0)
    assert "prior_z" not in size and size_warning(size, capture=False) == []
    assert size["height_interval_m"] == pytest.approx([45.0, 55.0])


def test_a_size_prior_damps_each_start_towards_its_own_familys_size():
    """``size_prior_of`` reads each start's family off its nearest training code and moves the
    family's log-normal into the fit's units."""
    from sdfnet.pipelines.posed import size_prior_of

    m = _model(["chair", "chair", "mug", "mug"], [0.8, 1.0, 0.1, 0.12])
    prior_of = size_prior_of(m, 0.5)  # one fit unit = half a metre
    mu, inv_var = prior_of(m.codes[[2, 0]] + 1e-3)
    assert mu[0].item() == pytest.approx(m.size_prior("mug").mu - np.log(0.5), abs=1e-6)
    assert mu[1].item() == pytest.approx(m.size_prior("chair").mu - np.log(0.5), abs=1e-6)
    assert inv_var[1].item() == pytest.approx(1 / m.size_prior("chair").sigma ** 2, rel=1e-5)
