"""Sweep specs: solve, check and (optionally) build every combination of varied fields.

``empc-gen sweep SPEC --vary FIELD=VALUES ...`` takes the Cartesian product of the
``--vary`` options over the base spec's TOML document. A FIELD is a dotted path such as
``mpc.check_points`` or ``domain.theta_box``; a per-axis list field (``mpc.R``,
``mpc.accel_min``...) is varied whole (``mpc.R=1,2`` sets both axes; a value may also be
a TOML list, ``mpc.R=[1.0,4.0],2``) or per axis (``mpc.R.x=1,2``). VALUES are
comma-separated TOML values. Each combination is validated by `empc_gen.spec.parse_spec`;
one that the validator refuses, or that fails anywhere later, is a row with its error.

Per combination (`compute_row`): regions and distinct laws, reduced parameters and
solve time per distinct block problem, the exact coverage certificate of
`empc_gen.coverage.facet_holes` run afresh without the solver's hints, and the worst
error of `Solution.evaluate` against DAQP (an exact dual active-set QP solver) at
points half uniform in the domain, half at realistic operating points; optionally the
search tree and its report (`empc_gen.emit.render_files`, as ``empc-gen build``).
Combinations run in Dask worker processes (`run`): a local cluster by default, or an
existing scheduler. Rows come back in combination order whatever the completion order.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import enum
import io
import itertools
import json
import logging
import math
import os
import re
import shutil
import time
import tomllib
import types
import typing
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen import pipeline
from empc_gen.coverage import facet_holes
from empc_gen.emit import render, report_files
from empc_gen.errors import BuildError, EmpcError
from empc_gen.outdir import install_directory, require_fresh_directory, staging_directory
from empc_gen.spec import N_AXES, Spec, load_spec, parse_spec
from empc_gen.verify import compare, realistic_thetas, uniform_thetas

Progress = Callable[[str], None]
AXIS_NAMES = ("x", "y")
ERROR_LIMIT = 1e-8          # worst relative error a row may have and pass
DEFAULT_POINTS = 2000
INSTALL_HINT = ("empc-gen sweep needs Dask's distributed scheduler: "
                "pip install 'empc-gen[sweep]' (or pip install 'dask[distributed]')")



# --------------------------------------------------------------------------- fields


@dataclass(frozen=True)
class Field:
    """A dotted path into the spec's TOML document.

    Attributes
    ----------
    path : tuple of str
        Keys from the document's top, e.g. ``("mpc", "R")``.
    kind : str
        "number", "integer", "string" or "pair" (a per-axis list of numbers).
    axis : int or None
        For a pair varied per axis (``mpc.R.x``), the axis; None for the whole field.
    """

    path: tuple[str, ...]
    kind: str
    axis: int | None = None

    @property
    def name(self) -> str:
        """The field as written on the command line."""
        suffix = "" if self.axis is None else f".{AXIS_NAMES[self.axis]}"
        return ".".join(self.path) + suffix


def _kind(hint: Any) -> str | None:
    """Map a spec dataclass field's type to a Field kind."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _kind(args[0]) if len(args) == 1 else None
    if (typing.get_origin(hint) is typing.Literal or hint is str
            or (isinstance(hint, type) and issubclass(hint, enum.StrEnum))):
        return "string"
    if hint is float:
        return "number"
    if hint is int:
        return "integer"
    if typing.get_origin(hint) is tuple and len(typing.get_args(hint)) == N_AXES:
        return "pair"
    return None


def _known_fields() -> dict[tuple[str, ...], str]:
    """Every field a spec has, by path, with its kind.

    Derived from `empc_gen.spec.Spec`: each field holding a dataclass is a TOML table
    whose keys are that dataclass's fields; the others (but ``source``, which says where
    the spec came from) are top-level keys.
    """
    out: dict[tuple[str, ...], str] = {}
    for top, hint in typing.get_type_hints(Spec).items():
        if dataclasses.is_dataclass(hint):
            for key, inner in typing.get_type_hints(hint).items():
                kind = _kind(inner)
                if kind is not None:
                    out[(top, key)] = kind
        elif top != "source" and (kind := _kind(hint)) is not None:
            out[(top,)] = kind
    return out


KNOWN_FIELDS = _known_fields()


