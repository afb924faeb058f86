"""The toolchain: compilers and flags, sizes, symbols and stack of objects with known answers."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from empc_gen import toolchain
from empc_gen.errors import BuildError

TOY = """
const unsigned char toy_table[100] = {1};
unsigned char toy_state[12] = {1};
unsigned char toy_scratch[40];
float sinf(float);
static int toy_helper(int x)
{
    volatile char buffer[256];
    buffer[x & 255] = (char)x;
    return buffer[(x + 1) & 255];
}
int toy_step(int x)
{
    return toy_helper(x) + toy_table[x & 63] + toy_state[0] + toy_scratch[1]
           + (int)sinf((float)x);
}
int toy_solve(int x)
{
    return x + 1;
}
"""


def _toy(tmp_path: Path) -> Path:
    (tmp_path / "toy.c").write_text(TOY)
    (tmp_path / "toy_data.c").write_text("const int toy_extra[3] = {1, 2, 3};\n")
    return tmp_path


def test_section_sizes_and_undefined_symbols_of_known_objects(tmp_path: Path) -> None:
    """100 bytes of const data, 12 of data, 40 of bss, 12 more const in the second object;
    only sinf is needed from elsewhere (toy_table and the rest are defined)."""
    objects = toolchain.compile_objects(_toy(tmp_path), "host", tmp_path / "o", name="toy")
    sizes = toolchain.section_sizes(objects, "host")
    assert sizes["toy.o"]["data"] == 12 and sizes["toy.o"]["bss"] == 40
    assert 100 <= sizes["toy.o"]["rodata"] < 100 + 16 and sizes["toy_data.o"]["rodata"] == 12
    assert sizes["total"]["rodata"] == sizes["toy.o"]["rodata"] + 12
    assert toolchain.undefined_symbols(objects, "host") == {"sinf"}
    assert toolchain.soft_float_helpers({"sinf", "memcpy"}) == {"sinf"}


def test_stack_usage_follows_the_call_graph(tmp_path: Path) -> None:
    """toy_step calls toy_helper (a 256-byte buffer): at least its frame, sinf outside."""
    stack = toolchain.stack_usage(_toy(tmp_path), "host", name="toy")
    if stack is None:
        pytest.skip("the host compiler has no -fcallgraph-info")
    step, solve = stack["functions"]["step"], stack["functions"]["solve"]
    assert step["bytes"] >= 256 > solve["bytes"]
    assert step["plus_library"] == ["sinf"] and solve["plus_library"] == []


def test_soft_float_helper_names() -> None:
    names = {"__aeabi_fadd", "__aeabi_dmul", "__aeabi_f2iz", "__aeabi_i2f", "__aeabi_ul2d",
             "__aeabi_cfcmple", "__addsf3", "__muldf3", "__ltsf2", "__fixsfsi", "__floatsisf",
             "__extendsfdf2", "__ieee754_sqrtf", "sinf", "atan2", "sqrt"}
    integer = {"__aeabi_idiv", "__aeabi_uidivmod", "__aeabi_lmul", "__aeabi_uldivmod",
               "__aeabi_memclr", "memcpy", "memset", "empc_tables", "empc_step"}
    assert toolchain.soft_float_helpers(names | integer) == names


def test_header_declarations_expand_the_size_macros(tmp_path: Path) -> None:
    header = tmp_path / "toy.h"
    header.write_text("#include <stdint.h>\n#define TOY_N 7\n/* a comment */\n"
                      "#ifndef TOY_NO_FLOAT_HELPERS\nstatic inline double toy_f(void);\n#endif\n"
                      "int toy_step(const int32_t x[TOY_N]);\n")
    text = toolchain.header_declarations(header)
    assert "int toy_step(const int32_t x[7]);" in text
    assert "comment" not in text and "toy_f" not in text and "TOY_N" not in text


def test_targets_flags_and_the_make_fragment() -> None:
    """Every target compiles strictly; the Cortex-M ones add their -m flags and sections,
    and the make fragment firmware/Makefile includes states exactly those flags."""
    for name, target in toolchain.TARGETS.items():
        assert set(toolchain.STRICT_CFLAGS) <= set(target.cflags)
        assert toolchain.get_target(name) is target
    m4 = toolchain.get_target("cortex-m4f")
    assert "-mfloat-abi=hard" in m4.arch_flags and "-ffunction-sections" in m4.cflags
    flags, libs = toolchain.link_flags("cortex-m0plus")
    assert "-Wl,--gc-sections" in flags and "-lm" in libs
    assert toolchain.link_flags("host") == ((), ("-lm",))
    fragment = toolchain.make_fragment()
    for name in ("cortex-m4f", "cortex-m0plus"):
        assert " ".join(toolchain.TARGETS[name].cflags) in fragment
    with pytest.raises(BuildError, match=r"unknown target 'cortex-m7'.*host"):
        toolchain.get_target("cortex-m7")


def test_a_missing_tool_is_one_line_naming_it() -> None:
    with pytest.raises(BuildError, match="no-such-cc: not found, needed for a test"):
        toolchain.run_tool(["no-such-cc", "--version"], "a test")
    if shutil.which("cc") is not None:
        with pytest.raises(BuildError, match=r"a failure: cc failed \(exit"):
            toolchain.run_tool(["cc", "-x", "c", "/dev/null", "-c", "-o", "/dev/null",
                                "-DX=", "-Werror", "-Wundef", "-include", "/nonexistent.h"],
                               "a failure")
