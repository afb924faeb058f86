"""empc-gen: explicit MPC for quadrotor trajectory tracking, from a TOML spec to embedded C.

Pipeline (one module per stage): spec -> formulate (mpQP) -> solve -> tree -> emit -> build -> sim.
"""

from empc_gen.errors import EmpcError, FormulationError, SolverError, SpecError, TrajectoryError
from empc_gen.formulate import MPQP, formulate, theta_from
from empc_gen.spec import Spec, load_spec, parse_spec

__all__ = [
    "MPQP",
    "EmpcError",
    "FormulationError",
    "SolverError",
    "Spec",
    "SpecError",
    "TrajectoryError",
    "formulate",
    "load_spec",
    "parse_spec",
    "theta_from",
]
__version__ = "0.2.0"