def parse_field(text: str) -> Field:
    """Return the Field a dotted path names; `EmpcError` naming it when there is none."""
    parts = tuple(text.strip().split("."))
    kind = KNOWN_FIELDS.get(parts)
    if kind is not None:
        return Field(path=parts, kind=kind)
    if len(parts) > 1 and KNOWN_FIELDS.get(parts[:-1]) == "pair":
        if parts[-1] in AXIS_NAMES:
            return Field(path=parts[:-1], kind="pair", axis=AXIS_NAMES.index(parts[-1]))
        raise EmpcError(f"--vary {text}: {'.'.join(parts[:-1])} is a per-axis list; "
                        f"vary it whole or per axis with .x or .y, not .{parts[-1]}")
    known = ", ".join(".".join(p) for p in KNOWN_FIELDS)
    raise EmpcError(f"--vary {text}: unknown field path {text!r}; known fields: {known} "
                    f"(per-axis lists also as FIELD.x, FIELD.y)")


# --------------------------------------------------------------------------- values


def split_values(text: str) -> list[str]:
    """Split comma-separated values at the top level (not inside [...] or quotes)."""
    items, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return [item.strip() for item in items]


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_value(field: Field, value: Any) -> str | None:
    """Return what is wrong with a value for a field (None: it is the right shape)."""
    if field.kind == "pair" and field.axis is None:
        if isinstance(value, list):
            if len(value) != N_AXES or not all(_is_number(v) for v in value):
                return f"expected a number or a list of {N_AXES} numbers (x, y)"
            return None
        return None if _is_number(value) else f"expected a number or a list of {N_AXES} numbers"
    if field.kind in ("pair", "number"):
        return None if _is_number(value) else "expected a number"
    if field.kind == "integer":
        return (None if isinstance(value, int) and not isinstance(value, bool)
                else "expected an integer")
    return None if isinstance(value, str) else "expected a string"


def parse_value(field: Field, item: str, option: str) -> Any:
    """Parse one TOML value for a field; `EmpcError` naming the option and the value."""
    if not item:
        raise EmpcError(f"--vary {option}: empty value (values are comma-separated)")
    try:
        value = tomllib.loads(f"v = {item}\n")["v"]
    except tomllib.TOMLDecodeError:
        if field.kind == "string" and re.fullmatch(r"[A-Za-z0-9_.+-]+", item):
            value = item  # a bare word for a string field
        else:
            raise EmpcError(f"--vary {option}: bad value {item!r}: not a TOML value") from None
    problem = _check_value(field, value)
    if problem is not None:
        raise EmpcError(f"--vary {option}: bad value {item!r} for {field.name}: {problem}")
    return value


@dataclass(frozen=True)
class Vary:
    """One ``--vary FIELD=VALUES`` option, parsed."""

    field: Field
    values: tuple[Any, ...]
    option: str


def parse_vary(option: str) -> Vary:
    """Parse ``FIELD=VALUES``; `EmpcError` naming the option on bad input."""
    name, sep, text = option.partition("=")
    if not sep or not name.strip():
        raise EmpcError(f"--vary {option}: expected FIELD=VALUES, e.g. mpc.check_points=3,5")
    field = parse_field(name)
    if not text.strip():
        raise EmpcError(f"--vary {option}: no values after '='")
    values = tuple(parse_value(field, item, option) for item in split_values(text))
    return Vary(field=field, values=values, option=option)


def parse_varies(options: Sequence[str]) -> list[Vary]:
    """Parse every option and refuse a field varied twice (or whole and per axis)."""
    if not options:
        raise EmpcError("sweep: give at least one --vary FIELD=VALUES")
    varies = [parse_vary(option) for option in options]
    for a, b in itertools.combinations(varies, 2):
        if a.field.path == b.field.path and (a.field.axis is None or b.field.axis is None
                                             or a.field.axis == b.field.axis):
            raise EmpcError(f"--vary {b.option}: {b.field.name} is already varied by "
                            f"--vary {a.option}")
    return varies


