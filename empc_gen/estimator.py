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

Ramp model (``[disturbance] model = "ramp"``): d moves at a rate r between steps,
``d_{k+1} = d_k + dt r_k``, so ``v_{k+1} = v_k + dt (u_k + d_k) + dt^2 / 2 r_k``; the
correction adds ``r^ = r^ + l3 e``. The constant model trails a d that changes at a rate r
by ``(l1 / l2) r`` (2 / (2 pi f) seconds of it: at 3 Hz a drag of 2.6 m/s^2 turning at
0.49 rad/s is booked 0.14 m/s^2 off); the ramp model follows it. Its error dynamics'
polynomial is ``(w + q)^3``, ``w = z - 1``, ``q = 1 - p``, with ``l1 = 1 - p^3``,
``l2 = 1.5 (1 - p)^2 (1 + p) / dt``, ``l3 = (1 - p)^3 / dt^2`` (three poles at p). r^ is
clamped to ``|r| <= 2 pi f bound``.

Lag (``[vehicle] accel_lag_s`` = tau per axis): the achieved acceleration a follows the
command through ``a' = (u - a) / tau``. Over a step with u held, ``a_{k+1} = u + alpha
(a_k - u)``, ``alpha = exp(-dt / tau)``, and the velocity gains ``dt u + tau (1 - alpha)
(a_k - u)``: the estimator predicts with that (it keeps a^, the lag's state), so the lag
is not booked as a disturbance (a constant model without it closes a loop through the
lag: its estimate and the command chase each other). The step then leads the command by
``lead_s`` (``[vehicle] lead_s``, by default tau), ``u = clamp(law(theta) + lead_s j_ref)``,
j_ref the reference window's jerk at its start (`lead`, a sum over theta's reference
points), and theta carries the disturbance expected when the command takes effect,
``clamp(d^ + lead_s r^)`` (ramp model). Neither
goes with a measurement delay or the fixed-point build yet (the spec refuses them).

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
from empc_gen.capi import STATUS_ARGUMENT, STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK
from empc_gen.formulate import theta_from
from empc_gen.spec import N_AXES, DisturbanceModel, Spec


@dataclass(frozen=True)
class ObserverGains:
    """The estimator's constants for one spec.

    Attributes
    ----------
    dt : float
        The controller's step, 1 / rate_hz (s), to 24 significant bits (`dyadic`).
    pole : float
        ``exp(-2 pi bandwidth_hz dt)``, every pole of the error dynamics (two; three with
        the ramp model).
    velocity_gain, disturbance_gain : float
        ``l1`` and ``l2`` (1/s), to 24 significant bits: ``1 - pole^2`` and
        ``(1 - pole)^2 / dt`` (constant model), ``1 - pole^3`` and
        ``1.5 (1 - pole)^2 (1 + pole) / dt`` (ramp model).
    bound : tuple of float
        ``|d| <= bound`` per axis (m/s^2).
    rate_gain : float or None
        The ramp model's ``l3 = (1 - pole)^3 / dt^2`` (1/s^2); None for the constant model.
    rate_bound : tuple of float
        The ramp model's ``|r| <= 2 pi bandwidth_hz bound`` per axis (m/s^3); empty for
        the constant model.
    half_step_sq : float
        The ramp model's ``dt^2 / 2`` (s^2): its rate's share of the velocity over a step.
    """

    dt: float
    pole: float
    velocity_gain: float
    disturbance_gain: float
    bound: tuple[float, ...]
    rate_gain: float | None = None
    rate_bound: tuple[float, ...] = ()
    half_step_sq: float = 0.0


@dataclass(frozen=True)
class LagModel:
    """The constants of ``[vehicle] accel_lag_s`` per axis, each to 24 significant bits.

    Attributes
    ----------
    tau : tuple of float
        The lag's time constant (s); 0 on an axis without lag.
    decay : tuple of float
        ``alpha = exp(-dt / tau)`` (0 where tau is 0).
    velocity_gain : tuple of float
        ``tau (1 - alpha)`` (s): the velocity the lag holds back over a step per m/s^2 of
        ``a - u``.
    lead_s : tuple of float
        How far ahead the command is led (s): ``[vehicle] lead_s``, by default tau.
    lead_gain : tuple of float
        ``lead_s m (m - 1) (m - 2) / T^3`` (s^-2): the lead per metre of the reference
        window's ``L3 - 3 L2 + 3 L1 - L0`` (0 for reference_degree < 3: no jerk).
    """

    tau: tuple[float, ...]
    decay: tuple[float, ...]
    velocity_gain: tuple[float, ...]
    lead_s: tuple[float, ...]
    lead_gain: tuple[float, ...]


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
    omega = 2.0 * math.pi * spec.disturbance.bandwidth_hz
    pole = math.exp(-omega / spec.codegen.rate_hz)
    if spec.disturbance.model == DisturbanceModel.RAMP:
        return ObserverGains(
            dt=dt, pole=pole, velocity_gain=dyadic(1.0 - pole**3),
            disturbance_gain=dyadic(1.5 * (1.0 - pole) ** 2 * (1.0 + pole) / dt),
            bound=spec.disturbance.bound_mps2, rate_gain=dyadic((1.0 - pole) ** 3 / dt**2),
            rate_bound=tuple(dyadic(omega * b) for b in spec.disturbance.bound_mps2),
            half_step_sq=dyadic(0.5 * dt * dt))
    return ObserverGains(dt=dt, pole=pole, velocity_gain=dyadic(1.0 - pole * pole),
                         disturbance_gain=dyadic((1.0 - pole) ** 2 / dt),
                         bound=spec.disturbance.bound_mps2)


