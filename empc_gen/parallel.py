"""Independent jobs of the offline stages on several processes: `map_jobs`.

The distinct block problems of a solve (a 3-D spec has two: x and y share one, z has its
own) and their tables are independent, so they run side by side, one process each, up to
the machine's cores. Each job's result is what it would be alone: the order of the
results is the order of the jobs, and nothing is shared, so the output does not depend
on how many processes ran. Worker processes are forked (the jobs' inputs are not pickled
on the way in; their results are, on the way back); where fork is not available, or one
process is enough, the jobs run here, one after the other.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")

# Problems with fewer reduced parameters solve (and grow their trees) in about a second:
# forking would cost more than it saves.
PARALLEL_MIN_PARAMETERS = 6
_JOBS: list[Callable[[], Any]] = []  # the forked workers read their job from here


def _run(index: int) -> Any:
    return _JOBS[index]()


def workers() -> int:
    """Return how many processes the offline stages may use (``EMPC_GEN_WORKERS``, or the cores)."""
    given = os.environ.get("EMPC_GEN_WORKERS")
    if given is not None and given.strip().isdigit() and int(given) >= 1:
        return int(given)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def side_by_side(n_thetas: Sequence[int]) -> bool:
    """Return whether problems of these reduced parameter counts run side by side.

    More than one problem, more than one process, and one of them large enough
    (`PARALLEL_MIN_PARAMETERS`) that forking saves more than it costs.
    """
    return (len(n_thetas) > 1 and workers() > 1
            and max(n_thetas) >= PARALLEL_MIN_PARAMETERS)


def map_jobs(jobs: Sequence[Callable[[], T]], *, worth_it: bool = True) -> list[T]:
    """Return ``[job() for job in jobs]``, run on up to `workers` processes.

    ``worth_it`` false (small jobs, where forking costs more than it saves) runs them here.
    An exception in a job is raised here, as it would be alone.
    """
    n = min(len(jobs), workers())
    if n <= 1 or not worth_it or "fork" not in multiprocessing.get_all_start_methods():
        return [job() for job in jobs]
    global _JOBS
    _JOBS = list(jobs)
    try:
        with ProcessPoolExecutor(max_workers=n,
                                 mp_context=multiprocessing.get_context("fork")) as pool:
            return list(pool.map(_run, range(len(jobs))))
    finally:
        _JOBS = []
