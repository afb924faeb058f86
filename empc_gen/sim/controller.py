"""The controller part of the flight loop: what `empc_gen.sim.flight.fly` flies.

A `StepController` is ``<name>_step`` behind Python: the compiled C
(`empc_gen.build.Controller`) or the same formulation solved online
(`empc_gen.sim.implicit.OnlineController`). The loop reads its state before and after
each step (the estimate, the commands sent) to evaluate the Python law at the
controller's own theta; ``report`` is the build's report (its real type, a fixed-point
build's formats and error bound), None for a controller with no build behind it.
"""

from __future__ import annotations

from typing import Any, Protocol

from empc_gen.build import Command, State
from empc_gen.report import ControllerReport


class StepController(Protocol):
    """``<name>_init``, ``<name>_step`` and the state between them, in SI units."""

    @property
    def report(self) -> ControllerReport | None:
        """The report of the build behind the controller, if there is one."""
        ...

    def init(self) -> None:
        """Forget everything (``<name>_init``)."""
        ...

    def state(self) -> State:
        """Return the step's state: the commands sent, the estimate, primed."""
        ...

    def step(self, position: Any, velocity: Any, yaw: float, reference: Any) -> Command:
        """Return the command for one tick and update the state (``<name>_step``)."""
        ...
