"""The package's layers (docs/development.md): no module imports from a layer above its own.

The imports are read from the source with `ast`, at any depth (a function-local import
counts too), so a cycle cannot hide behind a lazy import.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

# docs/development.md, "Module map": the top-level module or package of each layer.
LAYERS = (
    ("errors", "version", "capi", "bezier", "flatness", "templating", "outdir", "parallel"),
    ("spec_table", "limits", "spec", "reference", "formulate", "structure", "polytope",
     "region", "coverage",
     "solution", "oracle", "explicit", "verify", "estimator", "identify"),
    ("tree", "layout", "fixed", "report"),
    ("emit", "toolchain", "mcu", "crazyflie", "pipeline", "build"),
    ("sim", "sweep", "cli", "__main__", "__init__"),
)
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}
PACKAGE = REPO / "empc_gen"


def _top(module: str) -> str:
    """``empc_gen.tree.model`` -> ``tree``; a name imported from ``empc_gen`` itself too."""
    return module.split(".")[1]


def _imports(path: Path) -> set[str]:
    """Every ``empc_gen.<x>...`` module the file imports, at any depth."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("empc_gen.")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "empc_gen":
                found |= {f"empc_gen.{a.name}" for a in node.names}
            elif node.module.startswith("empc_gen."):
                found.add(node.module)
    return found


def _own_layer(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def test_every_module_has_a_layer() -> None:
    tops = {_own_layer(p) for p in PACKAGE.rglob("*.py")}
    assert tops <= set(RANK), sorted(tops - set(RANK))


def test_no_module_imports_from_a_layer_above() -> None:
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        own = _own_layer(path)
        if own == "__init__":
            continue  # the package's public names: the top, by definition
        for module in _imports(path):
            if RANK.get(_top(module), -1) > RANK[own]:
                upward.append(f"{path.relative_to(REPO)} imports {module}")
    assert not upward, upward


def test_the_layer_check_finds_an_upward_import(tmp_path: Path) -> None:
    """The parser sees a function-local import of a higher layer (the check can fail)."""
    source = tmp_path / "bezier.py"
    source.write_text("def f():\n    from empc_gen.sim.flight import fly\n    return fly\n")
    assert _imports(source) == {"empc_gen.sim.flight"}
    assert RANK[_top("empc_gen.sim.flight")] > RANK["bezier"]


@pytest.mark.parametrize("modules", ["empc_gen.build, empc_gen.sim.flight",
                                     "empc_gen.tree.model, empc_gen.estimator"])
def test_the_vehicle_side_loads_no_solver(modules: str) -> None:
    """Loading a built controller and flying it imports neither cvxpy, Clarabel nor Dask."""
    code = (f"import sys, {modules}\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'cvxpy', 'clarabel', "
            "'dask', 'distributed'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
