"""Generated C: strict compilers, reproducible bytes, read-only tables, prefixed symbols."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO, solved, variant
from empc_gen.emit import c_real, render_files
from empc_gen.errors import BuildError
from empc_gen.outdir import write_directory
from empc_gen.toolchain import STRICT_CFLAGS, header_declarations
from empc_gen.tree import build_tree

STRICT = list(STRICT_CFLAGS)
COMPILERS = [c for c in ("gcc", "clang") if shutil.which(c)]


def build_dir(tmp_path: Path, name: str = "empc", **codegen: str) -> Path:
    spec = variant(codegen=codegen, name=name)
    tmp_path.mkdir(parents=True, exist_ok=True)
    files = render_files(build_tree(solved(spec), spec), spec)
    return write_directory(files, tmp_path / name)


@pytest.mark.parametrize("real", ["float32", "fixed"])
def test_public_header_declares_the_api_and_nothing_internal(tmp_path: Path, real: str) -> None:
    """The issue's API, no more: the tables and tree encoding live in empc_internal.h."""
    out = build_dir(tmp_path, real=real)
    names = set(re.findall(r"\bempc_\w+", header_declarations(out / "empc.h")))
    api = {"empc_real_t", "empc_store_t", "empc_command_t", "empc_state_t", "empc_solve",
           "empc_init", "empc_step"}
    window = {"empc_segment_t", "empc_reference_window"}   # floating-point builds only
    assert names == (api if real == "fixed" else api | window)
    public = (out / "empc.h").read_text()
    internal = (out / "empc_internal.h").read_text()
    for symbol in ("empc_tables_t", "EMPC_IS_LEAF", "EMPC_N_NODES", "extern const"):
        assert symbol not in public and symbol in internal
    assert '#include "empc.h"' in internal
    for source in ("empc.c", "empc_data.c"):
        assert '#include "empc_internal.h"' in (out / source).read_text()


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("real", ["float32", "float64"])
@pytest.mark.parametrize("outputs", ["full", "first_move"])
def test_compiles_strictly_with_only_read_only_data(tmp_path: Path, compiler: str, real: str,
                                                    outputs: str) -> None:
    out = build_dir(tmp_path, real=real, outputs=outputs)
    assert sorted(p.name for p in out.iterdir()) == [
        "empc.c", "empc.empc", "empc.h", "empc_cost.h", "empc_data.c", "empc_internal.h",
        "report.json"]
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
    bodies = re.split(r"\n(?=(?:static )?\w+ empc_\w+\()", code)
    heads = 0
    for body in bodies:
        head = re.match(r"(?:static )?\w+ (empc_\w+)\(", body)
        if head:
            heads += 1
            assert f"{head.group(1)}(" not in body[head.end():], head.group(1)
    assert heads >= 6   # solve, init, step, reference_window and the helpers were all seen
    # No mutable file-scope object: every static variable is const (the tables live in
    # empc_data.c, the reference window's constants here).
    statics = re.findall(r"^static (?!inline\b)([^;{(]*?)(?:\[[^\]]*\])*\s*=", code, re.M)
    assert statics and all(decl.startswith("const ") for decl in statics), statics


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


def test_fixed_point_plan_refuses_a_tree_without_its_regions(tmp_path: Path) -> None:
    """A tree read back from its .empc file has no cells: the error bound needs them."""
    from empc_gen.tree import dumps, loads

    spec = variant(codegen={"real": "fixed"})
    tree = build_tree(solved(spec), spec)
    assert all(t.cells for t in tree.tables)
    with pytest.raises(BuildError, match="tree as build_tree made it"):
        render_files(loads(dumps(tree)), spec)


# --- the compile matrix: every kind of build, two compilers, two standards, strict ------
MATRIX_FLAGS = ["-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wshadow",
                "-Wcast-qual"]
MATRIX_BUILDS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "float32": ({}, {}), "float64": ({"real": "float64"}, {}),
    "fixed": ({"real": "fixed"}, {}), "first_move": ({"outputs": "first_move"}, {}),
    "offset_free": ({}, {"offset_free": True}),
    "offset_free_fixed": ({"real": "fixed"}, {"offset_free": True}),
    "offset_free_delay": ({"measurement_delay_ticks": 2}, {"offset_free": True}),
    # 500 Hz: the estimator's step 0.002 s needs Q32 to hold its 24 bits exactly
    "offset_free_fixed_500hz": ({"real": "fixed", "rate_hz": 500}, {"offset_free": True}),
    # a uniform box equal to the disturbance bound: no per-parameter bounds in the tables
    "offset_free_uniform_box": ({}, {"offset_free": True, "domain": {"theta_box": 2.5}}),
}


@pytest.fixture(scope="module")
def matrix_builds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import tomllib

    from conftest import dump_toml
    from empc_gen.spec import load_spec

    out = {}
    root = tmp_path_factory.mktemp("matrix")
    for key, (codegen, options) in MATRIX_BUILDS.items():
        source = REPO / "examples" / ("paper_offset_free.toml" if options else "paper.toml")
        data = tomllib.loads(source.read_text())
        data["codegen"].update(codegen)
        data["domain"].update(options.get("domain", {}))
        path = root / f"{key}.toml"
        path.write_text(dump_toml(data))
        spec = load_spec(path)
        solution = solved(spec)
        out[key] = write_directory(render_files(build_tree(solution, spec), spec),
                                   root / key)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("std", ["c99", "c11"])
