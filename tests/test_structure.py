"""The structure stage: separable blocks and invariant directions, mapped back exactly."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import VARIANT_SPECS, assert_covered, daqp_solve, paper_dict, variant
from empc_gen.explicit import solve
from empc_gen.formulate import formulate
from empc_gen.spec import Spec, parse_spec
from empc_gen.structure import decompose
from empc_gen.verify import realistic_thetas, uniform_thetas


def test_structure_of_the_paper(paper_spec: Spec) -> None:
    structure = decompose(formulate(paper_spec))
    assert len(structure.blocks) == 2 and len(structure.problems) == 1
    assert [b.z_index for b in structure.blocks] == [(0, 1, 2), (3, 4, 5)]
    assert [b.theta_index for b in structure.blocks] == [(0, 1, 2, 3, 8, 9),
                                                         (4, 5, 6, 7, 10, 11)]
    # Translation, the Galilean ramp and one more: the acceleration profile (degree n - 2)
    # is fixed by n - 1 numbers, so only 3 of 6 parameters per axis matter.
    assert [b.n_invariant for b in structure.blocks] == [3, 3]
    asymmetric = decompose(formulate(variant(**VARIANT_SPECS["n5_m2"])))
    assert len(asymmetric.problems) == 2

def test_invariance_holds_for_the_online_solution(paper_spec: Spec) -> None:
    """Shift every position point by c, or add a constant velocity: z follows exactly."""
    mpqp = formulate(paper_spec)
    rng = np.random.default_rng(3)
    n, m, T = 4, 3, 2.0
    for _ in range(20):
        theta = realistic_thetas(paper_spec, mpqp, 1, rng)[0]
        c, v = rng.normal(size=2) * 50
        shift = np.r_[np.full(4, c), np.zeros(4), c, c, 0, 0]
        ramp = np.r_[v * T * np.arange(4) / m, np.zeros(4), 0, v * T / n, 0, 0]
        z = daqp_solve(mpqp, theta)
        assert np.allclose(daqp_solve(mpqp, theta + shift), z + np.r_[c, c, c, 0, 0, 0])
        assert np.allclose(daqp_solve(mpqp, theta + ramp),
                           z + np.r_[v * T * np.arange(2, 5) / n, 0, 0, 0])

def test_relative_domain_keeps_translation_and_ramp() -> None:
    data = paper_dict()
    data["domain"]["relative_box"] = 30.0
    spec = parse_spec(data)
    mpqp = formulate(spec)
    structure = decompose(mpqp)
    assert [b.n_invariant for b in structure.blocks] == [2, 2]
    solution = solve(mpqp)
    rng = np.random.default_rng(5)
    for theta in realistic_thetas(spec, mpqp, 500, rng):
        assert np.allclose(solution.evaluate(theta), daqp_solve(mpqp, theta), atol=1e-8 * 1e3)
    outside = realistic_thetas(spec, mpqp, 1, rng)[0]
    outside[0] += 100.0  # a reference point 100 m off the vehicle's path
    assert solution.evaluate(outside) is None
    assert_covered(solution)


@pytest.mark.parametrize("name", ["paper", "n5_m2", "relative_box"])
def test_each_reduced_block_maps_back_to_the_full_qp(name: str) -> None:
    """DAQP on each block's reduced problem at rho = to_reduced theta_b, plus the lift,
    is DAQP on the whole mpQP at theta (every block, 300 theta in the domain)."""
    if name == "relative_box":
        data = paper_dict()
        data["domain"]["relative_box"] = 30.0
        spec = parse_spec(data)
    else:
        spec = variant(**VARIANT_SPECS.get(name, {}))
    mpqp = formulate(spec)
    structure = decompose(mpqp)
    rng = np.random.default_rng(9)
    import daqp

    for theta in np.vstack([uniform_thetas(mpqp, 150, rng, spec),
                            realistic_thetas(spec, mpqp, 150, rng)]):
        z = daqp_solve(mpqp, theta)
        for block in structure.blocks:
            p = structure.problems[block.problem]
            theta_b = theta[list(block.theta_index)]
            rho = block.to_reduced @ theta_b
            assert np.all(p.G @ rho <= p.g + 1e-9 * max(1.0, np.abs(p.g).max()))
            m = p.A.shape[0]
            x, _, flag, _ = daqp.solve(np.array(p.H), p.f + p.F @ rho, np.array(p.A),
                                       p.b + p.B @ rho, np.full(m, -1e30),
                                       np.zeros(m, dtype=np.intc))
            assert flag == 1
            mapped = np.asarray(x) + block.lift @ theta_b
            assert np.allclose(mapped, z[list(block.z_index)], rtol=0,
                               atol=1e-7 * max(1.0, float(np.abs(theta).max())))
