"""The Python law beside the controller: the domain's edge band."""

from __future__ import annotations

import numpy as np

from conftest import PAPER_TOML, solved
from empc_gen.spec import load_spec
from empc_gen.tree import build_tree


def test_domain_margin_is_the_distance_outside_the_box_and_rows() -> None:
    """Against the closed form on the paper's box (|theta_i| <= 1000, no rows)."""
    from empc_gen.sim.twin import domain_margin

    spec = load_spec(PAPER_TOML)
    tree = build_tree(solved(spec), spec)
    theta = np.zeros(tree.n_theta)
    assert domain_margin(tree, theta) == -1000.0
    theta[3] = 1000.5
    assert domain_margin(tree, theta) == 0.5
    theta[3], theta[7] = -999.0, -1002.0
    assert domain_margin(tree, theta) == 2.0
