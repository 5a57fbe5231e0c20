"""Nonlinear TWIPR plant: eq. (1)-(6) corrected (REFERENCE §4) plus two DC motors.

Mechanics (derivation in docs/plant.md; Lagrangian of Kim et al. 2005, the paper's [21],
with the non-holonomic rolling constraint handled by the moving-frame terms):

    [m11      Ml cosθ] [ẍ]   [ (τL+τR)/r + Ml sinθ (θ̇² + ψ̇²) − (M+2m) g sinα cosψ           ]
    [Ml cosθ  m22    ] [θ̈] = [ −(τL+τR) + Mgl (cosα sinθ − sinα cosψ cosθ) + ΔI sinθ cosθ ψ̇² ]

    m33(θ) ψ̈ = (τR−τL) d/(2r) − 2ΔI sinθ cosθ θ̇ψ̇ − Ml ẋ ψ̇ sinθ + Mgl sinα sinψ sinθ

with m11 = M+2m+2J/r², m22 = Ml²+I2, ΔI = Ml²+I1−I3,
m33(θ) = I3+2K+md²/2+Jd²/(2r²) + ΔI sin²θ, α the floor slope, and the wheel torques
τ = K_m i − C ω_rel (viscous friction on the wheel speed relative to the body).
Motors: L di/dt = v − R i − K_m ω_rel, ω_rel,L = (ẋ − ψ̇d/2)/r − θ̇,
ω_rel,R = (ẋ + ψ̇d/2)/r − θ̇; v clipped to ±supply and held (ZOH) from the instant it
takes over: with the current loop's delay robot.current_loop_delay_samples = n + f, the
command computed from the sample of t_k acts from t_k + (n + f)·Ts, so a step with f > 0
is two ZOH segments (previous command, then the new one), each integrated on its own.

`TwiprPlant.step` runs a numba kernel (twipr_sim.kernel) that repeats the plain-Python
float code of this module operation for operation, so both give bit-identical states;
`TwiprPlant(..., compiled=False)` runs the Python code (the reference). The default integrator
is a Lawson (integrating-factor) RK4 on the current's deviation from its quasi-steady
value, which integrates the electrical pole −R/L and the ZOH voltage exactly; with the
default 2 substeps per 0.25 ms (twice the 0.123 ms time constant) the current error stays
below 0.03 mA (measured against solve_ivp, docs/plant.md).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from twipr_sim.params import RobotParams, SimParams, TwiprParams
from twipr_sim.safety import SafetyParams, pitch_from_gravity, upright_pitch
from twipr_sim.sensors import SensorSuite

__all__ = [
    "STATE_NAMES",
    "Push",
    "SimulatedRobot",
    "TwiprPlant",
    "check_pushes",
    "energy",
    "first_step",
    "force_per_step",
    "linearize",
    "make_sim",
    "mechanics_rhs",
    "push_messages",
]

STATE_NAMES: tuple[str, ...] = (
    "x", "theta", "psi", "x_dot", "theta_dot", "psi_dot", "i_L", "i_R", "X", "Y")
"""Full state: path x [m], pitch θ [rad], yaw ψ [rad], their rates [m/s, rad/s, rad/s],
armature currents [A], position X, Y [m] in the odom frame."""

_Accel = Callable[[float, float, float, float, float, float, float, float],
                  tuple[float, float, float]]


def _robot(params: RobotParams | TwiprParams) -> RobotParams:
    if isinstance(params, TwiprParams):
        return params.robot
    if isinstance(params, RobotParams):
        return params
    raise TypeError(f"expected RobotParams or TwiprParams, got {type(params).__name__}")


def _accel_constants(p: RobotParams, slope: float) -> tuple[float, ...]:
    """(m11, m22, Ml, ΔI, m33_0, 1/r, d/(2r), Mgl cosα, Mgl sinα, (M+2m) g sinα, l).

    l [m] is the lever of a push at the body's centre of mass (Q_θ = F l cosθ).

    The one place these are computed: `_make_accel`'s closures and the compiled kernel
    (twipr_sim.kernel) use the same floats.
    """
    M, m, l, r, d, g = p.M, p.m, p.l, p.r, p.d, p.g  # noqa: E741 - paper symbols
    m11 = M + 2.0 * m + 2.0 * p.J / r**2  # [kg]
    m22 = M * l**2 + p.I2  # [kg m^2]
    Ml = M * l  # [kg m]
    dI = M * l**2 + p.I1 - p.I3  # ΔI [kg m^2]
    m33_0 = p.I3 + 2.0 * p.K + m * d**2 / 2.0 + p.J * d**2 / (2.0 * r**2)  # [kg m^2]
    inv_r = 1.0 / r
    d2r = d / (2.0 * r)
    Mgl_c = M * g * l * math.cos(slope)  # [N m]
    Mgl_s = M * g * l * math.sin(slope)  # [N m]
    Fslope = (M + 2.0 * m) * g * math.sin(slope)  # [N]
    return m11, m22, Ml, dI, m33_0, inv_r, d2r, Mgl_c, Mgl_s, Fslope, l


def _contact_constants(p: RobotParams) -> tuple[float, float]:
    """(θ_c, k): the body's contact pitch [rad] and k = Ml cosθ_c / m11 [m].

    k carries the body's pitch rate into the path speed where the floor stops the body:
    the impact conserves the x momentum m11 ẋ + Ml cosθ θ̇ (ẋ⁺ = ẋ⁻ + k θ̇⁻), and while
    it rests there ẍ = ẍ_free + k θ̈_free (the x equation with θ̈ = 0).
    """
    thc = p.body_contact_pitch
    m11 = p.M + 2.0 * p.m + 2.0 * p.J / p.r**2
    return thc, p.M * p.l * math.cos(thc) / m11


def _make_accel(p: RobotParams, slope: float) -> _Accel:
    """Closure (θ, ψ, ẋ, θ̇, ψ̇, τL, τR, F) -> (ẍ, θ̈, ψ̈) with the constants pre-computed.

    τL, τR [N m] are the net torques the axles apply to the wheels (motor minus
    friction); the body gets −τ. F [N] is a push along the heading at the body's centre
    of mass: Q_x = F, Q_θ = F l cosθ (docs/plant.md); F = 0 adds no operation. Floats
    only: this runs 4 times per 0.25 ms step. Free body (no floor contact).
    """
    m11, m22, Ml, dI, m33_0, inv_r, d2r, Mgl_c, Mgl_s, Fslope, l_arm = _accel_constants(
        p, slope)
    sin, cos = math.sin, math.cos

    if slope == 0.0:
        def accel(th: float, psi: float, xd: float, thd: float, psid: float,
                  tauL: float, tauR: float, F: float) -> tuple[float, float, float]:
            s = sin(th)
            c = cos(th)
            psid2 = psid * psid
            tau = tauL + tauR
            Fx = tau * inv_r + Ml * s * (thd * thd + psid2)
            Ft = -tau + Mgl_c * s + dI * s * c * psid2
            if F:
                Fx = Fx + F
                Ft = Ft + F * l_arm * c
            a12 = Ml * c
            det = m11 * m22 - a12 * a12
            return ((m22 * Fx - a12 * Ft) / det,
                    (m11 * Ft - a12 * Fx) / det,
                    ((tauR - tauL) * d2r - (2.0 * dI * c * thd + Ml * xd) * psid * s)
                    / (m33_0 + dI * s * s))
        return accel

    def accel_slope(th: float, psi: float, xd: float, thd: float, psid: float,
                    tauL: float, tauR: float, F: float) -> tuple[float, float, float]:
        s = sin(th)
        c = cos(th)
        cp = cos(psi)
        psid2 = psid * psid
        tau = tauL + tauR
        Fx = tau * inv_r + Ml * s * (thd * thd + psid2) - Fslope * cp
        Ft = -tau + Mgl_c * s - Mgl_s * cp * c + dI * s * c * psid2
        if F:
            Fx = Fx + F
            Ft = Ft + F * l_arm * c
        a12 = Ml * c
        det = m11 * m22 - a12 * a12
        return ((m22 * Fx - a12 * Ft) / det,
                (m11 * Ft - a12 * Fx) / det,
                ((tauR - tauL) * d2r - (2.0 * dI * c * thd + Ml * xd) * psid * s
                 + Mgl_s * sin(psi) * s) / (m33_0 + dI * s * s))
    return accel_slope


def mechanics_rhs(params: RobotParams | TwiprParams, q: Sequence[float], i_L: float,
                  i_R: float, slope: float | None = None, force: float = 0.0) -> np.ndarray:
    """q̇ (6,) of the mechanics for q = [x, θ, ψ, ẋ, θ̇, ψ̇] with currents as inputs.

    i_L, i_R [A] are the armature currents (the paper's inputs u, eq. 5), acting through
    each motor's own torque constant (K_m · *_torque_constant_scale). `slope` [rad]
    overrides the robot's floor_slope (None = use it); `force` [N] pushes the body along
    the heading at its centre of mass. The free body: no floor contact. Not for the hot
    loop.
    """
    p = _robot(params)
    alpha = p.floor_slope if slope is None else float(slope)
    _x, th, psi, xd, thd, psid = (float(v) for v in np.asarray(q, dtype=float).reshape(6))
    wL = (xd - psid * p.d / 2.0) / p.r - thd  # [rad/s] wheel speeds relative to the body
    wR = (xd + psid * p.d / 2.0) / p.r - thd
    tauL = p.Km_L * float(i_L) - p.C * wL
    tauR = p.Km_R * float(i_R) - p.C * wR
    xdd, thdd, psidd = _make_accel(p, alpha)(th, psi, xd, thd, psid, tauL, tauR,
                                             float(force))
    return np.array([xd, thd, psid, xdd, thdd, psidd])


def linearize(params: RobotParams | TwiprParams, eps: float = 1e-6
              ) -> tuple[np.ndarray, np.ndarray]:
    """(A 6×6, B 6×2) of q̇ = A q + B u at the upright equilibrium q = 0, u = 0.

    Central differences of `mechanics_rhs` on a flat floor (the design model of
    eq. 22-29); u = [i_L, i_R] [A]. eps is the perturbation [SI units of each entry].
    """
    p = _robot(params)
    if not eps > 0.0:
        raise ValueError(f"eps must be positive, got {eps!r}")
    q0 = np.zeros(6)
    A = np.empty((6, 6))
    B = np.empty((6, 2))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        A[:, j] = (mechanics_rhs(p, q0 + dq, 0.0, 0.0, 0.0)
                   - mechanics_rhs(p, q0 - dq, 0.0, 0.0, 0.0)) / (2.0 * eps)
    for j in range(2):
        du = np.zeros(2)
        du[j] = eps
        B[:, j] = (mechanics_rhs(p, q0, *(du), 0.0)
                   - mechanics_rhs(p, q0, *(-du), 0.0)) / (2.0 * eps)
    return A, B


def energy(params: RobotParams | TwiprParams, q: Sequence[float],
           currents: tuple[float, float] = (0.0, 0.0)) -> float:
    """Total energy [J] on a flat floor: kinetic + potential (axle height 0) + ½ L i².

    Conserved when C = 0 and no voltage is applied except for the R i² losses, so
    tests use it to check the yaw/pitch coupling terms.
    """
    p = _robot(params)
    _x, th, _psi, xd, thd, psid = (float(v) for v in np.asarray(q, dtype=float).reshape(6))
    M, l = p.M, p.l  # noqa: E741 - paper symbols
    m11 = M + 2.0 * p.m + 2.0 * p.J / p.r**2
    m22 = M * l**2 + p.I2
    m33 = (p.I3 + 2.0 * p.K + p.m * p.d**2 / 2.0 + p.J * p.d**2 / (2.0 * p.r**2)
           + (M * l**2 + p.I1 - p.I3) * math.sin(th) ** 2)
    kin = 0.5 * m11 * xd**2 + M * l * math.cos(th) * xd * thd + 0.5 * m22 * thd**2
    kin += 0.5 * m33 * psid**2
    mag = 0.5 * p.L * (currents[0] ** 2 + currents[1] ** 2)
    return kin + M * p.g * l * math.cos(th) + mag


class TwiprPlant:
    """The simulated robot: mechanics, motors and the odom position, one Ts per step.

    `TwiprPlant(TwiprParams)` or `TwiprPlant(RobotParams, SimParams)`. `state0` may be
    the 10-entry STATE_NAMES vector or the 6-entry mechanical q (currents, X, Y = 0);
    None starts at rest at sim.initial_pitch / initial_yaw.

    `compiled` (default True): `step` runs the numba kernel of twipr_sim.kernel; False
    runs the pure-Python reference integrator below. Both give bit-identical states.
    """

    def __init__(self, params: TwiprParams | RobotParams, sim: SimParams | None = None,
                 state0: Sequence[float] | None = None, *, compiled: bool = True) -> None:
        if isinstance(params, TwiprParams):
            robot, sim_p = params.robot, (sim if sim is not None else params.sim)
        elif isinstance(params, RobotParams):
            robot, sim_p = params, (sim if sim is not None else SimParams())
        else:
            raise TypeError(f"expected TwiprParams or RobotParams, got {type(params).__name__}")
        if not isinstance(sim_p, SimParams):
            raise TypeError(f"sim must be SimParams or None, got {type(sim).__name__}")
        self.robot = robot
        self.sim = sim_p
        self.dt = sim_p.dt  # [s] one plant step
        self._h = sim_p.dt / sim_p.substeps  # [s] integrator step
        self._substeps = sim_p.substeps
        self._lawson = sim_p.integrator == "lawson_rk4"
        self._accel = _make_accel(robot, robot.floor_slope)
        self._thc, self._kc = _contact_constants(robot)  # floor contact of the body
        self._force = 0.0  # [N] push along the heading at the body's centre of mass
        p = robot
        self._c_r = 1.0 / p.r
        self._c_hd = p.d / 2.0
        # each simulated motor has its own R and K_m (robot.*_scale; nominal by default)
        self._KmL, self._KmR = p.Km_L, p.Km_R
        self._C = p.C
        self._RL, self._RR = p.R_L, p.R_R
        self._invL = 1.0 / p.L
        self._vmax = p.supply_voltage
        aL = -p.R_L / p.L  # [1/s] electrical poles
        aR = -p.R_R / p.L
        self._aL, self._aR = aL, aR

        def exps(h: float) -> tuple[float, float, float, float]:
            """Lawson's (e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}) for a substep h [s]."""
            return (math.exp(aL * h), math.exp(aL * h / 2.0), math.exp(aR * h),
                    math.exp(aR * h / 2.0))
        self._ex = exps(self._h)
        # the current loop's delay D = n + f [samples]: the voltages of step k − n take
        # over at f·dt into step k (docs/current_loop.md); n is the caller's business
        # (which command it passes to `step`), f the plant's (two ZOH segments)
        delay = float(robot.current_loop_delay_samples)
        self.delay_samples = delay
        self.delay_steps = math.floor(delay)
        f = delay - self.delay_steps
        self.switch_fraction = f
        # segments [0, f·dt) and [f·dt, dt), each with substeps no longer than dt/substeps
        m_a = max(1, math.ceil(sim_p.substeps * f - 1e-9)) if f else 0
        m_b = max(1, math.ceil(sim_p.substeps * (1.0 - f) - 1e-9)) if f else 0
        h_a = f * sim_p.dt / m_a if f else 0.0
        h_b = (1.0 - f) * sim_p.dt / m_b if f else 0.0
        self._seg = ((m_a, h_a, exps(h_a)), (m_b, h_b, exps(h_b)))
        self._k = 0  # steps taken
        self._t0 = 0.0
        self.v_applied = (0.0, 0.0)  # last clipped voltages [V] (in force at the step's end)
        # the compiled kernel's constants: the same floats as above and in self._accel
        (_, h_a, ex_a), (_, h_b, ex_b) = self._seg
        self._c = np.array((*_accel_constants(robot, robot.floor_slope), self._thc,
                            self._kc, self._c_r, self._c_hd, self._KmL, self._KmR, self._C,
                            self._RL, self._RR, self._invL, self._vmax, aL, aR, self._h,
                            *self._ex, f, h_a, float(m_a), *ex_a, h_b, float(m_b), *ex_b),
                           dtype=float)
        self._sloped = robot.floor_slope != 0.0
        self._g = p.g
        self._sa, self._ca = math.sin(p.floor_slope), math.cos(p.floor_slope)
        self._kernel: Callable[..., tuple[float, ...]] | None = None
        self._switched_kernel: Callable[..., tuple[float, ...]] | None = None
        self._accel_body_kernel: Callable[..., tuple[float, float, float]] | None = None
        if compiled:
            from twipr_sim import kernel  # numba: imported on demand

            assert self._c.size == kernel.C_SIZE
            self._kernel = kernel.plant_step
            self._switched_kernel = kernel.plant_step_switched
            self._accel_body_kernel = kernel.accel_body
            zero = (0.0,) * 10
            # compile / load from numba's cache now, not in the first step (a plant
            # paced to the wall clock would start late); pure calls, results unused
            if not kernel.plant_step.signatures:
                kernel.plant_step(zero, 0.0, 0.0, self._c, self._sloped, self._lawson,
                                  self._substeps, 0.0)
                kernel.accel_body(zero, self._c, self._sloped, 0.0, self._g, self._sa,
                                  self._ca, 0.0)
            if f and not kernel.plant_step_switched.signatures:
                kernel.plant_step_switched(zero, 0.0, 0.0, 0.0, 0.0, self._c, self._sloped,
                                           self._lawson, self._substeps, 0.0)
        self.reset(state0)

    # --- state ----------------------------------------------------------------------
    def reset(self, state0: Sequence[float] | None = None, t: float = 0.0) -> None:
        """Set the state (see the class docstring) and the time `t` [s]."""
        if state0 is None:
            s = [0.0] * 10
            s[1] = float(self.sim.initial_pitch)
            s[2] = float(self.sim.initial_yaw)
        else:
            arr = np.asarray(state0, dtype=float).ravel()
            if arr.size == 6:
                arr = np.concatenate([arr, np.zeros(4)])
            if arr.size != 10:
                raise ValueError(f"state0 must have 6 or 10 entries, got {arr.size}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"state0 must be finite, got {arr}")
            s = [float(v) for v in arr]
        self._s: tuple[float, ...] = tuple(s)
        self._k = 0
        self._t0 = float(t)
        self.v_applied = (0.0, 0.0)
        self._force = 0.0

    def stand_up(self) -> tuple[float, ...]:
        """Stand the robot up at rest where it lies; returns the new state.

        x, ψ, X, Y are kept; θ becomes upright against gravity
        (`twipr_sim.safety.upright_pitch`: pitch_from_gravity is then exactly 0); the
        rates, the currents, the voltages in force and the push become 0. Time and the
        step count go on.
        """
        s = self._s
        theta = upright_pitch(s[2], self.robot.floor_slope)
        self._s = (s[0], theta, s[2], 0.0, 0.0, 0.0, 0.0, 0.0, s[8], s[9])
        self.v_applied = (0.0, 0.0)
        self._force = 0.0
        return self._s

    @property
    def force(self) -> float:
        """Push on the body [N]: along the heading, at the body's centre of mass, held
        until changed (0 = none). Acts in every step from the next one on."""
        return self._force

    @force.setter
    def force(self, value: float) -> None:
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(f"force must be finite [N], got {value!r}")
        self._force = f

    @property
    def contact_pitch(self) -> float:
        """Pitch from the floor normal at which the body rests on the floor [rad]."""
        return self._thc

    def on_floor(self) -> bool:
        """True while the body lies on the floor (|θ| at the contact pitch)."""
        return abs(self._s[1]) >= self._thc

    @property
    def state(self) -> np.ndarray:
        """Copy of the 10-entry state (STATE_NAMES order)."""
        return np.array(self._s)

    @property
    def q(self) -> np.ndarray:
        """Copy of the mechanical state [x, θ, ψ, ẋ, θ̇, ψ̇] (paper eq. 4)."""
        return np.array(self._s[:6])

    @property
    def t(self) -> float:
        """Simulated time [s] (k·dt, no accumulated rounding)."""
        return self._t0 + self._k * self.dt

    @property
    def steps(self) -> int:
        """Number of steps taken since reset."""
        return self._k

    @property
    def compiled(self) -> bool:
        """True if `step` runs the numba kernel (False: the pure-Python reference)."""
        return self._kernel is not None

    def kernel_config(self) -> tuple[np.ndarray, bool, bool, int]:
        """(constants c, sloped, lawson, substeps): what twipr_sim.kernel's functions take.

        c is a copy (float64, layout in twipr_sim.kernel's docstring).
        """
        return self._c.copy(), self._sloped, self._lawson, self._substeps

    def advance(self, state: Sequence[float], steps: int,
                v_applied: tuple[float, float] | None = None) -> None:
        """Take over `steps` steps integrated outside (twipr_sim.kernel.current_loop).

        state: the new 10-entry state (STATE_NAMES order); v_applied: the voltages [V]
        commanded over the last of those steps, clipped here like `step` does (None =
        leave `v_applied` as it is). For the ROS-free runner's fused loop.
        """
        s = tuple(map(float, state))
        if len(s) != 10:
            raise ValueError(f"state must have 10 entries, got {len(s)}")
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        self._s = s
        self._k += int(steps)
        if v_applied is not None:
            vmax = self._vmax
            self.v_applied = tuple(  # type: ignore[assignment]
                vmax if v > vmax else (-vmax if v < -vmax else float(v)) for v in v_applied)

    def is_fallen(self, crash_angle: float | None = None) -> bool:
        """True when the body leans from upright (against gravity) by more than
        `crash_angle` [rad] (None = `SafetyParams().crash_angle`). The body never passes
        through the floor: it rests at ±robot.body_contact_pitch (`on_floor`)."""
        limit = SafetyParams().crash_angle if crash_angle is None else float(crash_angle)
        return abs(pitch_from_gravity(self._s[1], self._s[2], self.robot.floor_slope)) > limit

    def true_currents(self) -> tuple[float, float]:
        """True armature currents (i_L, i_R) [A]."""
        return self._s[6], self._s[7]

    def wheel_angles(self) -> tuple[float, float]:
        """Encoder angles (φ_L, φ_R) [rad]: wheel angle relative to the body."""
        x, th, psi = self._s[0], self._s[1], self._s[2]
        return ((x - psi * self._c_hd) * self._c_r - th, (x + psi * self._c_hd) * self._c_r - th)

    def wheel_rates(self) -> tuple[float, float]:
        """Wheel speeds relative to the body (ω_L, ω_R) [rad/s]."""
        xd, thd, psid = self._s[3], self._s[4], self._s[5]
        return ((xd - psid * self._c_hd) * self._c_r - thd,
                (xd + psid * self._c_hd) * self._c_r - thd)

    def accelerations(self) -> tuple[float, float, float]:
        """(ẍ [m/s²], θ̈ [rad/s²], ψ̈ [rad/s²]) at the current state, currents and push
        (with the floor's contact when the body lies on it)."""
        s = self._s
        wL, wR = self.wheel_rates()
        tauL = self._KmL * s[6] - self._C * wL
        tauR = self._KmR * s[7] - self._C * wR
        return self._mech(s[1], s[2], s[3], s[4], s[5], tauL, tauR)

    def _mech(self, th: float, psi: float, xd: float, thd: float, psid: float, tauL: float,
              tauR: float) -> tuple[float, float, float]:
        """The accelerations, with the floor's contact: where the body lies on the floor
        (|θ| >= θ_c, not moving away) and is pressed into it, θ̈ = 0 and the x equation
        alone gives ẍ = ẍ_free + k θ̈_free (frictionless contact: its force does work on θ
        only)."""
        xdd, thdd, psidd = self._accel(th, psi, xd, thd, psid, tauL, tauR, self._force)
        thc = self._thc
        if th >= thc or th <= -thc:
            sg = 1.0 if th > 0.0 else -1.0
            if sg * thd >= 0.0 and sg * thdd > 0.0:
                xdd = xdd + self._kc * thdd
                thdd = 0.0
        return xdd, thdd, psidd

    def _touch(self, s: tuple[float, ...]) -> tuple[float, ...]:
        """After a substep: a body at or past the floor is put on it (θ = ±θ_c); a pitch
        rate into the floor is removed by an inelastic impact that keeps the x momentum
        m11 ẋ + Ml cosθ θ̇ (ẋ += k θ̇). A body away from the floor is left alone."""
        th = s[1]
        thc = self._thc
        if th < thc and th > -thc:
            return s
        sg = 1.0 if th > 0.0 else -1.0
        thd = s[4]
        xd = s[3]
        if sg * thd > 0.0:
            xd = xd + self._kc * thd
            thd = 0.0
        return (s[0], sg * thc, s[2], xd, thd, s[5], s[6], s[7], s[8], s[9])

    def angular_velocity_body(self) -> tuple[float, float, float]:
        """Body angular velocity in the body frame (x fwd, y left, z up) [rad/s].

        ω = ψ̇ ẑ_floor + θ̇ ŷ  ⇒  (−ψ̇ sinθ, θ̇, ψ̇ cosθ).
        """
        th, thd, psid = self._s[1], self._s[4], self._s[5]
        return (-psid * math.sin(th), thd, psid * math.cos(th))

    def accel_body(self, height: float = 0.0) -> tuple[float, float, float]:
        """Specific force (accelerometer reading) [m/s²] in the body frame.

        At a point `height` [m] above the axle on the body axis: its acceleration
        (translation, tangential θ̈/ψ̈ and centripetal terms) minus gravity. Upright at
        rest this is (0, 0, +g); tilted by θ at rest (−g sinθ, 0, g cosθ).
        """
        s = self._s
        if self._accel_body_kernel is not None:  # the same operations, compiled
            return self._accel_body_kernel(s, self._c, self._sloped, float(height),
                                           self._g, self._sa, self._ca, self._force)
        th, psi, xd, thd, psid = s[1], s[2], s[3], s[4], s[5]
        xdd, thdd, psidd = self.accelerations()
        sn, c = math.sin(th), math.cos(th)
        h = float(height)
        # acceleration in the heading frame (h: forward, n: left, z: floor normal)
        a_h = xdd + h * (thdd * c - (thd * thd + psid * psid) * sn)
        a_n = xd * psid + h * (2.0 * thd * psid * c + psidd * sn)
        a_z = -h * (thdd * sn + thd * thd * c)
        sa, ca = self._sa, self._ca
        g = self._g
        # minus gravity: g_vec = −g sinα (cosψ ĥ − sinψ n̂) − g cosα ẑ
        f_h = a_h + g * sa * math.cos(psi)
        f_n = a_n - g * sa * math.sin(psi)
        f_z = a_z + g * ca
        return (f_h * c - f_z * sn, f_n, f_h * sn + f_z * c)

    # --- integration -----------------------------------------------------------------
    def step(self, v_L: float, v_R: float) -> tuple[float, ...]:
        """Advance one dt; v_L, v_R [V] (clipped to ±supply) are the newest commands in
        force during the step.

        With the current loop's delay fraction f = `switch_fraction` > 0 they take over
        only at f·dt: the previous ones (`v_applied`) hold over [0, f·dt), these over
        [f·dt, dt) (zero-order hold per segment). f = 0: held over the whole step. The
        whole samples of the delay (`delay_steps`) are the caller's: it passes the
        commands computed `delay_steps` steps earlier. Returns the new state as an
        immutable 10-tuple (STATE_NAMES order).
        """
        vmax = self._vmax
        vL = vmax if v_L > vmax else (-vmax if v_L < -vmax else float(v_L))
        vR = vmax if v_R > vmax else (-vmax if v_R < -vmax else float(v_R))
        v0L, v0R = self.v_applied
        self.v_applied = (vL, vR)
        s = self._s
        if self.switch_fraction:
            if self._switched_kernel is not None:
                s = self._switched_kernel(s, v0L, v0R, vL, vR, self._c, self._sloped,
                                          self._lawson, self._substeps, self._force)
            else:
                s = self._segment(s, v0L, v0R, *self._seg[0])
                s = self._segment(s, vL, vR, *self._seg[1])
        elif self._kernel is not None:
            s = self._kernel(s, vL, vR, self._c, self._sloped, self._lawson, self._substeps,
                             self._force)
        else:
            s = self._segment(s, vL, vR, self._substeps, self._h, self._ex)
        self._s = s
        self._k += 1
        return s

    def _segment(self, s: tuple[float, ...], vL: float, vR: float, n: int, h: float,
                 ex: tuple[float, float, float, float]) -> tuple[float, ...]:
        """n substeps of h [s] under constant voltages (ex: Lawson's e^{a h}, e^{a h/2} of
        the left then the right motor), each followed by the floor contact (`_touch`)."""
        if self._lawson:
            EL, E2L, ER, E2R = ex
            for _ in range(n):
                s = self._touch(self._lawson_rk4(s, vL, vR, h, EL, E2L, ER, E2R))
        else:
            for _ in range(n):
                s = self._touch(self._rk4(s, vL, vR, h))
        return s

    def _f(self, s: tuple[float, ...], vL: float, vR: float, lawson: bool
           ) -> tuple[float, ...]:
        """State derivative; the current entries omit a·i when `lawson` (a = −R/L of
        each motor)."""
        _x, th, psi, xd, thd, psid, iL, iR, _X, _Y = s
        r_inv = self._c_r
        hd = self._c_hd
        wL = (xd - psid * hd) * r_inv - thd
        wR = (xd + psid * hd) * r_inv - thd
        KmL = self._KmL
        KmR = self._KmR
        C = self._C
        xdd, thdd, psidd = self._mech(th, psi, xd, thd, psid, KmL * iL - C * wL,
                                      KmR * iR - C * wR)
        invL = self._invL
        if lawson:
            diL = (vL - KmL * wL) * invL
            diR = (vR - KmR * wR) * invL
        else:
            diL = (vL - self._RL * iL - KmL * wL) * invL
            diR = (vR - self._RR * iR - KmR * wR) * invL
        return (xd, thd, psid, xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi))

    def _rk4(self, s: tuple[float, ...], vL: float, vR: float, h: float
             ) -> tuple[float, ...]:
        h2 = 0.5 * h
        f = self._f
        k1 = f(s, vL, vR, False)
        k2 = f(tuple([a + h2 * b for a, b in zip(s, k1, strict=True)]), vL, vR, False)
        k3 = f(tuple([a + h2 * b for a, b in zip(s, k2, strict=True)]), vL, vR, False)
        k4 = f(tuple([a + h * b for a, b in zip(s, k3, strict=True)]), vL, vR, False)
        h6 = h / 6.0
        return tuple([a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)])

    def _lawson_rk4(self, s: tuple[float, ...], vL: float, vR: float, h: float, EL: float,
                    E2L: float, ER: float, E2R: float) -> tuple[float, ...]:
        """Lawson RK4 on the current's deviation j = i − c from its frozen steady value.

        c = (v − K_m ω_rel(t_n))/R is the current the motor would settle to if the wheel
        speed stayed at its step-start value; j' = a j + N_j with a = −R/L and the small,
        slow N_j = −K_m (ω_rel − ω_rel(t_n))/L. RK4 on e^{−a t} j integrates the pole a
        exactly (E = e^{a h}, E2 = e^{a h/2}); the mechanical entries follow classic RK4:
        j2 = E2 (j + h/2 k1), j3 = E2 j + h/2 k2, j4 = E j + h E2 k3,
        j' = E j + h/6 (E k1 + 2 E2 (k2 + k3) + k4). Each motor has its own pole
        (aL, aR) and factors (EL, E2L, ER, E2R).
        """
        h2 = 0.5 * h
        aL = self._aL
        aR = self._aR
        f = self._f
        x, th, psi, xd, thd, psid, iL, iR, X, Y = s
        k1 = f(s, vL, vR, True)
        # frozen steady currents: a·c = −N(t_n), so N_j = N + a·c vanishes at stage 1
        cL = -k1[6] / aL
        cR = -k1[7] / aR
        jL = iL - cL
        jR = iR - cR
        s2 = (x + h2 * k1[0], th + h2 * k1[1], psi + h2 * k1[2], xd + h2 * k1[3],
              thd + h2 * k1[4], psid + h2 * k1[5], cL + E2L * jL, cR + E2R * jR,
              X + h2 * k1[8], Y + h2 * k1[9])
        k2 = f(s2, vL, vR, True)
        nL2 = k2[6] + aL * cL
        nR2 = k2[7] + aR * cR
        s3 = (x + h2 * k2[0], th + h2 * k2[1], psi + h2 * k2[2], xd + h2 * k2[3],
              thd + h2 * k2[4], psid + h2 * k2[5], cL + E2L * jL + h2 * nL2,
              cR + E2R * jR + h2 * nR2, X + h2 * k2[8], Y + h2 * k2[9])
        k3 = f(s3, vL, vR, True)
        nL3 = k3[6] + aL * cL
        nR3 = k3[7] + aR * cR
        heL = h * E2L
        heR = h * E2R
        s4 = (x + h * k3[0], th + h * k3[1], psi + h * k3[2], xd + h * k3[3],
              thd + h * k3[4], psid + h * k3[5], cL + EL * jL + heL * nL3,
              cR + ER * jR + heR * nR3, X + h * k3[8], Y + h * k3[9])
        k4 = f(s4, vL, vR, True)
        nL4 = k4[6] + aL * cL
        nR4 = k4[7] + aR * cR
        h6 = h / 6.0
        e2L = 2.0 * E2L
        e2R = 2.0 * E2R
        return (x + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                th + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                psi + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                xd + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
                thd + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
                psid + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
                cL + EL * jL + h6 * (e2L * (nL2 + nL3) + nL4),
                cR + ER * jR + h6 * (e2R * (nR2 + nR3) + nR4),
                X + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
                Y + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]))

    # --- reference right-hand side (numpy, for solve_ivp checks) ----------------------
    def rhs(self, state: Sequence[float], v_L: float, v_R: float) -> np.ndarray:
        """Full 10-state derivative ṡ for constant voltages [V] (clipped); not hot."""
        vmax = self._vmax
        vL = min(max(float(v_L), -vmax), vmax)
        vR = min(max(float(v_R), -vmax), vmax)
        return np.array(self._f(tuple(float(v) for v in state), vL, vR, False))


