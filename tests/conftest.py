"""Shared fixtures: the paper's spec, two specs that differ from it in every respect, one
solve per distinct mpQP for the whole session (`solved`), and the offset-free example
built for a flight (`offset_free`)."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import daqp
import numpy as np
import pytest

from empc_gen.explicit import Solution, solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.spec import Spec, parse_spec

REPO = Path(__file__).resolve().parents[1]
PAPER_TOML = REPO / "examples" / "paper.toml"


def load_bench(name: str) -> ModuleType:
    """Import ``bench/<name>.py`` as a module, with bench/ on the path for its own imports."""
    path = REPO / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module


def paper_dict() -> dict[str, Any]:
    """Return the paper's spec as a fresh TOML dictionary."""
    return tomllib.loads(PAPER_TOML.read_text())


def variant(codegen: dict[str, Any] | None = None, name: str = "empc", **mpc: Any) -> Spec:
    """Return the paper's spec with some [mpc] (and [codegen]) fields replaced."""
    data = copy.deepcopy(paper_dict())
    data["name"] = name
    data["mpc"].update(mpc)
    data["codegen"].update(codegen or {})
    return parse_spec(data, source="variant")


HELIX_TOML = PAPER_TOML.parent / "helix.toml"


def helix_dict() -> dict[str, Any]:
    """Return the 3-D example (examples/helix.toml) as a fresh TOML dictionary."""
    return tomllib.loads(HELIX_TOML.read_text())


def spec_3d(codegen: dict[str, Any] | None = None, vehicle: dict[str, Any] | None = None,
            **mpc: Any) -> Spec:
    """Return the 3-D example's spec with some [mpc], [codegen] or [vehicle] fields replaced."""
    data = helix_dict()
    data["name"] = "empc"
    data["mpc"].update(mpc)
    data["codegen"].update(codegen or {})
    data["vehicle"].update(vehicle or {})
    return parse_spec(data, source="spec_3d")


SLOW = pytest.mark.slow


def case(*values: Any, fast: bool, id: str | None = None) -> Any:
    """A parametrize case (one value per name); one not ``fast`` is marked slow.

    The fast cases take the paper's spec through each check; the slow ones extend it
    to the variant specs, the other real types and targets (`make test` runs them all).
    """
    return pytest.param(*values, marks=() if fast else SLOW, id=id)


# Other degrees, horizons, check points, weights and asymmetric bounds.
VARIANT_SPECS = {
    "n5_m2": dict(horizon_s=1.5, degree=5, reference_degree=2, check_points=7,
                  P=[3.0, 0.5], Q=[0.5, 2.0], R=[1.0, 4.0],
                  accel_min=[-2.0, -5.0], accel_max=[4.0, 1.0]),
    "n3_m4": dict(horizon_s=3.0, degree=3, reference_degree=4, check_points=4,
                  P=[1.0, 5.0], Q=[2.0, 1.0], R=[0.5, 0.25],
                  accel_min=[-1.0, -2.5], accel_max=[2.0, 0.5]),
}


@pytest.fixture
def paper_spec() -> Spec:
    return parse_spec(paper_dict(), source=str(PAPER_TOML))


@pytest.fixture(params=[case(name, fast=name == "paper") for name in ["paper", *VARIANT_SPECS]])
def any_spec(request: pytest.FixtureRequest) -> Spec:
    if request.param == "paper":
        return parse_spec(paper_dict(), source="paper")
    return variant(**VARIANT_SPECS[request.param])


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float):
        return repr(value) if value == value and abs(value) != float("inf") else (
            "nan" if value != value else ("inf" if value > 0 else "-inf"))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(value)


def dump_toml(data: dict[str, Any]) -> str:
    """Write a spec dictionary (top-level keys, then one level of tables) as TOML."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, table in data.items():
        if isinstance(table, dict):
            lines.append(f"\n[{key}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def daqp_solve(mpqp: MPQP, theta: np.ndarray) -> np.ndarray:
    """Independent online solve: DAQP's dual active-set method (exact at termination)."""
    m = mpqp.n_constraints
    x, _, flag, _ = daqp.solve(np.array(mpqp.H), mpqp.f + mpqp.F @ theta, np.array(mpqp.A),
                               mpqp.b + mpqp.B @ theta, np.full(m, -1e30),
                               np.zeros(m, dtype=np.intc))
    assert flag == 1
    return np.asarray(x)


def assert_covered(solution: Solution) -> None:
    """Every block problem's domain is covered: the exact LP set difference is empty."""
    from empc_gen.coverage import uncovered_points

    for sol in solution.solutions:
        assert uncovered_points(sol.problem, sol.regions, sol.tol) == []


_SOLUTIONS: dict[bytes, Solution] = {}


def solved(spec: Spec) -> Solution:
    """Return ``solve(formulate(spec))``, solved once per session per distinct mpQP.

    The key is the mpQP's matrices, bounds and names, so specs that differ only in
    [codegen], name or source share one solve. A `Solution` is frozen; tests must not
    write into its arrays.
    """
    mpqp = formulate(spec)
    key = hashlib.sha256()
    for item in dataclasses.astuple(mpqp):
        key.update(np.ascontiguousarray(item).tobytes() if isinstance(item, np.ndarray)
                   else repr(item).encode())
        key.update(b"|")
    digest = key.digest()
    if digest not in _SOLUTIONS:
        _SOLUTIONS[digest] = solve(mpqp)
    return _SOLUTIONS[digest]


OFFSET_FREE_TOML = PAPER_TOML.parent / "paper_offset_free.toml"
CALM_WIND = {"drag_coefficient": 0.2, "wind_mps": [-4.0, 0.0]}


def offset_free(tmp_path: Path, real: str, fields: dict[str, object]) -> tuple[Any, ...]:
    """Build the offset-free example for a real type with scenario fields changed.

    Returns (spec, scenario, solution, tree, the compiled controller).
    """
    from empc_gen.build import load
    from empc_gen.emit import render_files
    from empc_gen.outdir import write_directory
    from empc_gen.sim.scenario import load_scenario
    from empc_gen.spec import load_spec
    from empc_gen.tree import build_tree

    data = tomllib.loads(OFFSET_FREE_TOML.read_text())
    data["codegen"]["real"] = real
    data["scenario"].update(fields)
    path = tmp_path / f"offset_free_{real}.toml"
    path.write_text(dump_toml(data))
    spec, scenario = load_spec(path), load_scenario(path)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    out = write_directory(render_files(tree, spec), tmp_path / f"c_{real}")
    return spec, scenario, solution, tree, load(out)


def member_sizes(directory: Path, name: str = "empc") -> dict[str, int]:
    """Return sizeof of every member of <name>_tables_t, as the host C compiler lays it out."""
    internal = (directory / f"{name}_internal.h").read_text()
    body = internal[internal.index("typedef struct {"):internal.index(f"}} {name}_tables_t;")]
    members = re.findall(r"\b(\w+)\[[^;]*;", re.sub(r"/\*.*?\*/", "", body, flags=re.S))
    program = directory / "sizes.c"
    program.write_text(f'#include <stdio.h>\n#include "{name}_internal.h"\nint main(void) {{\n'
                       + "".join(f'    printf("{m} %zu\\n", sizeof {name}_tables.{m});\n'
                                 for m in members) + "    return 0;\n}\n")
    exe = directory / "sizes"
    subprocess.run(["cc", "-std=c99", "-I", str(directory), str(program),
                    str(directory / f"{name}_data.c"), "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    return {member: int(size) for member, size in (line.split() for line in out.splitlines())}