JERK_POINTS = 4  # the third difference L3 - 3 L2 + 3 L1 - L0 takes the first four points


def lag_model(spec: Spec) -> LagModel | None:
    """Return the lag's constants, or None without ``[vehicle] accel_lag_s``."""
    if spec.vehicle.accel_lag_s is None:
        return None
    dt, m, horizon = step_s(spec), spec.mpc.reference_degree, spec.mpc.horizon_s
    tau = tuple(dyadic(t) for t in spec.vehicle.accel_lag_s)
    lead = tuple(dyadic(t) for t in spec.vehicle.lead_s) if spec.vehicle.lead_s else tau
    decay = tuple(dyadic(math.exp(-dt / t)) if t > 0 else 0.0 for t in tau)
    jerk = m * (m - 1) * (m - 2) / horizon**3 if m >= JERK_POINTS - 1 else 0.0
    return LagModel(tau=tau, decay=decay,
                    velocity_gain=tuple(dyadic(t * (1.0 - a))
                                        for t, a in zip(tau, decay, strict=True)),
                    lead_s=lead, lead_gain=tuple(dyadic(t * jerk) for t in lead))


def lead(spec: Spec, lag: LagModel, theta: FloatArray) -> FloatArray:
    """Return the command's lead per axis, ``lead_s j_ref``: the lead times the window's jerk.

    ``j_ref = m (m - 1) (m - 2) / T^3 (L3 - 3 L2 + 3 L1 - L0)`` at the window's start,
    summed in the C's order.
    """
    n_ref = spec.mpc.reference_degree + 1
    out = np.zeros(spec.n_axes)
    if n_ref < JERK_POINTS:
        return out
    for axis in range(spec.n_axes):
        L = theta[axis * n_ref: axis * n_ref + JERK_POINTS]
        out[axis] = lag.lead_gain[axis] * ((L[3] - L[0]) + 3.0 * (L[1] - L[2]))
    return out


@dataclass
class StepState:
    """``<name>_state_t``: the commands sent, the estimator's v^ and d^, primed.

    The defaults are the paper's two axes; `StepLogic` sizes them for its spec.

    ``command`` is the command sent last; ``earlier`` (one row per tick of measurement
    delay, oldest first) the ones sent before it; ``rate`` the ramp model's r^ and
    ``lagged`` the lag's a^ (zero where unused).
    """

    command: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    velocity: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    disturbance: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    primed: bool = False
    earlier: FloatArray = field(default_factory=lambda: np.zeros((0, N_AXES)))
    rate: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))
    lagged: FloatArray = field(default_factory=lambda: np.zeros(N_AXES))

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
               since: FloatArray, disturbance: FloatArray | None,
               limits: FloatArray | None = None) -> FloatArray:
    """Return the theta ``<name>_step`` forms: eq. 30 at the measurement predicted forward.

    ``since`` are the commands sent since the (delayed) measurement (`since_measurement`;
    none without delay), ``disturbance`` the estimate d^ the step uses (None without
    ``[disturbance]``), which also drives the prediction; ``limits`` the run-time limits
    (the spec's defaults if None).
    """
    d = disturbance if disturbance is not None else np.zeros(spec.n_axes)
    now = predict(position, velocity, since, d, step_s(spec))
    return theta_from(np.r_[now], reference, spec, disturbance, limits)


def checked_limits(spec: Spec, values: FloatArray) -> tuple[int, FloatArray | None]:
    """Return (status, the run-time limits to hold) as ``<name>_set_limits`` decides them.

    ``values`` in theta's order (per kind, per axis, min, max). A NaN (ERR_NONFINITE),
    a bound outside its range (ERR_DOMAIN; an infinity on its loose side stands for the
    range's edge) or an inverted pair (ERR_ARGUMENT) is refused: (status, None).
    """
    limits = spec.limits
    assert limits is not None and limits.runtime
    lo, hi = limits.theta_ranges(spec.n_axes)
    values = np.array(values, dtype=float).reshape(-1)
    if np.any(np.isnan(values)):
        return STATUS_NONFINITE, None
    upper = np.arange(len(values)) % 2 == 1
    values = np.where(upper & (values == np.inf), hi, values)
    values = np.where(~upper & (values == -np.inf), lo, values)
    if np.any(values < lo) or np.any(values > hi):
        return STATUS_DOMAIN, None
    if np.any(values[0::2] >= values[1::2]):
        return STATUS_ARGUMENT, None
    return STATUS_OK, values


