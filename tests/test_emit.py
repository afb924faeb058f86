"""Generated C: strict compilers, reproducible bytes, read-only tables, prefixed symbols."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, variant
from empc_gen.emit import c_real, render_files, write_directory
from empc_gen.errors import BuildError
from empc_gen.formulate import formulate
from empc_gen.solve import solve
from empc_gen.tree import build_tree

STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
COMPILERS = [c for c in ("gcc", "clang") if shutil.which(c)]


def build_dir(tmp_path: Path, name: str = "empc", **codegen: str) -> Path:
    spec = variant(codegen=codegen, name=name)
    tmp_path.mkdir(parents=True, exist_ok=True)
    files = render_files(build_tree(solve(formulate(spec)), spec), spec)
    return write_directory(files, tmp_path / name)


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("real", ["float32", "float64"])
@pytest.mark.parametrize("outputs", ["full", "first_move"])
def test_compiles_strictly_with_only_read_only_data(tmp_path: Path, compiler: str, real: str,
                                                    outputs: str) -> None:
    out = build_dir(tmp_path, real=real, outputs=outputs)
    assert sorted(p.name for p in out.iterdir()) == [
        "empc.c", "empc.empc", "empc.h", "empc_data.c", "report.json"]
    for source in ("empc.c", "empc_data.c"):
        obj = out / source.replace(".c", ".o")
        subprocess.run([compiler, *STRICT, "-c", str(out / source), "-o", str(obj)],
                       check=True, capture_output=True, text=True)
        sections = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True,
                                  check=True).stdout
        for section in (".data", ".bss"):
            match = re.search(rf"^{re.escape(section)}\s+(\d+)", sections, re.M)
            assert match is None or int(match.group(1)) == 0, sections
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout.split()
        libm = {"sin", "cos", "sincos", "sqrt", "asin", "atan"}  # gcc fuses sin+cos
        allowed = {"U", "empc_tables"} | libm | {f + "f" for f in libm}
        assert set(undefined) <= allowed, undefined   # no malloc, no stdio
        defined = subprocess.run(["nm", "-g", "--defined-only", str(obj)], capture_output=True,
                                 text=True, check=True).stdout.split()[2::3]
        assert all(symbol.startswith("empc_") for symbol in defined), defined


def test_same_spec_gives_identical_bytes(tmp_path: Path) -> None:
    first = build_dir(tmp_path / "a")
    second = build_dir(tmp_path / "b")
    for path in first.iterdir():
        assert path.read_bytes() == (second / path.name).read_bytes(), path.name


def test_no_recursion_and_no_dynamic_memory(tmp_path: Path) -> None:
    out = build_dir(tmp_path)
    code = (out / "empc.c").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|fopen)\b", code)
    bodies = re.split(r"\n(?=(?:static )?(?:int|empc_\w+|int16_t|int32_t) empc_\w+\()", code)
    for body in bodies:
        head = re.match(r"(?:static )?\w+ (empc_\w+)\(", body)
        if head:
            assert f"{head.group(1)}(" not in body[head.end():], head.group(1)
    assert "static const" not in code or "empc_tables" in code


def test_table_literals_are_exact(tmp_path: Path) -> None:
    out = build_dir(tmp_path)
    data = (out / "empc_data.c").read_text()
    literals = re.findall(r"-?\d+\.\d*(?:e[+-]?\d+)?f|-?\d+e[+-]?\d+f", data)
    assert literals
    for text in literals:
        value = np.float32(float(text[:-1]))
        assert c_real(float(value), "float32") == text
    assert c_real(3.0, "float32") == "3.0f" and c_real(0.1, "float64") == "0.1"
    with pytest.raises(BuildError, match="non-finite"):
        c_real(float("nan"), "float32")


def test_report_states_sizes_and_targets(tmp_path: Path) -> None:
    full = json.loads((build_dir(tmp_path / "f") / "report.json").read_text())
    first = json.loads((build_dir(tmp_path / "m", outputs="first_move") / "report.json")
                       .read_text())
    assert full["regions"] == 1849 and full["laws"] == 43
    assert full["table_bytes_total"] == sum(full["table_bytes"].values())
    assert full["table_bytes_total"] <= 6 * 1024          # issue target, full Lambda2 law
    assert first["table_bytes_total"] <= 2 * 1024         # issue target, first move only
    macs = full["worst_case_multiply_adds"]
    assert macs["step"] == macs["solve"] > 0  # the first move is rows of the same law


def test_two_prefixed_controllers_link_into_one_binary(tmp_path: Path) -> None:
    a, b = build_dir(tmp_path, "ctl_a"), build_dir(tmp_path, "ctl_b")
    exe = tmp_path / "both"
    subprocess.run(["gcc", *STRICT, "-I", str(a), "-I", str(b),
                    str(REPO / "tests" / "c" / "two_controllers.c"), str(a / "ctl_a.c"),
                    str(a / "ctl_a_data.c"), str(b / "ctl_b.c"), str(b / "ctl_b_data.c"),
                    "-lm", "-o", str(exe)], check=True, capture_output=True)
    status_a, status_b, z_a, z_b = subprocess.run([str(exe)], capture_output=True, text=True,
                                                  check=True).stdout.split()
    assert (status_a, status_b) == ("0", "0") and z_a == z_b


def test_output_directory_is_never_clobbered_or_half_written(tmp_path: Path) -> None:
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    with pytest.raises(BuildError, match="not an empty directory"):
        write_directory({"a.c": b"x"}, target)
    assert [p.name for p in target.iterdir()] == ["keep.txt"]
    with pytest.raises(BuildError, match="parent directory"):
        write_directory({"a.c": b"x"}, tmp_path / "missing" / "out")
    assert not (tmp_path / "missing").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_fixed_point_needs_the_solution_for_its_bound(tmp_path: Path) -> None:
    spec = variant(codegen={"real": "fixed"})
    tree = build_tree(solve(formulate(spec)), spec)
    with pytest.raises(BuildError, match="fixed-point build needs the solution"):
        render_files(tree, spec)
