"""The public one-call API: `empc_gen.generate` and `empc_gen.solve` at the top level."""

from __future__ import annotations

from pathlib import Path

import pytest

import empc_gen
from conftest import PAPER_TOML, dump_toml, paper_dict, solved, variant
from empc_gen.cli import main
from empc_gen.errors import EmpcError, SpecError
from empc_gen.report import read_report


def test_generate_writes_what_the_cli_writes(tmp_path: Path) -> None:
    report = empc_gen.generate(PAPER_TOML, tmp_path / "api")
    assert main(["build", str(PAPER_TOML), "-o", str(tmp_path / "cli")]) == 0
    assert report.directory == tmp_path / "api"
    assert set(report.files) == {p.name for p in (tmp_path / "cli").iterdir()}
    for name in report.files:
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()
    assert report.report.regions == report.solution.n_regions == 1849  # 43 x 43 (paper)
    assert report.target.name == "host" and report.target.flash_bytes
    assert read_report(tmp_path / "cli") == report.report
    assert report.tree.n_theta == 12 and report.spec.name == "empc"


def test_top_level_solve_is_the_explicit_solver(tmp_path: Path) -> None:
    spec = empc_gen.load_spec(PAPER_TOML)
    solution = empc_gen.solve(empc_gen.formulate(spec))
    assert isinstance(solution, empc_gen.Solution) and solution.n_regions == 1849
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = empc_gen.nothing  # type: ignore[attr-defined]


def test_generate_refuses_and_loses_nothing(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    with pytest.raises(EmpcError, match="taken: exists and is not an empty directory"):
        empc_gen.generate(PAPER_TOML, taken)
    assert [p.name for p in taken.iterdir()] == ["keep.txt"]
    data = paper_dict()
    data["mpc"]["degree"] = 1
    bad = tmp_path / "bad.toml"
    bad.write_text(dump_toml(data))
    with pytest.raises(SpecError, match=r"\[mpc\] degree"):
        empc_gen.generate(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "taken"]


def test_stack_bytes_follow_the_call_graph(tmp_path: Path) -> None:
    """report.json's stack of step: its own frame at least, all frames at most (.su)."""
    import re
    import subprocess

    report = empc_gen.generate(PAPER_TOML, tmp_path / "b")
    stack = report.target.stack_bytes
    if stack is None:
        pytest.skip("the host compiler has no -fcallgraph-info")
    step = stack.functions["step"]
    subprocess.run(["cc", "-std=c99", "-O2", "-fstack-usage", "-I", str(tmp_path / "b"), "-c",
                    str(tmp_path / "b" / "empc.c"), "-o", str(tmp_path / "x.o")], check=True,
                   cwd=tmp_path)
    frames = {m.group(1): int(m.group(2)) for m in re.finditer(
        r":(\w+)\t(\d+)\t", (tmp_path / "x.su").read_text())}
    assert frames["empc_step"] <= step.bytes <= sum(frames.values())
    assert step.bytes > frames["empc_step"]          # it calls the evaluator
    assert "asinf" in step.plus_library and stack.functions["init"].bytes <= 16


def test_cost_header_states_what_was_measured_and_nothing_else_changes(
        tmp_path: Path) -> None:
    """Every file but the cost header and report.json is that of a render without a
    measurement; the cost header's macros, compiled, are the sizes `size -A` gives the
    objects and the stack of report.json (which the call-graph test checks)."""
    import re
    import subprocess

    from empc_gen.emit import render_files

    report = empc_gen.generate(PAPER_TOML, tmp_path / "b")
    plain = render_files(report.tree, report.spec)
    for name in ("empc.h", "empc.c", "empc_data.c", "empc_internal.h", "empc.empc"):
        assert (tmp_path / "b" / name).read_bytes() == plain[name]
    assert "Not measured" in plain["empc_cost.h"].decode()
    assert "EMPC_COST_FLASH_BYTES" not in plain["empc_cost.h"].decode()
    measured = (tmp_path / "b" / "empc_cost.h").read_text()
    assert measured != plain["empc_cost.h"].decode()
    program = tmp_path / "cost.c"
    program.write_text('#include <stdio.h>\n#include "empc_cost.h"\nint main(void) {\n'
                       '    printf("%d %d %d\\n", EMPC_COST_FLASH_BYTES, EMPC_COST_RAM_BYTES,'
                       ' EMPC_COST_STACK_STEP_BYTES);\n    return 0;\n}\n')
    subprocess.run(["cc", "-std=c99", "-I", str(tmp_path / "b"), str(program), "-o",
                    str(tmp_path / "cost")], check=True)
    flash, ram, stack = map(int, subprocess.run([str(tmp_path / "cost")], check=True,
                                                capture_output=True, text=True).stdout.split())
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for source in ("empc.c", "empc_data.c"):
        obj = tmp_path / source.replace(".c", ".o")
        subprocess.run(["cc", *report.target.cflags, "-I", str(tmp_path / "b"), "-c",
                        str(tmp_path / "b" / source), "-o", str(obj)], check=True)
        table = subprocess.run(["size", "-A", str(obj)], check=True, capture_output=True,
                               text=True).stdout
        for section, size in re.findall(r"^\.(text|rodata|data|bss)\S*\s+(\d+)", table, re.M):
            sizes[section] += int(size)
    assert flash == sizes["text"] + sizes["rodata"] + sizes["data"]
    assert ram == sizes["data"] + sizes["bss"]
    assert report.target.stack_bytes is not None
    assert stack == report.target.stack_bytes.functions["step"].bytes


def test_generate_refuses_a_solution_of_another_spec(tmp_path: Path) -> None:
    spec, other = variant(), variant(check_points=6)
    with pytest.raises(EmpcError, match="not of this spec's mpQP"):
        empc_gen.generate(spec, tmp_path / "x", solution=solved(other))
    assert not (tmp_path / "x").exists()
    built = empc_gen.generate(spec, tmp_path / "y", solution=solved(spec))
    assert built.report.regions == 1849
