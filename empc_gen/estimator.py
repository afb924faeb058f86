"""The disturbance estimate and the step's state machine, in Python (the C's twin).

Model, per axis, at the controller's fixed step ``dt = 1 / rate_hz``: the flat output
obeys ``v' = u + d``, u the acceleration the controller commanded (held over the step,
which the attitude loop turns into tilt) and d an acceleration bias (drag, wind, a mass
or thrust mismatch), constant between steps. The state ``[v, d]`` evolves as
``v_{k+1} = v_k + dt (u_k + d_k)``, ``d_{k+1} = d_k``, and the measured velocity is v.

Estimator: the current-estimate observer of that model. Each step predicts with the
command sent at the previous step, ``v- = v^ + dt (u + d^)``, and corrects with the
measured velocity: ``v^ = v- + l1 e``, ``d^ = d^ + l2 e``, ``e = v_meas - v-``. The error
dynamics have the characteristic polynomial ``z^2 - (2 - l1 - l2 dt) z + (1 - l1)``;
``l1 = 1 - p^2``, ``l2 = (1 - p)^2 / dt`` put both poles at ``p = exp(-2 pi f dt)``, f the
spec's ``[disturbance] bandwidth_hz`` (critically damped; a step in d is estimated with
time constant ``1 / (2 pi f)``). Anti-windup: d^ is clamped to ``|d| <= bound_mps2``
after each correction, so it never leaves the domain the law was solved on; the model
already uses the command actually sent (clamped by the law, the hover command after a
failure), so saturation does not wind it up.

Measurement delay (``[codegen] measurement_delay_ticks`` = k): the measurement is k
ticks old. The estimator runs on the measurement's own timeline (its model's command is
the one held over the tick before the measurement, k + 1 ticks ago), and theta is formed
at the measurement predicted forward over the k commands sent since (`predict`, with the
estimate d^), so the law acts on where the vehicle is now.

State machine of ``<name>_step``: the first call after ``<name>_init`` (and the first
after a failed call) only records (v^ = the measured velocity, d^ kept); a call that
fails (NaN/Inf, theta outside the domain) leaves v^ and d^ as they were, returns the
hover command and records it as the command sent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.capi import STATUS_NONFINITE, STATUS_OK
from empc_gen.formulate import theta_from
from empc_gen.spec import N_AXES, Spec


@dataclass(frozen=True)
class ObserverGains:
    """The estimator's constants for one spec.

    Attributes
    ----------
    dt : float
        The controller's step, 1 / rate_hz (s), to 24 significant bits (`dyadic`).
    pole : float
        ``exp(-2 pi bandwidth_hz dt)``, both poles of the error dynamics.
    velocity_gain, disturbance_gain : float
        ``l1 = 1 - pole^2`` and ``l2 = (1 - pole)^2 / dt`` (1/s), to 24 significant bits.
    bound : tuple of float
        ``|d| <= bound`` per axis (m/s^2).
    """

    dt: float
    pole: float
    velocity_gain: float
    disturbance_gain: float
    bound: tuple[float, ...]


CONSTANT_BITS = 24  # significant bits of the estimator's constants: float32's mantissa


def dyadic(value: float, bits: int = CONSTANT_BITS) -> float:
    """Return value rounded to ``bits`` significant bits (a float32, exact in every format).

    The estimator's constants (the step, both gains) are rounded so once, in the spec's
    estimator itself: float32 and float64 builds, the fixed-point build (Q31 / Q28
    formats hold 24 significant bits exactly) and the Python twin then run the same
    observer, and the only differences left are the arithmetic's roundings.
    """
    mantissa, exponent = math.frexp(value)
    return math.ldexp(round(mantissa * 2**bits), exponent - bits)


def step_s(spec: Spec) -> float:
    """Return the step the estimator and the delay prediction assume: 1 / rate_hz, dyadic."""
    return dyadic(1.0 / spec.codegen.rate_hz)


def since_measurement(earlier: FloatArray, command: FloatArray) -> FloatArray:
    """Return the commands sent since a delayed measurement, oldest first.

    ``earlier`` holds the commands sent before the last (one per tick of delay, oldest
    first) and ``command`` the last: with a delay of k ticks the last k commands.
    """
    if not len(earlier):
        return np.zeros((0, len(command)))
    return np.vstack([earlier[1:], command])


def gains(spec: Spec) -> ObserverGains | None:
    """Return the estimator's constants, or None without ``[disturbance]``."""
    if spec.disturbance is None:
        return None
    dt = step_s(spec)
    pole = math.exp(-2.0 * math.pi * spec.disturbance.bandwidth_hz / spec.codegen.rate_hz)
    return ObserverGains(dt=dt, pole=pole, velocity_gain=dyadic(1.0 - pole * pole),
                         disturbance_gain=dyadic((1.0 - pole) ** 2 / dt),
                         bound=spec.disturbance.bound_mps2)


