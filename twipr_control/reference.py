"""Reference generator: goal pose → smooth, feasible LQR reference with feedforward.

Pure numpy, no rclpy. A goal (X, Y, ψ) in `odom` becomes up to three phases:
turn in place towards the goal, drive straight, turn to the goal yaw (a phase is skipped
when it is negligible, e.g. the paper's 1 m move straight ahead is a single drive).

Drive phase. The pitch/position subsystem `z = [x, θ, ẋ, θ̇]` of the linear model
(A, B rows/columns 0, 1, 3, 4) with the common-mode current `i_c` (i_L = i_R = i_c) is
controllable with one input, hence differentially flat: with `c = e₄ᵀ [b, Ab, A²b, A³b]⁻¹`
the flat output `y ∝ c z` (scaled so y = x at rest; for the paper's numbers
`y = x + 0.101 θ`) gives every state and the input as linear combinations of
y, ẏ, ÿ, y⃛, y⁗. In particular `θ = κ ÿ` (κ = 0.154 rad per m/s²), so the pitch limit
is a bound on ÿ, and a bang-bang ÿ at the limit would be the quickest quasi-static
rest-to-rest move. The profile is not that: it is a smoothed bang-bang with a margin.
ÿ ramps between 0 and ±a_max with quintic smoothsteps of `ramp_time` (ÿ ∈ C², so the
feedforward current is continuous), holds, and (for long moves) cruises at `max_speed`;
`a_max = max_pitch/κ` with `max_pitch` 2.6° (the 3° bar minus 0.4° for noise), lowered
if the feedforward current would exceed `max_feedforward_current`. The motors' voltage
envelope (`MotorEnvelope`, with `voltage_margin`) bounds every plan per wheel: where
R i + L di/dt + K_m ω would exceed (1 − margin)·V_supply the cruise speed comes down
(long moves cruise near 0.42 m/s on 11.1 V), then the acceleration. For the paper's 1 m
move the reference comes to rest at the goal 4.06 s after the goal, against an LP floor
of 3.45 s for resting at 1 m, and the robot enters the 2 cm band at ≈3.57 s, against
a floor of 2.97 s (`FLOOR_1M_REST_S`, `FLOOR_1M_BAND_S`; docs/lqr_reference.md).
A goal behind the robot is reached rolling back when that ends sooner than turning.
The state reference and feedforward are exact for the linear model, so the linear
closed loop follows with zero error; the LQR only corrects noise and model error.

Turn phases. Yaw is the chain `ψ̈ = a66 ψ̇ + b_d i_d` (i_L = −i_d, i_R = +i_d,
`b_d = b62 − b61`): the same smoothed bang-bang on ψ within `max_yaw_accel` and
`max_yaw_rate`, feedforward `i_d = (ψ̈ − a66 ψ̇)/b_d`.

LQR coordinates. The LQR state is the paper's `q = [x, θ, ψ, ẋ, θ̇, ψ̇]`; x is the
along-track distance from the current segment's origin `(X0, Y0)` along its heading
(`RefSample.frame`); during turns and holds the frame heading is the reference yaw, so x
is the position error along the way the robot points. `lqr_state` expresses an estimate
in these coordinates.

Replanning. A goal arriving mid-motion first brings the moving subsystem to rest from
the *current reference state* (matching ÿ, y⃛, y⁗, so q_ref and the feedforward are
continuous), then plans to the new goal from that rest pose.
"""

from __future__ import annotations

import bisect
import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from twipr_control.kernel import horner
from twipr_msgs_py.errors import ParameterError, TwiprError
from twipr_msgs_py.geometry import wrap_angle
from twipr_msgs_py.params.schema import Section, param

if TYPE_CHECKING:
    from twipr_sim.params import RobotPhysics

__all__ = [
    "FLOOR_1M_BAND_S",
    "FLOOR_1M_REST_S",
    "GoalError",
    "MotorEnvelope",
    "Phase",
    "Plan",
    "RefSample",
    "ReferenceGenerator",
    "ReferenceParams",
    "ReferenceParamsError",
    "load_reference_params",
    "lqr_state",
    "plan_path",
    "to_speed",
]



FLOOR_1M_REST_S = 3.45
"""[s] The 1 m move's floor for coming to rest exactly at 1 m: the linear program of
`twipr_control.floors` on the linear model with |θ| ≤ 3°, |i| ≤ 1.5 A and the motors'
voltage |R i + K_m ω| ≤ 11.1 V per wheel gives 3.445 s (the voltage does not bind at
1 m; REFERENCE.md §7, §7c; tests/control/test_floors.py checks it). Compare the plan's
rest time with it."""

FLOOR_1M_BAND_S = 2.97
"""[s] The same LP's floor for entering and staying in the 2 cm band (2.969 s). Compare
the reach (band-entry) time with it."""


_BRAKE_RAMPS = (1.0, 0.5, 0.25, 1.5, 2.25)
"""Ramp times a brake tries, as multiples of `ramp_time` (`ReferenceGenerator._brake`)."""


class GoalError(TwiprError, ValueError):
    """A goal or start pose is not a finite (X, Y, ψ) triple."""


class ReferenceParamsError(ParameterError):
    """Invalid `reference` parameters or a model (A, B) the generator cannot use."""


