"""empc_gen.parallel: jobs side by side give what they give one after the other."""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest

from empc_gen import parallel


def _square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x + os.getpid() * 0


def test_results_come_in_the_jobs_order(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EMPC_GEN_WORKERS", "2")
    jobs = [functools.partial(_square, x) for x in range(7)]
    assert parallel.map_jobs(jobs) == [x * x for x in range(7)]
    assert parallel.map_jobs(jobs, worth_it=False) == [x * x for x in range(7)]


def test_a_job_s_error_is_raised_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EMPC_GEN_WORKERS", "2")
    with pytest.raises(ValueError, match="negative: -3"):
        parallel.map_jobs([functools.partial(_square, 2), functools.partial(_square, -3)])


def test_workers_reads_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EMPC_GEN_WORKERS", "3")
    assert parallel.workers() == 3
    monkeypatch.setenv("EMPC_GEN_WORKERS", "zero")   # not a count: the cores
    assert parallel.workers() >= 1


def test_distinct_problems_side_by_side_solve_as_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 3-D law with a run-time speed limit (two distinct problems, forked whatever their
    size here): the regions and laws solved in two processes are those solved in one."""
    from test_limits import cf_speed_spec

    from empc_gen import explicit
    from empc_gen.pipeline import solve_spec

    spec = cf_speed_spec()
    monkeypatch.setattr(parallel, "PARALLEL_MIN_PARAMETERS", 0)
    monkeypatch.setenv("EMPC_GEN_WORKERS", "1")
    alone = solve_spec(spec)
    monkeypatch.setenv("EMPC_GEN_WORKERS", "2")
    seen: list[str] = []
    side = explicit.solve(alone.mpqp, progress=seen.append)
    assert len(alone.solutions) == 2
    assert any("side by side" in line for line in seen)       # it did fork
    for a, b in zip(alone.solutions, side.solutions, strict=True):
        assert [r.active for r in a.regions] == [r.active for r in b.regions]
        for ra, rb in zip(a.regions, b.regions, strict=True):
            np.testing.assert_array_equal(ra.K, rb.K)
