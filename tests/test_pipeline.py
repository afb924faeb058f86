"""The public one-call API: `empc_gen.generate` and `empc_gen.solve` at the top level."""

from __future__ import annotations

from pathlib import Path

import pytest

import empc_gen
from conftest import PAPER_TOML, dump_toml, paper_dict, solved, variant
from empc_gen.cli import main
from empc_gen.errors import EmpcError, SpecError


def test_generate_writes_what_the_cli_writes(tmp_path: Path) -> None:
    report = empc_gen.generate(PAPER_TOML, tmp_path / "api")
    assert main(["build", str(PAPER_TOML), "-o", str(tmp_path / "cli")]) == 0
    assert report.directory == tmp_path / "api"
    assert set(report.files) == {p.name for p in (tmp_path / "cli").iterdir()}
    for name in report.files:
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()
    assert report.report["regions"] == report.solution.n_regions == 1849  # 43 x 43 (paper)
    assert report.target["name"] == "host" and report.target["flash_bytes"] > 0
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
    stack = report.target["stack_bytes"]
    if stack is None:
        pytest.skip("the host compiler has no -fcallgraph-info")
    step = stack["functions"]["step"]
    subprocess.run(["cc", "-std=c99", "-O2", "-fstack-usage", "-I", str(tmp_path / "b"), "-c",
                    str(tmp_path / "b" / "empc.c"), "-o", str(tmp_path / "x.o")], check=True,
                   cwd=tmp_path)
    frames = {m.group(1): int(m.group(2)) for m in re.finditer(
        r":(\w+)\t(\d+)\t", (tmp_path / "x.su").read_text())}
    assert frames["empc_step"] <= step["bytes"] <= sum(frames.values())
    assert step["bytes"] > frames["empc_step"]          # it calls the evaluator
    assert "asinf" in step["plus_library"] and stack["functions"]["init"]["bytes"] <= 16


def test_header_states_what_was_measured_and_nothing_else_changes(tmp_path: Path) -> None:
    """The header's cost lines are report.json's figures; the C files and the rest of the
    header are those of a render without measurement."""
    import re

    from empc_gen.emit import render_files

    report = empc_gen.generate(PAPER_TOML, tmp_path / "b")
    plain = render_files(report.tree, report.spec)
    header = (tmp_path / "b" / "empc.h").read_text()
    for name in ("empc.c", "empc_data.c", "empc_internal.h", "empc.empc"):
        assert (tmp_path / "b" / name).read_bytes() == plain[name]
    cost = re.search(r"/\* ---- cost -+ \*/\n(.*?\*/\n)", header, flags=re.S)
    assert cost is not None
    unmeasured = plain["empc.h"].decode()
    assert header.replace(cost.group(1), "") == re.sub(
        r"(/\* ---- cost -+ \*/\n).*?\*/\n", r"\1", unmeasured, flags=re.S)
    frames = report.target["stack_bytes"]["functions"]
    stated = dict(re.findall(r"(\w+) (\d+)", re.search(r"stack, bytes: (.*)", header)[1]))
    assert {k: int(v) for k, v in stated.items()} == {k: v["bytes"] for k, v in frames.items()}
    assert "Not measured" in unmeasured and "stack, bytes" not in unmeasured


def test_generate_refuses_a_solution_of_another_spec(tmp_path: Path) -> None:
    spec, other = variant(), variant(check_points=6)
    with pytest.raises(EmpcError, match="not of this spec's mpQP"):
        empc_gen.generate(spec, tmp_path / "x", solution=solved(other))
    assert not (tmp_path / "x").exists()
    built = empc_gen.generate(spec, tmp_path / "y", solution=solved(spec))
    assert built.report["regions"] == 1849
