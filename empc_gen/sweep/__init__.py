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
search tree and its report (`empc_gen.emit.render`, as ``empc-gen build``).
Combinations run in Dask worker processes (`empc_gen.sweep.cluster.run`): a local
cluster by default, or an existing scheduler. Rows come back in combination order
whatever the completion order.

Modules by job: `fields` (the options, values and combinations), `rows` (one row),
`cluster` (Dask), `output` (the files and the summary table); `sweep` runs them all.
"""

from __future__ import annotations

import os
import shutil
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from empc_gen.errors import BuildError, EmpcError
from empc_gen.outdir import install_directory, require_fresh_directory, staging_directory
from empc_gen.spec import load_spec
from empc_gen.sweep.cluster import Progress, require_dask, run
from empc_gen.sweep.fields import (
    KNOWN_FIELDS,
    Combination,
    Field,
    Vary,
    apply,
    combination,
    combinations,
    format_value,
    parse_field,
    parse_value,
    parse_varies,
    parse_vary,
    split_values,
)
from empc_gen.sweep.output import table, to_csv, to_json, write_outputs
from empc_gen.sweep.rows import DEFAULT_POINTS, ERROR_LIMIT, Row, TreeReport, compute_row

__all__ = [
    "DEFAULT_POINTS",
    "ERROR_LIMIT",
    "KNOWN_FIELDS",
    "Combination",
    "Field",
    "Row",
    "TreeReport",
    "Vary",
    "apply",
    "combination",
    "combinations",
    "compute_row",
    "format_value",
    "load_base",
    "parse_field",
    "parse_value",
    "parse_varies",
    "parse_vary",
    "require_dask",
    "run",
    "split_values",
    "sweep",
    "table",
    "to_csv",
    "to_json",
    "write_outputs",
]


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
