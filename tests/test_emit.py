"""Generated C: strict compilers, reproducible bytes, read-only tables, prefixed symbols."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import case, solved, variant
from empc_gen.emit import c_real, render_files
from empc_gen.errors import BuildError
from empc_gen.layout import layout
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


@pytest.mark.parametrize("real", ["float32", case("fixed", fast=False)])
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
@pytest.mark.parametrize("real", ["float32", case("float64", fast=False)])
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
    """Every plane and law literal of empc_data.c, read by Python's float, is the float32
    of the layout's float64 table, bit for bit (and c_real writes what it is given)."""
    spec = variant(name="empc")
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path / "empc")
    data = (out / "empc_data.c").read_text()
    lay = layout(tree)
    for block, values in (("planes", lay.planes), ("laws", lay.laws)):
        text = data[data.index(f"/* {block} */"):]
        text = text[:text.index("\n    },\n")]
        literals = re.findall(r"-?\d+\.\d*(?:e[+-]?\d+)?f|-?\d+e[+-]?\d+f", text)
        written = np.array([float(t[:-1]) for t in literals], dtype=np.float32)
        expected = np.asarray(values, dtype=float).ravel().astype(np.float32)
        assert written.tobytes() == expected.tobytes(), block
    assert c_real(3.0, "float32") == "3.0f" and c_real(0.1, "float64") == "0.1"
    assert c_real(0.1, "float32") == "0.100000001f"   # float32(0.1), 9 significant digits
    with pytest.raises(BuildError, match="non-finite"):
        c_real(float("nan"), "float32")


def test_report_states_sizes_and_targets(tmp_path: Path) -> None:
    full = json.loads((build_dir(tmp_path / "f") / "report.json").read_text())
    first = json.loads((build_dir(tmp_path / "m", outputs="first_move") / "report.json")
                       .read_text())
    assert full["regions"] == 1849 and full["laws"] == 43
    assert full["table_bytes_total"] <= 6 * 1024          # issue target, full Lambda2 law
    assert first["table_bytes_total"] <= 2 * 1024         # issue target, first move only


COUNTING = """#include "empc_internal.h"
#undef EMPC_LOAD
static long counted;    /* table entries loaded (gcc: constants are not) */
#define EMPC_LOAD(x) ((void)(counted += !__builtin_constant_p(x)), (empc_real_t)(x))
#include "empc.c"
long empc_counted(void);
long empc_counted(void) { return counted; }
"""


def test_worst_case_multiply_adds_are_what_the_c_does_on_its_longest_walks(
        tmp_path: Path) -> None:
    """The float64 evaluator compiled with every table load counted. Each multiply is a
    table entry times a value, so solve's multiplies are its loads less those that add
    (each walk's plane offsets, each law row's constant, the domain rows' bounds and the
    clamp's four bounds): at the tree's deepest walks they are the report's worst case,
    and at no theta more; step, which evaluates only the first-move rows, no more either."""
    import importlib.util

    from cffi import FFI

    from empc_gen.mcu.walks import deepest_thetas
    from empc_gen.verify import realistic_thetas

    spec = variant(codegen={"real": "float64"})
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path / "empc")
    macs = json.loads((out / "report.json").read_text())["worst_case_multiply_adds"]
    (out / "counting.c").write_text(COUNTING)
    ffi = FFI()
    ffi.cdef("int empc_solve(const double theta[12], double z[6]); long empc_counted(void);")
    ffi.set_source("_counting", "int empc_solve(const double *, double *);"
                   "long empc_counted(void);", sources=[str(out / "counting.c"),
                                                        str(out / "empc_data.c")],
                   include_dirs=[str(out)], libraries=["m"])
    library = ffi.compile(tmpdir=str(tmp_path / "ffi"))
    module_spec = importlib.util.spec_from_file_location("_counting", library)
    assert module_spec is not None and module_spec.loader is not None
    counting = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(counting)
    lib = counting.lib
    n_rows = sum(len(b.out_index) for b in tree.blocks)

    def multiplies(theta: np.ndarray) -> int:
        tests = sum(tree.tables[b.table].walk(b.to_reduced @ theta[b.theta_index])[1]
                    for b in tree.blocks)
        before = lib.empc_counted()
        z = ffi.new("double[6]")
        assert lib.empc_solve(ffi.new("double[12]", list(theta)), z) == 0
        return int(lib.empc_counted() - before) - tests - n_rows - len(tree.d) - 4

    deepest = [multiplies(theta) for theta in deepest_thetas(tree, limit=4)]
    assert max(deepest) == macs["solve"] and macs["step"] <= macs["solve"]
    rng = np.random.default_rng(3)
    for theta in realistic_thetas(spec, solved(spec).mpqp, 200, rng):
        assert multiplies(theta) <= macs["solve"]


def test_body_rates_left_false_change_no_byte_and_true_adds_the_field() -> None:
    """``[codegen] body_rates = false`` renders the same files as a spec without the field
    (the spec hash too); ``true`` adds ``body_rate[3]`` to the command and its computation
    to the step, and changes the hash."""
    plain, off, on = (variant(), variant(codegen={"body_rates": False}),
                      variant(codegen={"body_rates": True}))
    tree = build_tree(solved(plain), plain)
    files = {name: render_files(tree, spec) for name, spec in
             (("plain", plain), ("off", off), ("on", on))}
    assert files["off"] == files["plain"]
    header, source = files["on"]["empc.h"].decode(), files["on"]["empc.c"].decode()
    assert "body_rate[3];" in header and "body_rate" not in files["plain"]["empc.h"].decode()
    assert "command->body_rate[2] =" in source
    assert "body_rate" not in files["plain"]["empc.c"].decode()
    assert "RATE_REAL" in source and "RATE_REAL" not in files["plain"]["empc.c"].decode()
    hashes = {name: re.findall(r'SPEC_HASH "([0-9a-f]+)"', f["empc.h"].decode())[0]
              for name, f in files.items()}
    assert hashes["off"] == hashes["plain"] != hashes["on"]
