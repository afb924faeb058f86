"""The empc-gen error hierarchy: every refusal a user can cause is an `EmpcError`."""

from __future__ import annotations


class EmpcError(Exception):
    """Root of every error empc-gen raises on purpose; the CLI prints it on one line, exit 2."""


class SpecError(EmpcError):
    """The TOML spec is unreadable, incomplete or inconsistent; the message names the field."""


class TrajectoryError(EmpcError):
    """A reference trajectory is malformed or queried outside its time range."""


class FormulationError(EmpcError):
    """The spec cannot be turned into a well-posed mpQP (for example H is not positive definite)."""


class SolverError(EmpcError):
    """The explicit solver refuses a problem (an empty domain, a region limit reached)."""


class RegionLimitError(SolverError):
    """The solution needs more critical regions than the spec's ``[solver] max_regions``."""


class SolverInternalError(SolverError):
    """A numerical failure inside the solver that is not the user's mistake (exit code 3)."""


class TreeError(EmpcError):
    """The search tree cannot be built, or a serialised tree file is invalid."""


class BuildError(EmpcError):
    """Generating, writing or compiling the C controller failed."""


class SimulationError(EmpcError):
    """A flight cannot be run as asked (rates, the plant, C and Python laws disagreeing)."""
