"""The simulated robot's equations and per-step arithmetic, written once (no rclpy):
the plant step (mechanics, motors, gear backlash, wheel slip, floor contact, push), the
accelerometer's specific force, the MPU6050 and INA219 samples, the current PI and the
fused 4 kHz current loop.

One text, run two ways:

- as written, by CPython: the pure-Python reference. `PYTHON` holds the entry points;
  `TwiprPlant(..., compiled=False)`, `mechanics_rhs` and so `linearize`
  (twipr_sim.plant), `Ina219.sample` (twipr_sim.sensors) and `DiscretePI.step`
  (twipr_control.current_pi) call these functions;
- compiled by numba: the module's public `plant_step`, `plant_step_switched`,
  `accel_body`, `current_loop` and `imu_sample` (`Mpu6050.sample`) are the entry points
  njit(cache=True), with every helper registered jitable (`compiled()`, built on first
  use; numba is imported then, not with this module, so the cores that only linearize
  stay light).

No fastmath: numba then emits no fused multiply-add and reorders nothing, and
math.sin/cos/exp are the C library's, as in CPython, so both runs give the same floats
bit for bit (tests/sim/test_plant.py compares them with ==). Python runs take `c` as a
tuple of floats (indexing an array would give numpy scalars), numba as a float64 array,
which each entry point turns into a tuple of floats once (`_consts`): the helpers then
pass plain floats, not an array whose reference count numba takes and gives back around
every call (that cost a third of the step, and LLVM inlines no call across it).

`current_loop` runs n consecutive 0.25 ms steps of the ROS-free runner in one call: the
two INA219 samples (noise from pre-drawn arrays of the sensors' own streams), the two
current PIs and the plant step; it logs the 4 kHz signals into a preallocated array.

Everything compiled lives in this one file on purpose: numba's on-disk cache
(cache=True) is keyed on the file of each function, so a change here recompiles all of
it. When no cache directory is writable, the functions compile in memory at first use.

Constant vector `c` (built by twipr_sim.plant, `_robot_constants` for 0-38): 0 m11,
1 m22, 2 Ml, 3 ΔI, 4 m33_0 (the rotors' reflected inertia n² J_rotor included in these
three), 5 1/r, 6 d/(2r), 7 Mgl cosα, 8 Mgl sinα, 9 (M+2m) g sinα,
10 l (the lever of a push), 11 θ_c (the body's floor contact pitch), 12 k = (Ml cosθ_c −
j_x) / m11 (`_touch`), 13 1/r, 14 d/2, 15 K_m left, 16 K_m right, 17 C, 18 R left,
19 R right, 20 1/L, 21 supply voltage, 22 aL = −R_left/L, 23 aR = −R_right/L;
the hardware effects (each 0 = off, and off runs exactly the operations of the ideal
robot): 24 j_x = 2 n² J_rotor / r (the rotors' share of the x-θ mass coupling),
25 gear losses on (1.0) or off (0.0), 26 1 − η (gear efficiency η), 27 Coulomb friction
τ_c [N m], 28 1/ω_s (its tanh smoothing speed), 29 the stiction's excess τ_s − τ_c
[N m] (0: none), 30 1/ω_st (the Stribeck speed); 31 driver on (1.0) or the ideal source
(0.0), 32 the battery's open-circuit voltage [V] (the supply voltage without a battery),
33 its internal resistance [Ω], 34 1/V_n (the duty the driver sets is v/V_n, V_n the
nominal supply voltage), 35 PWM levels (0: a continuous duty), 36 dead-time share
2 t_d f_pwm, 37 1/i_s (the current over which the dead time's error changes sign),
38 the driver's on-resistance [Ω]; the gear's backlash: 39 β = b/2 [rad], half the play
(0.0: none), 40 J_m = n² J_rotor [kg m²] of each motor side, 41-43 m11, m22, m33_0
without the rotors, 44 the floor contact's k without them; the wheels' slip: 45 μ_s N,
the static traction limit [N] of each wheel (0.0: none, rolling without slip), 46 μ_k N,
the kinetic traction [N] of a slipping wheel, 47 J, a wheel's spin inertia [kg m²];
48 h = dt/substeps, 49-52 e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}; the current loop's
delay (robot.current_loop_delay_samples = n + f, docs/current_loop.md): 53 f, the
fraction of the step after which the new voltage takes over (0: at the step's start, one
segment as above); for f > 0 the step is two zero-order-hold segments, the previous
voltage over [0, f·dt) and the new one over [f·dt, dt), each with its own substeps:
54 h_a, 55 substeps of the first segment, 56-59 its four exponentials (as 49-52), 60 h_b,
61 substeps of the second, 62-65 its exponentials (counts stored as floats). Each
wheel at its own instant (the delay derived per wheel, f_L ≠ f_R): 66 +1.0 when the left
switches first, −1.0 when the right does (0.0: both at f, the two segments above); then
the step is three ZOH segments, [0, f1·dt) under the previous voltages (54-59 from f1 =
c[53], the earlier fraction; no substep when f1 = 0), [f1·dt, f2·dt) with the earlier
wheel's new voltage and the other's previous one (67 h_m, 68 its substeps, 69-72 its
exponentials), and [f2·dt, dt) under the new voltages (60-65 from f2). The
accelerations alone (`_accel`, `_mech_m`, `_f`) read only 0-30 and 39-47.

The state s (STATE_SIZE = 18 floats): x, θ, ψ, ẋ, θ̇, ψ̇, i_L, i_R, X, Y
(twipr_sim.plant.STATE_NAMES), then the gear's: the backlash gaps δ_L, δ_R and the motor
sides' speeds ω_m,L, ω_m,R (twipr_sim.plant.GEAR_STATE_NAMES; 0.0 and never changed
while c[BL] = 0, so a run without backlash computes what it did before they existed),
then the wheels' slip: the slip distances σ_L, σ_R [m] and speeds σ̇_L, σ̇_R [m/s]
(twipr_sim.plant.SLIP_STATE_NAMES; 0.0 and never changed while c[SLIP_S] = 0).

F [N] (an argument of every step function) is the push on the body along the heading
at its centre of mass; F = 0 runs exactly the operations of the model without it.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

__all__ = [
    "C_SIZE",
    "IMU_SIZE",
    "INA_SIZE",
    "LOG_GROUPS",
    "PI_SIZE",
    "PYTHON",
    "ROBOT_SIZE",
    "ROLL_SIZE",
    "STATE_SIZE",
    "accel_body",
    "compiled",
    "current_loop",
    "imu_sample",
    "plant_step",
    "plant_step_switched",
]

# the compiled entry points (module `__getattr__`, built on first use by `compiled()`)
accel_body: Any
current_loop: Any
imu_sample: Any
plant_step: Any
plant_step_switched: Any

# indices into the constant vector c (float64)
M11, M22, ML, DI, M33_0, INV_R, D2R, MGL_C, MGL_S, FSLOPE, L_ARM, TH_C, K_C = range(13)
C_R, C_HD, KM_L, KM_R, CV, RES_L, RES_R, INV_L, VMAX, A_L, A_R = range(13, 24)
# the hardware effects (docs/plant.md, "The robot as hardware"): the rotor's reflected
# inertia's share of the x-θ coupling, the gear's losses, the battery and the driver
J_X, GEAR, LOSS, FC, INV_WS, F_ST, INV_WST = range(24, 31)
DRV, V_OCV, R_INT, INV_VN, PWM_N, DT_V, INV_IS, R_ON = range(31, 39)
# the gear's backlash (0 = off): half the play β = b/2 [rad], the motor side's inertia
# n² J_rotor [kg m²] of each wheel, and the mass matrix without the rotors (m11, m22,
# m33_0 and the floor contact's k: the motor sides are their own bodies then)
BL, J_M, M11_0, M22_0, M33_00, K_C0 = range(39, 45)
# the wheels' slip on the floor (0 = off: rolling without slip): the static limit
# μ_s N and the kinetic traction μ_k N [N] of each wheel, and a wheel's own spin inertia J
SLIP_S, SLIP_K, J_W = range(45, 48)
H = 48
ROBOT_SIZE = H  # c[:48] depends on the robot and the floor only (no integrator)
E_FULL = 49  # four exponentials from here: e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}
F_SW, H_A, M_A, E_A = 53, 54, 55, 56  # E_A: the first segment's four exponentials
H_B, M_B, E_B = 60, 61, 62
SPLIT, H_M, M_M, E_M = 66, 67, 68, 69  # each wheel its own instant: the middle segment
C_SIZE = 73
# the state (14 floats): x, θ, ψ, ẋ, θ̇, ψ̇, i_L, i_R, X, Y (twipr_sim.plant.STATE_NAMES),
# then the gear's: the gap δ_L, δ_R [rad] and the motor sides' speeds ω_m,L, ω_m,R
# [rad/s] (at the wheel, relative to the body; all four 0 while the backlash is off)
S_GAP_L, S_GAP_R, S_WM_L, S_WM_R = 10, 11, 12, 13
# then the wheels' slip on the floor: the slip distances σ_L, σ_R [m] and speeds σ̇_L, σ̇_R
# [m/s] (the wheel's rim speed r Ω minus its hub's speed along the heading; all four 0
# while the slip is off, σ̇ = 0 while a wheel sticks)
S_SX_L, S_SX_R, S_SV_L, S_SV_R = 14, 15, 16, 17
STATE_SIZE = 18
# the rolling state: STATE_NAMES only, what the step integrates while the backlash and the
# slip are off (the gear's and the slip's entries then only keep their values, `_segment`)
ROLL_SIZE = 10
# PI vector (float64): kp, ki·Ts, u_min, u_max of the left then the right PI, then the
# two integrators (read and written by current_loop)
PI_SIZE = 10
# INA219 vector: std, range, lsb of the left then the right sensor
INA_SIZE = 6
# current_loop's log (LOG_GROUPS, steps, 2): measured, true, setpoint, voltage, each (L, R)
# of every step (so each group is one contiguous (steps, 2) array)
LOG_GROUPS = 4

_HELPERS: list[Callable[..., Any]] = []  # called by the entry points (jitable)
_ENTRIES: dict[str, Callable[..., Any]] = {}  # public name -> the text
# helpers with one text per state width: (the helper, its rolling text, its full text)
_WIDTHS: list[tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]] = []
# helpers numba inlines into their callers (its own IR inlining, not LLVM's): the state
# derivative, called 8 times per step; a call there (its arguments' reference counts, the
# tuple through memory) cost about 15 % of the step. Only these: inlining more of the
# step's helpers multiplies the compile time (15 s -> minutes) for a few % more.
_INLINED: list[Callable[..., Any]] = []


def _helper(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Mark a function the entry points call: a plain function, jitable once compiled."""
    _HELPERS.append(fn)
    return fn


