"""The house rules that code review keeps forgetting: each stage module imports only the stages
before it (the order in ``sdfnet/__init__.py``), and inference does not load the trainer."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import sdfnet

PKG = Path(sdfnet.__file__).parent


def stage_order() -> list[str]:
    return re.findall(r"``(\w+)``", sdfnet.__doc__.split("Stages")[1].split("A *field*")[0])


def sdfnet_imports(path: Path) -> set[str]:
    """Every ``sdfnet.X`` module a file imports, at the top or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sdfnet."):
            names.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            names |= {a.name.split(".")[1] for a in node.names if a.name.startswith("sdfnet.")}
    return names


def test_every_module_is_a_stage_and_imports_only_earlier_ones():
    order = stage_order()
    modules = sorted(p.stem for p in PKG.glob("*.py") if not p.stem.startswith("__"))
    assert sorted(order) == modules, set(order) ^ set(modules)
    for name in modules:
        later = {m for m in sdfnet_imports(PKG / f"{name}.py") if order.index(m) >= order.index(name)}
        assert not later, f"{name} imports later stage(s) {later}"


def test_reconstruction_does_not_load_the_trainer_or_the_dataset_builder():
    code = ("import sys, sdfnet.pipeline; "
            "print(sorted(m for m in sys.modules if m in ('sdfnet.train', 'sdfnet.data', 'sdfnet.sampling')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