@dataclass
class StepState:
    """``<name>_state_t``: the commands sent, the estimator's v^ and d^, primed.

    The defaults are the paper's two axes; `StepLogic` sizes them for its spec.

    ``command`` is the command sent last; ``earlier`` (one row per tick of measurement
    delay, oldest first) the ones sent before it.
    """

    command: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    velocity: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    disturbance: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    primed: bool = False
    earlier: FloatArray = field(default_factory=lambda: np.zeros((0, N_AXES)))

    def record(self, command: FloatArray) -> None:
        """Shift the command history by one tick: ``command`` is now the last sent."""
        if len(self.earlier):
            self.earlier = np.vstack([self.earlier[1:], self.command])
        self.command = np.asarray(command, dtype=float)

    def since_measurement(self) -> FloatArray:
        """Return the commands sent since the measurement was taken (`since_measurement`)."""
        return since_measurement(self.earlier, self.command)

    def before_measurement(self) -> FloatArray:
        """Return the command held over the tick before the measurement (the model's u)."""
        return np.array(self.earlier[0]) if len(self.earlier) else np.array(self.command)


def predict(position: FloatArray, velocity: FloatArray, commands: FloatArray,
            disturbance: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Predict a delayed measurement forward over the commands sent since it was taken.

    Each command is held for one step dt with the acceleration ``u + d``:
    ``p += dt (v + dt a / 2)``, ``v += dt a``, in the order of the C.
    """
    p = np.array(position, dtype=float)
    v = np.array(velocity, dtype=float)
    for u in commands:
        a = u + disturbance
        p = p + dt * (v + 0.5 * dt * a)
        v = v + dt * a
    return p, v


def step_theta(spec: Spec, position: FloatArray, velocity: FloatArray, reference: FloatArray,
               since: FloatArray, disturbance: FloatArray | None) -> FloatArray:
    """Return the theta ``<name>_step`` forms: eq. 30 at the measurement predicted forward.

    ``since`` are the commands sent since the (delayed) measurement (`since_measurement`;
    none without delay), ``disturbance`` the estimate d^ the step uses (None without
    ``[disturbance]``), which also drives the prediction.
    """
    d = disturbance if disturbance is not None else np.zeros(spec.n_axes)
    now = predict(position, velocity, since, d, step_s(spec))
    return theta_from(np.r_[now], reference, spec, disturbance)


def update(state: StepState, velocity: FloatArray, g: ObserverGains) -> tuple[
        FloatArray, FloatArray]:
    """Return the estimate (v^, d^) after a measured velocity (not yet committed)."""
    velocity = np.asarray(velocity, dtype=float)
    if not state.primed:
        return velocity.copy(), state.disturbance.copy()
    predicted = state.velocity + g.dt * (state.before_measurement() + state.disturbance)
    innovation = velocity - predicted
    bound = np.array(g.bound)
    d = np.clip(state.disturbance + g.disturbance_gain * innovation, -bound, bound)
    return predicted + g.velocity_gain * innovation, d


FirstMove = Callable[[FloatArray], tuple[int, FloatArray]]


class StepLogic:
    """``<name>_step`` in Python over any first-move law (explicit tree or online QP).

    ``first_move(theta) -> (status, u)`` gives the command at theta (clamped to the
    bounds); this class adds theta's assembly (eq. 30, the estimate d^) and the state
    machine of the module docstring.
    """

    def __init__(self, spec: Spec, first_move: FirstMove) -> None:
        self.spec = spec
        self.first_move = first_move
        self.gains = gains(spec)
        self.delay = spec.codegen.measurement_delay_ticks
        self.state = self._fresh()
        self.theta: FloatArray | None = None  # the last theta formed

    def _fresh(self) -> StepState:
        n = self.spec.n_axes
        return StepState(command=np.zeros(n), velocity=np.zeros(n), disturbance=np.zeros(n),
                         earlier=np.zeros((self.delay, n)))

    def init(self) -> None:
        """``<name>_init``: forget everything."""
        self.state = self._fresh()

    def step(self, position: FloatArray, velocity: FloatArray, yaw: float,
             reference: FloatArray) -> tuple[int, FloatArray]:
        """Return (status, u) and update the state as ``<name>_step`` does."""
        v_est, d_est = (update(self.state, velocity, self.gains) if self.gains is not None
                        else (None, None))
        theta = step_theta(self.spec, position, velocity, reference,
                           self.state.since_measurement(), d_est)
        self.theta = theta
        hover = np.zeros(self.spec.n_axes)
        status, u = (self.first_move(theta) if np.isfinite(yaw)
                     else (STATUS_NONFINITE, hover))
        if status != STATUS_OK:
            self.state.record(hover)
            self.state.primed = False
            return status, hover
        self.state.record(u)
        if v_est is not None and d_est is not None:
            self.state.velocity, self.state.disturbance = v_est, d_est
        self.state.primed = True
        return status, np.asarray(u, dtype=float)