def format_value(value: Any) -> str:
    """Write a value compactly for labels and tables (TOML-like)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return str(value)


# --------------------------------------------------------------------------- combinations


@dataclass(frozen=True)
class Combination:
    """One point of the sweep: a value for each varied field, in option order."""

    index: int
    settings: tuple[tuple[Field, Any], ...]

    @property
    def label(self) -> str:
        """E.g. ``mpc.check_points=3 mpc.degree=4``."""
        return " ".join(f"{f.name}={format_value(v)}" for f, v in self.settings) or "base"

    @property
    def values(self) -> dict[str, Any]:
        """The varied values by field name."""
        return {f.name: v for f, v in self.settings}

    @property
    def directory(self) -> str:
        """A file-system-safe subdirectory name for this combination's build."""
        slug = re.sub(r"[^A-Za-z0-9._=+-]+", "_", self.label).strip("_")
        return f"{self.index + 1:03d}_{slug}"[:120]


def combinations(varies: Sequence[Vary]) -> list[Combination]:
    """Return the Cartesian product of the options, the first option varying slowest."""
    product = itertools.product(*[[(v.field, value) for value in v.values] for v in varies])
    return [Combination(index=i, settings=tuple(settings)) for i, settings in enumerate(product)]


def combination(settings: Mapping[str, Any], index: int = 0) -> Combination:
    """Return a Combination from ``{field path: value}`` (values already parsed)."""
    out = []
    for name, value in settings.items():
        field = parse_field(name)
        problem = _check_value(field, value)
        if problem is not None:
            raise EmpcError(f"{name}={value!r}: {problem}")
        out.append((field, value))
    return Combination(index=index, settings=tuple(out))


def apply(base: Mapping[str, Any], settings: Iterable[tuple[Field, Any]]) -> dict[str, Any]:
    """Return a deep copy of the TOML document with each field set."""
    data = copy.deepcopy(dict(base))
    for field, value in settings:
        table = data
        for key in field.path[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise EmpcError(f"{field.name}: {key} is not a table in the base spec")
        key = field.path[-1]
        if field.kind != "pair":
            table[key] = copy.deepcopy(value)
        elif field.axis is None:
            table[key] = list(value) if isinstance(value, list) else [value] * N_AXES
        else:
            current = table.get(key)
            if not isinstance(current, list) or len(current) != N_AXES:
                raise EmpcError(f"{field.name}: the base spec has no {N_AXES}-axis list "
                                f"{'.'.join(field.path)}")
            table[key] = [value if axis == field.axis else item
                          for axis, item in enumerate(current)]
    return data


# --------------------------------------------------------------------------- one row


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


# --------------------------------------------------------------------------- the sweep


def require_dask() -> Any:
    """Return the `distributed` module, or raise `EmpcError` saying what to install."""
    try:
        import distributed
    except ImportError:
        raise EmpcError(INSTALL_HINT) from None
    return distributed


def _progress_line(done: int, total: int, row: Row) -> str:
    head = f"[{done}/{total}] {row.label}: "
    took = f" after {row.row_seconds:.2f} s" if row.row_seconds is not None else ""
    if row.error is not None:
        return head + f"error{took}: {row.error}"
    return head + f"{row.regions} regions, solved in {row.solve_seconds:.2f} s, {row.status}"


def run(base: Mapping[str, Any], combos: Sequence[Combination], *, source: str = "<spec>",
        points: int = DEFAULT_POINTS, seed: int = 0, build: bool = False,
        scheduler: str | None = None, workers: int | None = None,
        progress: Progress | None = None) -> list[tuple[Row, dict[str, bytes]]]:
    """Compute every combination's row in Dask worker processes; return them in order.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler (its workers need empc_gen installed); by
        default a `distributed.LocalCluster` of ``workers`` single-threaded processes
        (default: one per core, at most one per combination) runs for the sweep only.
    progress : callable, optional
        Receives a line as each combination finishes.
    """
    distributed = require_dask()
    cluster = None
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=15)
        except (OSError, TimeoutError, ValueError) as exc:
            raise EmpcError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        n_workers = workers or max(1, min(len(combos), os.cpu_count() or 1))
        with warnings.catch_warnings():  # the scheduler's HTTP port: any free one will do
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
    results: list[tuple[Row, dict[str, bytes]] | None] = [None] * len(combos)
    try:
        futures = {client.submit(compute_row, base, combo, source=source, points=points,
                                 seed=seed, build=build, pure=False): combo
                   for combo in combos}
        for done, future in enumerate(distributed.as_completed(list(futures)), start=1):
            combo = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # the worker died, or the task could not run
                result = (_Partial(combo).row(error=f"{type(exc).__name__}: {exc}"), {})
            results[combo.index] = result
            if progress is not None:
                progress(_progress_line(done, len(combos), result[0]))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return [r for r in results if r is not None]


