"""empc-gen: explicit MPC for quadrotor trajectory tracking, from a TOML spec to embedded C.

Pipeline (one module per stage): spec -> formulate (mpQP) -> explicit (the solve) -> tree
-> emit -> build -> sim; `generate` runs it from a spec to a build directory.

    import empc_gen
    report = empc_gen.generate("examples/paper.toml", "build/empc")
    solution = empc_gen.solve(empc_gen.formulate(empc_gen.load_spec("examples/paper.toml")))
"""

from typing import TYPE_CHECKING, Any

from empc_gen.errors import EmpcError, FormulationError, SolverError, SpecError, TrajectoryError
from empc_gen.formulate import MPQP, formulate, theta_from
from empc_gen.spec import Spec, load_spec, parse_spec
from empc_gen.version import __version__

if TYPE_CHECKING:
    from empc_gen.explicit import solve
    from empc_gen.pipeline import BuildReport, generate
    from empc_gen.solution import Solution

_LAZY = {"generate": "empc_gen.pipeline", "BuildReport": "empc_gen.pipeline",
         "solve": "empc_gen.explicit", "Solution": "empc_gen.solution"}


def __getattr__(name: str) -> Any:
    """Import the solver and the pipeline on first use (``import empc_gen`` stays light)."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'empc_gen' has no attribute {name!r}")


__all__ = [
    "MPQP",
    "BuildReport",
    "EmpcError",
    "FormulationError",
    "Solution",
    "SolverError",
    "Spec",
    "SpecError",
    "TrajectoryError",
    "__version__",
    "formulate",
    "generate",
    "load_spec",
    "parse_spec",
    "solve",
    "theta_from",
]