def _inlined(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Mark a helper (`_helper`, `_by_width`) numba inlines into its callers."""
    _INLINED.append(fn)
    return fn


def _by_width(rolling: Callable[..., Any], full: Callable[..., Any]
              ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Mark a helper that runs `rolling` on a rolling state (ROLL_SIZE entries) and `full`
    on the whole kernel state (STATE_SIZE), by the width of its argument `s`: CPython
    reads the width at each call (the helper's own text), numba once, when it types the
    call (a tuple's length is part of its type), so each width compiles straight code."""
    def mark(fn: Callable[..., Any]) -> Callable[..., Any]:
        _WIDTHS.append((fn, rolling, full))
        return fn
    return mark


def _entry(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Mark an entry point `_name`: `PYTHON.name` runs it as written, `name` compiled."""
    _ENTRIES[fn.__name__.lstrip("_")] = fn
    return fn


def _jit(fn: Callable[..., Any]) -> Any:
    """njit(cache=True), or njit without the disk cache when no cache dir is writable."""
    from numba import njit

    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(fn)


@_helper
def _accel(c, sloped, th, psi, xd, thd, psid, tauL, tauR, F):
    """(ẍ, θ̈, ψ̈) [m/s², rad/s², rad/s²] of the free body (no floor contact), the rotors
    turning with the wheels: `_accel_m` with the mass matrix of c[M11], c[M22],
    c[M33_0], c[J_X]."""
    return _accel_m(_body(c), sloped, th, psi, xd, thd, psid, tauL, tauR, F, c[M11], c[M22],
                    c[M33_0], c[J_X])


# the body's constants (`_body`), by position: Ml, ΔI, 1/r, Mgl cosα, (M+2m) g sinα,
# Mgl sinα, l, d/(2r), θ_c
B_ML, B_DI, B_INV_R, B_MGL_C, B_FSLOPE, B_MGL_S, B_L_ARM, B_D2R, B_TH_C = range(9)


@_helper
def _body(c):
    """The constants `_accel_m` and `_mech_m` read, as a tuple (B_ML …): numba passes a
    tuple of floats to a call as it is, an array with a reference count taken and given
    back around every call (a fifth of the derivative's cost)."""
    return (c[ML], c[DI], c[INV_R], c[MGL_C], c[FSLOPE], c[MGL_S], c[L_ARM], c[D2R],
            c[TH_C])


def _consts(c):
    """The constant vector as a tuple of floats (C_SIZE), as every helper takes it: CPython
    as given (a tuple), or an array's floats; compiled, an array becomes a tuple once per
    entry point (numba's to_fixed_tuple), so the step's calls pass the constants as plain
    floats (numba takes and gives back an array argument's reference count around every
    call, and LLVM inlines no call across those)."""
    return c if type(c) is tuple else tuple(c.tolist())


@_helper
def _accel_m(b, sloped, th, psi, xd, thd, psid, tauL, tauR, F, m11, m22, m33_0, jx):
    """(ẍ, θ̈, ψ̈) [m/s², rad/s², rad/s²] of the free body (no floor contact) with the
    mass matrix m11 [kg], m22 [kg m²], m33_0 [kg m²], jx [kg m] (the rotors' share of the
    x-θ coupling; 0: none).

    The equations of twipr_sim.plant's docstring (derivation: docs/plant.md). τL, τR
    [N m] are the net torques the axles apply to the wheels (motor minus friction); the
    body gets −τ. F [N] is a push along the heading at the body's centre of mass:
    Q_x = F, Q_θ = F l cosθ; F = 0 adds no operation. sloped: the floor slope is not 0
    (Mgl sinα and (M+2m) g sinα are 0 otherwise, and their terms are not computed).
    b: the body's constants (`_body`).
    """
    Ml = b[B_ML]
    dI = b[B_DI]
    s = math.sin(th)
    co = math.cos(th)
    psid2 = psid * psid
    tau = tauL + tauR
    Fx = tau * b[B_INV_R] + Ml * s * (thd * thd + psid2)
    Ft = -tau + b[B_MGL_C] * s
    if sloped:
        cp = math.cos(psi)
        Fx = Fx - b[B_FSLOPE] * cp
        Ft = Ft - b[B_MGL_S] * cp * co
    Ft = Ft + dI * s * co * psid2
    if F != 0.0:
        Fx = Fx + F
        Ft = Ft + F * b[B_L_ARM] * co
    a12 = Ml * co
    if jx != 0.0:  # the rotors turn with the wheels relative to the body
        a12 = a12 - jx
    det = m11 * m22 - a12 * a12
    yaw = (tauR - tauL) * b[B_D2R] - (2.0 * dI * co * thd + Ml * xd) * psid * s
    if sloped:
        yaw = yaw + b[B_MGL_S] * math.sin(psi) * s
    return ((m22 * Fx - a12 * Ft) / det,
            (m11 * Ft - a12 * Fx) / det,
            yaw / (m33_0 + dI * s * s))


@_helper
def _mech_m(b, sloped, th, psi, xd, thd, psid, tauL, tauR, F, m11, m22, m33_0, jx, kc):
    """The accelerations, with the floor's contact: where the body lies on the floor
    (|θ| >= θ_c, not moving away) and is pressed into it, θ̈ = 0 and the x equation
    alone gives ẍ = ẍ_free + k θ̈_free (frictionless contact: its force does work on θ
    only). The mass matrix as `_accel_m`'s, the floor contact's k = kc [m]; b: the
    body's constants (`_body`)."""
    xdd, thdd, psidd = _accel_m(b, sloped, th, psi, xd, thd, psid, tauL, tauR, F, m11, m22,
                                m33_0, jx)
    thc = b[B_TH_C]
    if th >= thc or th <= -thc:
        sg = 1.0 if th > 0.0 else -1.0
        if sg * thd >= 0.0 and sg * thdd > 0.0:
            xdd = xdd + kc * thdd
            thdd = 0.0
    return xdd, thdd, psidd


@_helper
def _touch(c, s):
    """After a substep: a body at or past the floor is put on it (θ = ±θ_c); a pitch
    rate into the floor is removed by an inelastic impact that keeps the x momentum
    m11 ẋ + Ml cosθ θ̇ (ẋ += k θ̇, k = Ml cosθ_c / m11). A body away from the floor is
    left alone. Either width of s (ROLL_SIZE or STATE_SIZE)."""
    th = s[1]
    thc = c[TH_C]
    if th < thc and th > -thc:
        return s
    sg = 1.0 if th > 0.0 else -1.0
    thd = s[4]
    xd = s[3]
    if sg * thd > 0.0:
        xd = xd + c[K_C] * thd
        thd = 0.0
    return (s[0], sg * thc, s[2], xd, thd, *s[5:])


@_helper
def _accelerations(c, sloped, s, F):
    """(ẍ, θ̈, ψ̈) at state s (its currents, with the floor's contact), push F [N]: `_f`'s
    entries (the current derivatives it also computes are not needed here)."""
    k = _f(c, sloped, s, 0.0, 0.0, True, F)
    return k[3], k[4], k[5]


@_helper
def _axle_torques(c, s, wL, wR):
    """(τ_L, τ_R) [N m]: the net torques the axles apply to the wheels turning at wL, wR
    [rad/s] relative to the body, τ = K_m i − C ω_rel, less the gear's losses when
    modelled (c[GEAR])."""
    KmL = c[KM_L]
    KmR = c[KM_R]
    C = c[CV]
    if c[GEAR] != 0.0:  # gear losses: (1 − η)|τ_m| + τ_c against the wheel's motion
        tmL = KmL * s[6]
        tmR = KmR * s[7]
        fL = c[LOSS] * abs(tmL) + c[FC]
        fR = c[LOSS] * abs(tmR) + c[FC]
        if c[F_ST] != 0.0:  # stiction: the Stribeck excess τ_s − τ_c near rest
            uL = wL * c[INV_WST]
            uR = wR * c[INV_WST]
            fL = fL + c[F_ST] * math.exp(-uL * uL)
            fR = fR + c[F_ST] * math.exp(-uR * uR)
        return (tmL - fL * math.tanh(wL * c[INV_WS]) - C * wL,
                tmR - fR * math.tanh(wR * c[INV_WS]) - C * wR)
    return KmL * s[6] - C * wL, KmR * s[7] - C * wR


@_helper
def _current_rates(c, s, vL, vR, wL, wR, lawson):
    """(di_L/dt, di_R/dt) [A/s] under the voltages vL, vR [V] with the back-EMF of the
    rotors turning at wL, wR [rad/s] (at the wheel, relative to the body); without a·i
    when `lawson` (a = −R/L of each motor)."""
    invL = c[INV_L]
    if lawson:
        return (vL - c[KM_L] * wL) * invL, (vR - c[KM_R] * wR) * invL
    return ((vL - c[RES_L] * s[6] - c[KM_L] * wL) * invL,
            (vR - c[RES_R] * s[7] - c[KM_R] * wR) * invL)


@_inlined
@_helper
def _f_rolling(c, sloped, s, vL, vR, lawson, F):
    """ṡ of STATE_NAMES (ROLL_SIZE) while the backlash and the slip are off: the wheels
    roll and the rotors turn with them (reads only those entries of s, either width).
    The wheel speeds relative to the body ω_rel and the axle torques on the wheels
    (`_axle_torques`), the accelerations with the floor's contact (`_mech_m`)."""
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    r_inv = c[C_R]
    hd = c[C_HD]
    wL = (xd - psid * hd) * r_inv - thd
    wR = (xd + psid * hd) * r_inv - thd
    tL, tR = _axle_torques(c, s, wL, wR)
    xdd, thdd, psidd = _mech_m(_body(c), sloped, s[1], psi, xd, thd, psid, tL, tR, F, c[M11],
                               c[M22], c[M33_0], c[J_X], c[K_C])
    diL, diR = _current_rates(c, s, vL, vR, wL, wR, lawson)
    return (xd, s[4], s[5], xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi))


@_helper
def _f_full(c, sloped, s, vL, vR, lawson, F):
    """ṡ of the whole kernel state (STATE_SIZE): with the gear's backlash (c[BL] ≠ 0)
    `_f_backlash`; else `_f_rolling` and the gear's four entries 0, and the slip's from
    `_slip_mech` (c[SLIP_S] ≠ 0; else σ̇ = the slip speeds, σ̈ = 0)."""
    if c[BL] != 0.0:
        return _f_backlash(c, sloped, s, vL, vR, lawson, F)
    if c[SLIP_S] == 0.0:
        return (*_f_rolling(c, sloped, s, vL, vR, lawson, F), 0.0, 0.0, 0.0, 0.0, s[16],
                s[17], 0.0, 0.0)
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    r_inv = c[C_R]
    hd = c[C_HD]
    # a slipping wheel spins σ̇/r faster than it rolls
    wL = (xd - psid * hd) * r_inv - thd + s[16] * r_inv
    wR = (xd + psid * hd) * r_inv - thd + s[17] * r_inv
    tL, tR = _axle_torques(c, s, wL, wR)
    # the wheel spins with its rotor: J_s = J + n² J_rotor, J_c = n² J_rotor
    xdd, thdd, psidd, aL, aR = _slip_mech(c, sloped, s, tL, tR, F, c[M11], c[M22], c[M33_0],
                                          c[J_X], c[K_C], c[J_W] + c[J_M], c[J_M])
    diL, diR = _current_rates(c, s, vL, vR, wL, wR, lawson)
    return (xd, s[4], s[5], xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi),
            0.0, 0.0, 0.0, 0.0, s[16], s[17], aL, aR)


@_inlined
@_by_width(_f_rolling, _f_full)
def _f(c, sloped, s, vL, vR, lawson, F):
    """State derivative ṡ under the voltages vL, vR [V], of the width of s: a rolling
    state's (`_f_rolling`) or the whole kernel state's (`_f_full`). The current entries
    omit a·i when `lawson` (a = −R/L of each motor)."""
    if len(s) == ROLL_SIZE:
        return _f_rolling(c, sloped, s, vL, vR, lawson, F)
    return _f_full(c, sloped, s, vL, vR, lawson, F)


# --- the gear's backlash (docs/plant.md, "Gear backlash") ---------------------------
# Each wheel's motor side (its rotor, reflected: J_m = n² J_rotor at the wheel) and the
# wheel meet through a dead zone: the gap δ = φ_m − φ_w [rad] (motor side minus wheel,
# both relative to the body) lies in [−β, β], β = b/2. Inside it the motor side turns
# freely under the motor's torque, its losses and C, and the wheel gets no torque from
# the gear; at δ = ±β the two turn together while the mesh torque presses (±τ_g ≥ 0),
# and a closing contact is an inelastic impact. The mesh torques and impulses come from
# one small linear system over the wheels in contact (`_mesh_solve`): g_w·q̈ is wheel w's
# angular acceleration relative to the body (g_L/R = (1/r, −1, ∓d/(2r))), and the free
# body's response to a unit torque on wheel v is u_v = M⁻¹ g_v, so g_w·u_v = S ± Y.


@_helper
def _motor_side(c, Km, i, w, mesh):
    """The torque [N m] on a motor side (at the wheel) turning at w [rad/s] relative to the
    body with the current i [A]: K_m i minus the gear's losses (as in `_f`) and C w. The
    efficiency's loss (1 − η)|K_m i| only when the gear transmits (`mesh`): in the gap the
    teeth carry no load."""
    tm = Km * i
    if c[GEAR] != 0.0:
        f = c[FC]
        if mesh:
            f = c[LOSS] * abs(tm) + f
        if c[F_ST] != 0.0:
            u = w * c[INV_WST]
            f = f + c[F_ST] * math.exp(-u * u)
        return tm - f * math.tanh(w * c[INV_WS]) - c[CV] * w
    return tm - c[CV] * w


@_helper
def _mesh_gains(c, th):
    """(S, Y, u_x, u_θ, u_ψ) at pitch θ [rad] of the body without the rotors: a unit
    torque [N m] on the left (right) wheel gives the free body q̈ = (u_x, u_θ, ∓u_ψ) and
    the wheels' relative accelerations S + Y on itself and S − Y on the other."""
    m11 = c[M11_0]
    m22 = c[M22_0]
    r_inv = c[C_R]
    a12 = c[ML] * math.cos(th)
    det = m11 * m22 - a12 * a12
    ux = (m22 * r_inv + a12) / det
    uth = -(m11 + a12 * r_inv) / det
    sn = math.sin(th)
    upsi = c[D2R] / (c[M33_00] + c[DI] * sn * sn)
    return ux * r_inv - uth, c[D2R] * upsi, ux, uth, upsi


@_helper
def _mesh_solve(eL, eR, bL, bR, jm, S, Y):
    """(x_L, x_R, e_L, e_R): (I + J_m G) x = b over the wheels in contact (e = ±1, 0:
    in the gap, x = 0), G_ww = S + Y, G_LR = S − Y; a wheel whose x would pull its
    contact (e·x < 0) leaves it and the rest is solved again. x: the mesh torques [N m]
    for b = τ_m − J_m a_free, the impulses [N m s] for b = J_m (ω_m − ω_w)."""
    for _ in range(3):
        if eL != 0.0 and eR != 0.0:
            a = 1.0 + jm * (S + Y)
            o = jm * (S - Y)
            det = a * a - o * o
            xL = (a * bL - o * bR) / det
            xR = (a * bR - o * bL) / det
        elif eL != 0.0:
            xL = bL / (1.0 + jm * (S + Y))
            xR = 0.0
        elif eR != 0.0:
            xL = 0.0
            xR = bR / (1.0 + jm * (S + Y))
        else:
            return 0.0, 0.0, 0.0, 0.0
        pullL = eL * xL < 0.0
        pullR = eR * xR < 0.0
        if not (pullL or pullR):
            return xL, xR, eL, eR
        if pullL:
            eL = 0.0
        if pullR:
            eR = 0.0
    return 0.0, 0.0, 0.0, 0.0


# a gear in mesh stays there to the floats' rounding: its gap within 1e-9 β of the end,
# its relative speed within 1e-9 rad/s of 0 (else rounding would open it for a stage)
_GAP_TOL = 1e-9  # [-] of β
_REL_TOL = 1e-9  # [rad/s]


@_helper
def _in_contact(b, d, rel):
    """+1.0 / −1.0: the gear at the gap's end δ = ±β [rad] and not opening (±(ω_m − ω_w)
    = ±rel ≥ 0), to the rounding (`_GAP_TOL`, `_REL_TOL`); 0.0: in the gap."""
    bt = b - _GAP_TOL * b
    if d >= bt and rel >= -_REL_TOL:
        return 1.0
    if d <= -bt and rel <= _REL_TOL:
        return -1.0
    return 0.0


@_helper
def _f_backlash(c, sloped, s, vL, vR, lawson, F):
    """`_f` with the gear's backlash: the wheels get the mesh torques τ_g (0 in the gap),
    the motor sides J_m ω̇_m = τ_m − τ_g, the back-EMF follows the motor side's speed,
    and the body's mass matrix is the one without the rotors."""
    th = s[1]
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    r_inv = c[C_R]
    hd = c[C_HD]
    wL = (xd - psid * hd) * r_inv - thd
    wR = (xd + psid * hd) * r_inv - thd
    slip = c[SLIP_S] != 0.0
    if slip:
        wL = wL + s[16] * r_inv
        wR = wR + s[17] * r_inv
    mL = s[12]
    mR = s[13]
    KmL = c[KM_L]
    KmR = c[KM_R]
    b = c[BL]
    jm = c[J_M]
    eL = _in_contact(b, s[10], mL - wL)
    eR = _in_contact(b, s[11], mR - wR)
    tmL = _motor_side(c, KmL, s[6], mL, eL != 0.0)
    tmR = _motor_side(c, KmR, s[7], mR, eR != 0.0)
    gL = 0.0
    gR = 0.0
    if eL != 0.0 or eR != 0.0:
        # the free body's relative wheel accelerations without gear torques, then the
        # mesh torques that make the motor sides in contact follow their wheels
        x0, t0, p0 = _accel_m(_body(c), sloped, th, psi, xd, thd, psid, 0.0, 0.0, F, c[M11_0],
                              c[M22_0], c[M33_00], 0.0)
        S, Y, _ux, _uth, _upsi = _mesh_gains(c, th)
        aL = x0 * r_inv - t0 - p0 * c[D2R]
        aR = x0 * r_inv - t0 + p0 * c[D2R]
        gL, gR, fL, fR = _mesh_solve(eL, eR, tmL - jm * aL, tmR - jm * aR, jm, S, Y)
        if fL != eL:  # the mesh opened: the motor side turns free, without the load's loss
            tmL = _motor_side(c, KmL, s[6], mL, False)
        if fR != eR:
            tmR = _motor_side(c, KmR, s[7], mR, False)
    aL = 0.0
    aR = 0.0
    if slip:  # the wheel spins alone (its rotor is the motor side): J_s = J, J_c = 0
        xdd, thdd, psidd, aL, aR = _slip_mech(c, sloped, s, gL, gR, F, c[M11_0], c[M22_0],
                                              c[M33_00], 0.0, c[K_C0], c[J_W], 0.0)
    else:
        xdd, thdd, psidd = _mech_m(_body(c), sloped, th, psi, xd, thd, psid, gL, gR, F, c[M11_0],
                                   c[M22_0], c[M33_00], 0.0, c[K_C0])
    diL, diR = _current_rates(c, s, vL, vR, mL, mR, lawson)
    return (xd, thd, psid, xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi),
            mL - wL, mR - wR, (tmL - gL) / jm, (tmR - gR) / jm, s[16], s[17], aL, aR)