@dataclass(frozen=True)
class ReferenceParams(Section):
    """The `reference` section of the parameter file (SI units)."""

    SECTION: ClassVar[str] = "reference"
    ERROR: ClassVar[type[ParameterError]] = ReferenceParamsError

    max_pitch: float = param(math.radians(2.6), "rad",
                             "|theta_ref| bound of the planned moves (3 deg limit minus "
                             "margin for noise; the linear model holds well below 20 deg)",
                             1e-4, math.radians(20.0))
    ramp_time: float = param(0.2, "s", "smoothstep time of every acceleration ramp",
                             1e-3, 10.0)
    max_speed: float = param(1.0, "m/s", "cruise speed cap (the motors' voltage envelope "
                             "usually binds first: voltage_margin)", 1e-3, 10.0)
    voltage_margin: float = param(
        0.38, "", "fraction of the supply voltage every plan leaves to the feedback: per "
        "wheel |R i + L di/dt + K_m (x_dot/r -+ psi_dot d/(2r) - theta_dot)| <= (1 - margin) "
        "V_supply along the plan (model section's motor)", 0.0, 0.95)
    min_speed: float = param(0.05, "m/s", "slowest cruise speed the envelope may impose; a "
                             "model whose supply cannot drive it is refused", 1e-3, 10.0)
    max_yaw_rate: float = param(2.0, "rad/s", "yaw-rate cap of turns", 1e-3, 100.0)
    max_yaw_accel: float = param(4.0, "rad/s^2", "yaw acceleration cap of turns",
                                 1e-3, 1000.0)
    max_feedforward_current: float = param(0.75, "A", "feedforward current cap per motor "
                                           "(leaves room for feedback)", 1e-3, 100.0)
    min_distance: float = param(0.005, "m", "goals closer than this are a pure rotation",
                                0.0, 10.0)
    min_turn: float = param(math.radians(0.2), "rad", "turns smaller than this are skipped",
                            0.0, 1.0)
    cross_track_gain: float = param(1.0, "rad/m", "yaw correction per lateral error at full "
                                    "speed", 0.0, 100.0)
    max_goal_distance: float = param(50.0, "m", "goals farther than this from the robot are "
                                     "rejected", 1e-3, 1e4)


def load_reference_params(mapping: Mapping[str, Any] | None) -> ReferenceParams:
    """Validate the `reference` section; missing keys take the defaults."""
    return ReferenceParams.from_mapping(mapping)


@dataclass(frozen=True)
class MotorEnvelope:
    """What one wheel's motor can give: the driver's supply against R i + L di/dt + K_m ω.

    ω is the wheel's speed relative to the body (the motor shaft is fixed to the body),
    ω = (ẋ ± ψ̇ d/2)/r − θ̇, and K_m (at the wheel) is both the torque and the back-EMF
    constant. Built from the controllers' `model` (`from_model`), never from the simulated
    robot. Plain floats; `limit(margin)` is the voltage a plan may use per wheel.
    """

    resistance: float  # R  # [ohm]
    inductance: float  # L  # [H]
    torque_constant: float  # K_m  # [N m/A] = [V s/rad]
    wheel_radius: float  # r  # [m]
    track_width: float  # d  # [m]
    viscous_friction: float  # C  # [N m s/rad]
    supply_voltage: float  # [V]

    @classmethod
    def from_model(cls, model: RobotPhysics) -> MotorEnvelope:
        """From a `ModelParams` or `RobotParams` (fields armature_resistance, ...)."""
        return cls(float(model.armature_resistance), float(model.armature_inductance),
                   float(model.torque_constant), float(model.wheel_radius),
                   float(model.track_width), float(model.viscous_friction),
                   float(model.supply_voltage))

    def limit(self, margin: float) -> float:
        """(1 − margin)·V_supply  # [V]: what a plan may ask of one wheel."""
        return (1.0 - margin) * self.supply_voltage

    def cruise_voltage(self, speed: float) -> float:
        """Voltage [V] that holds a steady straight `speed` [m/s]: back-EMF plus the
        current that balances the viscous friction C·ω."""
        w = speed / self.wheel_radius
        return (self.torque_constant + self.resistance * self.viscous_friction
                / self.torque_constant) * w

    def wheel_voltage(self, current: float, current_rate: float, wheel_rate: float) -> float:
        """R i + L di/dt + K_m ω  # [V] for i [A], di/dt [A/s], ω [rad/s]."""
        return (self.resistance * current + self.inductance * current_rate
                + self.torque_constant * wheel_rate)

    def check(self, params: ReferenceParams) -> None:
        """Raise `ReferenceParamsError` (one line naming the parameters) when the envelope
        leaves no feasible motion: the slowest cruise speed needs more than the plan's
        share of the supply."""
        lim = self.limit(params.voltage_margin)
        need = self.cruise_voltage(params.min_speed)
        if not need < 0.5 * lim:
            raise ReferenceParamsError(
                f"no feasible motion: cruising at reference.min_speed = {params.min_speed:g} "
                f"m/s needs {need:.2f} V per wheel, more than half of (1 - "
                f"reference.voltage_margin) * model.supply_voltage = (1 - "
                f"{params.voltage_margin:g}) * {self.supply_voltage:g} V = {lim:.2f} V "
                "(raise the supply, lower the margin or the minimum speed)")


# --------------------------------------------------------------------------------------
# 1-D profiles of a flat output: pieces of (duration, polynomial of y in local time)


def _hermite5(p0: float, d0: float, dd0: float, p1: float, tau: float) -> np.ndarray:
    """Quintic p(s) on [0, τ] with p, p', p'' = (p0, d0, dd0) at 0 and (p1, 0, 0) at τ."""
    c0, c1, c2 = p0, d0, 0.5 * dd0
    M = np.array([[tau**3, tau**4, tau**5],
                  [3 * tau**2, 4 * tau**3, 5 * tau**4],
                  [6 * tau, 12 * tau**2, 20 * tau**3]])
    rhs = np.array([p1 - (c0 + c1 * tau + c2 * tau**2), -(c1 + 2 * c2 * tau), -2 * c2])
    c3, c4, c5 = np.linalg.solve(M, rhs)
    return np.array([c0, c1, c2, c3, c4, c5])


