"""tools/bench and tools/experiments: every module imports as a package module (``python -m
tools.bench.<name>`` from the repo root; pytest finds ``tools`` through its ``pythonpath`` option)
and answers ``--help`` from its ``main(argv)``. The modules are globbed, so a new bench is covered
without a change here."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
MODULES = sorted(f"tools.{path.parent.name}.{path.stem}"
                 for folder in ("bench", "experiments")
                 for path in (TOOLS / folder).glob("*.py") if not path.stem.startswith("_"))  # _x: a helper


def test_the_glob_finds_the_tools():
    assert len(MODULES) >= 10, MODULES


@pytest.mark.parametrize("name", MODULES)
def test_help(name, capsys):
    module = importlib.import_module(name)
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: python -m {name}"), out[:200]


def test_paired_differences_match_shapes_by_key_and_leave_unmatched_ones_out(tmp_path, capsys):
    from tools.bench import paired
    header = "shape,family,method,fscore@0.01\n"
    (tmp_path / "a.csv").write_text(header + "s1,chair,auto-depth,0.9\ns2,chair,auto-depth,0.5\n"
                                    "s3,mug,auto-depth,0.7\ns1,chair,given-depth,0.1\ns4,mug,auto-depth,0.2\n")
    (tmp_path / "b.csv").write_text(header + "s2,chair,auto-depth,0.6\ns1,chair,auto-depth,0.6\n"
                                    "s3,mug,auto-depth,0.7\n")
    assert paired.main([str(tmp_path / "a.csv"), str(tmp_path / "b.csv")]) == 0
    out = capsys.readouterr().out
    # differences +0.3, -0.1, 0: mean +0.0667, sd 0.2082, se 0.2082 / sqrt(3) = 0.120
    assert "3 shapes paired (1 on one side only)" in out
    assert "A - B +0.067 (se 0.120), 1 better / 1 worse of 3" in out
    assert "chair      +0.100 (se 0.200), 1 better / 1 worse of 2" in out


def test_paired_refuses_a_csv_without_the_metric_in_one_line(tmp_path, capsys):
    from tools.bench import paired
    (tmp_path / "a.csv").write_text("shape,family,method,f\ns1,chair,auto-depth,0.9\n")
    assert paired.main([str(tmp_path / "a.csv"), str(tmp_path / "a.csv")]) == 2
    assert "no column 'fscore@0.01'" in capsys.readouterr().err