@_helper
def _gear_touch(c, s):
    """After a substep (the backlash on): a gap past its end is put on it (δ = ±β); a
    motor side closing on its wheel there meets it in an inelastic impact that keeps the
    momentum (the impulse P on the wheel, −P on the motor side, `_mesh_solve`), and after
    it turns with the wheel. A gap inside [−β, β] is left alone."""
    b = c[BL]
    bt = b - _GAP_TOL * b
    dL = s[10]
    dR = s[11]
    if dL < bt and dL > -bt and dR < bt and dR > -bt:
        return s
    dL = b if dL >= bt else (-b if dL <= -bt else dL)
    dR = b if dR >= bt else (-b if dR <= -bt else dR)
    th = s[1]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    mL = s[12]
    mR = s[13]
    r_inv = c[C_R]
    hd = c[C_HD]
    slip = c[SLIP_S] != 0.0
    wL = (xd - psid * hd) * r_inv - thd
    wR = (xd + psid * hd) * r_inv - thd
    if slip:  # the wheels' own spin (`_f`)
        wL = wL + s[16] * r_inv
        wR = wR + s[17] * r_inv
    eL = _in_contact(b, dL, mL - wL)
    eR = _in_contact(b, dR, mR - wR)
    if eL != 0.0 or eR != 0.0:
        jm = c[J_M]
        S, Y, ux, uth, upsi = _mesh_gains(c, th)
        pL, pR, eL, eR = _mesh_solve(eL, eR, jm * (mL - wL), jm * (mR - wR), jm, S, Y)
        xd = xd + ux * (pL + pR)
        thd = thd + uth * (pL + pR)
        psid = psid + upsi * (pR - pL)
        wL = (xd - psid * hd) * r_inv - thd
        wR = (xd + psid * hd) * r_inv - thd
        if slip:
            wL = wL + s[16] * r_inv
            wR = wR + s[17] * r_inv
        mL = wL if eL != 0.0 else mL - pL / jm
        mR = wR if eR != 0.0 else mR - pR / jm
    return (s[0], s[1], s[2], xd, thd, psid, s[6], s[7], s[8], s[9], dL, dR, mL, mR, s[14],
            s[15], s[16], s[17])


