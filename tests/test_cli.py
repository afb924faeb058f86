"""The CLI: `empc-gen info`, and user mistakes as one line on stderr with exit code 2."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import PAPER_TOML, REPO, case, dump_toml, paper_dict
from empc_gen.cli import main


def test_info_prints_dimensions_weights_and_conditioning(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(PAPER_TOML)]) == 0
    out = capsys.readouterr().out
    assert "theta in R^12" in out and "z     in R^6" in out and "constraints: 20" in out
    assert "P = (2.0, 2.0)" in out and "R = (2.0, 2.0)" in out
    assert "min = (-3.0, -3.0)" in out
    assert "condition number" in out


def test_info_matrices(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(PAPER_TOML), "--matrices"]) == 0
    out = capsys.readouterr().out
    for name in ("H =", "F =", "A =", "b =", "B ="):
        assert name in out
    assert "-0. " not in out


def test_bad_spec_gives_one_line_and_exit_2(tmp_path: Path) -> None:
    data = paper_dict()
    data["mpc"]["horizon_s"] = -1.0
    spec = tmp_path / "bad.toml"
    spec.write_text(dump_toml(data))
    proc = subprocess.run([sys.executable, "-m", "empc_gen", "info", str(spec)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "[mpc] horizon_s" in lines[0] and "-1.0" in lines[0]
    assert "Traceback" not in proc.stderr


def test_missing_spec_file_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["info", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).with_name("empc-gen")
    proc = subprocess.run([str(exe), "info", str(REPO / "examples" / "paper.toml")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "theta in R^12" in proc.stdout


def test_solve_prints_summary_and_progress(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", str(PAPER_TOML)]) == 0
    captured = capsys.readouterr()
    assert "regions: 1849 (43 x 43 over 2 block(s), 1 distinct problem(s) solved)" in captured.out
    assert "distinct laws: 43" in captured.out
    assert "problem 1/1: 3 variables, 3 parameters, 10 constraints" in captured.err


def test_verify_passes_on_the_paper(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", str(PAPER_TOML), "-n", "200"]) == 0
    out = capsys.readouterr().out
    assert "points: 400, not located: 0" in out
    assert "0 hole(s)" in out and "verify: OK" in out


def test_verify_refuses_bad_point_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", str(PAPER_TOML), "-n", "0"]) == 2
    assert "--points" in capsys.readouterr().err


def test_build_writes_the_controller_and_inspect_reads_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ctl"
    assert main(["build", str(PAPER_TOML), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert f"tree: {report['nodes']} nodes, {report['planes']} planes" in printed
    assert f"tables {report['table_bytes_total']} bytes (float32, outputs full)" in printed
    assert sorted(p.name for p in out.iterdir()) == [
        "empc.c", "empc.empc", "empc.h", "empc_cost.h", "empc_data.c", "empc_internal.h",
        "report.json"]
    assert main(["inspect", str(out / "empc.empc")]) == 0
    assert "1849 regions" in capsys.readouterr().out
    # A second build into the same directory is refused before any work, nothing changes.
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["build", str(PAPER_TOML), "-o", str(out)]) == 2
    assert "not an empty directory" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_inspect_refuses_a_corrupted_file(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.empc"
    bad.write_bytes(b"EMPC" + b"\0" * 40)
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.empc" in err and "not a valid .empc file" in err and "Traceback" not in err


def test_force_replaces_an_existing_build_whole(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ctl"
    out.mkdir()
    (out / "stale.txt").write_text("from an older build")
    assert main(["build", str(PAPER_TOML), "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["build", str(PAPER_TOML), "-o", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "empc.c", "empc.empc", "empc.h", "empc_cost.h", "empc_data.c", "empc_internal.h",
        "report.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ctl"]   # no staging left behind


ARM = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                         reason="needs arm-none-eabi-gcc")


@ARM
def test_build_for_a_target_records_flags_sizes_and_instructions(tmp_path: Path) -> None:
    out = tmp_path / "m4f"
    assert main(["build", str(PAPER_TOML), "-o", str(out), "--target", "cortex-m4f"]) == 0
    target = json.loads((out / "report.json").read_text())["target"]
    assert target["name"] == "cortex-m4f" and "-mfloat-abi=hard" in target["cflags"]
    sizes = target["sizes"]["total"]
    assert target["flash_bytes"] == sizes["text"] + sizes["rodata"] + sizes["data"] > 5000
    assert sizes["data"] == sizes["bss"] == 0
    assert target["float_helpers"] and set(target["undefined_symbols"]) <= {
        "sinf", "cosf", "sincosf", "asinf", "atanf", "sqrtf", "memset", "memcpy"}
    assert target["instructions"]["step_worst"] > target["instructions"]["solve_worst"] > 100


@ARM
@pytest.mark.slow
def test_fixed_build_for_cortex_m0plus_needs_no_float_data_or_bss(tmp_path: Path) -> None:
    out = tmp_path / "m0"
    assert main(["build", str(REPO / "examples" / "paper_fixed.toml"), "-o", str(out),
                 "--target", "cortex-m0plus"]) == 0
    target = json.loads((out / "report.json").read_text())["target"]
    assert "-mcpu=cortex-m0plus" in target["cflags"] and "-Werror" in target["cflags"]
    sizes = target["sizes"]["total"]
    assert sizes["data"] == sizes["bss"] == 0 and sizes["rodata"] > 1000
    assert target["float_helpers"] == []
    assert set(target["undefined_symbols"]) <= {"memcpy", "memset"}   # as documented
    assert target["instructions"]["step_worst"] > 1000


@ARM
@pytest.mark.parametrize(("budget", "target", "words"), [
    # Above the tables' lower bound (3,256 bytes: laws and 3 per inner node), below the
    # flash (7,920): refused after the compile, by the measured size.
    case({"max_flash_bytes": 6000}, "cortex-m4f", ["max_flash_bytes = 6000 exceeded",
                                                   "cortex-m4f", "rodata"],
         fast=False, id="flash-cortex-m4f"),
    # Below the laws alone: refused before the tree grows, whatever the target.
    case({"max_flash_bytes": 1000}, "host", ["max_flash_bytes = 1000 exceeded by the search "
                                             "tables alone", "43 laws"],
         fast=True, id="flash-host"),
    case({"max_instructions": 100}, "cortex-m0plus", ["max_instructions = 100 exceeded",
                                                      "cortex-m0plus"],
         fast=False, id="instructions-cortex-m0plus"),
    case({"max_instructions": 100}, "host", ["max_instructions needs", "Cortex-M target"],
         fast=True, id="instructions-host"),
])
def test_exceeded_budget_is_one_line_and_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], budget: dict, target: str,
        words: list[str]) -> None:
    data = paper_dict()
    data["codegen"].update(budget)
    spec = tmp_path / "budget.toml"
    spec.write_text(dump_toml(data))
    out = tmp_path / "out"
    assert main(["build", str(spec), "-o", str(out), "--target", target]) == 2
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert message.startswith(f"empc-gen: error: {spec}: [codegen]")
    for word in words:
        assert word in message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["budget.toml"]


def test_out_of_memory_in_build_exits_3_and_writes_nothing(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    """A tree too large for the machine (the point sets of thin regions once grew to
    4 GiB in one clip) is a resource failure: one line, exit 3, no output directory."""
    from empc_gen import pipeline

    def exhausted(*args: object, **kwargs: object) -> None:
        raise MemoryError

    monkeypatch.setattr(pipeline, "build_tree", exhausted)
    out = tmp_path / "out"
    assert main(["build", str(PAPER_TOML), "-o", str(out)]) == 3
    err = capsys.readouterr().err
    assert "out of memory in `build`" in err and "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


CRAZYFLIE_TOML = REPO / "examples" / "crazyflie.toml"


def test_info_prints_the_largest_horizontal_box(capsys: pytest.CaptureFixture[str],
                                                tmp_path: Path) -> None:
    """The spec's own vertical range, then --vertical's; the printed h loads as the box."""
    import re
    import tomllib

    from empc_gen.spec import load_spec

    assert main(["info", str(CRAZYFLIE_TOML), "--vertical", "-4,4"]) == 0
    out = capsys.readouterr().out
    assert ("  xy box   largest horizontal box for z in [-4, 4] m/s^2 (NED): +-3.827 m/s^2 "
            "(limited by max_tilt_rad)\n") in out
    assert main(["info", str(CRAZYFLIE_TOML)]) == 0   # the example's own: -3.4, 3
    line = [row for row in capsys.readouterr().out.splitlines() if "xy box" in row]
    assert line == ["  xy box   largest horizontal box for z in [-3.4, 3] m/s^2 (NED): "
                    "+-4.486 m/s^2 (limited by max_tilt_rad)"]
    h = float(re.findall(r"\+-([0-9.]+)", line[0])[0])  # rounded down: it loads
    data = tomllib.loads(CRAZYFLIE_TOML.read_text())
    data["mpc"]["accel_min"], data["mpc"]["accel_max"] = [-h, -h, -3.4], [h, h, 3.0]
    (tmp_path / "cf.toml").write_text(dump_toml(data))
    assert load_spec(tmp_path / "cf.toml").mpc.accel_max == (h, h, 3.0)
    assert main(["info", str(PAPER_TOML)]) == 0
    assert "xy box" not in capsys.readouterr().out


@pytest.mark.parametrize(("value", "words"), [
    ("garbage", "two numbers"), ("-1", "two numbers"), ("-1,2,3", "two numbers"),
    ("-1,nan", "LO < 0 < HI"), ("1,3", "LO < 0 < HI"),
    ("-20,4", "thrust_max_n"), ("-1,9", "thrust_min_n")])
def test_info_vertical_refuses_a_bad_range(capsys: pytest.CaptureFixture[str], value: str,
                                           words: str) -> None:
    assert main(["info", str(CRAZYFLIE_TOML), "--vertical", value]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "--vertical" in lines[0] and words in lines[0]


def test_info_vertical_needs_a_3d_spec(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(PAPER_TOML), "--vertical=-4,4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--vertical needs the altitude in the law" in err[0]
