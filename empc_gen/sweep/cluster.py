"""The sweep's combinations in Dask worker processes: a local cluster, or a scheduler."""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from empc_gen.errors import EmpcError
from empc_gen.sweep.fields import Combination
from empc_gen.sweep.rows import DEFAULT_POINTS, Row, _Partial, compute_row

Progress = Callable[[str], None]
INSTALL_HINT = ("empc-gen sweep needs Dask's distributed scheduler: "
                "pip install 'empc-gen[sweep]' (or pip install 'dask[distributed]')")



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