# --- the wheels' slip on the floor (docs/plant.md, "Wheel slip") -----------------------
# Each wheel's rim may slide on the floor: σ̇_w = r Ω_w − v_w [m/s] (Ω_w its spin, v_w =
# ẋ ∓ ψ̇ d/2 its hub's speed along the heading). In (x, θ, ψ, σ_L, σ_R) the kinetic
# energy gains, per wheel, σ̇_w (J_s v_w / r² − J_c θ̇ / r) + J_s σ̇_w² / (2 r²) (J_s the
# spinning inertia, J_c the rotor's share that turns relative to the body); the floor's
# traction F_w (forward on the wheel) works on σ only (Q_σ = τ_w / r − F_w), so the
# rolling equations M q̈ = Q gain b_w σ̈_w with b_w = (J_s/r², −J_c/r, ∓J_s d/(2r²)), and
# σ_w's own equation is b_w·q̈ + J_s σ̈_w / r² = τ_w / r − F_w. A sticking wheel has σ̈_w =
# 0 and needs F_w = τ_w / r − b_w·q̈; past |F_w| > μ_s N it slips, with F_w = μ_k N
# sign(σ̇_w) (at the onset the needed traction's sign).


@_helper
def _slip_mech(c, sloped, s, tL, tR, F, m11, m22, m33_0, jx, kc, js, jc):
    """(ẍ, θ̈, ψ̈, σ̈_L, σ̈_R) at state s with the axle torques tL, tR [N m] on the wheels,
    the push F [N], the rolling mass matrix (m11, m22, m33_0, jx as `_accel_m`), the
    floor contact's kc [m] (`_mech_m`'s rule, applied as for rolling wheels) and the
    wheels' spinning inertia js and its part jc [kg m²] that turns relative to the body.

    A wheel slips when σ̇_w ≠ 0 or when the traction it needs to roll exceeds μ_s N
    (c[SLIP_S]); a slipping wheel gets μ_k N (c[SLIP_K]) against its slip and drops out
    of the rolling constraint (the Schur complement: M − Σ k b bᵀ, k = r²/J_s).
    """
    th = s[1]
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    Ml = c[ML]
    dI = c[DI]
    r_inv = c[C_R]
    sn = math.sin(th)
    co = math.cos(th)
    psid2 = psid * psid
    tau = tL + tR
    Fx = tau * r_inv + Ml * sn * (thd * thd + psid2)
    Ft = -tau + c[MGL_C] * sn
    if sloped:
        cp = math.cos(psi)
        Fx = Fx - c[FSLOPE] * cp
        Ft = Ft - c[MGL_S] * cp * co
    Ft = Ft + dI * sn * co * psid2
    if F != 0.0:
        Fx = Fx + F
        Ft = Ft + F * c[L_ARM] * co
    a12 = Ml * co - jx
    yaw = (tR - tL) * c[D2R] - (2.0 * dI * co * thd + Ml * xd) * psid * sn
    if sloped:
        yaw = yaw + c[MGL_S] * math.sin(psi) * sn
    m33 = m33_0 + dI * sn * sn
    bx = js * r_inv * r_inv
    bt = -jc * r_inv
    bp = js * r_inv * c[D2R]  # ψ entry: −bp for the left wheel, +bp for the right
    k = 1.0 / bx  # r² / J_s
    vL = s[16]
    vR = s[17]
    lim = c[SLIP_S]
    fk = c[SLIP_K]
    sL = vL != 0.0
    sR = vR != 0.0
    FL = fk if vL > 0.0 else -fk
    FR = fk if vR > 0.0 else -fk
    xdd = 0.0
    thdd = 0.0
    psidd = 0.0
    for _ in range(3):
        # A q̈ = R over the wheels that roll (symmetric 3x3, by its adjugate)
        a = m11
        b = a12
        d = 0.0
        e = m22
        f = 0.0
        i = m33
        R1 = Fx
        R2 = Ft
        R3 = yaw
        if sL:
            qL = k * (tL * r_inv - FL)
            a = a - k * bx * bx
            b = b - k * bx * bt
            d = d + k * bx * bp
            e = e - k * bt * bt
            f = f + k * bt * bp
            i = i - k * bp * bp
            R1 = R1 - bx * qL
            R2 = R2 - bt * qL
            R3 = R3 + bp * qL
        if sR:
            qR = k * (tR * r_inv - FR)
            a = a - k * bx * bx
            b = b - k * bx * bt
            d = d - k * bx * bp
            e = e - k * bt * bt
            f = f - k * bt * bp
            i = i - k * bp * bp
            R1 = R1 - bx * qR
            R2 = R2 - bt * qR
            R3 = R3 - bp * qR
        c11 = e * i - f * f
        c12 = d * f - b * i
        c13 = b * f - e * d
        c22 = a * i - d * d
        c23 = b * d - a * f
        c33 = a * e - b * b
        det = a * c11 + b * c12 + d * c13
        xdd = (c11 * R1 + c12 * R2 + c13 * R3) / det
        thdd = (c12 * R1 + c22 * R2 + c23 * R3) / det
        psidd = (c13 * R1 + c23 * R2 + c33 * R3) / det
        more = False
        if not sL:  # the traction this wheel needs to roll
            need = tL * r_inv - (bx * xdd + bt * thdd - bp * psidd)
            if need > lim or need < -lim:
                sL = True
                FL = fk if need > 0.0 else -fk
                more = True
        if not sR:
            need = tR * r_inv - (bx * xdd + bt * thdd + bp * psidd)
            if need > lim or need < -lim:
                sR = True
                FR = fk if need > 0.0 else -fk
                more = True
        if not more:
            break
    aL = 0.0
    aR = 0.0
    if sL:
        aL = k * (tL * r_inv - FL - (bx * xdd + bt * thdd - bp * psidd))
    if sR:
        aR = k * (tR * r_inv - FR - (bx * xdd + bt * thdd + bp * psidd))
    thc = c[TH_C]
    if th >= thc or th <= -thc:
        sg = 1.0 if th > 0.0 else -1.0
        if sg * thd >= 0.0 and sg * thdd > 0.0:
            xdd = xdd + kc * thdd
            thdd = 0.0
    return xdd, thdd, psidd, aL, aR


