"""report.json: the typed report written and read back, field by field."""

from __future__ import annotations

import json

import pytest

from conftest import case, solved, variant
from empc_gen.emit import render
from empc_gen.errors import BuildError
from empc_gen.report import ControllerReport, MultiplyAdds, TableBytes, TargetReport
from empc_gen.spec import Outputs, RealType
from empc_gen.tree import build_tree


@pytest.mark.parametrize("codegen", [{}, case({"real": "fixed", "outputs": "first_move"},
                                              fast=False, id="fixed")])
def test_a_report_reads_back_as_it_was_written(codegen: dict[str, str]) -> None:
    spec = variant(codegen=codegen)
    report = render(build_tree(solved(spec), spec), spec).report
    back = ControllerReport.from_json(json.loads(report.dumps()))
    assert back == report
    assert (back.fixed is not None) == (spec.codegen.real == "fixed")
    data = json.loads(report.dumps())
    assert data["table_bytes_total"] == report.table_bytes.total
    assert "target" not in data                       # optional and unset: left out
    assert ("api_q" in data) == (back.fixed is not None)  # fixed-point fields at the top


def test_optional_fields_are_left_out_and_required_ones_are_not() -> None:
    bytes_ = TableBytes(theta_box=0, domain_rows=0, nodes=3, planes=4, laws=5, block_maps=6,
                        accel_bounds=7)
    target = TargetReport(name="host", cc="cc", cflags=("-O2",))
    report = ControllerReport(
        name="x", generator="g", real=RealType.FLOAT32, outputs=Outputs.FULL, n_theta=1,
        n_z=1, regions=1, laws=1, nodes=1, inner_nodes=0, planes=0, depth=0, blocks=1, tables=1,
        table_bytes=bytes_, worst_case_multiply_adds=MultiplyAdds(solve=1, step=1),
        step_libm_calls=(), status_codes={"OK": 0}, n_ref=1, horizon_s=1.0,
        velocity_gain_s=1.0, measurement_delay_ticks=0, rate_hz=50.0, disturbance=None,
        target=target)
    data = report.to_json()
    assert data["disturbance"] is None and data["table_bytes_total"] == 25
    assert "fixed_point" not in data["table_bytes"] and "sizes" not in data["target"]


@pytest.mark.parametrize(("path", "value", "words"), [
    (("regions",), "1849", "regions: expected an integer"),
    (("real",), "float16", "real: unknown value 'float16'"),
    (("table_bytes", "laws"), None, "table_bytes.laws: expected an integer"),
    (("worst_case_multiply_adds",), [1, 2], "worst_case_multiply_adds: expected an object"),
    (("status_codes",), None, "status_codes: expected an object"),
])
def test_a_report_that_is_not_one_is_refused_naming_the_field(
        path: tuple[str, ...], value: object, words: str) -> None:
    spec = variant()
    text = render(build_tree(solved(spec), spec), spec).report.dumps()
    data = json.loads(text)
    where = data
    for key in path[:-1]:
        where = where[key]
    where[path[-1]] = value
    with pytest.raises(BuildError, match=f"not a report empc-gen wrote .{words}"):
        ControllerReport.from_json(data)
    data = json.loads(text)
    del data["n_z"]
    with pytest.raises(BuildError, match="n_z: missing"):
        ControllerReport.from_json(data)