class Push(NamedTuple):
    """A push on the body: `force` [N] along the heading at the body's centre of mass,
    during the plant steps whose start time lies in [t, t + duration) [s]."""

    t: float  # [s] sim time it starts
    force: float  # [N]
    duration: float  # [s]


def check_pushes(pushes: Sequence[Sequence[float]]) -> tuple[Push, ...]:
    """The pushes ((t [s], force [N], duration [s]), ...) checked and sorted by t.

    Raises
    ------
    ValueError
        A push that is not three finite numbers, t < 0, duration <= 0, or two pushes that
        overlap in time (one /disturbance force is in force at a time).
    """
    out = []
    for item in pushes:
        try:
            t, f, d = (float(v) for v in item)
        except (TypeError, ValueError):
            raise ValueError(f"a push is (t [s], force [N], duration [s]), got {item!r}"
                             ) from None
        if not all(math.isfinite(v) for v in (t, f, d)):
            raise ValueError(f"push {item!r}: every value must be finite")
        if t < 0.0 or d <= 0.0:
            raise ValueError(f"push {item!r}: needs t >= 0 s and duration > 0 s")
        out.append(Push(t, f, d))
    out.sort(key=lambda p: p.t)
    for a, b in itertools.pairwise(out):
        if b.t < a.t + a.duration:
            raise ValueError(f"pushes at t = {a.t:g} s and {b.t:g} s overlap")
    return tuple(out)


