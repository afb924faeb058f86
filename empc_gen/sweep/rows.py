"""One row of a sweep: a combination validated, solved, certified, checked (and built).

`compute_row` runs the pipeline's own stages (`empc_gen.pipeline.solve_spec`,
`build_tables`, `empc_gen.emit.render`) and the checks of `empc_gen.verify`, and never
raises: a failure is the row's ``error``, with what was measured before it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from empc_gen import pipeline
from empc_gen.coverage import facet_holes
from empc_gen.emit import render, report_files
from empc_gen.spec import parse_spec
from empc_gen.sweep.fields import Combination, apply
from empc_gen.verify import compare, realistic_thetas, uniform_thetas

ERROR_LIMIT = 1e-8          # worst relative error a row may have and pass
DEFAULT_POINTS = 2000



@dataclass(frozen=True)
class TreeReport:
    """The search tree and C tables of a combination (from report.json of its build)."""

    nodes: int
    depth: int
    table_bytes: int
    multiply_adds: int      # worst case per step
    directory: str          # the combination's subdirectory of the sweep's output


@dataclass(frozen=True)
class Row:
    """What one combination gave; every field is JSON-serialisable (`to_json`).

    A row with ``error`` set failed there: the fields before the failure are filled in,
    the rest are None. Fields ending in ``_seconds`` are timings (the only fields that
    differ between two runs of the same sweep); ``row_seconds`` is the whole row's.
    """

    index: int
    label: str
    values: dict[str, Any]
    error: str | None = None
    regions: int | None = None
    regions_per_problem: tuple[int, ...] = ()
    parameters_per_problem: tuple[int, ...] = ()
    laws: int | None = None
    solve_seconds: float | None = None
    problem_solve_seconds: tuple[float, ...] = ()
    holes: int | None = None
    coverage_seconds: float | None = None
    points: int | None = None
    not_located: int | None = None
    reference_failures: int | None = None
    worst_abs_error: float | None = None
    worst_rel_error: float | None = None
    overlaps: int | None = None
    thin_regions: tuple[int, ...] = ()
    smallest_radius: tuple[float, ...] = ()
    check_seconds: float | None = None
    tree: TreeReport | None = None
    row_seconds: float | None = None

    @property
    def ok(self) -> bool:
        """Return whether it solved with no hole, no overlap, every point located, <= 1e-8."""
        return (self.error is None and self.holes == 0 and self.not_located == 0
                and self.overlaps == 0
                and self.worst_rel_error is not None and self.worst_rel_error <= ERROR_LIMIT)

    @property
    def status(self) -> str:
        """"ok", "error" or what failed."""
        if self.error is not None:
            return "error"
        if self.ok:
            return "ok"
        failed = []
        if self.holes:
            failed.append("holes")
        if self.not_located:
            failed.append("not located")
        if self.overlaps:
            failed.append("overlaps")
        if self.worst_rel_error is None or self.worst_rel_error > ERROR_LIMIT:
            failed.append("error > 1e-8")
        return "FAILED: " + ", ".join(failed)

    def to_json(self) -> dict[str, Any]:
        """Return the row as plain JSON types (tuples as lists), with ``ok``."""
        out = dataclasses.asdict(self)
        out["ok"] = self.ok
        return out


class _Partial:
    """A row being filled in, so that a failure keeps what was measured before it."""

    def __init__(self, combo: Combination) -> None:
        self.fields: dict[str, Any] = {"index": combo.index, "label": combo.label,
                                       "values": combo.values}

    def row(self, error: str | None = None) -> Row:
        return Row(error=error, **self.fields)


def compute_row(base: Mapping[str, Any], combo: Combination, *, source: str = "<spec>",
                points: int = DEFAULT_POINTS, seed: int = 0,
                build: bool = False) -> tuple[Row, dict[str, bytes]]:
    """Validate, solve, certify, check (and build) one combination; never raises.

    Parameters
    ----------
    base : mapping
        The base spec's TOML document.
    combo : Combination
        The fields to set on it.
    source : str
        The base spec's path, for error messages (the combination is appended).
    points : int
        Points compared with DAQP: ``points // 2`` uniform in the domain, the rest
        realistic (`empc_gen.verify`).
    seed : int
        Seed of the points (the same for every combination).
    build : bool
        Also build the search tree and the C files.

    Returns
    -------
    (Row, dict)
        The row, and with ``build`` the C files of the combination by name (else empty).
        Any exception becomes ``Row.error`` (its type and message).
    """
    partial = _Partial(combo)
    files: dict[str, bytes] = {}
    begin = time.perf_counter()
    try:
        spec = parse_spec(apply(base, combo.settings), source=f"{source} [{combo.label}]")
        start = time.perf_counter()
        solution = pipeline.solve_spec(spec)
        mpqp, problems = solution.mpqp, solution.solutions
        partial.fields |= {
            "solve_seconds": time.perf_counter() - start,
            "regions": solution.n_regions, "laws": solution.n_laws,
            "regions_per_problem": tuple(len(s.regions) for s in problems),
            "parameters_per_problem": tuple(s.problem.n_theta for s in problems),
            "problem_solve_seconds": tuple(s.stats.seconds for s in problems),
            "thin_regions": tuple(s.stats.thin_regions for s in problems),
            "smallest_radius": tuple(s.stats.smallest_radius for s in problems),
        }
        start = time.perf_counter()
        holes = sum(len(facet_holes(s.regions, s.problem.G, s.problem.g, s.tol))
                    for s in problems)
        partial.fields |= {"holes": holes, "coverage_seconds": time.perf_counter() - start}
        start = time.perf_counter()
        rng = np.random.default_rng(seed)
        thetas = np.vstack([uniform_thetas(mpqp, points // 2, rng, spec),
                            realistic_thetas(spec, mpqp, points - points // 2, rng)])
        check = compare(solution, thetas)
        partial.fields |= {"points": check.points, "not_located": check.not_located,
                           "reference_failures": check.reference_failures,
                           "worst_abs_error": check.worst_abs_error,
                           "worst_rel_error": check.worst_rel_error,
                           "overlaps": check.overlaps,
                           "check_seconds": time.perf_counter() - start}
        if build:  # the pipeline's stages, as empc-gen build runs them (no target measured)
            tree, plan = pipeline.build_tables(spec, solution)
            rendered = render(tree, spec, plan=plan)
            files = rendered.files | report_files(rendered.report)
            info = rendered.report
            partial.fields["tree"] = TreeReport(
                nodes=info.nodes, depth=info.depth, table_bytes=info.table_bytes_total,
                multiply_adds=info.worst_case_multiply_adds.step,
                directory=combo.directory)
    except Exception as exc:
        partial.fields["row_seconds"] = time.perf_counter() - begin
        return partial.row(error=f"{type(exc).__name__}: {exc}"), {}
    partial.fields["row_seconds"] = time.perf_counter() - begin
    return partial.row(), files
