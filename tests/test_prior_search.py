"""tools/bench/prior_search.py: its budget, cost, leak check and Pareto front, on the tiny set
with real `sdfnet train` runs (the benches it calls have their own tests)."""

from __future__ import annotations

import json

import pytest

from sdfnet.errors import SdfnetError
from tools.bench import prior_search as ps


def test_quiet_seconds_are_the_fastest_tenth():
    seconds = [10.0] * 18 + [1.0, 1.2]  # a run beside other work but for two epochs
    assert ps.quiet_epoch_seconds(seconds) == pytest.approx(1.1)
    assert ps.quiet_epoch_seconds([3.0]) == 3.0


def test_pareto_keeps_what_no_cheaper_prior_beats():
    e = [{"name": n, "quiet_hours": h, "f": f} for n, h, f in
         (("a", 1.0, 0.5), ("b", 2.0, 0.4), ("c", 3.0, 0.7), ("d", 0.5, 0.3), ("e", 3.0, 0.6))]
    assert [x["name"] for x in ps.pareto(e, "f")] == ["d", "a", "c"]


def test_a_candidate_trains_to_its_budget_once_and_is_charged_its_epochs(tiny_dataset, tmp_path):
    run = tmp_path / "standard"
    cand = ps.Candidate("curriculum", "test", ("--curriculum", "--hidden", "96", "--latent-dim", "8"))
    lines: list[str] = []
    epochs = ps.train_candidate(cand, tiny_dataset, run, 0.05, lines.append)
    assert epochs >= 1 and ps.trained_epochs(run) == epochs
    assert json.loads((run / "config.json").read_text())["train"]["curriculum"] is True
    c = ps.cost(run)
    assert c["epochs"] == epochs and 0 < c["quiet_hours"] <= c["wall_hours"] + 1e-12
    before = (run / "checkpoints" / "latest.pt").stat().st_mtime_ns
    assert ps.train_candidate(cand, tiny_dataset, run, 99.0, lines.append) == epochs  # budget.txt holds
    assert (run / "checkpoints" / "latest.pt").stat().st_mtime_ns == before
    assert sum(line.startswith("$ ") for line in lines) == 2  # the probe and the training, nothing more


def test_scoring_on_shapes_a_candidate_trained_on_is_refused(tiny_dataset, tmp_path):
    ps.check_unseen(tiny_dataset, tiny_dataset, "standard")  # its own split: nothing seen
    other = tmp_path / "other"
    other.mkdir()
    meta = json.loads((tiny_dataset / "dataset.json").read_text())
    for s in meta["shapes"]:
        s["split"] = "train"  # another recipe that trains on every shape
    (other / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(SdfnetError, match=r"x5-shapes trains on 2 of .* held-out shapes"):
        ps.check_unseen(other, tiny_dataset, "x5-shapes")


def test_bad_requests_are_one_line_before_any_training(tiny_dataset, tmp_path, capsys):
    assert ps.main([str(tiny_dataset), "--runs", str(tmp_path), "--candidates", "nope"]) == 1
    assert "unknown nope" in capsys.readouterr().err
    assert ps.main([str(tiny_dataset), "--runs", str(tmp_path), "--candidates", "x5-shapes"]) == 1
    assert "give --x5" in capsys.readouterr().err
    assert ps.main([str(tiny_dataset), "--runs", str(tmp_path), "--candidates", "primitives",
                    "--primitives", str(tmp_path / "nowhere")]) == 1
    assert "primitives trains on the standard_primitives.toml set: give --primitives" in capsys.readouterr().err
    assert ps.main([str(tiny_dataset), "--runs", str(tmp_path), "--minutes", "0"]) == 1
    assert "--minutes" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_a_candidate_of_the_same_step_cost_trains_for_its_twins_epochs(tiny_dataset, tmp_path):
    twin = tmp_path / "standard-1min"
    twin.mkdir()
    (twin / "budget.txt").write_text("3 epochs for 1 min of training\n")
    cand = ps.Candidate("curriculum", "test", ("--curriculum", "--hidden", "96", "--latent-dim", "8"),
                        same_cost_as="standard")
    lines: list[str] = []
    assert ps.train_candidate(cand, tiny_dataset, tmp_path / "curriculum-1min", 1.0, lines.append) == 3
    assert len(lines) == 1 and "--epochs 3" in lines[0]  # no probe of its own
    assert ps.trained_epochs(tmp_path / "curriculum-1min") == 3


def test_a_second_training_seed_trains_for_seed_zeros_epochs_at_its_own_seed(tiny_dataset, tmp_path):
    first = tmp_path / "curriculum-1min"
    first.mkdir()
    (first / "budget.txt").write_text("2 epochs for 1 min of training\n")
    cand = ps.Candidate("curriculum", "test", ("--curriculum", "--hidden", "96", "--latent-dim", "8"))
    lines: list[str] = []
    run = tmp_path / "curriculum-1min-seed1"
    assert ps.train_candidate(cand, tiny_dataset, run, 1.0, lines.append, seed=1) == 2
    assert len(lines) == 1 and "--epochs 2" in lines[0] and "--seed 1" in lines[0]  # no probe of its own
    assert "as seed 0" in (run / "budget.txt").read_text()
    assert json.loads((run / "config.json").read_text())["train"]["seed"] == 1


def test_a_baseline_is_described_by_the_settings_it_changed(tmp_path):
    import dataclasses

    from sdfnet.config import PRESETS, TrainConfig

    model = {**dataclasses.asdict(PRESETS["small"]), "fourier": 6}
    train = {**dataclasses.asdict(TrainConfig()), "curriculum": True, "epochs": 3000, "seed": 4}
    (tmp_path / "config.json").write_text(json.dumps({"model": model, "train": train}))
    assert ps.baseline_lever(tmp_path) == "as trained: fourier 6, curriculum"  # length and seed are columns
    plain = {"model": dataclasses.asdict(PRESETS["small"]), "train": dataclasses.asdict(TrainConfig())}
    (tmp_path / "config.json").write_text(json.dumps(plain))
    assert ps.baseline_lever(tmp_path) == "as trained: the standard settings"
