"""What the Crazyflie SIL streams: the high-level commander's plan, or setpoints computed here.

The firmware's high-level commander (``crtp_commander_high_level.c``) runs its planner
(``planner.c``, ``pptraj.c``) at ``RATE_HL_COMMANDER`` (100 Hz) and writes, every time,
the planned position, velocity, acceleration and jerk, the yaw, and the attitude rate of
the plan's body rates ``omega`` (flatness of the planned jerk), all axes ``modeAbs``;
between its updates the setpoint holds. The SIL compiles those two firmware sources and
drives them the way the commander does (`templates/crazyflie_sil.c.j2`): a `HighLevelPlan`
is the script of commander calls (take off, start an uploaded trajectory, land) and the
trajectory's pieces, polynomials of degree 7 (``PP_DEGREE``) as ``poly4d``.

`FigureEight` is the SIL's manoeuvre: its analytic curve, and `FigureEight.plan` the same
curve as uploaded pieces (degree-7 Hermite interpolation of position, velocity,
acceleration and jerk at knots evenly spaced over the ramp in, the full speed and the
ramp out, so the pieces join C3 within each, in at most `MAX_PIECES`, what the
firmware's 4 KB trajectory memory holds). `Setpoint` is a setpoint computed here instead
(the analytic stream, and the tests' scripted setpoints); its attitude rate is the same
flatness of the jerk as the planner's (`body_rates`). That is not the law's
`empc_gen.flatness.body_rates`: the planner's body frame takes y along z_b x x_c
(Mellinger's), eq. 5's is Z-Y-X angles at the yaw, and the two frames turn differently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from empc_gen.bezier import FloatArray

GRAVITY = 9.81
PP_SIZE = 8              # the coefficients of a piece per axis (pptraj.h: degree 7)
PIECE_FLOATS = 4 * PP_SIZE + 1   # x, y, z, yaw coefficients, then the duration (struct poly4d)
MAX_PIECES = 31          # 4096 B of trajectory memory / 132 B per poly4d
PIECE_S = 0.75           # the longest piece FigureEight.plan uses


def body_rates(acceleration: FloatArray, jerk: FloatArray, yaw: float,
               yaw_rate: float = 0.0) -> FloatArray:
    """Return the body rates (rad/s, body x forward, y left, z up) a flat trajectory implies.

    The thrust direction ``z_b = (a + g e3) / |a + g e3|`` (world z up) turns at
    ``(j - (j . z_b) z_b) / |a + g e3|``; with ``x_c = (cos yaw, sin yaw, 0)``,
    ``y_b = z_b x x_c / |.|`` and ``x_b = y_b x z_b``, the roll rate is minus that turn
    along ``y_b``, the pitch rate that turn along ``x_b``, and the yaw rate
    ``z_b[2] yaw_rate`` (the high-level commander's ``omega``).
    """
    thrust = np.asarray(acceleration, dtype=float) + np.array([0.0, 0.0, GRAVITY])
    z_b = thrust / np.linalg.norm(thrust)
    y_b = np.cross(z_b, [math.cos(yaw), math.sin(yaw), 0.0])
    y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b)
    j = np.asarray(jerk, dtype=float)
    turn = (j - np.dot(j, z_b) * z_b) / np.linalg.norm(thrust)
    return np.array([-np.dot(turn, y_b), np.dot(turn, x_b), z_b[2] * yaw_rate])


@dataclass(frozen=True)
class Setpoint:
    """A setpoint as the high-level commander writes it (Crazyflie frame: x fwd, y left, z up).

    Position (m), velocity (m/s), acceleration (m/s^2), jerk (m/s^3), yaw (deg) and the
    attitude rate (deg/s: roll, pitch, yaw of the body rates, as the commander writes the
    plan's omega); ``stop`` is the commander's null setpoint (motors off).
    """

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    jerk: FloatArray = field(default_factory=lambda: np.zeros(3))
    yaw_deg: float = 0.0
    attitude_rate_deg: FloatArray = field(default_factory=lambda: np.zeros(3))
    stop: bool = False

    @staticmethod
    def of_flat(p: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray,
                yaw_deg: float = 0.0) -> Setpoint:
        """Return the setpoint of a flat trajectory's derivatives at a held yaw (deg).

        The attitude rate is flatness of the jerk at that heading (`body_rates`).
        """
        return Setpoint(p, v, a, j, yaw_deg,
                        np.degrees(body_rates(a, j, math.radians(yaw_deg))))

    def values(self) -> list[float]:
        """Return the 17 values the harness takes: p, v, a, j, yaw, attitude rate, stop."""
        return [*self.position, *self.velocity, *self.acceleration, *self.jerk, self.yaw_deg,
                *self.attitude_rate_deg, 1.0 if self.stop else 0.0]


def _smooth(tau: float, before: bool = False) -> FloatArray:
    """Quintic smoothstep on [0, 1] and its first three derivatives (C2 at both ends).

    The third derivative jumps at 0 and 1: ``before`` takes its limit from below there,
    else from above.
    """
    t = min(max(tau, 0.0), 1.0)
    inside = float(0.0 < tau <= 1.0) if before else float(0.0 <= tau < 1.0)
    return np.array([10 * t**3 - 15 * t**4 + 6 * t**5,
                     (30 * t**2 - 60 * t**3 + 30 * t**4) * inside,
                     (60 * t - 180 * t**2 + 120 * t**3) * inside,
                     (60 - 360 * t + 360 * t**2) * inside])


def _climb(t: float, height: float, takeoff_s: float, land_at: float,
           land_s: float) -> FloatArray | None:
    """Return the height and its first three derivatives while taking off or landing.

    The take-off rises from 0 to ``height`` over [0, takeoff_s], the landing descends
    over [land_at, land_at + land_s], both by the smoothstep; None in between.
    """
    if takeoff_s <= t < land_at:
        return None
    up = t < takeoff_s
    span = takeoff_s if up else land_s
    s = _smooth((t if up else t - land_at) / span) / span ** np.arange(4)
    out: FloatArray = height * (s if up else np.r_[1.0 - s[0], -s[1:]])
    return out


def _sine(amplitude: float, psi: FloatArray) -> FloatArray:
    """Return amplitude sin(psi(t)) and its first three time derivatives, psi's given."""
    s, c = math.sin(psi[0]), math.cos(psi[0])
    out: FloatArray = amplitude * np.array([
        s, c * psi[1], c * psi[2] - s * psi[1] ** 2,
        c * psi[3] - 3 * s * psi[1] * psi[2] - c * psi[1] ** 3])
    return out


@dataclass(frozen=True)
class Command:
    """One call of the high-level commander at time ``t_s``.

    ``kind``: ``"takeoff"`` (height m, duration s), ``"start_trajectory"`` (the uploaded
    pieces; timescale), ``"land"`` (height m, duration s) or ``"stop"``.
    """

    t_s: float
    kind: str
    args: tuple[float, ...] = ()


@dataclass(frozen=True)
class HighLevelPlan:
    """A flight for the firmware's planner: the uploaded pieces and the commander's calls.

    ``pieces`` is (n, 33): per piece the x, y, z and yaw coefficients (ascending powers of
    the time since the piece began) and the duration (s); ``window_s`` the interval the RMS
    error is taken over; ``duration_s`` how long the flight runs; ``initial_yaw_deg`` the
    vehicle's heading on the ground (the take-off keeps it).
    """

    pieces: FloatArray
    commands: tuple[Command, ...]
    window_s: tuple[float, float]
    duration_s: float
    initial_yaw_deg: float = 0.0


def hermite_piece(start: FloatArray, end: FloatArray, duration: float) -> FloatArray:
    """Return the degree-7 piece from ``start`` (4,) at 0 to ``end`` (4,) at ``duration``.

    ``start`` and ``end`` are the value and its first three derivatives; the
    coefficients are in ascending powers of t.
    """
    rows = []
    for t in (0.0, duration):
        for k in range(4):
            rows.append([math.perm(i, k) * t ** (i - k) if i >= k else 0.0
                         for i in range(PP_SIZE)])
    return np.linalg.solve(np.array(rows), np.r_[start, end])


@dataclass(frozen=True)
class FigureEight:
    """The SIL's manoeuvre: take off, a figure-eight, land, stop.

    Take off to ``height``, a figure-eight ``width`` x ``width / 2`` for ``loops`` loops in
    ``duration_s`` (its speed ramped in and out over ``ramp_s``, C2), hover, land, stop;
    the vehicle heads ``yaw_deg`` throughout (from the ground on, in `plan`).
    The eight: x = (w / 2) sin(phi), y = (w / 4) sin(2 phi), and over the ramps phi turns
    so that the loops close: phi(end) = 2 pi loops.
    """

    height: float = 1.0
    width: float = 1.5
    loops: int = 3
    duration_s: float = 20.0
    takeoff_s: float = 2.0
    hover_s: float = 1.0
    ramp_s: float = 2.0
    land_s: float = 2.0
    yaw_deg: float = 0.0

    @property
    def eight_start(self) -> float:
        """When the figure-eight starts (its speed ramps in from there)."""
        return self.takeoff_s + self.hover_s

    @property
    def eight_end(self) -> float:
        """When the figure-eight has ramped out (the RMS window's end)."""
        return self.eight_start + self.duration_s + self.ramp_s

    @property
    def end(self) -> float:
        """When the stop is sent (after the landing)."""
        return self.eight_end + self.hover_s + self.land_s

    @property
    def window_s(self) -> tuple[float, float]:
        """The interval the RMS error is taken over: the eight with its ramps."""
        return self.eight_start, self.eight_end

    @property
    def peak_speed_mps(self) -> float:
        """The eight's largest speed, at full rate (where it crosses itself)."""
        omega = 2 * math.pi * self.loops / self.duration_s
        return omega * math.hypot(self.width / 2, self.width / 2)

    def _phase(self, t: float, before: bool = False) -> FloatArray:
        """Return phi and its first three derivatives at t (``before``: see `_smooth`)."""
        omega = 2 * math.pi * self.loops / self.duration_s
        r = self.ramp_s
        tau = min(max(t - self.eight_start, 0.0), self.duration_s + r)
        up = _smooth(tau / r, before)
        down = _smooth((tau - self.duration_s) / r, before)
        phase = omega * r * (self._integral(tau / r) - self._integral((tau - self.duration_s) / r))
        return np.array([phase, omega * (up[0] - down[0]), omega * (up[1] - down[1]) / r,
                         omega * (up[2] - down[2]) / r**2])

    def flat(self, t: float, before: bool = False) -> FloatArray:
        """Return the eight's position and its first three derivatives at t: (4, 3).

        The jerk jumps where the speed ramps end and begin: ``before`` takes its limit
        from below there, else from above.
        """
        phi = self._phase(t, before)
        out = np.zeros((4, 3))
        out[:, 0] = _sine(self.width / 2, phi)
        out[:, 1] = _sine(self.width / 4, 2 * phi)
        out[0, 2] = self.height
        return out

    def __call__(self, t: float) -> Setpoint:
        """Return the analytic setpoint at t (take-off and landing by the smoothstep)."""
        if t >= self.end:
            return Setpoint(np.zeros(3), np.zeros(3), np.zeros(3), stop=True)
        flat = self.flat(t)
        climb = _climb(t, self.height, self.takeoff_s, self.end - self.land_s, self.land_s)
        if climb is not None:   # straight up or down
            flat[:, 2] = climb
        p, v, a, j = flat
        return Setpoint.of_flat(p, v, a, j, yaw_deg=self.yaw_deg)

    @staticmethod
    def _integral(tau: float) -> float:
        """Return the integral of the smoothstep from 0 to tau (past 1, plus tau - 1)."""
        t = min(max(tau, 0.0), 1.0)
        return 2.5 * t**4 - 3 * t**5 + t**6 + max(tau - 1.0, 0.0)

    def pieces(self) -> FloatArray:
        """Return the eight as degree-7 pieces (n, 33), Hermite at evenly spaced knots.

        The ramp in, the full speed and the ramp out are split apart (the jerk jumps
        between them), each into pieces of at most `PIECE_S`, each piece matching the
        eight's position, velocity, acceleration and jerk at its ends, the jerk's limit
        from inside the piece.
        """
        r, full = self.ramp_s, self.duration_s - self.ramp_s
        spans = [(self.eight_start + start, length, math.ceil(length / PIECE_S - 1e-9))
                 for start, length in ((0.0, r), (r, full), (self.duration_s, r)) if length > 0]
        n = sum(count for *_, count in spans)
        if n > MAX_PIECES:
            raise ValueError(f"the eight needs {n} pieces of <= {PIECE_S} s, more than the "
                             f"firmware's {MAX_PIECES}")
        out = np.zeros((n, PIECE_FLOATS))
        row = 0
        for start, length, count in spans:
            h = length / count
            for k in range(count):
                a = self.flat(start + k * h)
                b = self.flat(start + (k + 1) * h, before=True)
                for axis in range(3):
                    out[row, axis * PP_SIZE:(axis + 1) * PP_SIZE] = hermite_piece(
                        a[:, axis], b[:, axis], h)
                out[row, 3 * PP_SIZE] = math.radians(self.yaw_deg)   # the yaw held (rad)
                out[row, -1] = h
                row += 1
        return out

    def plan(self) -> HighLevelPlan:
        """Return the flight for the firmware's planner.

        Take off to ``height`` over ``takeoff_s``, start the eight's pieces at
        ``eight_start``, land to 0 over ``land_s`` after a hover; the planner stops the
        motors when the landing ends. The flight lasts one second more.
        """
        land_at = self.eight_end + self.hover_s
        return HighLevelPlan(
            pieces=self.pieces(),
            commands=(Command(0.0, "takeoff", (self.height, self.takeoff_s)),
                      Command(self.eight_start, "start_trajectory", (1.0,)),
                      Command(land_at, "land", (0.0, self.land_s))),
            window_s=self.window_s,
            duration_s=land_at + self.land_s + 1.0, initial_yaw_deg=self.yaw_deg)


@dataclass(frozen=True)
class GoTos:
    """Take off, then rest-to-rest legs through waypoints, a hover, land.

    Each leg is one degree-7 piece from rest to rest (zero velocity, acceleration and jerk
    at both ends, as the planner's go_to plans them), ``leg_s`` long; the first starts
    where the take-off ends, (0, 0, ``height``). Waypoints in the Crazyflie's frame (m).
    """

    waypoints: tuple[tuple[float, float, float], ...]
    leg_s: tuple[float, ...]
    height: float = 1.0
    takeoff_s: float = 2.0
    hover_s: float = 1.5
    land_s: float = 2.0

    @property
    def legs_start(self) -> float:
        """When the first leg starts (a hover after the take-off)."""
        return self.takeoff_s + 1.0

    @property
    def window_s(self) -> tuple[float, float]:
        """The legs and the hover after them."""
        return self.legs_start, self.legs_start + sum(self.leg_s) + self.hover_s

    def pieces(self) -> FloatArray:
        """Return the legs as degree-7 pieces (n, 33), the yaw 0."""
        if len(self.leg_s) != len(self.waypoints) or len(self.leg_s) > MAX_PIECES:
            raise ValueError(f"one duration per waypoint, at most {MAX_PIECES}")
        out = np.zeros((len(self.leg_s), PIECE_FLOATS))
        here = np.array([0.0, 0.0, self.height])
        for row, (target, duration) in enumerate(zip(self.waypoints, self.leg_s, strict=True)):
            for axis in range(3):
                out[row, axis * PP_SIZE:(axis + 1) * PP_SIZE] = hermite_piece(
                    np.array([here[axis], 0.0, 0.0, 0.0]),
                    np.array([target[axis], 0.0, 0.0, 0.0]), duration)
            out[row, -1] = duration
            here = np.array(target, dtype=float)
        return out

    def plan(self) -> HighLevelPlan:
        """Return the flight for the firmware's planner (it lands where the legs end)."""
        land_at = self.window_s[1]
        return HighLevelPlan(
            pieces=self.pieces(),
            commands=(Command(0.0, "takeoff", (self.height, self.takeoff_s)),
                      Command(self.legs_start, "start_trajectory", (1.0,)),
                      Command(land_at, "land", (0.0, self.land_s))),
            window_s=self.window_s, duration_s=land_at + self.land_s + 1.0)


@dataclass(frozen=True)
class PositionSteps:
    """Step responses: take off, then position steps on each axis in turn, land, stop.

    Take off to ``height`` over ``takeoff_s`` (the smoothstep), then every ``hold_s`` the
    position setpoint jumps by ``step_m`` along x, y, z in turn and back (``rounds``
    times), velocity and acceleration zero: what the law answers with acceleration steps
    that the attitude loop and the motors follow late (`empc_gen.identify`).
    """

    height: float = 1.0
    step_m: float = 0.3
    hold_s: float = 1.5
    rounds: int = 2
    takeoff_s: float = 2.0
    land_s: float = 2.0

    @property
    def steps_start(self) -> float:
        """When the first step is set (a hover after the take-off)."""
        return self.takeoff_s + self.hold_s

    @property
    def end(self) -> float:
        """When the stop is sent (after the landing)."""
        return self.steps_start + 6 * self.rounds * self.hold_s + self.land_s

    def __call__(self, t: float) -> Setpoint:
        """Return the setpoint at t."""
        zero = np.zeros(3)
        if t >= self.end:
            return Setpoint(zero, zero, zero, stop=True)
        z = _climb(t, self.height, self.takeoff_s, self.end - self.land_s, self.land_s)
        if z is not None:
            return Setpoint(np.array([0.0, 0.0, z[0]]), np.array([0.0, 0.0, z[1]]),
                            np.array([0.0, 0.0, z[2]]), np.array([0.0, 0.0, z[3]]))
        position = np.array([0.0, 0.0, self.height])
        k = int((t - self.steps_start) // self.hold_s) if t >= self.steps_start else -1
        if 0 <= k < 6 * self.rounds and k % 2 == 0:   # out on axis (k // 2) % 3, then back
            position[(k // 2) % 3] += self.step_m
        return Setpoint(position, zero, zero)
