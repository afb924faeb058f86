"""What a sweep writes: sweep.json, sweep.csv, one plot per numeric field, the summary."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from empc_gen.sweep.fields import Vary, format_value, is_number
from empc_gen.sweep.rows import Row

CSV_COLUMNS = ("regions", "regions_per_problem", "parameters_per_problem", "laws",
               "solve_seconds", "holes", "coverage_seconds", "points", "not_located",
               "reference_failures", "worst_abs_error", "worst_rel_error", "overlaps",
               "thin_regions", "smallest_radius", "check_seconds")
TREE_COLUMNS = ("nodes", "depth", "table_bytes", "multiply_adds")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, tuple | list) and not all(is_number(v) for v in value):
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
        if not solved or not all(is_number(v) for v in vary.values):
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
