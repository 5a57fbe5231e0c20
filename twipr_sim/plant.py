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
is two ZOH segments (previous command, then the new one), each integrated on its own;
with the delay derived per wheel (robot.current_loop_delay_derived, `RobotParams.
current_loop_delays`) each wheel's command takes over at its own instant: three segments.

The equations and the integrators are written once, in twipr_sim.kernel: `TwiprPlant.step`
runs them compiled by numba, `TwiprPlant(..., compiled=False)` runs the same functions in
CPython (the reference, bit-identical), and `mechanics_rhs`, `linearize`, `energy` read
the same functions and constants (`_robot_constants`). The default integrator
is a Lawson (integrating-factor) RK4 on the current's deviation from its quasi-steady
value, which integrates the electrical pole −R/L and the ZOH voltage exactly; with the
default 2 substeps per 0.25 ms (twice the 0.123 ms time constant) the current error stays
below 0.03 mA (measured against solve_ivp, docs/plant.md).

The robot as hardware (docs/plant.md; every effect off by default): the rotors'
reflected inertia n² J_rotor in the mass matrix, the gear's efficiency and Coulomb
friction in the wheel torque, its backlash (a dead zone between each motor side and its
wheel: four more entries of the kernel's state, GEAR_STATE_NAMES), the wheels' slip on
the floor (each wheel's slip distance and speed: four more, SLIP_STATE_NAMES), and the
driver (PWM duty, battery sag, dead time, on-resistance) between the clipped command and
the motor's terminal voltage.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from twipr_sim import kernel
from twipr_sim.params import RobotParams, SimParams, TwiprParams
from twipr_sim.safety import SafetyParams, pitch_from_gravity, upright_pitch
from twipr_sim.sensors import SensorSuite

__all__ = [
    "GEAR_STATE_NAMES",
    "SLIP_STATE_NAMES",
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
GEAR_STATE_NAMES: tuple[str, ...] = ("gap_L", "gap_R", "omega_m_L", "omega_m_R")
"""The gear's state after STATE_NAMES in the kernel's state (`TwiprPlant.kernel_state`):
each gear's backlash gap δ = φ_motor − φ_wheel [rad] (in [−b/2, b/2]) and its motor
side's speed at the wheel, relative to the body [rad/s]; all 0 while robot.gear_backlash
is 0."""
SLIP_STATE_NAMES: tuple[str, ...] = ("slip_L", "slip_R", "slip_speed_L", "slip_speed_R")
"""The wheels' slip after GEAR_STATE_NAMES in the kernel's state: each wheel's slip
distance [m] and speed [m/s] on the floor (its rim speed minus its hub's speed along the
heading); all 0 while robot.floor_friction = 0 (rolling without slip)."""


def _robot(params: RobotParams | TwiprParams) -> RobotParams:
    if isinstance(params, TwiprParams):
        return params.robot
    if isinstance(params, RobotParams):
        return params
    raise TypeError(f"expected RobotParams or TwiprParams, got {type(params).__name__}")


def _robot_constants(p: RobotParams, slope: float) -> tuple[float, ...]:
    """c[0:24] of the kernel's constant vector for the robot on a floor of `slope` [rad]
    (layout: twipr_sim.kernel): the mechanics' m11, m22, Ml, ΔI, m33_0, 1/r, d/(2r),
    Mgl cosα, Mgl sinα, (M+2m) g sinα, l (the lever of a push at the body's centre of
    mass, Q_θ = F l cosθ); the floor contact θ_c [rad] and k = Ml cosθ_c / m11 [m]; the
    wheels' 1/r, d/2 and each motor's K_m, C, R, 1/L, the supply voltage and the poles
    −R/L.

    The one place these are computed: the plant (compiled or not), `mechanics_rhs`,
    `linearize`, `energy` and the floor contact all read them from here. k carries the
    body's pitch rate into the path speed where the floor stops it: the impact conserves
    the x momentum m11 ẋ + Ml cosθ θ̇ (ẋ⁺ = ẋ⁻ + k θ̇⁻), and while the body rests there
    ẍ = ẍ_free + k θ̈_free (the x equation with θ̈ = 0).
    """
    M, m, l, r, d, g = p.M, p.m, p.l, p.r, p.d, p.g  # noqa: E741 - paper symbols
    m11 = M + 2.0 * m + 2.0 * p.J / r**2  # [kg]
    m22 = M * l**2 + p.I2  # [kg m^2]
    Ml = M * l  # [kg m]
    dI = M * l**2 + p.I1 - p.I3  # ΔI [kg m^2]
    m33_0 = p.I3 + 2.0 * p.K + m * d**2 / 2.0 + p.J * d**2 / (2.0 * r**2)  # [kg m^2]
    jx = 0.0  # [kg m] the rotors' share of the x-θ coupling (off: no operation at all)
    m11_0, m22_0, m33_00 = m11, m22, m33_0  # without the rotors (the backlash's gap)
    if p.rotor_inertia > 0.0:
        # each rotor spins at n ω_rel: T gains J_r n² Σ ω_rel² / 2 = j (ẋ/r − θ̇)² / 2
        # + j (ψ̇ d/(2r))² / 2 with j = 2 n² J_r for both wheels
        j = 2.0 * p.gear_ratio**2 * p.rotor_inertia  # [kg m^2]
        m11 = m11 + j / r**2
        m22 = m22 + j
        m33_0 = m33_0 + j * d**2 / (4.0 * r**2)
        jx = j / r
    thc = float(p.body_contact_pitch)  # [rad]
    mu = p.floor_friction  # static = kinetic (0 = rolling without slip)
    n_w = (0.5 * M + m) * g * math.cos(slope)  # [N] each wheel's normal load
    gear = p.gear_efficiency < 1.0 or p.coulomb_friction > 0.0 or p.stiction_torque > 0.0
    # stiction: the breakaway torque τ_s decays to τ_c above the Stribeck speed
    f_st = max(p.stiction_torque - p.coulomb_friction, 0.0) if p.stiction_torque > 0.0 else 0.0
    drv = (p.battery_cells > 0 or p.pwm_levels > 0 or p.driver_dead_time > 0.0
           or p.driver_on_resistance > 0.0)
    # the dead time's error changes sign over the PWM ripple's half amplitude
    # V_n / (8 L f_pwm), at least 2 ΔV / R so that its slope stays below R / 2 (stable
    # under the explicit, per-substep drive)
    dt_share = 2.0 * p.driver_dead_time * p.pwm_frequency
    i_s = max(p.supply_voltage / (8.0 * p.L * p.pwm_frequency),
              2.0 * dt_share * p.supply_voltage / min(p.R_L, p.R_R))  # [A]
    c = (m11, m22, Ml, dI, m33_0, 1.0 / r, d / (2.0 * r),
         M * g * l * math.cos(slope), M * g * l * math.sin(slope),  # [N m]
         (M + 2.0 * m) * g * math.sin(slope), l,  # [N], [m]
         thc, (Ml * math.cos(thc) - jx) / m11 if jx else Ml * math.cos(thc) / m11,
         1.0 / r, d / 2.0, p.Km_L, p.Km_R, p.C, p.R_L, p.R_R, 1.0 / p.L, p.supply_voltage,
         -p.R_L / p.L, -p.R_R / p.L,  # [1/s] the electrical poles
         jx, 1.0 if gear else 0.0, 1.0 - p.gear_efficiency, p.coulomb_friction,
         1.0 / p.friction_smoothing_speed, f_st, 1.0 / p.stribeck_speed,
         1.0 if drv else 0.0, p.battery_open_circuit_voltage,
         p.battery_internal_resistance if p.battery_cells > 0 else 0.0,
         1.0 / p.supply_voltage, float(p.pwm_levels), dt_share, 1.0 / i_s,
         p.driver_on_resistance,
         # the gear's backlash: half the play [rad] (0 = off), n² J_rotor [kg m²], the
         # mass matrix without the rotors and its floor contact's k [m]
         0.5 * p.gear_backlash, p.gear_ratio**2 * p.rotor_inertia, m11_0, m22_0, m33_00,
         Ml * math.cos(thc) / m11_0,
         # the wheels' slip (0 = off): the static limit and the kinetic traction [N] on
         # each wheel's normal load N = (M/2 + m) g cos(slope) (the body's pitch motion's
         # vertical dynamics and the yaw's load transfer neglected), and a wheel's J
         mu * n_w, mu * n_w, p.J)
    assert len(c) == kernel.ROBOT_SIZE
    return tuple(float(v) for v in c)


def _state(q: Sequence[float] | np.ndarray, i_L: float = 0.0, i_R: float = 0.0
           ) -> tuple[float, ...]:
    """The kernel's whole state (kernel.STATE_SIZE) of a mechanical q (6,) and the
    currents [A] (X, Y, the gear's and the slip's state 0)."""
    _x, th, psi, xd, thd, psid = (float(v) for v in np.asarray(q, dtype=float).reshape(6))
    return (_x, th, psi, xd, thd, psid, float(i_L), float(i_R), *(0.0,) * (kernel.STATE_SIZE - 8))


def mechanics_rhs(params: RobotParams | TwiprParams, q: Sequence[float] | np.ndarray,
                  i_L: float, i_R: float, slope: float | None = None, force: float = 0.0
                  ) -> np.ndarray:
    """q̇ (6,) of the mechanics for q = [x, θ, ψ, ẋ, θ̇, ψ̇] with currents as inputs.

    i_L, i_R [A] are the armature currents (the paper's inputs u, eq. 5), acting through
    each motor's own torque constant (K_m · *_torque_constant_scale). `slope` [rad]
    overrides the robot's floor_slope (None = use it); `force` [N] pushes the body along
    the heading at its centre of mass. The free body: no floor contact, and the gears
    in mesh (a backlash's gap closed: the rotors turn with the wheels). Not for the hot
    loop.
    """
    p = _robot(params)
    alpha = p.floor_slope if slope is None else float(slope)
    c = list(_robot_constants(p, alpha))
    c[kernel.TH_C] = math.inf  # the free body: no floor to rest on
    c[kernel.BL] = 0.0  # the gears in mesh
    c[kernel.SLIP_S] = 0.0  # the wheels rolling
    qd = kernel._f(tuple(c), alpha != 0.0, _state(q, i_L, i_R), 0.0, 0.0, True, float(force))
    return np.array(qd[:6])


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
        B[:, j] = (mechanics_rhs(p, q0, du[0], du[1], 0.0)
                   - mechanics_rhs(p, q0, -du[0], -du[1], 0.0)) / (2.0 * eps)
    return A, B


def energy(params: RobotParams | TwiprParams, q: Sequence[float],
           currents: tuple[float, float] = (0.0, 0.0),
           motor_speeds: tuple[float, float] | None = None) -> float:
    """Total energy [J] on a flat floor: kinetic + potential (axle height 0) + ½ L i².

    Conserved when C = 0 and no voltage is applied except for the R i² losses, so
    tests use it to check the yaw/pitch coupling terms. motor_speeds (ω_m,L, ω_m,R)
    [rad/s]: the motor sides' own speeds (GEAR_STATE_NAMES) when the gear has backlash:
    the rotors' kinetic energy ½ n² J_rotor ω_m² each, the body's without them (None:
    the rotors turn with the wheels).
    """
    p = _robot(params)
    c = _robot_constants(p, 0.0)
    _x, th, _psi, xd, thd, psid = _state(q)[:6]
    if motor_speeds is not None:
        m33 = c[kernel.M33_00] + c[kernel.DI] * math.sin(th) ** 2
        wl, wr = (float(v) for v in motor_speeds)
        kin = (0.5 * c[kernel.M11_0] * xd**2 + c[kernel.ML] * math.cos(th) * xd * thd
               + 0.5 * c[kernel.M22_0] * thd**2 + 0.5 * m33 * psid**2
               + 0.5 * c[kernel.J_M] * (wl**2 + wr**2))
        mag = 0.5 * p.L * (currents[0] ** 2 + currents[1] ** 2)
        return kin + c[kernel.MGL_C] * math.cos(th) + mag
    m33 = c[kernel.M33_0] + c[kernel.DI] * math.sin(th) ** 2
    kin = (0.5 * c[kernel.M11] * xd**2 + (c[kernel.ML] * math.cos(th) - c[kernel.J_X]) * xd * thd
           + 0.5 * c[kernel.M22] * thd**2 + 0.5 * m33 * psid**2)
    mag = 0.5 * p.L * (currents[0] ** 2 + currents[1] ** 2)
    return kin + c[kernel.MGL_C] * math.cos(th) + mag

class TwiprPlant:
    """The simulated robot: mechanics, motors and the odom position, one Ts per step.

    `TwiprPlant(TwiprParams)` or `TwiprPlant(RobotParams, SimParams)`. `state0` may be
    the 10-entry STATE_NAMES vector, the 6-entry mechanical q (currents, X, Y = 0) or
    the whole kernel state (`kernel_state`; with 6 or 10 entries a gear's backlash gap
    starts in its middle, its motor side turning with the wheel; with 6, 10 or 14 the
    wheels roll, no slip);
    None starts at rest at sim.initial_yaw, leaning sim.initial_pitch from upright against
    gravity (`twipr_sim.safety.pitch_from_gravity`): on a slope the default start is
    upright, θ(0) = atan(tan α cos ψ(0)), not perpendicular to the floor.

    `dt` [s]: the plant step, Ts by default (another only for numerical tests: the graph
    and the runner step at Ts).

    `compiled` (default True): `step` and `accel_body` run twipr_sim.kernel compiled by
    numba; False runs the same functions in CPython (the reference). Both give
    bit-identical states.
    """

    def __init__(self, params: TwiprParams | RobotParams, sim: SimParams | None = None,
                 state0: Sequence[float] | None = None, *, compiled: bool = True,
                 dt: float | None = None) -> None:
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
        self.dt = sim_p.dt if dt is None else float(dt)  # [s] one plant step (Ts)
        h = self.dt / sim_p.substeps  # [s] integrator step
        self._substeps = sim_p.substeps
        self._lawson = sim_p.integrator == "lawson_rk4"
        self._force = 0.0  # [N] push along the heading at the body's centre of mass
        rc = _robot_constants(robot, robot.floor_slope)
        aL, aR = rc[kernel.A_L], rc[kernel.A_R]  # [1/s] electrical poles

        def exps(h: float) -> tuple[float, float, float, float]:
            """Lawson's (e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}) for a substep h [s]."""
            return (math.exp(aL * h), math.exp(aL * h / 2.0), math.exp(aR * h),
                    math.exp(aR * h / 2.0))
        # the current loop's delay D = n + f [samples] of each wheel: the voltages of step
        # k − n take over at f·dt into step k (docs/current_loop.md); n is the caller's
        # business (which command it passes to `step`; the same for both wheels), f the
        # plant's (ZOH segments: two, or three when the wheels switch at their own instants)
        self.delays = robot.current_loop_delays  # (D_L, D_R) [samples]
        delay = self.delays[0]
        self.delay_samples = delay  # the left wheel's (both wheels' unless derived apart)
        self.delay_steps = math.floor(delay)
        fl, fr = (d - self.delay_steps for d in self.delays)
        self.switch_fractions = (fl, fr)
        self.switch_fraction = fl  # the left wheel's (both wheels' unless derived apart)
        self._switched = fl > 0.0 or fr > 0.0
        split = 0.0 if fl == fr else (1.0 if fl < fr else -1.0)
        f, f2 = min(fl, fr), max(fl, fr)  # the first and the second switch instant
        n_sub = sim_p.substeps

        def segment(share: float) -> tuple[int, float]:
            """(substeps, their length [s]) of a segment of `share`·dt: none no longer
            than dt/substeps (no substep for an empty segment)."""
            m = max(1, math.ceil(n_sub * share - 1e-9)) if share > 0.0 else 0
            return m, (share * self.dt / m if m else 0.0)

        if split:  # [0, f·dt), [f·dt, f2·dt), [f2·dt, dt)
            (m_a, h_a), (m_m, h_m), (m_b, h_b) = segment(f), segment(f2 - f), segment(1.0 - f2)
        else:  # [0, f·dt) and [f·dt, dt) (none when f = 0: one plain step)
            (m_a, h_a), (m_b, h_b) = (segment(f), segment(1.0 - f)) if f else ((0, 0.0),) * 2
            m_m, h_m = 0, 0.0
        self._k = 0  # steps taken
        self._t0 = 0.0
        self.v_applied = (0.0, 0.0)  # last clipped voltages [V] (in force at the step's end)
        # the kernel's constants (layout: twipr_sim.kernel): a tuple of floats for the
        # functions run by CPython, the same floats as an array for numba
        cp = (*rc, h, *exps(h), f, h_a, float(m_a), *exps(h_a), h_b, float(m_b), *exps(h_b),
              split, h_m, float(m_m), *exps(h_m))
        assert len(cp) == kernel.C_SIZE
        self._cp: tuple[float, ...] = tuple(float(v) for v in cp)
        self._c = np.array(self._cp, dtype=float)
        self._vmax = rc[kernel.VMAX]  # [V]
        self._sloped = robot.floor_slope != 0.0
        self._backlash = robot.gear_backlash > 0.0
        self._slip = robot.floor_friction > 0.0
        self._g = robot.g
        self._sa, self._ca = math.sin(robot.floor_slope), math.cos(robot.floor_slope)
        self._compiled = bool(compiled)
        # the kernel's entry points: compiled by numba, or the same functions in CPython
        fns = kernel.compiled() if compiled else kernel.PYTHON
        self._args_c = self._c if compiled else self._cp
        self._step_fn = fns.plant_step
        self._switched_fn = fns.plant_step_switched
        self._accel_body_fn = fns.accel_body
        self._imu_fn = fns.imu_sample
        if compiled:
            zero = (0.0,) * kernel.STATE_SIZE
            # compile / load from numba's cache now, not in the first step (a plant
            # paced to the wall clock would start late); pure calls, results unused
            if not fns.plant_step.signatures:
                fns.plant_step(zero, 0.0, 0.0, self._c, self._sloped, self._lawson,
                               self._substeps, 0.0)
                fns.accel_body(zero, self._c, self._sloped, 0.0, self._g, self._sa,
                               self._ca, 0.0)
            if not fns.imu_sample.signatures:
                unit = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])  # the LSBs 1
                fns.imu_sample(zero, self._c, self._sloped, 0.0, self._g, self._sa,
                               self._ca, 0.0, 0.0, 0.0, 0.0, unit, 0.0, 0.0, 0.0, 0.0,
                               0.0, 0.0)
            if self._switched and not fns.plant_step_switched.signatures:
                fns.plant_step_switched(zero, 0.0, 0.0, 0.0, 0.0, self._c, self._sloped,
                                        self._lawson, self._substeps, 0.0)
        self.reset(state0)

    # --- state ----------------------------------------------------------------------
    def reset(self, state0: Sequence[float] | None = None, t: float = 0.0) -> None:
        """Set the state (see the class docstring) and the time `t` [s]."""
        if state0 is None:
            # at rest, sim.initial_pitch from upright against gravity: on a slope θ(0) is
            # the upright pitch plus it (pitch_from_gravity(θ(0)) = initial_pitch)
            s = [0.0] * 10
            s[2] = float(self.sim.initial_yaw)
            s[1] = upright_pitch(s[2], self.robot.floor_slope) + float(self.sim.initial_pitch)
        else:
            arr = np.asarray(state0, dtype=float).ravel()
            if arr.size == 6:
                arr = np.concatenate([arr, np.zeros(4)])
            if arr.size not in (10, 14, kernel.STATE_SIZE):
                raise ValueError(f"state0 must have 6, 10, 14 or {kernel.STATE_SIZE} "
                                 f"entries, got {arr.size}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"state0 must be finite, got {arr}")
            s = [float(v) for v in arr]
        if len(s) == 10:  # the gear: the gap in its middle, the motor sides with the wheels
            s.extend((0.0, 0.0, *self._wheel_rates(s)) if self._backlash else (0.0,) * 4)
        elif not self._backlash:
            s[10:14] = (0.0,) * 4
        if len(s) == 14:  # the wheels roll, no slip yet
            s.extend((0.0,) * 4)
        elif not self._slip:
            s[14:] = (0.0,) * 4
        self._s: tuple[float, ...] = tuple(s)
        self._k = 0
        self._t0 = float(t)
        self.v_applied = (0.0, 0.0)
        self._force = 0.0

    def stand_up(self) -> tuple[float, ...]:
        """Stand the robot up at rest where it lies; returns the new state.

        x, ψ, X, Y are kept; θ becomes upright against gravity
        (`twipr_sim.safety.upright_pitch`: pitch_from_gravity is then exactly 0); the
        rates, the currents, the voltages in force and the push become 0; a gear's
        backlash gap stays as it is, its motor side at rest. Time and the step count go on.
        """
        s = self._s
        theta = upright_pitch(s[2], self.robot.floor_slope)
        self._s = (s[0], theta, s[2], 0.0, 0.0, 0.0, 0.0, 0.0, s[8], s[9], s[10], s[11],
                   0.0, 0.0, s[14], s[15], 0.0, 0.0)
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
        return self._cp[kernel.TH_C]

    def on_floor(self) -> bool:
        """True while the body lies on the floor (|θ| at the contact pitch)."""
        return abs(self._s[1]) >= self._cp[kernel.TH_C]

    @property
    def state(self) -> np.ndarray:
        """Copy of the 10-entry state (STATE_NAMES order)."""
        return np.array(self._s[:10])

    @property
    def kernel_state(self) -> tuple[float, ...]:
        """The kernel's whole state (twipr_sim.kernel.STATE_SIZE floats): STATE_NAMES,
        then GEAR_STATE_NAMES, then SLIP_STATE_NAMES. What twipr_sim.kernel.current_loop
        takes and `advance` takes back."""
        return self._s

    @property
    def gear_state(self) -> tuple[float, float, float, float]:
        """(δ_L, δ_R [rad], ω_m,L, ω_m,R [rad/s]): the gears' backlash gaps and motor side
        speeds (GEAR_STATE_NAMES; all 0 without backlash)."""
        s = self._s
        return s[10], s[11], s[12], s[13]

    @property
    def slip_state(self) -> tuple[float, float, float, float]:
        """(σ_L, σ_R [m], σ̇_L, σ̇_R [m/s]): the wheels' slip distances and speeds on the
        floor (SLIP_STATE_NAMES; all 0 while robot.floor_friction = 0, σ̇ 0 while a wheel
        sticks)."""
        s = self._s
        return s[14], s[15], s[16], s[17]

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
        return self._compiled

    def kernel_config(self) -> tuple[np.ndarray, bool, bool, int]:
        """(constants c, sloped, lawson, substeps): what twipr_sim.kernel's functions take.

        c is a copy (float64, layout in twipr_sim.kernel's docstring).
        """
        return self._c.copy(), self._sloped, self._lawson, self._substeps

    def advance(self, state: Iterable[float], steps: int,
                v_applied: tuple[float, float] | None = None) -> None:
        """Take over `steps` steps integrated outside (twipr_sim.kernel.current_loop).

        state: the new kernel state (`kernel_state`), or its 10 STATE_NAMES entries (the
        gear's state kept); v_applied: the voltages [V] commanded over the last of those
        steps, clipped here like `step` does (None = leave `v_applied` as it is). For the
        ROS-free runner's fused loop.
        """
        s = tuple(map(float, state))
        if len(s) == 10:
            s = s + self._s[10:]
        if len(s) != kernel.STATE_SIZE:
            raise ValueError(f"state must have 10 or {kernel.STATE_SIZE} entries, got {len(s)}")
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
        """Encoder angles (φ_L, φ_R) [rad]: wheel angle relative to the body (with its
        slip distance σ/r while the slip is modelled)."""
        x, th, psi = self._s[0], self._s[1], self._s[2]
        hd, r_inv = self._cp[kernel.C_HD], self._cp[kernel.C_R]
        if self._slip:  # the wheels also turned by their slip distances
            s = self._s
            return ((x - psi * hd + s[14]) * r_inv - th, (x + psi * hd + s[15]) * r_inv - th)
        return ((x - psi * hd) * r_inv - th, (x + psi * hd) * r_inv - th)

    def wheel_rates(self) -> tuple[float, float]:
        """Wheel speeds relative to the body (ω_L, ω_R) [rad/s]."""
        return self._wheel_rates(self._s)

    def _wheel_rates(self, s: Sequence[float]) -> tuple[float, float]:
        xd, thd, psid = s[3], s[4], s[5]
        hd, r_inv = self._cp[kernel.C_HD], self._cp[kernel.C_R]
        if self._slip and len(s) == kernel.STATE_SIZE:  # and their slip speeds
            return ((xd - psid * hd + s[16]) * r_inv - thd,
                    (xd + psid * hd + s[17]) * r_inv - thd)
        return ((xd - psid * hd) * r_inv - thd, (xd + psid * hd) * r_inv - thd)

    def accelerations(self) -> tuple[float, float, float]:
        """(ẍ [m/s²], θ̈ [rad/s²], ψ̈ [rad/s²]) at the current state, currents and push
        (with the floor's contact when the body lies on it)."""
        return kernel._accelerations(self._cp, self._sloped, self._s, self._force)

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
        return self._accel_body_fn(self._s, self._args_c, self._sloped, float(height),
                                   self._g, self._sa, self._ca, self._force)

    def imu_sample(self, height: float, bias: Sequence[float], imu: np.ndarray,
                   noise: Sequence[float]) -> tuple[float, ...]:
        """The MPU6050's reading of this state (twipr_sim.kernel.imu_sample, compiled or
        as written like `step`): gyro x, y, z [rad/s], accel x, y, z [m/s²] at `height`
        [m], with the gyro `bias` (3,) [rad/s], the IMU vector (kernel.IMU_SIZE) and six
        standard normals (gyro x, y, z, accel x, y, z). For twipr_sim.sensors.Mpu6050."""
        b0, b1, b2 = bias
        n0, n1, n2, n3, n4, n5 = noise
        return self._imu_fn(self._s, self._args_c, self._sloped, float(height), self._g,
                            self._sa, self._ca, self._force, b0, b1, b2,
                            imu if self._compiled else tuple(imu.tolist()),
                            n0, n1, n2, n3, n4, n5)

    # --- integration -----------------------------------------------------------------
    def step(self, v_L: float, v_R: float) -> tuple[float, ...]:
        """Advance one dt; v_L, v_R [V] (clipped to ±supply) are the newest commands in
        force during the step.

        With the current loop's delay fraction f = `switch_fraction` > 0 they take over
        only at f·dt: the previous ones (`v_applied`) hold over [0, f·dt), these over
        [f·dt, dt) (zero-order hold per segment). f = 0: held over the whole step. With
        the delay derived per wheel, each wheel's takes over at its own fraction
        (`switch_fractions`): up to three segments. The
        whole samples of the delay (`delay_steps`) are the caller's: it passes the
        commands computed `delay_steps` steps earlier. Returns the new kernel state as an
        immutable tuple (`kernel_state`: STATE_NAMES, GEAR_STATE_NAMES, SLIP_STATE_NAMES).
        """
        vmax = self._vmax
        vL = vmax if v_L > vmax else (-vmax if v_L < -vmax else float(v_L))
        vR = vmax if v_R > vmax else (-vmax if v_R < -vmax else float(v_R))
        v0L, v0R = self.v_applied
        self.v_applied = (vL, vR)
        if self._switched:
            s = self._switched_fn(self._s, v0L, v0R, vL, vR, self._args_c, self._sloped,
                                  self._lawson, self._substeps, self._force)
        else:
            s = self._step_fn(self._s, vL, vR, self._args_c, self._sloped, self._lawson,
                              self._substeps, self._force)
        self._s = s
        self._k += 1
        return s

    def terminal_voltages(self, v_L: float, v_R: float) -> tuple[float, float]:
        """The motors' terminal voltages [V] for the commands v_L, v_R [V] (clipped) at
        the current state: what the driver and the battery make of them over the next
        substep (twipr_sim.kernel's `_drive`); the commands themselves when neither is
        modelled."""
        vmax = self._vmax
        vL = min(max(float(v_L), -vmax), vmax)
        vR = min(max(float(v_R), -vmax), vmax)
        if self._cp[kernel.DRV] == 0.0:
            return vL, vR
        return kernel._drive(self._cp, self._s, vL, vR)

    # --- reference right-hand side (numpy, for solve_ivp checks) ----------------------
    def rhs(self, state: Sequence[float], v_L: float, v_R: float) -> np.ndarray:
        """State derivative ṡ for constant voltages [V] (clipped); not hot. A 10-entry
        state (STATE_NAMES) gets its 10 derivatives, with the gear's state of the plant;
        a whole kernel state all of them (kernel.STATE_SIZE)."""
        vmax = self._vmax
        vL = min(max(float(v_L), -vmax), vmax)
        vR = min(max(float(v_R), -vmax), vmax)
        st = tuple(float(v) for v in state)
        n = len(st)
        if n == 10:
            st = st + self._s[10:]
        qd = kernel._f(self._cp, self._sloped, st, vL, vR, False, self._force)
        return np.array(qd[:n])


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
