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

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from twipr_sim.params import RobotParams, SimParams, TwiprParams
from twipr_sim.sensors import SensorSuite

__all__ = [
    "STATE_NAMES",
    "SimulatedRobot",
    "TwiprPlant",
    "energy",
    "linearize",
    "make_sim",
    "mechanics_rhs",
]

STATE_NAMES: tuple[str, ...] = (
    "x", "theta", "psi", "x_dot", "theta_dot", "psi_dot", "i_L", "i_R", "X", "Y")
"""Full state: path x [m], pitch θ [rad], yaw ψ [rad], their rates [m/s, rad/s, rad/s],
armature currents [A], position X, Y [m] in the odom frame."""

_Accel = Callable[[float, float, float, float, float, float, float], tuple[float, float, float]]


def _robot(params: RobotParams | TwiprParams) -> RobotParams:
    if isinstance(params, TwiprParams):
        return params.robot
    if isinstance(params, RobotParams):
        return params
    raise TypeError(f"expected RobotParams or TwiprParams, got {type(params).__name__}")


def _accel_constants(p: RobotParams, slope: float) -> tuple[float, ...]:
    """(m11, m22, Ml, ΔI, m33_0, 1/r, d/(2r), Mgl cosα, Mgl sinα, (M+2m) g sinα).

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
    return m11, m22, Ml, dI, m33_0, inv_r, d2r, Mgl_c, Mgl_s, Fslope


def _make_accel(p: RobotParams, slope: float) -> _Accel:
    """Closure (θ, ψ, ẋ, θ̇, ψ̇, τL, τR) -> (ẍ, θ̈, ψ̈) with the constants pre-computed.

    τL, τR [N m] are the net torques the axles apply to the wheels (motor minus
    friction); the body gets −τ. Floats only: this runs 4 times per 0.25 ms step.
    """
    m11, m22, Ml, dI, m33_0, inv_r, d2r, Mgl_c, Mgl_s, Fslope = _accel_constants(p, slope)
    sin, cos = math.sin, math.cos

    if slope == 0.0:
        def accel(th: float, psi: float, xd: float, thd: float, psid: float,
                  tauL: float, tauR: float) -> tuple[float, float, float]:
            s = sin(th)
            c = cos(th)
            psid2 = psid * psid
            tau = tauL + tauR
            Fx = tau * inv_r + Ml * s * (thd * thd + psid2)
            Ft = -tau + Mgl_c * s + dI * s * c * psid2
            a12 = Ml * c
            det = m11 * m22 - a12 * a12
            return ((m22 * Fx - a12 * Ft) / det,
                    (m11 * Ft - a12 * Fx) / det,
                    ((tauR - tauL) * d2r - (2.0 * dI * c * thd + Ml * xd) * psid * s)
                    / (m33_0 + dI * s * s))
        return accel

    def accel_slope(th: float, psi: float, xd: float, thd: float, psid: float,
                    tauL: float, tauR: float) -> tuple[float, float, float]:
        s = sin(th)
        c = cos(th)
        cp = cos(psi)
        psid2 = psid * psid
        tau = tauL + tauR
        Fx = tau * inv_r + Ml * s * (thd * thd + psid2) - Fslope * cp
        Ft = -tau + Mgl_c * s - Mgl_s * cp * c + dI * s * c * psid2
        a12 = Ml * c
        det = m11 * m22 - a12 * a12
        return ((m22 * Fx - a12 * Ft) / det,
                (m11 * Ft - a12 * Fx) / det,
                ((tauR - tauL) * d2r - (2.0 * dI * c * thd + Ml * xd) * psid * s
                 + Mgl_s * sin(psi) * s) / (m33_0 + dI * s * s))
    return accel_slope


def mechanics_rhs(params: RobotParams | TwiprParams, q: Sequence[float], i_L: float,
                  i_R: float, slope: float | None = None) -> np.ndarray:
    """q̇ (6,) of the mechanics for q = [x, θ, ψ, ẋ, θ̇, ψ̇] with currents as inputs.

    i_L, i_R [A] are the armature currents (the paper's inputs u, eq. 5). `slope` [rad]
    overrides the robot's floor_slope (None = use it). Not for the hot loop.
    """
    p = _robot(params)
    alpha = p.floor_slope if slope is None else float(slope)
    _x, th, psi, xd, thd, psid = (float(v) for v in np.asarray(q, dtype=float).reshape(6))
    wL = (xd - psid * p.d / 2.0) / p.r - thd  # [rad/s] wheel speeds relative to the body
    wR = (xd + psid * p.d / 2.0) / p.r - thd
    tauL = p.Km * float(i_L) - p.C * wL
    tauR = p.Km * float(i_R) - p.C * wR
    xdd, thdd, psidd = _make_accel(p, alpha)(th, psi, xd, thd, psid, tauL, tauR)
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
        self._n = sim_p.substeps
        self._lawson = sim_p.integrator == "lawson_rk4"
        self._accel = _make_accel(robot, robot.floor_slope)
        p = robot
        self._c_r = 1.0 / p.r
        self._c_hd = p.d / 2.0
        self._Km = p.Km
        self._C = p.C
        self._R = p.R
        self._invL = 1.0 / p.L
        self._vmax = p.supply_voltage
        a = -p.R / p.L  # [1/s] electrical pole
        self._a = a
        self._E = math.exp(a * self._h)
        self._E2 = math.exp(a * self._h / 2.0)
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
        self._seg = ((m_a, h_a, math.exp(a * h_a), math.exp(a * h_a / 2.0)),
                     (m_b, h_b, math.exp(a * h_b), math.exp(a * h_b / 2.0)))
        self._k = 0  # steps taken
        self._t0 = 0.0
        self.v_applied = (0.0, 0.0)  # last clipped voltages [V] (in force at the step's end)
        # the compiled kernel's constants: the same floats as above and in self._accel
        (_, h_a, e_a, e2_a), (_, h_b, e_b, e2_b) = self._seg
        self._c = np.array((*_accel_constants(robot, robot.floor_slope), self._c_r,
                            self._c_hd, self._Km, self._C, self._R, self._invL, self._vmax, a,
                            self._E, self._E2, self._h, f, h_a, e_a, e2_a, float(m_a), h_b,
                            e_b, e2_b, float(m_b)), dtype=float)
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
                                  self._n)
                kernel.accel_body(zero, self._c, self._sloped, 0.0, self._g, self._sa,
                                  self._ca)
            if f and not kernel.plant_step_switched.signatures:
                kernel.plant_step_switched(zero, 0.0, 0.0, 0.0, 0.0, self._c, self._sloped,
                                           self._lawson, self._n)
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
        return self._c.copy(), self._sloped, self._lawson, self._n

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

    def is_fallen(self, limit: float = math.pi / 2) -> bool:
        """True once |θ| exceeds `limit` [rad]: the model has no floor contact for the body."""
        return abs(self._s[1]) > limit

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
        """(ẍ [m/s²], θ̈ [rad/s²], ψ̈ [rad/s²]) at the current state and currents."""
        s = self._s
        wL, wR = self.wheel_rates()
        tauL = self._Km * s[6] - self._C * wL
        tauR = self._Km * s[7] - self._C * wR
        return self._accel(s[1], s[2], s[3], s[4], s[5], tauL, tauR)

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
                                           self._g, self._sa, self._ca)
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
                                          self._lawson, self._n)
            else:
                s = self._segment(s, v0L, v0R, *self._seg[0])
                s = self._segment(s, vL, vR, *self._seg[1])
        elif self._kernel is not None:
            s = self._kernel(s, vL, vR, self._c, self._sloped, self._lawson, self._n)
        else:
            s = self._segment(s, vL, vR, self._n, self._h, self._E, self._E2)
        self._s = s
        self._k += 1
        return s

    def _segment(self, s: tuple[float, ...], vL: float, vR: float, n: int, h: float,
                 E: float, E2: float) -> tuple[float, ...]:
        """n substeps of h [s] under constant voltages (E, E2 = e^{a h}, e^{a h/2})."""
        if self._lawson:
            for _ in range(n):
                s = self._lawson_rk4(s, vL, vR, h, E, E2)
        else:
            for _ in range(n):
                s = self._rk4(s, vL, vR, h)
        return s

    def _f(self, s: tuple[float, ...], vL: float, vR: float, lin: float
           ) -> tuple[float, ...]:
        """State derivative; current entries omit lin·i (lin = a for Lawson, 0 for RK4)."""
        _x, th, psi, xd, thd, psid, iL, iR, _X, _Y = s
        r_inv = self._c_r
        hd = self._c_hd
        wL = (xd - psid * hd) * r_inv - thd
        wR = (xd + psid * hd) * r_inv - thd
        Km = self._Km
        C = self._C
        xdd, thdd, psidd = self._accel(th, psi, xd, thd, psid, Km * iL - C * wL, Km * iR - C * wR)
        invL = self._invL
        if lin:
            diL = (vL - Km * wL) * invL
            diR = (vR - Km * wR) * invL
        else:
            R = self._R
            diL = (vL - R * iL - Km * wL) * invL
            diR = (vR - R * iR - Km * wR) * invL
        return (xd, thd, psid, xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi))

    def _rk4(self, s: tuple[float, ...], vL: float, vR: float, h: float
             ) -> tuple[float, ...]:
        h2 = 0.5 * h
        f = self._f
        k1 = f(s, vL, vR, 0.0)
        k2 = f(tuple([a + h2 * b for a, b in zip(s, k1, strict=True)]), vL, vR, 0.0)
        k3 = f(tuple([a + h2 * b for a, b in zip(s, k2, strict=True)]), vL, vR, 0.0)
        k4 = f(tuple([a + h * b for a, b in zip(s, k3, strict=True)]), vL, vR, 0.0)
        h6 = h / 6.0
        return tuple([a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)])

    def _lawson_rk4(self, s: tuple[float, ...], vL: float, vR: float, h: float, E: float,
                    E2: float) -> tuple[float, ...]:
        """Lawson RK4 on the current's deviation j = i − c from its frozen steady value.

        c = (v − K_m ω_rel(t_n))/R is the current the motor would settle to if the wheel
        speed stayed at its step-start value; j' = a j + N_j with a = −R/L and the small,
        slow N_j = −K_m (ω_rel − ω_rel(t_n))/L. RK4 on e^{−a t} j integrates the pole a
        exactly (E = e^{a h}, E2 = e^{a h/2}); the mechanical entries follow classic RK4:
        j2 = E2 (j + h/2 k1), j3 = E2 j + h/2 k2, j4 = E j + h E2 k3,
        j' = E j + h/6 (E k1 + 2 E2 (k2 + k3) + k4).
        """
        h2 = 0.5 * h
        a = self._a
        f = self._f
        x, th, psi, xd, thd, psid, iL, iR, X, Y = s
        k1 = f(s, vL, vR, a)
        # frozen steady currents: a·c = −N(t_n), so N_j = N + a·c vanishes at stage 1
        cL = -k1[6] / a
        cR = -k1[7] / a
        jL = iL - cL
        jR = iR - cR
        s2 = (x + h2 * k1[0], th + h2 * k1[1], psi + h2 * k1[2], xd + h2 * k1[3],
              thd + h2 * k1[4], psid + h2 * k1[5], cL + E2 * jL, cR + E2 * jR,
              X + h2 * k1[8], Y + h2 * k1[9])
        k2 = f(s2, vL, vR, a)
        nL2 = k2[6] + a * cL
        nR2 = k2[7] + a * cR
        s3 = (x + h2 * k2[0], th + h2 * k2[1], psi + h2 * k2[2], xd + h2 * k2[3],
              thd + h2 * k2[4], psid + h2 * k2[5], cL + E2 * jL + h2 * nL2,
              cR + E2 * jR + h2 * nR2, X + h2 * k2[8], Y + h2 * k2[9])
        k3 = f(s3, vL, vR, a)
        nL3 = k3[6] + a * cL
        nR3 = k3[7] + a * cR
        he = h * E2
        s4 = (x + h * k3[0], th + h * k3[1], psi + h * k3[2], xd + h * k3[3],
              thd + h * k3[4], psid + h * k3[5], cL + E * jL + he * nL3,
              cR + E * jR + he * nR3, X + h * k3[8], Y + h * k3[9])
        k4 = f(s4, vL, vR, a)
        nL4 = k4[6] + a * cL
        nR4 = k4[7] + a * cR
        h6 = h / 6.0
        e2 = 2.0 * E2
        return (x + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                th + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                psi + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                xd + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
                thd + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
                psid + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
                cL + E * jL + h6 * (e2 * (nL2 + nL3) + nL4),
                cR + E * jR + h6 * (e2 * (nR2 + nR3) + nR4),
                X + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
                Y + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]))

    # --- reference right-hand side (numpy, for solve_ivp checks) ----------------------
    def rhs(self, state: Sequence[float], v_L: float, v_R: float) -> np.ndarray:
        """Full 10-state derivative ṡ for constant voltages [V] (clipped); not hot."""
        vmax = self._vmax
        vL = min(max(float(v_L), -vmax), vmax)
        vR = min(max(float(v_R), -vmax), vmax)
        return np.array(self._f(tuple(float(v) for v in state), vL, vR, 0.0))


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
