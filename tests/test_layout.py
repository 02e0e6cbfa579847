"""The house rules that code review keeps forgetting: every module belongs to a stage group, each
group imports only itself and the groups before it (the order in ``sdfnet/__init__.py``), a group's
modules import each other without cycles, and inference does not load the trainer."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import sdfnet

PKG = Path(sdfnet.__file__).parent


def group_order() -> list[str]:
    return re.findall(r"``(\w+)``", sdfnet.__doc__.split("Stages")[1].split("\n\n")[0])


def module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def sdfnet_imports(path: Path) -> set[str]:
    """Every ``sdfnet.X[.Y]`` module a file imports, at the top or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sdfnet."):
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names
                      if (PKG / node.module.split(".", 1)[1].replace(".", "/") / f"{a.name}.py").exists()}
        elif isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.startswith("sdfnet.")}
    return names


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in PKG.rglob("*.py") if p.name != "__main__.py" and module_name(p) != "sdfnet"}


def test_every_module_is_in_a_stage_group():
    order = group_order()
    tops = {p.stem for p in PKG.iterdir() if (p.suffix == ".py" and not p.stem.startswith("__"))
            or (p.is_dir() and (p / "__init__.py").exists())}
    assert sorted(order) == sorted(tops), set(order) ^ tops


def test_each_group_imports_only_itself_and_earlier_groups():
    order = group_order()
    for name, path in modules().items():
        group = name.split(".")[1]
        later = {m for m in sdfnet_imports(path) if order.index(m.split(".")[1]) > order.index(group)}
        assert not later, f"{name} imports later stage(s) {later}"


def test_modules_of_a_group_import_each_other_without_cycles():
    mods = modules()
    graph = {name: {m for m in sdfnet_imports(path) if m in mods and m != name and not mods[m].name == "__init__.py"}
             for name, path in mods.items() if path.name != "__init__.py"}
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        if state.get(node) == 2:
            return
        assert state.get(node) != 1, f"import cycle: {' -> '.join(trail + [node])}"
        state[node] = 1
        for nxt in graph.get(node, ()):
            visit(nxt, trail + [node])
        state[node] = 2

    for node in graph:
        visit(node, [])


def test_reconstruction_does_not_load_the_trainer_or_the_dataset_builder():
    banned = ("sdfnet.prior.train", "sdfnet.data.dataset", "sdfnet.data.sampling")
    code = ("import sys, sdfnet.pipelines.reconstruct, sdfnet.pipelines.scene; "
            f"print(sorted(m for m in sys.modules if m in {banned!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_command_line_builds_without_torch():
    """``sdfnet --help`` (every verb's flags included) stays instant: the verbs import torch, the
    stages' heavy libraries and the field's code only when they run."""
    code = ("import sys; from sdfnet.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('torch', 'trimesh', 'igl', 'pyvista', 'skimage', 'scipy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