def _integrate2(acc: np.ndarray, y0: float, v0: float) -> np.ndarray:
    """y(s) = y0 + v0 s + ∫∫ acc: coefficients (ascending) of degree len(acc)+1."""
    k = np.arange(len(acc))
    return np.concatenate([[y0, v0], acc / ((k + 1) * (k + 2))])


def _polyder(c: Sequence[float] | np.ndarray, order: int) -> list[float]:
    """`numpy.polynomial.polynomial.polyder(c, order)` on plain floats: the same
    products (j·c_j, order times), so the same floats, without numpy's per-call cost."""
    d = [float(v) for v in c]
    if order >= len(d):
        return [d[0] * 0] if d else []  # numpy: c[:1]*0
    for _ in range(order):
        d = [j * d[j] for j in range(1, len(d))]
    return d


def _polyval(s: float, c: Sequence[float] | np.ndarray) -> float:
    """`numpy.polynomial.polynomial.polyval(s, c)` at one point, on plain floats: the same
    Horner steps (c_n + s·0, then c_i + c0·s)."""
    c0 = c[-1] + s * 0
    for i in range(2, len(c) + 1):
        c0 = c[-i] + c0 * s
    return float(c0)


def _poly_at(c: Sequence[float] | np.ndarray, s: float, order: int) -> float:
    d = _polyder(c, order) if order else c
    return _polyval(float(s), d) if len(d) else 0.0


def _chain(pieces_acc: list[tuple[float, np.ndarray]], y0: float, v0: float
           ) -> list[tuple[float, np.ndarray]]:
    """Integrate acceleration pieces into y pieces, carrying position and velocity."""
    out = []
    y, v = y0, v0
    for dur, acc in pieces_acc:
        if dur <= 1e-12:
            continue
        c = _integrate2(acc, y, v)
        out.append((dur, c))
        y, v = _poly_at(c, dur, 0), _poly_at(c, dur, 1)
    return out


def _rest_to_rest(D: float, a: float, v_max: float, tau: float) -> list[tuple[float, np.ndarray]]:
    """Smoothed bang-bang from y = 0 to y = D, at rest at both ends (|ÿ| ≤ a, |ẏ| ≤ v_max).

    ÿ: ramp 0→a (τ), hold h, ramp a→0 (τ), cruise c, ramp 0→−a (τ), hold h, ramp −a→0 (τ).
    Each ramp averages half its level, so v_peak = a(τ + h) and D = v_peak (2τ + h + c).
    """
    sgn = 1.0 if D >= 0 else -1.0
    D = abs(D)
    h = 0.5 * (-3.0 * tau + math.sqrt(tau * tau + 4.0 * D / a))
    if h < 0.0:
        h, a = 0.0, D / (2.0 * tau * tau)
    c = 0.0
    if a * (tau + h) > v_max:
        h = v_max / a - tau
        if h < 0.0:
            h, a = 0.0, v_max / tau
        c = D / v_max - (2.0 * tau + h)
    a *= sgn
    acc = [
        (tau, _hermite5(0.0, 0.0, 0.0, a, tau)),
        (h, np.array([a])),
        (tau, _hermite5(a, 0.0, 0.0, 0.0, tau)),
        (c, np.array([0.0])),
        (tau, _hermite5(0.0, 0.0, 0.0, -a, tau)),
        (h, np.array([-a])),
        (tau, _hermite5(-a, 0.0, 0.0, 0.0, tau)),
    ]
    return _chain(acc, 0.0, 0.0)


def _to_rest(y0: float, v0: float, a0: float, j0: float, s0: float, a_max: float, tau: float
             ) -> list[tuple[float, np.ndarray]]:
    """Bring a flat output moving with (ẏ, ÿ, y⃛, y⁗) = (v0, a0, j0, s0) to rest, fast
    (`to_speed` with target 0)."""
    return to_speed(y0, v0, a0, j0, s0, 0.0, a_max, tau)


def to_speed(y0: float, v0: float, a0: float, j0: float, s0: float, v_target: float,
             a_max: float, tau: float, cruise: float = 0.0) -> list[tuple[float, np.ndarray]]:
    """Bring a flat output moving with (ẏ, ÿ, y⃛, y⁗) = (v0, a0, j0, s0) to the speed
    `v_target`, fast, then hold that speed for `cruise` [s]: (duration, polynomial) pieces.

    ÿ: Hermite (a0, j0, s0) → b over τ, hold b for h, ramp b → 0 over τ, with |b| = a_max
    towards the target and h solving ẏ_end = v_target; for a small change h = 0 and
    |b| < a_max.
    """
    tau1 = tau * (1.0 + min(abs(a0) / a_max, 1.0))  # ramp from a0 to ∓a_max at the usual rate
    first0 = _hermite5(a0, j0, s0, 0.0, tau1)
    i0 = float(np.polynomial.polynomial.polyval(tau1, np.polynomial.polynomial.polyint(first0)))
    # ∫ first ramp = i0 + b τ1/2; hold b h; last ramp b τ/2  ⇒  Δv = i0 + b (τ1/2 + h + τ/2)
    need = v_target - v0 - i0
    half = 0.5 * (tau1 + tau)
    if abs(need) < 1e-12:
        b, h = 0.0, 0.0
    else:
        b = math.copysign(a_max, need)
        h = need / b - half
        if h < 0.0:
            h, b = 0.0, need / half
    acc = [
        (tau1, _hermite5(a0, j0, s0, b, tau1)),
        (h, np.array([b])),
        (tau, _hermite5(b, 0.0, 0.0, 0.0, tau)),
        (cruise, np.array([0.0])),
    ]
    return _chain(acc, y0, v0)


