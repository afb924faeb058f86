"""`empc-gen sweep`: the FIELD=VALUES parser, the Dask sweep through the CLI, the bench specs."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from conftest import PAPER_TOML, dump_toml, load_bench, member_sizes, paper_dict
from empc_gen.cli import main
from empc_gen.errors import EmpcError
from empc_gen.explicit import solve
from empc_gen.formulate import formulate
from empc_gen.spec import parse_spec
from empc_gen.sweep import (
    KNOWN_FIELDS,
    apply,
    combination,
    combinations,
    compute_row,
    parse_varies,
    parse_vary,
    split_values,
)
from empc_gen.tree import load as load_tree

BENCH = load_bench("sweep")


# ----------------------------------------------------------------------------- parser


def test_split_values_keeps_lists_and_strings_whole() -> None:
    assert split_values("1, [1.0, 4.0],2") == ["1", "[1.0, 4.0]", "2"]
    assert split_values('"a,b",c') == ['"a,b"', "c"]
    assert split_values("[[1,2],[3]],4") == ["[[1,2],[3]]", "4"]


def test_every_spec_field_is_known() -> None:
    data = paper_dict()
    paths = {(key,) for key, value in data.items() if not isinstance(value, dict)}
    paths |= {(table, key) for table, values in data.items() if isinstance(values, dict)
              and table != "scenario" for key in values}
    paths |= {("domain", "relative_box"), ("codegen", "outputs"),
              ("codegen", "max_flash_bytes"), ("codegen", "max_instructions")}
    assert paths <= set(KNOWN_FIELDS)
    assert KNOWN_FIELDS[("mpc", "R")] == "pair" and KNOWN_FIELDS[("codegen", "real")] == "string"


def test_scalar_field() -> None:
    vary = parse_vary("mpc.check_points=3,5")
    assert vary.field.name == "mpc.check_points" and vary.field.kind == "integer"
    assert vary.values == (3, 5)
    assert parse_vary("domain.theta_box=10,1e5").values == (10, 1e5)
    assert parse_vary("domain.relative_box=30").values == (30,)  # optional, not in the base


def test_whole_list_field_takes_scalars_and_lists() -> None:
    vary = parse_vary("mpc.R=1, 2.5 ,[1.0,4.0]")
    assert vary.field.axis is None and vary.values == (1, 2.5, [1.0, 4.0])
    specs = [parse_spec(apply(paper_dict(), c.settings)) for c in combinations([vary])]
    assert [s.mpc.R for s in specs] == [(1.0, 1.0), (2.5, 2.5), (1.0, 4.0)]
    assert all(s.mpc.Q == (1.0, 1.0) for s in specs)


def test_per_axis_field_sets_one_axis() -> None:
    vary = parse_vary("mpc.accel_min.y=-1,-5")
    assert vary.field.name == "mpc.accel_min.y" and vary.field.axis == 1
    specs = [parse_spec(apply(paper_dict(), c.settings)) for c in combinations([vary])]
    assert [s.mpc.accel_min for s in specs] == [(-3.0, -1.0), (-3.0, -5.0)]
    x = combinations([parse_vary("mpc.R.x=4")])[0]
    assert parse_spec(apply(paper_dict(), x.settings)).mpc.R == (4.0, 2.0)


def test_string_field_takes_bare_words_and_toml_strings() -> None:
    assert parse_vary('codegen.real=float64,"fixed"').values == ("float64", "fixed")


def test_cartesian_product_in_option_order() -> None:
    combos = combinations(parse_varies(["mpc.check_points=3,5", "mpc.degree=3,4"]))
    assert [c.label for c in combos] == [
        "mpc.check_points=3 mpc.degree=3", "mpc.check_points=3 mpc.degree=4",
        "mpc.check_points=5 mpc.degree=3", "mpc.check_points=5 mpc.degree=4"]
    assert [c.index for c in combos] == [0, 1, 2, 3]
    assert combos[1].values == {"mpc.check_points": 3, "mpc.degree": 4}


@pytest.mark.parametrize("option, words", [
    ("mpc.nope=1", ["mpc.nope", "unknown field"]),
    ("scenario.duration_s=3", ["scenario.duration_s", "unknown field"]),
    ("mpc=1", ["'mpc'", "unknown field"]),
    ("mpc.R.w=1", ["mpc.R.w", ".w"]),
    ("mpc.degree.x=1", ["mpc.degree.x", "unknown field"]),
    ("mpc.check_points", ["FIELD=VALUES"]),
    ("=3", ["FIELD=VALUES"]),
    ("mpc.degree=", ["mpc.degree=", "no values"]),
    ("mpc.degree=4.5", ["mpc.degree=4.5", "'4.5'", "integer"]),
    ("mpc.degree=3,,5", ["mpc.degree=3,,5", "empty value"]),
    ("domain.theta_box=abc", ["domain.theta_box=abc", "'abc'", "not a TOML value"]),
    ("domain.theta_box=[1,2]", ["'[1,2]'", "expected a number"]),
    ("mpc.R=[1,2,3,4]", ["mpc.R=[1,2,3,4]", "'[1,2,3,4]'", "2 numbers"]),
    ("mpc.R=[1,2", ["'[1,2'", "not a TOML value"]),
    ("mpc.R.x=[1,2]", ["mpc.R.x", "expected a number"]),
    ("mpc.R=true", ["'true'", "number"]),
    ("codegen.real=3", ["codegen.real", "string"]),
])
def test_bad_option_names_it(option: str, words: list[str]) -> None:
    with pytest.raises(EmpcError) as info:
        parse_vary(option)
    message = str(info.value)
    for word in words:
        assert word in message, message


def test_field_varied_twice_is_refused() -> None:
    with pytest.raises(EmpcError, match=r"mpc\.R\.x.*already varied by --vary mpc\.R=1"):
        parse_varies(["mpc.R=1", "mpc.R.x=2"])
    with pytest.raises(EmpcError, match="already varied"):
        parse_varies(["mpc.degree=3", "mpc.degree=4"])
    assert len(parse_varies(["mpc.R.x=1", "mpc.R.y=2"])) == 2
    with pytest.raises(EmpcError, match="at least one"):
        parse_varies([])


# ----------------------------------------------------------------------------- the CLI


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """A LocalCluster of 2 single-threaded worker processes, shared by this module."""
    import distributed

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield str(cluster.scheduler_address)


def _rows(out: Path) -> list[dict[str, Any]]:
    return list(json.loads((out / "sweep.json").read_text())["rows"])


def _without_timings(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if not k.endswith("_seconds")}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


@pytest.mark.slow
def test_sweep_cli_on_its_own_local_cluster(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = main(["sweep", str(PAPER_TOML), "--vary", "mpc.check_points=3,5",
                 "--vary", "mpc.degree=3,4", "-o", str(out), "--workers", "2"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    rows = _rows(out)
    assert [r["label"] for r in rows] == [
        "mpc.check_points=3 mpc.degree=3", "mpc.check_points=3 mpc.degree=4",
        "mpc.check_points=5 mpc.degree=3", "mpc.check_points=5 mpc.degree=4"]
    assert all(r["ok"] and r["error"] is None for r in rows)
    paper = rows[3]  # the paper's own spec: 43 regions per axis, 1849 in all
    assert paper["regions"] == 1849 and paper["regions_per_problem"] == [43]
    assert paper["laws"] == 43 and paper["parameters_per_problem"] == [3]
    for row in rows:
        assert row["holes"] == 0 and row["points"] == 2000 and row["not_located"] == 0
        assert row["worst_rel_error"] <= 1e-8
    # A varied row is what a direct solve of that combination gives.
    data = paper_dict()
    data["mpc"] |= {"check_points": 3, "degree": 3}
    direct = solve(formulate(parse_spec(data)))
    assert rows[0]["regions"] == direct.n_regions and rows[0]["laws"] == direct.n_laws
    assert rows[0]["regions_per_problem"] == [len(s.regions) for s in direct.solutions]
    assert (out / "sweep.csv").read_text().count("\n") == 5
    assert {p.name for p in out.glob("*.png")} == {"sweep_mpc.check_points.png",
                                                  "sweep_mpc.degree.png"}
    assert "[4/4]" in captured.err and "1849" in captured.out
    assert "4/4 combination(s) solved" in captured.out


@pytest.mark.slow
def test_refused_combination_is_a_row_and_exit_1(tmp_path: Path, scheduler: str,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = main(["sweep", str(PAPER_TOML), "--vary", "mpc.check_points=1,4", "-o", str(out),
                 "--scheduler", scheduler])
    assert code == 1
    bad, good = _rows(out)
    assert not bad["ok"] and bad["regions"] is None
    assert bad["error"].startswith("SpecError: ") and "[mpc] check_points" in bad["error"]
    assert "mpc.check_points=1" in bad["error"]  # names the combination
    assert good["ok"] and good["error"] is None and good["regions"] > 0
    assert "SpecError" in capsys.readouterr().out


@pytest.mark.slow
def test_sweep_json_is_reproducible_and_build_writes_c(tmp_path: Path, scheduler: str) -> None:
    args = ["sweep", str(PAPER_TOML), "--vary", "mpc.R=1,[1.0,4.0]", "--build",
            "--scheduler", scheduler, "--points", "200"]
    assert main([*args, "-o", str(tmp_path / "a")]) == 0
    assert main([*args, "-o", str(tmp_path / "b")]) == 0
    first, second = (json.loads((tmp_path / d / "sweep.json").read_text()) for d in "ab")
    assert _without_timings(first) == _without_timings(second)
    assert first["vary"] == ["mpc.R=1,[1.0,4.0]"] and first["base_spec"] == str(PAPER_TOML)
    assert [r["values"] for r in first["rows"]] == [{"mpc.R": 1}, {"mpc.R": [1.0, 4.0]}]
    assert len(first["rows"][0]["regions_per_problem"]) == 1  # both axes the same problem
    assert len(first["rows"][1]["regions_per_problem"]) == 2  # R = [1, 4]: two problems
    for row in first["rows"]:
        # the row's figures against the build it wrote: its tree file and its C tables
        sub = tmp_path / "a" / row["tree"]["directory"]
        tree = load_tree(sub / "empc.empc")
        assert row["tree"]["nodes"] == sum(len(t.node_plane) for t in tree.tables)
        assert row["tree"]["depth"] == max(t.depth for t in tree.tables)
        assert row["tree"]["table_bytes"] == sum(member_sizes(sub).values())
        assert row["tree"]["multiply_adds"] > 0 and (sub / "empc.c").is_file()
    # The existing directory is refused without --force, replaced with it.
    assert main([*args, "-o", str(tmp_path / "a")]) == 2
    assert main([*args, "-o", str(tmp_path / "a"), "--force"]) == 0


def test_bad_base_spec_creates_nothing(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    data = paper_dict()
    data["mpc"]["degree"] = 1
    spec = tmp_path / "bad.toml"
    spec.write_text(dump_toml(data))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--vary", "mpc.check_points=3", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "[mpc] degree" in err
    assert main(["sweep", str(PAPER_TOML), "--vary", "mpc.nope=3", "-o", str(out)]) == 2
    assert "mpc.nope" in capsys.readouterr().err
    assert main(["sweep", str(PAPER_TOML), "--vary", "mpc.degree=3", "-o", str(out),
                 "--points", "1"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_without_dask_says_what_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    out = tmp_path / "out"
    assert main(["sweep", str(PAPER_TOML), "--vary", "mpc.degree=3", "-o", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "pip install" in lines[0] and "dask[distributed]" in lines[0]
    assert not out.exists()


def test_any_failure_is_a_row_not_a_crash(monkeypatch: pytest.MonkeyPatch) -> None:
    combo = combination({"mpc.check_points": 41})  # the validator's limit is 40
    row, files = compute_row(paper_dict(), combo, points=10)
    assert row.error is not None and row.error.startswith("SpecError: ") and files == {}
    assert not row.ok and row.status == "error"
    from empc_gen.sweep import rows

    def broken(*args: Any, **kwargs: Any) -> None:
        raise ZeroDivisionError("inside the check")

    monkeypatch.setattr(rows, "compare", broken)
    row, _ = compute_row(paper_dict(), combination({"mpc.degree": 3}), points=10)
    assert row.error == "ZeroDivisionError: inside the check"
    assert row.regions == 81 and row.holes == 0 and row.worst_rel_error is None  # kept


# ----------------------------------------------------------------------------- bench specs


@pytest.mark.slow
@pytest.mark.parametrize("name", BENCH.FAST)
def test_fast_bench_spec_solves_exactly(name: str) -> None:
    row, _ = compute_row(paper_dict(), combination(BENCH.SPECS[name]), points=2000)
    assert row.error is None, row.error
    assert row.holes == 0
    assert row.points == 2000 and row.not_located == 0 and row.reference_failures == 0
    assert row.overlaps == 0
    assert row.worst_rel_error is not None and row.worst_rel_error <= 1e-8
    assert row.ok


@pytest.mark.slow
def test_bench_builds_and_flies_a_sweep_spec() -> None:
    """bench/sweep.py's `build_and_fly` on `degree=6` (157 regions per axis): the tree it
    reports is `build_tree`'s, and the compiled C flies the paper's scenario with every
    tick OK, settling, within float32 rounding of the Python law."""
    from empc_gen.explicit import solve
    from empc_gen.formulate import formulate
    from empc_gen.spec import parse_spec
    from empc_gen.sweep import apply
    from empc_gen.tree import build_tree

    settings = BENCH.SPECS["degree=6"]
    got = BENCH.build_and_fly(paper_dict(), settings)
    assert "build_error" not in got, got.get("build_error")
    spec = parse_spec(apply(paper_dict(), combination(settings).settings), source="degree=6")
    tree = build_tree(solve(formulate(spec)), spec)
    assert got["tree"]["nodes"] == sum(len(t.node_plane) for t in tree.tables)
    assert got["tree"]["depth"] == max(t.depth for t in tree.tables)
    flight = got["flight"]
    assert flight["status_counts"] == {"0": flight["ticks"]} and flight["ticks"] == 1601
    assert flight["settle_time_s"] is not None and flight["final_error_m"] < 0.05
    assert flight["max_c_python_accel_diff_mps2"] < 1e-3


def test_a_3d_base_spec_is_varied_per_axis_and_whole() -> None:
    """z is an axis like x and y: FIELD.z replaces the third entry, a number the whole list
    (three entries), and the row solves the 3-D problem (x and y share one block)."""
    from conftest import helix_dict

    base = helix_dict()
    data = apply(base, combination({"mpc.R.z": 0.25, "mpc.Q": 30.0}).settings)
    assert data["mpc"]["R"] == [0.5, 0.5, 0.25] and data["mpc"]["Q"] == [30.0] * 3
    row, _ = compute_row(base, combination({"mpc.R.z": 0.25}), points=20)
    assert row.ok and len(row.regions_per_problem) == 2, row.error
    with pytest.raises(EmpcError, match=r"mpc.R.z: the base spec has no per-axis list mpc.R"):
        apply(paper_dict(), combination({"mpc.R.z": 1.0}).settings)