@dataclass(frozen=True)
class Estimate:
    """The estimator's state after one measurement: v^, d^, r^ (ramp) and a^ (lag)."""

    velocity: FloatArray
    disturbance: FloatArray
    rate: FloatArray
    lagged: FloatArray


def update(state: StepState, velocity: FloatArray, g: ObserverGains,
           lag: LagModel | None = None) -> Estimate:
    """Return the estimate after a measured velocity (not yet committed).

    The terms of the ramp and of the lag are added only where the spec has them, so the
    constant model without lag is the same arithmetic as before they existed.
    """
    velocity = np.asarray(velocity, dtype=float)
    u = state.before_measurement()
    if not state.primed:
        return Estimate(velocity.copy(), state.disturbance.copy(), state.rate.copy(), u)
    predicted = state.velocity + g.dt * (u + state.disturbance)
    lagged = u
    if lag is not None:
        held = state.lagged - u
        predicted = predicted + np.array(lag.velocity_gain) * held
        lagged = u + np.array(lag.decay) * held
    moved, rate = state.disturbance, state.rate.copy()
    if g.rate_gain is not None:
        predicted = predicted + g.half_step_sq * state.rate
        moved = moved + g.dt * state.rate
    innovation = velocity - predicted
    bound = np.array(g.bound)
    d = np.clip(moved + g.disturbance_gain * innovation, -bound, bound)
    if g.rate_gain is not None:
        rate_bound = np.array(g.rate_bound)
        rate = np.clip(state.rate + g.rate_gain * innovation, -rate_bound, rate_bound)
    return Estimate(predicted + g.velocity_gain * innovation, d, rate, lagged)


def theta_disturbance(disturbance: FloatArray, rate: FloatArray, g: ObserverGains,
                      lag: LagModel | None) -> FloatArray:
    """Return the d theta carries: d^, or with the ramp and a lag ``clamp(d^ + lead_s r^)``."""
    if g.rate_gain is None or lag is None:
        return disturbance
    bound = np.array(g.bound)
    ahead: FloatArray = np.clip(disturbance + np.array(lag.lead_s) * rate, -bound, bound)
    return ahead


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
        self.lag = lag_model(spec)
        self.delay = spec.codegen.measurement_delay_ticks
        self.state = self._fresh()
        self.theta: FloatArray | None = None  # the last theta formed
        self.limits = self._default_limits()   # the run-time limits (theta's order)
        self.limits_refused = 0

    def _fresh(self) -> StepState:
        n = self.spec.n_axes
        return StepState(command=np.zeros(n), velocity=np.zeros(n), disturbance=np.zeros(n),
                         earlier=np.zeros((self.delay, n)), rate=np.zeros(n),
                         lagged=np.zeros(n))

    def _default_limits(self) -> FloatArray | None:
        limits = self.spec.limits
        return limits.default_theta() if limits is not None and limits.runtime else None

    def init(self) -> None:
        """``<name>_init``: forget everything; the run-time limits back to the spec's."""
        self.state = self._fresh()
        self.limits = self._default_limits()
        self.limits_refused = 0

    def set_limits(self, values: FloatArray) -> int:
        """``<name>_set_limits`` with the bounds in theta's order; returns the status."""
        status, held = checked_limits(self.spec, values)
        if held is None:
            self.limits_refused += 1
            return status
        self.limits = held
        return status

    def step(self, position: FloatArray, velocity: FloatArray, yaw: float,
             reference: FloatArray) -> tuple[int, FloatArray]:
        """Return (status, u) and update the state as ``<name>_step`` does."""
        estimate = (update(self.state, velocity, self.gains, self.lag)
                    if self.gains is not None else None)
        theta = step_theta(self.spec, position, velocity, reference,
                           self.state.since_measurement(),
                           None if estimate is None or self.gains is None
                           else theta_disturbance(estimate.disturbance, estimate.rate,
                                                  self.gains, self.lag), self.limits)
        self.theta = theta
        hover = np.zeros(self.spec.n_axes)
        status, u = (self.first_move(theta) if np.isfinite(yaw)
                     else (STATUS_NONFINITE, hover))
        if status != STATUS_OK:
            self.state.record(hover)
            self.state.primed = False
            return status, hover
        if self.lag is not None:
            u = led(self.spec, self.lag, theta, u)
        self.state.record(u)
        if estimate is not None:
            self.state.velocity, self.state.disturbance = estimate.velocity, estimate.disturbance
            self.state.rate, self.state.lagged = estimate.rate, estimate.lagged
        self.state.primed = True
        return status, np.asarray(u, dtype=float)


def led(spec: Spec, lag: LagModel, theta: FloatArray, u: FloatArray) -> FloatArray:
    """Return the command sent: the law's first move u plus the lead, clamped to the box."""
    sent: FloatArray = np.clip(np.asarray(u, dtype=float) + lead(spec, lag, theta),
                               np.array(spec.mpc.accel_min), np.array(spec.mpc.accel_max))
    return sent