# --------------------------------------------------------------------------------------
# phases, plans and samples


@dataclass(frozen=True)
class RefSample:
    """The reference at one instant, in LQR coordinates.

    q_ref: [x, θ, ψ, ẋ, θ̇, ψ̇] (6 floats)  # [m, rad, rad, m/s, rad/s, rad/s]
    u_ff: feedforward (i_L, i_R)  # [A]
    frame: segment origin and heading (X0, Y0, ψ_f) in odom  # [m, m, rad]
    phase: "hold", "turn" or "drive"; cross_track_gain: see `lqr_state`  # [rad/m]
    """

    t: float
    q_ref: tuple[float, float, float, float, float, float]
    u_ff: tuple[float, float]
    frame: tuple[float, float, float]
    phase: str
    cross_track_gain: float = 0.0

    def pose(self) -> tuple[float, float, float]:
        """Reference pose (X, Y, ψ) in odom  # [m, m, rad]."""
        X0, Y0, h = self.frame
        x = self.q_ref[0]
        return (X0 + x * math.cos(h), Y0 + x * math.sin(h), self.q_ref[2])


@dataclass(frozen=True)
class Phase:
    """One phase: `kind` "hold", "turn" (pieces move ψ) or "drive" (pieces move y).

    Pieces are (t_start, t_end, flat-output polynomial, channel polynomials), local time
    s = t − t_start; drive channels are (x, θ, ẋ, θ̇, i_c), turn channels (ψ, ψ̇, i_d).
    """

    kind: str
    t_start: float
    t_end: float
    origin: tuple[float, float]  # [m]
    heading: float  # drive: frame heading = ψ_ref; hold: ψ_ref  # [rad]
    pieces: tuple[tuple[float, float, np.ndarray, tuple[tuple[float, ...], ...]], ...] = ()
    v_scale: float = 0.0  # drive: peak speed of the move, for the cross-track gain  # [m/s]
    braking: bool = False
    forward: bool = True  # drive: the robot moves along its heading (False: backwards)

    def end_pose(self) -> tuple[float, float, float]:
        """(X, Y, ψ) at the end of the phase (at rest)."""
        X0, Y0 = self.origin
        if self.kind == "drive" and self.pieces:
            t0, t1, y, _ = self.pieces[-1]
            d = _poly_at(y, t1 - t0, 0)
            return (X0 + d * math.cos(self.heading), Y0 + d * math.sin(self.heading), self.heading)
        if self.kind == "turn" and self.pieces:
            t0, t1, y, _ = self.pieces[-1]
            return (X0, Y0, _poly_at(y, t1 - t0, 0))
        return (X0, Y0, self.heading)


_horner = horner  # a channel polynomial at s: twipr_control.kernel's text


@dataclass(frozen=True)
class Plan:
    """A planned motion: phases from `t0`, at rest at the goal from `arrival_time` on."""

    t0: float
    start: tuple[float, float, float]  # pose the plan starts from (after any braking)
    goal: tuple[float, float, float]  # (X, Y, ψ) with ψ unwrapped near the start yaw
    phases: tuple[Phase, ...]
    _starts: tuple[float, ...] = ()

    @property
    def arrival_time(self) -> float:
        """Time the reference comes to rest at the goal  # [s]."""
        return self.phases[-1].t_start

    def phase_at(self, t: float) -> Phase:
        """The phase active at time t (the first one before t0, the hold after arrival)."""
        i = bisect.bisect_right(self._starts, t) - 1
        return self.phases[max(i, 0)]

    def sample(self, t: float, ct_gain: float = 0.0) -> RefSample:
        """Reference at time t (plain floats; cheap enough for the 2.5 ms loop)."""
        ph = self.phase_at(t)
        X0, Y0 = ph.origin
        if ph.kind == "hold" or not ph.pieces:
            return RefSample(t, (0.0, 0.0, ph.heading, 0.0, 0.0, 0.0), (0.0, 0.0),
                             (X0, Y0, ph.heading), "hold", 0.0)
        pcs = ph.pieces
        k = 0
        while k + 1 < len(pcs) and t >= pcs[k + 1][0]:
            k += 1
        t_a, t_b, _, ch = pcs[k]
        s = min(max(t - t_a, 0.0), t_b - t_a)
        if ph.kind == "drive":
            x, th, xd, thd, ic = (horner(ch[0], s), horner(ch[1], s), horner(ch[2], s),
                                  horner(ch[3], s), horner(ch[4], s))
            if ph.v_scale > 0.0:  # steer with the speed; backwards the lateral error flips
                g = ct_gain * (max(xd, 0.0) if ph.forward else min(xd, 0.0)) / ph.v_scale
            else:
                g = 0.0
            return RefSample(t, (x, th, ph.heading, xd, thd, 0.0), (ic, ic),
                             (X0, Y0, ph.heading), "drive", g)
        psi, psid, i_d = horner(ch[0], s), horner(ch[1], s), horner(ch[2], s)
        return RefSample(t, (0.0, 0.0, psi, 0.0, 0.0, psid), (-i_d, i_d), (X0, Y0, psi),
                         "turn", 0.0)

    def flat_state(self, t: float) -> tuple[str, tuple[float, ...]]:
        """(kind, (y, ẏ, ÿ, y⃛, y⁗)) of the moving subsystem at t (zeros when holding)."""
        ph = self.phase_at(t)
        if ph.kind == "hold" or not ph.pieces or t >= ph.t_end:
            return "hold", (0.0,) * 5
        pcs = ph.pieces
        k = 0
        while k + 1 < len(pcs) and t >= pcs[k + 1][0]:
            k += 1
        t_a, t_b, y, _ = pcs[k]
        s = min(max(t - t_a, 0.0), t_b - t_a)
        return ph.kind, tuple(_poly_at(y, s, n) for n in range(5))


