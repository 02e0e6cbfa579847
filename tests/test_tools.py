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