# --------------------------------------------------------------------------- outputs


CSV_COLUMNS = ("regions", "regions_per_problem", "parameters_per_problem", "laws",
               "solve_seconds", "holes", "coverage_seconds", "points", "not_located",
               "reference_failures", "worst_abs_error", "worst_rel_error", "overlaps",
               "thin_regions", "smallest_radius", "check_seconds")
TREE_COLUMNS = ("nodes", "depth", "table_bytes", "multiply_adds")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, tuple | list) and not all(_is_number(v) for v in value):
        return format_value(list(value))
    if isinstance(value, tuple | list):
        return " ".join(format_value(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return format_value(value)


def to_csv(rows: Sequence[Row], varies: Sequence[Vary]) -> str:
    """Return the rows as CSV: index, the varied fields, the measurements, status, error."""
    names = [v.field.name for v in varies]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["index", *names, *CSV_COLUMNS, *TREE_COLUMNS, "status", "error"])
    for row in rows:
        tree = [getattr(row.tree, key) if row.tree else None for key in TREE_COLUMNS]
        writer.writerow([row.index, *[_cell(row.values[n]) for n in names],
                         *[_cell(getattr(row, key)) for key in CSV_COLUMNS],
                         *[_cell(v) for v in tree], row.status, row.error or ""])
    return out.getvalue()


def to_json(rows: Sequence[Row], varies: Sequence[Vary], *, spec_path: str, points: int,
            seed: int, build: bool) -> str:
    """Return sweep.json: the base spec, the options, and every row."""
    document = {"base_spec": spec_path, "vary": [v.option for v in varies],
                "fields": [v.field.name for v in varies], "points": points, "seed": seed,
                "build": build, "ok": all(r.ok for r in rows),
                "rows": [r.to_json() for r in rows]}
    return json.dumps(document, indent=2, sort_keys=True) + "\n"


def plot(rows: Sequence[Row], varies: Sequence[Vary], out: Path) -> list[Path]:
    """Write one PNG per numeric varied field: regions and solve time against it.

    Where other fields are varied too, each combination of their values is one line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    written = []
    solved = [r for r in rows if r.error is None and r.regions is not None]
    for vary in varies:
        name = vary.field.name
        if not solved or not all(_is_number(v) for v in vary.values):
            continue
        series: dict[str, list[Row]] = {}
        for row in solved:
            rest = " ".join(f"{k}={format_value(v)}" for k, v in row.values.items() if k != name)
            series.setdefault(rest, []).append(row)
        fig, (ax_r, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
        for rest, members in series.items():
            members = sorted(members, key=lambda r: float(r.values[name]))
            x = [float(r.values[name]) for r in members]
            ax_r.plot(x, [r.regions for r in members], "o-", label=rest or None)
            ax_t.plot(x, [r.solve_seconds for r in members], "o-", label=rest or None)
        xs = [float(v) for v in vary.values]
        for ax in (ax_r, ax_t):
            ax.set_yscale("log")
            if min(xs) > 0 and max(xs) / min(xs) >= 20:
                ax.set_xscale("log")
            ax.grid(True, which="both", lw=0.3)
        if vary.field.kind == "integer":
            ax_t.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax_r.set(ylabel="regions (all blocks)", title=f"Sweep over {name}")
        ax_t.set(ylabel="solve time (s)", xlabel=name)
        if len(series) > 1:
            ax_r.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"sweep_{name}.png"
        fig.savefig(path, dpi=110, metadata={"Software": None})
        plt.close(fig)
        written.append(path)
    return written


def write_outputs(out: Path, results: Sequence[tuple[Row, dict[str, bytes]]],
                  varies: Sequence[Vary], *, spec_path: str, points: int, seed: int,
                  build: bool) -> list[Path]:
    """Write sweep.json, sweep.csv, the plots and each built combination's C files."""
    rows = [row for row, _ in results]
    written = [out / "sweep.json", out / "sweep.csv"]
    written[0].write_text(to_json(rows, varies, spec_path=spec_path, points=points, seed=seed,
                                  build=build))
    written[1].write_text(to_csv(rows, varies))
    written += plot(rows, varies, out)
    for row, files in results:
        if row.tree is not None and files:
            sub = out / row.tree.directory
            sub.mkdir()
            for name, data in files.items():
                (sub / name).write_bytes(data)
            written.append(sub)
    return written


def _fmt(value: float | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def table(rows: Sequence[Row]) -> str:
    """Return the summary table printed at the end of a sweep (errors listed below it)."""
    has_tree = any(r.tree is not None for r in rows)
    width = max([len("combination"), *(len(r.label) for r in rows)])
    head = (f"{'#':>3}  {'combination':<{width}}  {'regions':>8}  {'per problem':>12}  "
            f"{'laws':>5}  {'solve s':>8}  {'holes':>5}  {'worst err':>9}")
    if has_tree:
        head += f"  {'nodes':>6}  {'depth':>5}  {'bytes':>7}  {'MACs':>5}"
    lines = [head + "  status", "-" * (len(head) + 8)]
    for r in rows:
        per = "x".join(str(n) for n in r.regions_per_problem) or "-"
        line = (f"{r.index + 1:>3}  {r.label:<{width}}  {_fmt(r.regions, 'd'):>8}  "
                f"{per:>12}  {_fmt(r.laws, 'd'):>5}  {_fmt(r.solve_seconds, '.3f'):>8}  "
                f"{_fmt(r.holes, 'd'):>5}  {_fmt(r.worst_rel_error, '.1e'):>9}")
        if has_tree:
            t = r.tree
            line += (f"  {_fmt(t.nodes if t else None, 'd'):>6}  "
                     f"{_fmt(t.depth if t else None, 'd'):>5}  "
                     f"{_fmt(t.table_bytes if t else None, 'd'):>7}  "
                     f"{_fmt(t.multiply_adds if t else None, 'd'):>5}")
        lines.append(f"{line}  {r.status}")
    errors = [r for r in rows if r.error is not None]
    if errors:
        lines.append("")
        lines += [f"{r.index + 1:>3}  {r.label}: {r.error}" for r in errors]
    ok = sum(r.ok for r in rows)
    lines.append("")
    lines.append(f"{ok}/{len(rows)} combination(s) solved with no holes and errors <= 1e-8")
    return "\n".join(lines)


def load_base(path: str | Path) -> dict[str, Any]:
    """Read the base spec's TOML document, refusing it (`SpecError`) if it is not valid."""
    load_spec(path)  # one-line refusals naming the file and the field
    return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def sweep(spec_path: str | Path, options: Sequence[str], output: str | Path, *,
          force: bool = False, build: bool = False, scheduler: str | None = None,
          workers: int | None = None, points: int = DEFAULT_POINTS, seed: int = 0,
          progress: Progress | None = None) -> tuple[list[Row], Path]:
    """Run a whole sweep and write its output directory; return the rows and the directory.

    Every input is checked before any work (the base spec, the options, the output
    path, Dask), so a bad one raises `EmpcError` and leaves nothing behind. The outputs
    are written into a temporary sibling of ``output`` and renamed into place:
    sweep.json, sweep.csv, ``sweep_<field>.png`` per numeric field and, with ``build``,
    one subdirectory of C files per solved combination.
    """
    base = load_base(spec_path)
    varies = parse_varies(options)
    if points < 2:
        raise EmpcError(f"--points must be >= 2, got {points}")
    if workers is not None and workers < 1:
        raise EmpcError(f"--workers must be >= 1, got {workers}")
    target = require_fresh_directory(output, force=force)
    require_dask()
    combos = combinations(varies)
    if scheduler is None and workers is None:
        workers = max(1, min(len(combos), os.cpu_count() or 1))
    if progress is not None:
        where = scheduler or f"a local cluster of {workers} worker process(es)"
        progress(f"sweep: {len(combos)} combination(s) of {', '.join(v.field.name for v in varies)}"
                 f" on {where}")
    results = run(base, combos, source=str(spec_path), points=points, seed=seed, build=build,
                  scheduler=scheduler, workers=workers, progress=progress)
    staging = staging_directory(target)
    try:
        write_outputs(staging, results, varies, spec_path=str(spec_path), points=points,
                      seed=seed, build=build)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise BuildError(f"{target}: cannot write ({exc.strerror})") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    install_directory(staging, target)
    return [row for row, _ in results], target