def plan_path(plan: Plan, dt: float = 0.05) -> list[tuple[float, float, float]]:
    """Reference poses (X, Y, ψ) from t0 to arrival every dt [s] (for nav_msgs/Path)."""
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be > 0 [s], got {dt}")
    t_end = plan.arrival_time
    n = max(math.ceil((t_end - plan.t0) / dt), 0)
    times = [plan.t0 + i * dt for i in range(n)] + [t_end]
    return [plan.sample(t).pose() for t in times]


def lqr_state(X: float, Y: float, psi: float, x_dot: float, theta: float, theta_dot: float,
              psi_dot: float, sample: RefSample) -> tuple[float, float, float, float, float, float]:
    """The estimate in the LQR coordinates of `sample`: q = [x, θ, ψ, ẋ, θ̇, ψ̇].

    x = (X − X0, Y − Y0) projected on the frame heading. ψ is unwrapped to within π of
    ψ_ref. While driving, the lateral offset e (left of the track positive) is added as
    `cross_track_gain · e` to ψ, so the yaw loop steers back onto the line (the gain is
    scaled with the reference speed and is zero at rest, keeping q continuous).
    """
    X0, Y0, h = sample.frame
    dX, dY = X - X0, Y - Y0
    ch, sh = math.cos(h), math.sin(h)
    x = dX * ch + dY * sh
    psi_ref = sample.q_ref[2]
    q_psi = psi_ref + wrap_angle(psi - psi_ref)
    if sample.cross_track_gain:
        q_psi += sample.cross_track_gain * (dY * ch - dX * sh)
    return (x, theta, q_psi, x_dot, theta_dot, psi_dot)


def _pose(p: Any, what: str) -> tuple[float, float, float]:
    try:
        X, Y, psi = (float(v) for v in p)
    except (TypeError, ValueError) as exc:
        raise GoalError(f"{what} must be (X [m], Y [m], yaw [rad]), got {p!r}") from exc
    if not all(math.isfinite(v) for v in (X, Y, psi)):
        raise GoalError(f"{what} must be finite, got {(X, Y, psi)}")
    return X, Y, psi