@_helper
def _slip_touch(c, s0, s):
    """After a substep from s0 to s (the slip on): a wheel whose slip speed crossed 0
    (or reached it) sticks again: σ̇_w = 0, and the body keeps its generalized momentum
    M q̇ + Σ b σ̇ (q̇ += M⁻¹ b_w σ̇_w). Whether it stays stuck decides `_slip_mech` from
    the traction it then needs."""
    vL0 = s0[16]
    vR0 = s0[17]
    vL = s[16]
    vR = s[17]
    stL = vL0 != 0.0 and (vL == 0.0 or (vL > 0.0) != (vL0 > 0.0))
    stR = vR0 != 0.0 and (vR == 0.0 or (vR > 0.0) != (vR0 > 0.0))
    if not (stL or stR):
        return s
    r_inv = c[C_R]
    th = s[1]
    co = math.cos(th)
    sn = math.sin(th)
    if c[BL] != 0.0:  # the wheel spins alone, the body's mass matrix without the rotors
        m11 = c[M11_0]
        m22 = c[M22_0]
        m33 = c[M33_00] + c[DI] * sn * sn
        a12 = c[ML] * co
        js = c[J_W]
        jc = 0.0
    else:
        m11 = c[M11]
        m22 = c[M22]
        m33 = c[M33_0] + c[DI] * sn * sn
        a12 = c[ML] * co - c[J_X]
        js = c[J_W] + c[J_M]
        jc = c[J_M]
    bx = js * r_inv * r_inv
    bt = -jc * r_inv
    bp = js * r_inv * c[D2R]
    det = m11 * m22 - a12 * a12
    ux = (m22 * bx - a12 * bt) / det
    ut = (m11 * bt - a12 * bx) / det
    up = bp / m33
    xd = s[3]
    thd = s[4]
    psid = s[5]
    if stL:
        xd = xd + ux * vL
        thd = thd + ut * vL
        psid = psid - up * vL
        vL = 0.0
    if stR:
        xd = xd + ux * vR
        thd = thd + ut * vR
        psid = psid + up * vR
        vR = 0.0
    return (s[0], s[1], s[2], xd, thd, psid, s[6], s[7], s[8], s[9], s[10], s[11], s[12],
            s[13], s[14], s[15], vL, vR)