def test_compile_matrix(matrix_builds: dict[str, Path], compiler: str, std: str) -> None:
    """gcc and clang, C99 and C11, -Wconversion -Wshadow -Wcast-qual: no warning at all."""
    for key, directory in matrix_builds.items():
        for source in ("empc.c", "empc_data.c"):
            proc = subprocess.run([compiler, f"-std={std}", *MATRIX_FLAGS, "-I", str(directory),
                                   "-c", str(directory / source), "-o", os.devnull],
                                  capture_output=True, text=True)
            assert proc.returncode == 0 and not proc.stderr, f"{key}/{source}: {proc.stderr}"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc is not installed")
def test_compile_matrix_arm(matrix_builds: dict[str, Path]) -> None:
    """Cortex-M4F (hard float) and Cortex-M0+ (soft float), the same strict flags."""
    arches = {"m4f": ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"],
              "m0plus": ["-mcpu=cortex-m0plus", "-mthumb", "-mfloat-abi=soft"]}
    for key, directory in matrix_builds.items():
        for arch, flags in arches.items():
            for source in ("empc.c", "empc_data.c"):
                proc = subprocess.run(["arm-none-eabi-gcc", "-std=c99", *flags, *MATRIX_FLAGS,
                                       "-I", str(directory), "-c", str(directory / source),
                                       "-o", os.devnull], capture_output=True, text=True)
                assert proc.returncode == 0 and not proc.stderr, (
                    f"{key}/{source} ({arch}): {proc.stderr}")


def test_fixed_point_conversion_helpers_for_every_format(tmp_path: Path) -> None:
    """The header's to_fixed / to_real for every q in [-8, 30] against the Python boundary
    (`empc_gen.build.to_fixed`), under UBSan: a negative q once shifted by a negative
    amount (1L << q), which is undefined."""
    from empc_gen.build import to_fixed

    out = build_dir(tmp_path, real="fixed", outputs="first_move")
    values = [0.0, 1.0, -1.0, 0.3, -2.75, 123.456, -4096.5, 1e6, -3e9, float("nan")]
    program = tmp_path / "conv.c"
    program.write_text(
        '#include <math.h>\n#include <stdio.h>\n#include "empc.h"\nint main(void) {\n'
        f"    const double x[] = {{ {', '.join(repr(v) if v == v else 'NAN' for v in values)} }};"
        "\n    int q, i;\n    for (q = -8; q <= 30; ++q) {\n"
        f"        for (i = 0; i < {len(values)}; ++i) {{\n"
        "            int32_t v = empc_to_fixed(x[i], q);\n"
        '            printf("%d %ld %.17g\\n", q, (long)v, empc_to_real(v, q));\n'
        "        }\n    }\n    return 0;\n}\n")
    exe = tmp_path / "conv"
    subprocess.run(["gcc", *STRICT, "-fsanitize=undefined", "-fno-sanitize-recover=all",
                    "-I", str(out), str(program), "-lm", "-o", str(exe)], check=True,
                   capture_output=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True,
                           text=True).stdout.splitlines()
    assert len(lines) == 39 * len(values)
    for index, line in enumerate(lines):
        q, integer, real = line.split()
        assert int(q) == index // len(values) - 8
        expected = int(to_fixed([values[index % len(values)]], int(q))[0])
        assert int(integer) == expected
        assert float(real) == expected * 2.0 ** -int(q)


def test_header_states_the_specs_constants(tmp_path: Path) -> None:
    """The rate, bounds, boxes and version integers of the header, compiled and printed,
    are the spec's values and empc_gen.version's."""
    from empc_gen.emit import render_files as render
    from empc_gen.spec import load_spec
    from empc_gen.version import VERSION

    data = (REPO / "examples" / "paper_offset_free.toml").read_text().replace(
        "theta_box = 1000.0", "theta_box = 1000.0\nrelative_box = 30.0").replace(
        "accel_min = [-3.0, -3.0]", "accel_min = [-3.0, -2.75]")
    (tmp_path / "spec.toml").write_text(data)
    spec = load_spec(tmp_path / "spec.toml")
    out = write_directory(render(build_tree(solved(spec), spec), spec), tmp_path / "out")
    names = ["RATE_HZ", "ACCEL_MIN_X_MPS2", "ACCEL_MIN_Y_MPS2", "ACCEL_MAX_X_MPS2",
             "ACCEL_MAX_Y_MPS2", "DISTURBANCE_BOUND_X_MPS2", "DISTURBANCE_BOUND_Y_MPS2",
             "THETA_BOX_M", "RELATIVE_BOX_M", "GENERATOR_VERSION_MAJOR",
             "GENERATOR_VERSION_MINOR", "GENERATOR_VERSION_PATCH"]
    program = tmp_path / "consts.c"
    program.write_text('#include <stdio.h>\n#include "empc.h"\n'
                       "typedef char rate_is_an_integer_expression["
                       "((int)EMPC_RATE_HZ == 50) ? 1 : -1];\nint main(void) {\n"
                       + "".join(f'    printf("%.17g\\n", (double)EMPC_{n});\n' for n in names)
                       + "    return 0;\n}\n")
    subprocess.run(["gcc", *STRICT, "-I", str(out), str(program), "-o", str(tmp_path / "c")],
                   check=True, capture_output=True)
    printed = [float(v) for v in subprocess.run([str(tmp_path / "c")], check=True,
                                                capture_output=True, text=True).stdout.split()]
    assert spec.disturbance is not None
    assert printed == [spec.codegen.rate_hz, *spec.mpc.accel_min[:1], spec.mpc.accel_min[1],
                       *spec.mpc.accel_max, *spec.disturbance.bound_mps2,
                       spec.domain.theta_box, 30.0, *VERSION]
