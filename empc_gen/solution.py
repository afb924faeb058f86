"""The explicit solution of an mpQP: its critical regions and laws, in the paper's coordinates.

What `empc_gen.explicit.solve` returns and every later stage reads (the tree, verify,
the sweep, the pipeline): `Solution` per whole problem, `ProblemSolution` per distinct
reduced block problem (`empc_gen.structure`), `SolveStats` per solve. Nothing here
solves anything, so reading a solution needs no QP oracle (cvxpy, Clarabel).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.formulate import MPQP
from empc_gen.region import DOMAIN, CriticalRegion, RegionLocator, law_key
from empc_gen.structure import ReducedProblem, Structure


@dataclass(frozen=True)
class SolveStats:
    """What one solve did."""

    regions: int
    graph_steps: int
    oracle_calls: int
    holes_filled: int
    lps: int
    seconds: float
    coverage: str
    thin_regions: int = 0
    smallest_radius: float = 0.0



@dataclass(frozen=True, eq=False)
class ProblemSolution:
    """All critical regions of one reduced problem."""

    problem: ReducedProblem
    regions: tuple[CriticalRegion, ...]
    stats: SolveStats
    tol: float

    locator: RegionLocator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "locator",
                           RegionLocator.of(self.regions, self.problem.n_theta))

    def locate(self, rho: FloatArray) -> int:
        """Return the index of the region that contains rho best (largest worst slack)."""
        return self.locator.best(rho)


@dataclass(frozen=True, eq=False)
class Solution:
    """The explicit solution of the paper's mpQP, in the paper's coordinates."""

    mpqp: MPQP
    structure: Structure
    solutions: tuple[ProblemSolution, ...]
    seconds: float
    tolerance: float = field(default=1e-7)

    @property
    def n_regions(self) -> int:
        """Number of critical regions of the whole problem (product over its blocks)."""
        return int(np.prod([len(self.solutions[b.problem].regions)
                            for b in self.structure.blocks]))

    @property
    def n_laws(self) -> int:
        """Number of distinct affine laws over the distinct problems (1e-9 relative keys)."""
        keys = set()
        for index, sol in enumerate(self.solutions):
            for region in sol.regions:
                keys.add((index, law_key(np.hstack([region.K, region.k[:, None]]))))
        return len(keys)

    @property
    def n_facets(self) -> int:
        """Number of facets over the regions of the distinct problems."""
        return sum(len(r.e) for sol in self.solutions for r in sol.regions)

    def summary(self) -> str:
        """Return a one-paragraph summary: regions, laws, facets, blocks, time."""
        blocks = self.structure.blocks
        per = " x ".join(str(len(self.solutions[b.problem].regions)) for b in blocks)
        lines = [
            f"regions: {self.n_regions} ({per} over {len(blocks)} block(s), "
            f"{len(self.solutions)} distinct problem(s) solved)",
            f"distinct laws: {self.n_laws}, facets: {self.n_facets}, "
            f"invariant directions removed per block: "
            f"{', '.join(str(b.n_invariant) for b in blocks)}",
        ]
        for index, sol in enumerate(self.solutions):
            st = sol.stats
            lines.append(f"problem {index + 1}: {st.regions} regions, {sol.problem.n_theta} "
                         f"parameters, {st.graph_steps} facet steps, {st.oracle_calls} QP oracle "
                         f"calls, {st.holes_filled} holes filled, {st.lps} LPs, "
                         f"{st.seconds:.2f} s; coverage {st.coverage}")
            if st.thin_regions:
                lines.append(f"  {st.thin_regions} region(s) thinner than the tolerance "
                             f"({sol.tol:.3g}) kept where they fill a gap; smallest "
                             f"inscribed radius {st.smallest_radius:.3g}")
        lines.append(f"time: {self.seconds:.2f} s")
        return "\n".join(lines)

    def evaluate(self, theta: FloatArray) -> FloatArray | None:
        """Return the optimal z at theta, or None where theta is outside the domain."""
        theta = np.asarray(theta, dtype=float)
        if not self.mpqp.in_domain(theta, tol=self.tolerance * max(
                1.0, float(np.abs(self.mpqp.theta_ub).max()))):
            return None
        z = np.zeros(self.mpqp.n_z)
        for block in self.structure.blocks:
            theta_b = theta[list(block.theta_index)]
            rho = block.to_reduced @ theta_b
            sol = self.solutions[block.problem]
            region = sol.regions[sol.locate(rho)]
            z[list(block.z_index)] = region.K @ rho + region.k + block.lift @ theta_b
        return z

    def regions(self) -> Iterator[CriticalRegion]:
        """Yield every critical region in the paper's coordinates (product of blocks)."""
        n_theta = self.mpqp.n_theta
        per_block = []
        for block in self.structure.blocks:
            cols = list(block.theta_index)
            items = []
            for region in self.solutions[block.problem].regions:
                keep = region.facet_kind != DOMAIN
                E = np.zeros((int(keep.sum()), n_theta))
                E[:, cols] = region.E[keep] @ block.to_reduced
                K = np.zeros((len(block.z_index), n_theta))
                K[:, cols] = region.K @ block.to_reduced + block.lift
                active = tuple(block.constraint_index[i] for i in region.active)
                items.append((E, region.e[keep], K, region.k, active))
            per_block.append(items)
        box_E = np.vstack([np.eye(n_theta), -np.eye(n_theta), self.mpqp.D])
        box_e = np.concatenate([self.mpqp.theta_ub, -self.mpqp.theta_lb, self.mpqp.d])
        for combo in itertools.product(*per_block):
            E = np.vstack([c[0] for c in combo] + [box_E])
            e = np.concatenate([c[1] for c in combo] + [box_e])
            K = np.zeros((self.mpqp.n_z, n_theta))
            k = np.zeros(self.mpqp.n_z)
            for block, c in zip(self.structure.blocks, combo, strict=True):
                K[list(block.z_index)] = c[2]
                k[list(block.z_index)] = c[3]
            active = tuple(sorted(i for c in combo for i in c[4]))
            kinds = np.zeros(len(e), dtype=int)
            yield CriticalRegion(E=E, e=e, K=K, k=k, active=active, facet_kind=kinds,
                                 facet_index=np.arange(len(e)), center=np.zeros(n_theta),
                                 radius=0.0)