@_helper
def _no_tail(s, h, k):
    return ()


@_helper
def _axpy_tail_full(s, h, k):
    return (s[10] + h * k[10], s[11] + h * k[11], s[12] + h * k[12], s[13] + h * k[13],
            s[14] + h * k[14], s[15] + h * k[15], s[16] + h * k[16], s[17] + h * k[17])


@_by_width(_no_tail, _axpy_tail_full)
def _axpy_tail(s, h, k):
    """s + h·k in the entries after STATE_NAMES: none of a rolling state."""
    if len(s) == ROLL_SIZE:
        return _no_tail(s, h, k)
    return _axpy_tail_full(s, h, k)


@_helper
def _axpy(s, h, k):
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3],
            s[4] + h * k[4], s[5] + h * k[5], s[6] + h * k[6], s[7] + h * k[7],
            s[8] + h * k[8], s[9] + h * k[9], *_axpy_tail(s, h, k))


@_helper
def _stage(s, h, k, iL, iR):
    """A Lawson stage: s + h·k in every entry but the currents, which are iL, iR [A]."""
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3],
            s[4] + h * k[4], s[5] + h * k[5], iL, iR, s[8] + h * k[8], s[9] + h * k[9],
            *_axpy_tail(s, h, k))


@_helper
def _no_sum_tail(s, h6, k1, k2, k3, k4):
    return ()


@_helper
def _sum_tail_full(s, h6, k1, k2, k3, k4):
    return (s[10] + h6 * (k1[10] + 2.0 * (k2[10] + k3[10]) + k4[10]),
            s[11] + h6 * (k1[11] + 2.0 * (k2[11] + k3[11]) + k4[11]),
            s[12] + h6 * (k1[12] + 2.0 * (k2[12] + k3[12]) + k4[12]),
            s[13] + h6 * (k1[13] + 2.0 * (k2[13] + k3[13]) + k4[13]),
            s[14] + h6 * (k1[14] + 2.0 * (k2[14] + k3[14]) + k4[14]),
            s[15] + h6 * (k1[15] + 2.0 * (k2[15] + k3[15]) + k4[15]),
            s[16] + h6 * (k1[16] + 2.0 * (k2[16] + k3[16]) + k4[16]),
            s[17] + h6 * (k1[17] + 2.0 * (k2[17] + k3[17]) + k4[17]))


@_by_width(_no_sum_tail, _sum_tail_full)
def _sum_tail(s, h6, k1, k2, k3, k4):
    """RK4's sum s + h/6 (k1 + 2 (k2 + k3) + k4) in the entries after STATE_NAMES: none
    of a rolling state."""
    if len(s) == ROLL_SIZE:
        return _no_sum_tail(s, h6, k1, k2, k3, k4)
    return _sum_tail_full(s, h6, k1, k2, k3, k4)