def push_messages(pushes: Sequence[Sequence[float]]) -> list[tuple[int, float]]:
    """The /disturbance messages (stamp [ns], force [N]) that carry `pushes`: the force
    stamped t, then 0 N stamped t + duration (in time order)."""
    msgs = []
    for p in check_pushes(pushes):
        msgs.append((round(p.t * 1e9), p.force))
        msgs.append((round((p.t + p.duration) * 1e9), 0.0))
    msgs.sort(key=lambda m: (m[0], m[1] != 0.0))  # a push that starts as one ends: after
    return msgs


def first_step(stamp_ns: int, period_ns: int) -> int:
    """Index of the first plant step whose start time k·period is >= `stamp_ns` (a
    /disturbance message stamped then acts from that step on)."""
    return -(-int(stamp_ns) // int(period_ns))


def force_per_step(pushes: Sequence[Sequence[float]], n_steps: int, dt: float
                   ) -> np.ndarray:
    """The push [N] acting during each of the steps 0 … n_steps−1 of `dt` [s]: each
    message of `push_messages` holds from its `first_step` until the next one's, as
    the plant node applies /disturbance."""
    period_ns = round(dt * 1e9)
    out = np.zeros(max(0, int(n_steps)))
    msgs = push_messages(pushes)
    for i, (stamp, force) in enumerate(msgs):
        k0 = first_step(stamp, period_ns)
        k1 = first_step(msgs[i + 1][0], period_ns) if i + 1 < len(msgs) else out.size
        out[max(k0, 0):max(k1, 0)] = force
    return out


class SimulatedRobot(NamedTuple):
    """What `make_sim` builds: the plant at its initial state and its sensors."""

    plant: TwiprPlant
    sensors: SensorSuite


def make_sim(params: TwiprParams, seed: int | None = None, *, compiled: bool = True
             ) -> SimulatedRobot:
    """The simulated robot as the plant node and the ROS-free runner build it.

    `TwiprPlant(params)` (robot + sim sections, at rest at sim.initial_pitch/initial_yaw)
    and `SensorSuite(params.sensors, seed)` with seed None = params.seed. compiled=False:
    the plant runs the pure-Python reference step (same states).
    """
    return SimulatedRobot(TwiprPlant(params, compiled=compiled),
                          SensorSuite(params.sensors, params.seed if seed is None else seed))