class ReferenceGenerator:
    """Plans goal moves on the linear model (A, B) and samples the reference.

    A (6, 6), B (6, 2): the linearised model in the paper's state/input order (e.g.
    `twipr_sim.plant.linearize(params)`). Before any goal it holds `pose0`.
    motor: the motors' voltage envelope (`MotorEnvelope.from_model`); every plan then
    keeps each wheel's voltage within (1 − voltage_margin)·V_supply (None: no voltage
    bound, only pitch and current). Raises `ReferenceParamsError`.
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, params: ReferenceParams | None = None,
                 pose0: Sequence[float] = (0.0, 0.0, 0.0), t0: float = 0.0,
                 motor: MotorEnvelope | None = None) -> None:
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        if A.shape != (6, 6) or B.shape != (6, 2):
            raise ReferenceParamsError(f"A must be 6x6 and B 6x2, got {A.shape} and {B.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise ReferenceParamsError("A and B must be finite")
        self.params = params if params is not None else ReferenceParams()
        self.motor = motor
        if motor is not None:
            motor.check(self.params)
        idx = [0, 1, 3, 4]
        A4 = A[np.ix_(idx, idx)]
        b4 = B[idx] @ np.array([1.0, 1.0])
        ctrb = np.column_stack([np.linalg.matrix_power(A4, k) @ b4 for k in range(4)])
        if np.linalg.cond(ctrb) > 1e14:
            raise ReferenceParamsError("the pitch/position subsystem is not controllable")
        c = np.linalg.solve(ctrb.T, np.array([0.0, 0.0, 0.0, 1.0]))
        T = np.vstack([c @ np.linalg.matrix_power(A4, k) for k in range(4)])
        Winv = np.linalg.inv(T)
        scale = float(c[0])
        if abs(scale) < 1e-12:
            raise ReferenceParamsError("flat output does not contain x; unexpected model")
        # z = W Y[0:4], i_c = wu · Y[0:5], with y normalised so y = x at rest
        self._W = scale * Winv
        cA4 = c @ np.linalg.matrix_power(A4, 4)
        self._wu = scale * np.concatenate([-(cA4 @ Winv), [1.0]])
        self._W_rows = [[float(v) for v in row] for row in self._W]  # as plain floats
        self._wu_row = [float(v) for v in self._wu]
        self.kappa = float(self._W[1, 2])  # θ per ÿ  # [rad per m/s²]
        self.a66 = float(A[5, 5])  # [1/s]
        self.b_d = float(B[5, 1] - B[5, 0])  # ψ̈ per differential current  # [rad/s² per A]
        if abs(self.b_d) < 1e-9:
            raise ReferenceParamsError("B gives no yaw authority (b62 − b61 = 0)")
        self._plan = self._hold_plan(t0, _pose(pose0, "pose0"))

    def fresh(self, pose0: Sequence[float] = (0.0, 0.0, 0.0), t0: float = 0.0
              ) -> ReferenceGenerator:
        """A generator of the same design holding `pose0` from t0 [s]: its constants are
        shared, nothing is recomputed (one per run)."""
        other = copy.copy(self)
        other._plan = other._hold_plan(t0, _pose(pose0, "pose0"))
        return other

    # -- public API ----------------------------------------------------------------------

    @property
    def current_plan(self) -> Plan:
        """The plan being followed (a hold plan before any goal)."""
        return self._plan

    @property
    def arrival_time(self) -> float:
        """Arrival time of the current plan  # [s]."""
        return self._plan.arrival_time

    def done(self, t: float) -> bool:
        """True once the reference is at rest at the goal."""
        return t >= self._plan.arrival_time

    def sample(self, t: float) -> RefSample:
        """Reference at time t [s]."""
        return self._plan.sample(t, self.params.cross_track_gain)

    def reset(self, t: float, pose: Sequence[float]) -> Plan:
        """Drop any plan and hold `pose` (X, Y, ψ) from t on (e.g. at start-up)."""
        self._plan = self._hold_plan(t, _pose(pose, "pose"))
        return self._plan

    def plan(self, t0: float, pose0: Sequence[float] | None, goal: Sequence[float]) -> Plan:
        """Plan from time t0 to `goal` (X, Y, ψ) in odom and follow it; returns the plan.

        At rest, the move starts from `pose0` (the current estimate; None = the reference
        pose). Mid-motion, pose0 is ignored: the reference is first brought to rest from
        its current state (continuous q_ref and feedforward), then planned to the goal.
        Re-sending the goal being followed keeps the current plan. Raises GoalError.
        """
        gX, gY, gpsi = _pose(goal, "goal")
        if not math.isfinite(t0):
            raise GoalError(f"t0 must be finite, got {t0}")
        cur = self._plan
        p = self.params
        if (t0 < cur.arrival_time and math.hypot(gX - cur.goal[0], gY - cur.goal[1])
                < p.min_distance and abs(wrap_angle(gpsi - cur.goal[2])) < max(p.min_turn, 1e-9)):
            return cur
        kind, fs = cur.flat_state(t0)
        phases: list[Phase] = []
        if kind == "hold":
            ref = cur.sample(t0).pose()
            start = _pose(pose0, "pose0") if pose0 is not None else ref
            # keep the reference yaw continuous: same angle, unwrapped near the old reference
            start = (start[0], start[1], ref[2] + wrap_angle(start[2] - ref[2]))
            t_start = t0
        else:
            ph = cur.phase_at(t0)
            brake = self._brake(ph, t0, fs)
            phases.append(brake)
            start = brake.end_pose()
            t_start = brake.t_end
        phases += self._phases(t_start, start, (gX, gY, gpsi))
        end = phases[-1].end_pose() if phases else start
        phases.append(Phase("hold", phases[-1].t_end if phases else t0, math.inf,
                            (end[0], end[1]), end[2]))
        gpsi_u = end[2] + wrap_angle(gpsi - end[2])
        self._plan = Plan(t0, start, (gX, gY, gpsi_u), tuple(phases),
                          tuple(ph.t_start for ph in phases))
        return self._plan

    def stop(self, t: float) -> Plan:
        """Stop the plan at t [s]: brake to rest from the reference state (continuous
        q_ref and feedforward, within the pitch limit), then hold there.

        The plan keeps its goal (`Plan.goal`), so a caller can plan to it again once the
        robot is balanced (`twipr_control.outer_loop`). A stopped reference asks for no
        more speed, so the motors' whole headroom goes to balancing. (Braking from the
        *estimated* state instead was tried and measured worse: after a push the flat
        output of the estimate asks for a violent catch that the motors cannot give.)
        """
        cur = self._plan
        kind, fs = cur.flat_state(t)
        if kind == "hold":
            return cur
        brake = self._brake(cur.phase_at(t), t, fs)
        end = brake.end_pose()
        hold = Phase("hold", brake.t_end, math.inf, (end[0], end[1]), end[2])
        self._plan = Plan(t, end, cur.goal, (brake, hold), (brake.t_start, hold.t_start))
        return self._plan

    # -- internals -----------------------------------------------------------------------

    def _hold_plan(self, t: float, pose: tuple[float, float, float]) -> Plan:
        ph = Phase("hold", t, math.inf, (pose[0], pose[1]), pose[2])
        return Plan(t, pose, pose, (ph,), (t,))

    def drive_channels(self, y: np.ndarray) -> tuple[tuple[float, ...], ...]:
        """(x, θ, ẋ, θ̇, i_c) polynomials (ascending coefficients) of a drive's flat-output
        polynomial y (local time)."""
        return self._drive_channels(y)

    def turn_channels(self, y: np.ndarray) -> tuple[tuple[float, ...], ...]:
        """(ψ, ψ̇, i_d) polynomials of a turn's yaw polynomial y (local time)."""
        return self._turn_channels(y)

    def _drive_channels(self, y: np.ndarray) -> tuple[tuple[float, ...], ...]:
        # row i = W[i,0]·y + W[i,1]·y' + … (derivatives padded with zeros to len(y)),
        # summed from 0 in that order, coefficient by coefficient: numpy's floats
        n = len(y)
        d = [float(v) for v in y]
        ders = [d]
        for k in range(1, 5):  # each derivative from the last: `_polyder`'s products
            d = [j * d[j] for j in range(1, len(d))] if k < n else _polyder(y, k)
            ders.append(d + [0.0] * (n - len(d)))
        rows = [(self._W_rows[i], 4) for i in range(4)] + [(self._wu_row, 5)]
        out = []
        for w, m in rows:
            terms = list(zip(w[:m], ders[:m], strict=True))
            r = []
            for j in range(n):
                acc = 0.0  # sum's start: 0 + a is a, exactly
                for wk, dk in terms:
                    acc = acc + wk * dk[j]
                r.append(acc)
            out.append(tuple(r))
        return tuple(out)

    def _turn_channels(self, y: np.ndarray) -> tuple[tuple[float, ...], ...]:
        d1 = [*_polyder(y, 1), 0.0]
        d2 = [*_polyder(y, 2), 0.0, 0.0]
        if not len(d1) == len(d2) == len(y):  # numpy would not broadcast them either
            raise ValueError(f"a turn's yaw polynomial needs 3 coefficients, got {len(y)}")
        a66, b_d = self.a66, self.b_d
        i_d = tuple((b - a66 * a) / b_d for a, b in zip(d1, d2, strict=True))
        return (tuple(float(v) for v in y), tuple(d1), i_d)

    def _make_phase(self, kind: str, t0: float, origin: tuple[float, float], heading: float,
                    pcs: list[tuple[float, np.ndarray]], braking: bool = False,
                    v_scale: float | None = None, forward: bool = True) -> Phase:
        chan = self._drive_channels if kind == "drive" else self._turn_channels
        out = []
        t = t0
        for dur, y in pcs:
            out.append((t, t + dur, y, chan(y)))
            t += dur
        if v_scale is None:
            v_scale = max((abs(_poly_at(y, 0.5 * d, 1)) for d, y in pcs), default=0.0)
            v_scale = max(v_scale, max((abs(_poly_at(y, 0.0, 1)) for _, y in pcs), default=0.0))
        return Phase(kind, t0, t, origin, heading, tuple(out), v_scale, braking, forward)

    @staticmethod
    def _peaks(ph: Phase, n_per_piece: int = 60) -> np.ndarray:
        """max |channel| over the phase, per channel (sampled densely)."""
        P = np.polynomial.polynomial
        peaks = None
        for t_a, t_b, _, ch in ph.pieces:
            s = np.linspace(0.0, t_b - t_a, n_per_piece)
            if len({len(c) for c in ch}) == 1:  # every channel at once, the same floats
                vals = np.abs(P.polyval(s, np.array(ch).T)).max(axis=1)
            else:
                vals = np.array([np.abs(P.polyval(s, np.array(c))).max() for c in ch])
            peaks = vals if peaks is None else np.maximum(peaks, vals)
        return peaks if peaks is not None else np.zeros(5)

    def voltage_peak(self, ph: Phase, n_per_piece: int = 60) -> float:
        """max |V| [V] of one wheel along a drive or turn phase (the envelope's
        R i + L di/dt + K_m ω of the feedforward; 0 without a `motor`)."""
        if self.motor is None or not ph.pieces:
            return 0.0
        P = np.polynomial.polynomial
        peak = 0.0
        for t_a, t_b, _, ch in ph.pieces:
            v = np.array(self._voltage_coefficients(ph.kind, ch))
            s = np.linspace(0.0, t_b - t_a, n_per_piece)
            peak = max(peak, float(np.abs(P.polyval(s, v)).max()))
        return peak

    def _voltage_coefficients(self, kind: str, ch: tuple[tuple[float, ...], ...]
                              ) -> list[float]:
        """V = R i + L di/dt + K_m ω of one piece's channels, coefficient by coefficient
        (plain floats; a `motor` is set)."""
        env = self.motor
        assert env is not None
        R, L, K_m, r = env.resistance, env.inductance, env.torque_constant, env.wheel_radius
        if kind == "drive":
            i = list(ch[4])
            w = [a / r - b for a, b in zip(ch[2], ch[3], strict=True)]
        else:
            i = list(ch[2])
            half = 0.5 * env.track_width / r
            w = [a * half for a in ch[1]]
        di = [*_polyder(i, 1), 0.0]
        n = max(len(i), len(w))
        i, di, w = (c + [0.0] * (n - len(c)) for c in (i, di, w))
        return [R * a + L * b + K_m * c for a, b, c in zip(i, di, w, strict=True)]

    def _phase_peaks(self, ph: Phase, n_per_piece: int = 60) -> tuple[np.ndarray, float]:
        """(`_peaks(ph)`, `voltage_peak(ph)`) from one evaluation per piece: the channels
        and the voltage stacked, the same floats as each alone."""
        if self.motor is None or not ph.pieces:
            return self._peaks(ph, n_per_piece), self.voltage_peak(ph, n_per_piece)
        P = np.polynomial.polynomial
        peaks = None
        peak = 0.0
        for t_a, t_b, _, ch in ph.pieces:
            rows = [*ch, self._voltage_coefficients(ph.kind, ch)]
            if len({len(c) for c in rows}) != 1:
                return self._peaks(ph, n_per_piece), self.voltage_peak(ph, n_per_piece)
            s = np.linspace(0.0, t_b - t_a, n_per_piece)
            vals = np.abs(P.polyval(s, np.array(rows).T)).max(axis=1)
            peaks = vals[:-1] if peaks is None else np.maximum(peaks, vals[:-1])
            peak = max(peak, float(vals[-1]))
        assert peaks is not None
        return peaks, peak

    def steady_speed(self) -> float:
        """The highest straight speed [m/s] the envelope holds steadily (inf without a
        `motor`): where every plan's cruise starts, and the velocity commands' cap."""
        env = self.motor
        return math.inf if env is None else self._rate_cap(math.inf, env.cruise_voltage(1.0))

    def _rate_cap(self, cap: float, volts_per_unit: float) -> float:
        """`cap` lowered to what the envelope holds steadily: 95 % of the plan's voltage
        share over `volts_per_unit` [V per m/s or per rad/s] (the caller keeps its own
        floor, `min_speed`)."""
        env = self.motor
        if env is None:
            return cap
        return min(cap, 0.95 * env.limit(self.params.voltage_margin) / volts_per_unit)

    def _drive(self, t0: float, origin: tuple[float, float], heading: float, D: float) -> Phase:
        p = self.params
        env = self.motor
        a = p.max_pitch / abs(self.kappa)
        v = p.max_speed
        lim = math.inf
        if env is not None:
            lim = env.limit(p.voltage_margin)
            v = max(min(p.min_speed, v), self._rate_cap(v, env.cruise_voltage(1.0)))
        for _ in range(80):
            ph = self._make_phase("drive", t0, origin, heading,
                                  _rest_to_rest(D, a, v, p.ramp_time), forward=D >= 0.0)
            pk, v_peak = self._phase_peaks(ph)
            ratio = max(pk[1] / p.max_pitch, pk[4] / p.max_feedforward_current)
            ratio_v = v_peak / lim
            if ratio <= 1.0 + 1e-9 and ratio_v <= 1.0 + 1e-9:
                return ph
            if ratio > 1.0 + 1e-9:
                a *= min(0.99, 0.995 / ratio)
            elif v > p.min_speed:  # the back-EMF binds: cruise slower
                v = max(p.min_speed, v * min(0.99, 0.995 / ratio_v))
            else:  # slow already: accelerate more gently
                a *= min(0.99, 0.995 / ratio_v)
        return ph

    def _turn(self, t0: float, origin: tuple[float, float], psi0: float, dpsi: float) -> Phase:
        p = self.params
        env = self.motor
        a = p.max_yaw_accel
        w = p.max_yaw_rate
        lim = math.inf
        if env is not None:
            lim = env.limit(p.voltage_margin)
            w = self._rate_cap(w, env.torque_constant * 0.5 * env.track_width
                               / env.wheel_radius)
        w_min = p.min_speed * 2.0 / (env.track_width if env is not None else 1.0)
        for _ in range(80):
            pcs = [(d, y + np.eye(len(y))[0] * psi0)
                   for d, y in _rest_to_rest(dpsi, a, w, p.ramp_time)]
            ph = self._make_phase("turn", t0, origin, psi0, pcs)
            pk, v_peak = self._phase_peaks(ph)
            ratio = pk[2] / p.max_feedforward_current
            ratio_v = v_peak / lim
            if ratio <= 1.0 + 1e-9 and ratio_v <= 1.0 + 1e-9:
                return ph
            if ratio > 1.0 + 1e-9:
                a *= min(0.99, 0.995 / ratio)
            elif w > w_min:
                w = max(w_min, w * min(0.99, 0.995 / ratio_v))
            else:
                a *= min(0.99, 0.995 / ratio_v)
        return ph

    def _brake(self, ph: Phase, t0: float, fs: tuple[float, ...]) -> Phase:
        p = self.params
        if ph.kind == "drive":
            a_max = p.max_pitch / abs(self.kappa)
        else:
            a_max = p.max_yaw_accel
        # the usual ramp first; then quicker and slower ones (mid-ramp, with a large jerk
        # and snap, a slower first ramp lets the Hermite overshoot more, not less): the
        # first within 5 % of the bound, else the one with the smallest peak
        best: tuple[float, Phase] | None = None
        for scale in _BRAKE_RAMPS:
            pcs = _to_rest(fs[0], fs[1], fs[2], fs[3], fs[4], a_max=a_max,
                           tau=p.ramp_time * scale)
            out = self._make_phase(ph.kind, t0, ph.origin, ph.heading, pcs, braking=True,
                                   v_scale=ph.v_scale, forward=ph.forward)
            pk = self._peaks(out)
            over = pk[1] / p.max_pitch if ph.kind == "drive" else pk[2] / p.max_feedforward_current
            if over <= 1.05:
                return out
            if best is None or over < best[0]:
                best = (over, out)
        assert best is not None
        return best[1]

    def _phases(self, t: float, start: tuple[float, float, float],
                goal: tuple[float, float, float]) -> list[Phase]:
        """Turn, drive, turn: forwards, or backwards when that ends sooner (a goal behind
        the robot is reached by rolling back, as a differential-drive planner does)."""
        X0, Y0, psi = start
        gX, gY = goal[0], goal[1]
        if math.hypot(gX - X0, gY - Y0) < self.params.min_distance:
            return self._route(t, start, goal, 1.0)
        bearing = wrap_angle(math.atan2(gY - Y0, gX - X0) - psi)
        if abs(bearing) <= 0.5 * math.pi:  # ahead: forwards (the paper's moves)
            return self._route(t, start, goal, 1.0)
        ahead = self._route(t, start, goal, 1.0)
        back = self._route(t, start, goal, -1.0)
        return back if back[-1].t_end < ahead[-1].t_end else ahead

    def _route(self, t: float, start: tuple[float, float, float],
               goal: tuple[float, float, float], direction: float) -> list[Phase]:
        """The phases driving forwards (direction +1) or backwards (−1) to `goal`."""
        p = self.params
        X0, Y0, psi = start
        gX, gY, gpsi = goal
        dist = math.hypot(gX - X0, gY - Y0)
        out: list[Phase] = []
        origin = (X0, Y0)
        if dist >= p.min_distance:
            bearing = math.atan2(gY - Y0, gX - X0)
            if direction < 0.0:
                bearing += math.pi  # the robot faces away from the goal
            d1 = wrap_angle(bearing - psi)
            if abs(d1) >= p.min_turn:
                out.append(self._turn(t, origin, psi, d1))
                t = out[-1].t_end
            psi += d1  # below min_turn the drive heading steps by < min_turn
            out.append(self._drive(t, origin, psi, direction * dist))
            t = out[-1].t_end
            origin = (gX, gY)
        d2 = wrap_angle(gpsi - psi)
        if abs(d2) >= p.min_turn:
            out.append(self._turn(t, origin, psi, d2))
        return out