@_helper
def _rk4(c, sloped, s, vL, vR, h, F):
    """Classic RK4 over one substep h [s] under constant voltages (either width of s)."""
    h2 = 0.5 * h
    k1 = _f(c, sloped, s, vL, vR, False, F)
    k2 = _f(c, sloped, _axpy(s, h2, k1), vL, vR, False, F)
    k3 = _f(c, sloped, _axpy(s, h2, k2), vL, vR, False, F)
    k4 = _f(c, sloped, _axpy(s, h, k3), vL, vR, False, F)
    h6 = h / 6.0
    return (s[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            s[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            s[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            s[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            s[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            s[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            s[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
            s[7] + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
            s[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
            s[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
            *_sum_tail(s, h6, k1, k2, k3, k4))


@_helper
def _lawson_rk4(c, sloped, s, vL, vR, h, ex, F):
    """Lawson RK4 on the current's deviation j = i − c from its frozen steady value,
    over one substep h [s] (either width of s); exponentials from c[ex]: e^{aL h},
    e^{aL h/2}, e^{aR h}, e^{aR h/2}.

    c = (v − K_m ω_rel(t_n))/R is the current the motor would settle to if the wheel
    speed stayed at its step-start value; j' = a j + N_j with a = −R/L and the small,
    slow N_j = −K_m (ω_rel − ω_rel(t_n))/L. RK4 on e^{−a t} j integrates the pole a
    exactly (E = e^{a h}, E2 = e^{a h/2}); the mechanical entries follow classic RK4:
    j2 = E2 (j + h/2 k1), j3 = E2 j + h/2 k2, j4 = E j + h E2 k3,
    j' = E j + h/6 (E k1 + 2 E2 (k2 + k3) + k4). Each motor has its own pole.
    """
    EL = c[ex]
    E2L = c[ex + 1]
    ER = c[ex + 2]
    E2R = c[ex + 3]
    h2 = 0.5 * h
    aL = c[A_L]
    aR = c[A_R]
    k1 = _f(c, sloped, s, vL, vR, True, F)
    # frozen steady currents: a·c = −N(t_n), so N_j = N + a·c vanishes at stage 1
    cL = -k1[6] / aL
    cR = -k1[7] / aR
    jL = s[6] - cL
    jR = s[7] - cR
    s2 = _stage(s, h2, k1, cL + E2L * jL, cR + E2R * jR)
    k2 = _f(c, sloped, s2, vL, vR, True, F)
    nL2 = k2[6] + aL * cL
    nR2 = k2[7] + aR * cR
    s3 = _stage(s, h2, k2, cL + E2L * jL + h2 * nL2, cR + E2R * jR + h2 * nR2)
    k3 = _f(c, sloped, s3, vL, vR, True, F)
    nL3 = k3[6] + aL * cL
    nR3 = k3[7] + aR * cR
    heL = h * E2L
    heR = h * E2R
    s4 = _stage(s, h, k3, cL + EL * jL + heL * nL3, cR + ER * jR + heR * nR3)
    k4 = _f(c, sloped, s4, vL, vR, True, F)
    nL4 = k4[6] + aL * cL
    nR4 = k4[7] + aR * cR
    h6 = h / 6.0
    e2L = 2.0 * E2L
    e2R = 2.0 * E2R
    return (s[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            s[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            s[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            s[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            s[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            s[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            cL + EL * jL + h6 * (e2L * (nL2 + nL3) + nL4),
            cR + ER * jR + h6 * (e2R * (nR2 + nR3) + nR4),
            s[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
            s[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
            *_sum_tail(s, h6, k1, k2, k3, k4))


@_helper
def _drive(c, s, vL, vR):
    """(u_L, u_R) [V]: the H-bridges' terminal voltages for the clipped commands vL, vR
    [V] at state s (its currents), held over one substep.

    The driver sets the duty δ = v/V_n (V_n the nominal supply voltage, no compensation
    of the battery's voltage), quantised to 1/levels when c[PWM_N] > 0; the battery
    gives V_b = V_ocv − R_int·(δ_L i_L + δ_R i_R) (its current through ideal switches,
    negative when the motors brake); the bridge's dead time 2 t_d f_pwm of each period
    loses that share of V_b against the current's sign (tanh over the ripple's current
    i_s), and its on-resistance R_on·i.
    """
    dL = vL * c[INV_VN]
    dR = vR * c[INV_VN]
    lv = c[PWM_N]
    if lv > 0.0:
        dL = round(dL * lv) / lv
        dR = round(dR * lv) / lv
    iL = s[6]
    iR = s[7]
    vb = c[V_OCV] - c[R_INT] * (dL * iL + dR * iR)
    if vb < 0.0:
        vb = 0.0
    uL = dL * vb
    uR = dR * vb
    dv = c[DT_V] * vb
    if dv != 0.0:
        uL = uL - dv * math.tanh(iL * c[INV_IS])
        uR = uR - dv * math.tanh(iR * c[INV_IS])
    ron = c[R_ON]
    if ron != 0.0:
        uL = uL - ron * iL
        uR = uR - ron * iR
    return uL, uR


@_helper
def _substep(c, sloped, lawson, drv, s, vL, vR, h, ex, F):
    """One substep of h [s] from s (either width) under the voltages vL, vR [V] (with the
    driver modelled, `drv`: its terminal voltages, `_drive`), then the floor's contact
    (`_touch`)."""
    uL = vL
    uR = vR
    if drv:
        uL, uR = _drive(c, s, vL, vR)
    if lawson:
        return _touch(c, _lawson_rk4(c, sloped, s, uL, uR, h, ex, F))
    return _touch(c, _rk4(c, sloped, s, uL, uR, h, F))


@_helper
def _kept(s):
    """The entries after STATE_NAMES of s after a substep without backlash and slip that
    starts with both slip speeds 0: each is its own sum s + h·0 (so +0.0 for −0.0)."""
    return (s[10] + 0.0, s[11] + 0.0, s[12] + 0.0, s[13] + 0.0, s[14] + 0.0, s[15] + 0.0,
            s[16] + 0.0, s[17] + 0.0)


@_helper
def _segment(c, sloped, lawson, n, s, vL, vR, h, ex, F):
    """n substeps of h [s] under constant voltages (ex: index in c of Lawson's four
    exponentials), each followed by the floor contact (`_substep`); with the wheels'
    slip (c[SLIP_S]), by their sticking (`_slip_touch`), then with the gear's backlash
    (c[BL]) by the gear's contact (`_gear_touch`).

    Without both (and with the slip speeds 0, as they are then), only the rolling state
    (STATE_NAMES, ROLL_SIZE) is integrated: its derivative reads nothing else, and the
    other entries would only add h·0 in every stage (`_kept`). The same floats, with a
    derivative of 10 entries instead of 18 and no branch for the gear or the slip."""
    bl = c[BL] != 0.0
    slip = c[SLIP_S] != 0.0
    drv = c[DRV] != 0.0
    if not (bl or slip) and n > 0 and s[S_SV_L] == 0.0 and s[S_SV_R] == 0.0:
        r = s[:ROLL_SIZE]
        for _ in range(n):
            r = _substep(c, sloped, lawson, drv, r, vL, vR, h, ex, F)
        return r + _kept(s)
    for _ in range(n):
        s1 = _substep(c, sloped, lawson, drv, s, vL, vR, h, ex, F)
        if slip:
            s1 = _slip_touch(c, s, s1)
        if bl:
            s1 = _gear_touch(c, s1)
        s = s1
    return s


@_helper
def _substeps(c, sloped, lawson, n, s, vL, vR, F):
    """One whole step under constant voltages: n substeps of c[H]."""
    return _segment(c, sloped, lawson, n, s, vL, vR, c[H], E_FULL, F)


@_helper
def _step(c, sloped, lawson, n, s, v0L, v0R, v1L, v1R, F):
    """One step with the current loop's delay: v0 until f·dt, then v1 (c[F_SW] = f);
    f = 0: v1 over the whole step (`_substeps`). Each wheel at its own instant
    (c[SPLIT] ≠ 0): v0 until f1·dt, then the earlier wheel's v1 with the other's v0
    until f2·dt, then v1. F [N]: the push."""
    sp = c[SPLIT]
    if sp != 0.0:
        s = _segment(c, sloped, lawson, int(c[M_A]), s, v0L, v0R, c[H_A], E_A, F)
        if sp > 0.0:  # the left wheel's new voltage first
            s = _segment(c, sloped, lawson, int(c[M_M]), s, v1L, v0R, c[H_M], E_M, F)
        else:
            s = _segment(c, sloped, lawson, int(c[M_M]), s, v0L, v1R, c[H_M], E_M, F)
        return _segment(c, sloped, lawson, int(c[M_B]), s, v1L, v1R, c[H_B], E_B, F)
    if c[F_SW] > 0.0:
        s = _segment(c, sloped, lawson, int(c[M_A]), s, v0L, v0R, c[H_A], E_A, F)
        return _segment(c, sloped, lawson, int(c[M_B]), s, v1L, v1R, c[H_B], E_B, F)
    return _substeps(c, sloped, lawson, n, s, v1L, v1R, F)


@_entry
def _plant_step(s, vL, vR, c, sloped, lawson, n, F):
    """One plant step: state 14-tuple `s` under already clipped voltages vL, vR [V].

    c: constant vector (see module docstring); sloped: the floor slope is not 0;
    lawson: Lawson RK4 (else plain RK4); n: substeps; F: the push [N]. Returns the new
    14-tuple.
    """
    return _substeps(_consts(c), sloped, lawson, n, s, vL, vR, F)


@_entry
def _plant_step_switched(s, v0L, v0R, v1L, v1R, c, sloped, lawson, n, F):
    """One plant step of the delayed current loop: the previous voltages v0 [V] until
    c[F_SW]·dt, then v1 [V] (both already clipped); F: the push [N]; see the module
    docstring."""
    return _step(_consts(c), sloped, lawson, n, s, v0L, v0R, v1L, v1R, F)


@_entry
def _accel_body(s, c, sloped, height, g, sa, ca, F):
    """Specific force (the accelerometer's reading) [m/s²] in the body frame at a point
    `height` [m] above the axle on the body axis: `_specific_force`."""
    return _specific_force(s, _consts(c), sloped, height, g, sa, ca, F)


@_helper
def _specific_force(s, c, sloped, height, g, sa, ca, F):
    """Specific force (the accelerometer's reading) [m/s²] in the body frame at a point
    `height` [m] above the axle on the body axis: its acceleration (translation,
    tangential θ̈/ψ̈ and centripetal terms) minus gravity. g [m/s²]; sa, ca = sin α,
    cos α of the floor slope; F the push [N]. Upright at rest (0, 0, +g)."""
    th = s[1]
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    xdd, thdd, psidd = _accelerations(c, sloped, s, F)
    sn = math.sin(th)
    co = math.cos(th)
    h = height
    # acceleration in the heading frame (h: forward, n: left, z: floor normal), then
    # minus gravity: g_vec = −g sinα (cosψ ĥ − sinψ n̂) − g cosα ẑ
    a_h = xdd + h * (thdd * co - (thd * thd + psid * psid) * sn)
    a_n = xd * psid + h * (2.0 * thd * psid * co + psidd * sn)
    a_z = -h * (thdd * sn + thd * thd * co)
    f_h = a_h + g * sa * math.cos(psi)
    f_n = a_n - g * sa * math.sin(psi)
    f_z = a_z + g * ca
    return (f_h * co - f_z * sn, f_n, f_h * sn + f_z * co)


@_helper
def _clip(v, vmax):
    return vmax if v > vmax else (-vmax if v < -vmax else v)


@_helper
def _ina(i, std, n, rng, lsb):
    """The INA219's reading [A] of the true current i [A]: noise std·n (n a standard
    normal already drawn), clipped to ±rng, quantised to the LSB (half to even; exact
    below 2^53 LSB). twipr_sim.sensors.Ina219.sample. A NaN current: CPython raises
    (round(nan)), numba gives garbage, so `current_loop` stops before."""
    v = i + std * n
    v = rng if v > rng else (-rng if v < -rng else v)
    return round(v / lsb) * lsb


@_helper
def _pi(kp, kits, u_min, u_max, integ, i_ref, i_meas):
    """One step of the discrete current PI -> (u [V], new integral [V]).

    u = kp·e + I with I += ki·Ts·e (kits = ki·Ts), e = i_ref − i_meas [A], u limited to
    [u_min, u_max]; anti-windup by back-calculation (a saturated output sets I = u − kp·e)
    and I kept inside the limits too. twipr_control.current_pi.DiscretePI.step.
    A NaN setpoint is the outer loop's "no command" (disarmed): 0 V, integral cleared."""
    if i_ref != i_ref:
        return 0.0, 0.0
    e = i_ref - i_meas
    pe = kp * e
    integ = integ + kits * e
    u = pe + integ
    if u > u_max:
        u = u_max
        integ = u - pe
    elif u < u_min:
        u = u_min
        integ = u - pe
    if integ > u_max:
        integ = u_max
    elif integ < u_min:
        integ = u_min
    return u, integ


@_entry
def _current_loop(s, c, sloped, lawson, nsub, pi, ina, noise_l, noise_r,
                 sp0_l, sp0_r, sp1_l, sp1_r, k0, n, log, nd, ring, vin, force):
    """Steps k0 … k0+n−1 of the runner's 4 kHz loop; returns (state, steps done).

    Step k: INA219 samples of the true currents with noise_l[k], noise_r[k]; both PIs
    on them with the setpoints sp0 at the first step and sp1 after it (the LQR's new
    setpoint acts from the step after its tick); log[:, k] = (measured, true, setpoint,
    voltage) of both wheels (L, R), with the voltages the PIs computed at t_k. The current
    loop's delay n_d + f (robot.current_loop_delay_samples): the voltages of step k − nd
    take over at f·dt into step k (`_step`, f = c[F_SW]; each wheel at its own f when the
    delay is derived per wheel, c[SPLIT]), the ones in force before stay until then.
    ring (max(nd, 1), 2): the PI voltages not yet in force, u_j in row
    j % nd (zeros before the first); vin (2,): the clipped voltages in force at the
    start of step k0. Both are updated in place, like pi (PI_SIZE,), which holds both
    PIs' gains and their integrators. force (≥ k0+n,): the push [N] during each step.
    Stops early, returning the steps done, at a NaN current (the INA219 model raises
    there in CPython: round(nan)).
    """
    c = _consts(c)
    integ_l = pi[8]
    integ_r = pi[9]
    vmax = c[VMAX]
    in_l = vin[0]
    in_r = vin[1]
    done = n
    for j in range(n):
        k = k0 + j
        if math.isnan(s[6]) or math.isnan(s[7]):
            done = j
            break
        i_ml = _ina(s[6], ina[0], noise_l[k], ina[1], ina[2])
        i_mr = _ina(s[7], ina[3], noise_r[k], ina[4], ina[5])
        if j == 0:
            sp_l = sp0_l
            sp_r = sp0_r
        else:
            sp_l = sp1_l
            sp_r = sp1_r
        v_l, integ_l = _pi(pi[0], pi[1], pi[2], pi[3], integ_l, sp_l, i_ml)
        v_r, integ_r = _pi(pi[4], pi[5], pi[6], pi[7], integ_r, sp_r, i_mr)
        log[0, k, 0] = i_ml
        log[0, k, 1] = i_mr
        log[1, k, 0] = s[6]
        log[1, k, 1] = s[7]
        log[2, k, 0] = sp_l
        log[2, k, 1] = sp_r
        log[3, k, 0] = v_l
        log[3, k, 1] = v_r
        if nd == 0:
            a_l = v_l
            a_r = v_r
        else:  # u_{k−nd} takes over now; u_k waits in its place
            slot = k % nd
            a_l = ring[slot, 0]
            a_r = ring[slot, 1]
            ring[slot, 0] = v_l
            ring[slot, 1] = v_r
        a_l = _clip(a_l, vmax)
        a_r = _clip(a_r, vmax)
        s = _step(c, sloped, lawson, nsub, s, in_l, in_r, a_l, a_r, force[k])
        in_l = a_l
        in_r = a_r
    pi[8] = integ_l
    pi[9] = integ_r
    vin[0] = in_l
    vin[1] = in_r
    return s, done


# --- the MPU6050 (twipr_sim.sensors.Mpu6050): its arithmetic on the true state --------
# IMU vector (float64, IMU_SIZE): the accelerometer's biases x, y, z [m/s²], the gyro's
# and the accelerometer's white-noise std [rad/s, m/s²], their LSBs [rad/s, m/s²]
IMU_SIZE = 7
_INT16_MIN, _INT16_MAX = -32768, 32767


@_helper
def _quantise16(value, lsb):
    """`value` rounded to the int16 code of size `lsb` (half to even, saturating), back in
    units. A NaN or an infinite value raises what CPython's round raises, compiled too."""
    if not math.isfinite(value):
        if value != value:
            raise ValueError("cannot convert float NaN to integer")
        raise OverflowError("cannot convert float infinity to integer")
    code = round(value / lsb)
    code = _INT16_MAX if code > _INT16_MAX else (_INT16_MIN if code < _INT16_MIN else code)
    return code * lsb


@_helper
def _imu_reading(w0, w1, w2, f0, f1, f2, b0, b1, b2, imu, n0, n1, n2, n3, n4, n5):
    """The MPU6050's quantised reading (gyro x, y, z [rad/s], accel x, y, z [m/s²]) of the
    true rates w [rad/s] and specific force f [m/s²]: the gyro bias b [rad/s], the
    accelerometer's bias and the white noise std·n (n0-n2 gyro, n3-n5 accelerometer
    standard normals, already drawn) added, then quantised (`_quantise16`)."""
    gs = imu[3]
    acs = imu[4]
    glsb = imu[5]
    alsb = imu[6]
    return (_quantise16(w0 + b0 + gs * n0, glsb), _quantise16(w1 + b1 + gs * n1, glsb),
            _quantise16(w2 + b2 + gs * n2, glsb), _quantise16(f0 + imu[0] + acs * n3, alsb),
            _quantise16(f1 + imu[1] + acs * n4, alsb), _quantise16(f2 + imu[2] + acs * n5, alsb))


@_entry
def _imu_sample(s, c, sloped, height, g, sa, ca, F, b0, b1, b2, imu, n0, n1, n2, n3, n4,
                n5):
    """One MPU6050 sample (no filter delay) of the state s: the body's angular velocity
    (−ψ̇ sinθ, θ̇, ψ̇ cosθ) [rad/s] and the specific force at `height` [m] (`_accel_body`;
    g, sa, ca, F as there), read through `_imu_reading` (gyro bias b [rad/s], IMU vector,
    the six normals). Returns (gyro x, y, z [rad/s], accel x, y, z [m/s²])."""
    th = s[1]
    psid = s[5]
    f0, f1, f2 = _specific_force(s, _consts(c), sloped, height, g, sa, ca, F)
    return _imu_reading(-psid * math.sin(th), s[4], psid * math.cos(th), f0, f1, f2,
                        b0, b1, b2, imu, n0, n1, n2, n3, n4, n5)


PYTHON = SimpleNamespace(**_ENTRIES)
"""The entry points as written, run by CPython (the reference; `c` a tuple of floats)."""


@functools.cache
def compiled() -> SimpleNamespace:
    """The entry points compiled by numba: njit(cache=True) of the same functions, their
    helpers registered jitable (numba.extending.register_jitable: still plain functions
    for CPython callers). Built once, on first use; compiling itself happens at each
    entry point's first call, or loads from numba's disk cache."""
    from numba.extending import overload, register_jitable

    for fn in _HELPERS:
        register_jitable(inline="always" if fn in _INLINED else "never")(fn)
    for fn, rolling, full in _WIDTHS:
        overload(fn, inline="always" if fn in _INLINED else "never")(
            _width_typing(fn, rolling, full))
    overload(_consts)(_consts_typing)
    return SimpleNamespace(**{name: _jit(fn) for name, fn in _ENTRIES.items()})


def _consts_typing(c):  # unannotated: numba compares its signature with the lambdas'
    """numba's `_consts`: an array (C_SIZE floats) to a tuple, a tuple as it is."""
    from numba import types
    from numba.np.unsafe.ndarray import to_fixed_tuple

    if isinstance(c, types.Array):
        return lambda c: to_fixed_tuple(c, C_SIZE)
    return lambda c: c


def _width_typing(fn: Callable[..., Any], rolling: Callable[..., Any],
                  full: Callable[..., Any]) -> Callable[..., Any]:
    """numba's typing of a `_by_width` helper: the text for the width of `s`'s type."""
    pos = list(inspect.signature(fn).parameters).index("s")

    def typing(*args: Any) -> Callable[..., Any]:
        return rolling if args[pos].count == ROLL_SIZE else full

    typing.__wrapped__ = fn  # type: ignore[attr-defined]  # numba checks the signature
    return typing


def __getattr__(name: str) -> Any:
    """`plant_step`, `plant_step_switched`, `accel_body`, `current_loop`, `imu_sample`:
    compiled."""
    if name in _ENTRIES:
        return getattr(compiled(), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
