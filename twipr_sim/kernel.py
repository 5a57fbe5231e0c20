"""Compiled hot path of the simulated robot (numba, no rclpy): the plant step and the
fused 4 kHz current loop.

`plant_step` is `TwiprPlant.step`'s integrator (Lawson RK4 or plain RK4, `substeps` per
step) written operation for operation like the pure-Python reference in
twipr_sim/plant.py (`TwiprPlant(..., compiled=False)`): the same expressions, in the
same order, with the same constants, so every state entry is bit-identical (tests/
test_plant.py checks this with ==). No fastmath: numba then emits no fused multiply-add
and reorders nothing, and math.sin/cos/exp are the C library's, as in CPython.

`current_loop` runs n consecutive 0.25 ms steps of the ROS-free runner in one call: the
two INA219 samples (noise from pre-drawn arrays of the sensors' own streams), the two
current PIs (`twipr_control.current_pi.DiscretePI.step`, same operations) and the plant
step; it logs the 4 kHz signals into a preallocated array.

Everything compiled lives in this one file on purpose: numba's on-disk cache
(cache=True) is keyed on the file of each function, so a change here recompiles all of
it. When no cache directory is writable, the functions compile in memory at first use.

Constant vector `c` (float64, built by `TwiprPlant`): 0 m11, 1 m22, 2 Ml, 3 ΔI, 4 m33_0,
5 1/r, 6 d/(2r), 7 Mgl cosα, 8 Mgl sinα, 9 (M+2m) g sinα, 10 l (the lever of a push),
11 θ_c (the body's floor contact pitch), 12 k = Ml cosθ_c / m11 (twipr_sim.plant.
_contact_constants), 13 1/r, 14 d/2, 15 K_m left, 16 K_m right, 17 C, 18 R left,
19 R right, 20 1/L, 21 supply voltage, 22 aL = −R_left/L, 23 aR = −R_right/L,
24 h = dt/substeps, 25-28 e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}; the current loop's
delay (robot.current_loop_delay_samples = n + f, docs/current_loop.md): 29 f, the fraction
of the step after which the new voltage takes over (0: at the step's start, one segment
as above); for f > 0 the step is two zero-order-hold segments, the previous voltage over
[0, f·dt) and the new one over [f·dt, dt), each with its own substeps: 30 h_a,
31 substeps of the first segment, 32-35 its four exponentials (as 25-28), 36 h_b,
37 substeps of the second, 38-41 its exponentials (counts stored as floats).

F [N] (an argument of every step function) is the push on the body along the heading
at its centre of mass; F = 0 runs exactly the operations of the model without it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "C_SIZE",
    "INA_SIZE",
    "LOG_COLS",
    "PI_SIZE",
    "accel_body",
    "current_loop",
    "plant_step",
    "plant_step_switched",
]

# indices into the constant vector c (float64)
M11, M22, ML, DI, M33_0, INV_R, D2R, MGL_C, MGL_S, FSLOPE, L_ARM, TH_C, K_C = range(13)
C_R, C_HD, KM_L, KM_R, CV, RES_L, RES_R, INV_L, VMAX, A_L, A_R, H = range(13, 25)
E_FULL = 25  # four exponentials from here: e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}
F_SW, H_A, M_A, E_A = 29, 30, 31, 32  # E_A: the first segment's four exponentials
H_B, M_B, E_B = 36, 37, 38
C_SIZE = 42
# PI vector (float64): kp, ki·Ts, u_min, u_max of the left then the right PI, then the
# two integrators (read and written by current_loop)
PI_SIZE = 10
# INA219 vector: std, range, lsb of the left then the right sensor
INA_SIZE = 6
# columns of current_loop's log: measured L/R, true L/R, setpoint L/R, voltage L/R
LOG_COLS = 8


def _jit(fn):
    """njit(cache=True), or njit without the disk cache when no cache dir is writable."""
    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(fn)


@_jit
def _accel(c, sloped, th, psi, xd, thd, psid, tauL, tauR, F):
    """(ẍ, θ̈, ψ̈): twipr_sim.plant._make_accel's closures, same operations."""
    m11 = c[M11]
    m22 = c[M22]
    Ml = c[ML]
    dI = c[DI]
    s = math.sin(th)
    co = math.cos(th)
    psid2 = psid * psid
    tau = tauL + tauR
    if sloped:
        cp = math.cos(psi)
        Fx = tau * c[INV_R] + Ml * s * (thd * thd + psid2) - c[FSLOPE] * cp
        Ft = -tau + c[MGL_C] * s - c[MGL_S] * cp * co + dI * s * co * psid2
        if F != 0.0:
            Fx = Fx + F
            Ft = Ft + F * c[L_ARM] * co
        a12 = Ml * co
        det = m11 * m22 - a12 * a12
        return ((m22 * Fx - a12 * Ft) / det,
                (m11 * Ft - a12 * Fx) / det,
                ((tauR - tauL) * c[D2R] - (2.0 * dI * co * thd + Ml * xd) * psid * s
                 + c[MGL_S] * math.sin(psi) * s) / (c[M33_0] + dI * s * s))
    Fx = tau * c[INV_R] + Ml * s * (thd * thd + psid2)
    Ft = -tau + c[MGL_C] * s + dI * s * co * psid2
    if F != 0.0:
        Fx = Fx + F
        Ft = Ft + F * c[L_ARM] * co
    a12 = Ml * co
    det = m11 * m22 - a12 * a12
    return ((m22 * Fx - a12 * Ft) / det,
            (m11 * Ft - a12 * Fx) / det,
            ((tauR - tauL) * c[D2R] - (2.0 * dI * co * thd + Ml * xd) * psid * s)
            / (c[M33_0] + dI * s * s))


@_jit
def _mech(c, sloped, th, psi, xd, thd, psid, tauL, tauR, F):
    """TwiprPlant._mech: the accelerations with the floor's contact."""
    xdd, thdd, psidd = _accel(c, sloped, th, psi, xd, thd, psid, tauL, tauR, F)
    thc = c[TH_C]
    if th >= thc or th <= -thc:
        sg = 1.0 if th > 0.0 else -1.0
        if sg * thd >= 0.0 and sg * thdd > 0.0:
            xdd = xdd + c[K_C] * thdd
            thdd = 0.0
    return xdd, thdd, psidd


@_jit
def _touch(c, s):
    """TwiprPlant._touch: after a substep, a body at or past the floor is put on it and
    its pitch rate into the floor removed (the x momentum kept)."""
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
    return (s[0], sg * thc, s[2], xd, thd, s[5], s[6], s[7], s[8], s[9])


@_jit
def _f(c, sloped, s, vL, vR, lawson, F):
    """TwiprPlant._f: state derivative; current entries omit a·i when `lawson`."""
    th = s[1]
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    iL = s[6]
    iR = s[7]
    r_inv = c[C_R]
    hd = c[C_HD]
    wL = (xd - psid * hd) * r_inv - thd
    wR = (xd + psid * hd) * r_inv - thd
    KmL = c[KM_L]
    KmR = c[KM_R]
    C = c[CV]
    xdd, thdd, psidd = _mech(c, sloped, th, psi, xd, thd, psid,
                             KmL * iL - C * wL, KmR * iR - C * wR, F)
    invL = c[INV_L]
    if lawson:
        diL = (vL - KmL * wL) * invL
        diR = (vR - KmR * wR) * invL
    else:
        diL = (vL - c[RES_L] * iL - KmL * wL) * invL
        diR = (vR - c[RES_R] * iR - KmR * wR) * invL
    return (xd, thd, psid, xdd, thdd, psidd, diL, diR, xd * math.cos(psi), xd * math.sin(psi))


@_jit
def _axpy(s, h, k):
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3],
            s[4] + h * k[4], s[5] + h * k[5], s[6] + h * k[6], s[7] + h * k[7],
            s[8] + h * k[8], s[9] + h * k[9])


@_jit
def _rk4(c, sloped, s, vL, vR, h, F):
    """TwiprPlant._rk4 with substep h [s]."""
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
            s[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]))


@_jit
def _lawson_rk4(c, sloped, s, vL, vR, h, ex, F):
    """TwiprPlant._lawson_rk4 (see its docstring for the scheme): substep h [s],
    exponentials from c[ex]: e^{aL h}, e^{aL h/2}, e^{aR h}, e^{aR h/2}."""
    EL = c[ex]
    E2L = c[ex + 1]
    ER = c[ex + 2]
    E2R = c[ex + 3]
    h2 = 0.5 * h
    aL = c[A_L]
    aR = c[A_R]
    x, th, psi, xd, thd, psid, iL, iR, X, Y = s
    k1 = _f(c, sloped, s, vL, vR, True, F)
    cL = -k1[6] / aL
    cR = -k1[7] / aR
    jL = iL - cL
    jR = iR - cR
    s2 = (x + h2 * k1[0], th + h2 * k1[1], psi + h2 * k1[2], xd + h2 * k1[3],
          thd + h2 * k1[4], psid + h2 * k1[5], cL + E2L * jL, cR + E2R * jR,
          X + h2 * k1[8], Y + h2 * k1[9])
    k2 = _f(c, sloped, s2, vL, vR, True, F)
    nL2 = k2[6] + aL * cL
    nR2 = k2[7] + aR * cR
    s3 = (x + h2 * k2[0], th + h2 * k2[1], psi + h2 * k2[2], xd + h2 * k2[3],
          thd + h2 * k2[4], psid + h2 * k2[5], cL + E2L * jL + h2 * nL2,
          cR + E2R * jR + h2 * nR2, X + h2 * k2[8], Y + h2 * k2[9])
    k3 = _f(c, sloped, s3, vL, vR, True, F)
    nL3 = k3[6] + aL * cL
    nR3 = k3[7] + aR * cR
    heL = h * E2L
    heR = h * E2R
    s4 = (x + h * k3[0], th + h * k3[1], psi + h * k3[2], xd + h * k3[3],
          thd + h * k3[4], psid + h * k3[5], cL + EL * jL + heL * nL3,
          cR + ER * jR + heR * nR3, X + h * k3[8], Y + h * k3[9])
    k4 = _f(c, sloped, s4, vL, vR, True, F)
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


@_jit
def _segment(c, sloped, lawson, n, s, vL, vR, h, ex, F):
    """n substeps of h [s] under constant voltages (ex: index in c of Lawson's four
    exponentials), each followed by the floor contact (`_touch`)."""
    if lawson:
        for _ in range(n):
            s = _touch(c, _lawson_rk4(c, sloped, s, vL, vR, h, ex, F))
    else:
        for _ in range(n):
            s = _touch(c, _rk4(c, sloped, s, vL, vR, h, F))
    return s


@_jit
def _substeps(c, sloped, lawson, n, s, vL, vR, F):
    """One whole step under constant voltages: n substeps of c[H]."""
    return _segment(c, sloped, lawson, n, s, vL, vR, c[H], E_FULL, F)


@_jit
def _step(c, sloped, lawson, n, s, v0L, v0R, v1L, v1R, F):
    """One step with the current loop's delay: v0 until f·dt, then v1 (c[F_SW] = f);
    f = 0: v1 over the whole step (`_substeps`). F [N]: the push."""
    if c[F_SW] > 0.0:
        s = _segment(c, sloped, lawson, int(c[M_A]), s, v0L, v0R, c[H_A], E_A, F)
        return _segment(c, sloped, lawson, int(c[M_B]), s, v1L, v1R, c[H_B], E_B, F)
    return _substeps(c, sloped, lawson, n, s, v1L, v1R, F)


@_jit
def plant_step(s, vL, vR, c, sloped, lawson, n, F):
    """One plant step: state 10-tuple `s` under already clipped voltages vL, vR [V].

    c: constant vector (see module docstring); sloped: the floor slope is not 0;
    lawson: Lawson RK4 (else plain RK4); n: substeps; F: the push [N]. Returns the new
    10-tuple.
    """
    return _substeps(c, sloped, lawson, n, s, vL, vR, F)


@_jit
def plant_step_switched(s, v0L, v0R, v1L, v1R, c, sloped, lawson, n, F):
    """One plant step of the delayed current loop: the previous voltages v0 [V] until
    c[F_SW]·dt, then v1 [V] (both already clipped); F: the push [N]; see the module
    docstring."""
    return _step(c, sloped, lawson, n, s, v0L, v0R, v1L, v1R, F)


@_jit
def accel_body(s, c, sloped, height, g, sa, ca, F):
    """TwiprPlant.accel_body: specific force [m/s²] in the body frame at `height` [m]
    above the axle; g [m/s²], sa, ca = sin α, cos α of the floor slope; F the push [N]."""
    th = s[1]
    psi = s[2]
    xd = s[3]
    thd = s[4]
    psid = s[5]
    hd = c[C_HD]
    r_inv = c[C_R]
    wL = (xd - psid * hd) * r_inv - thd
    wR = (xd + psid * hd) * r_inv - thd
    tauL = c[KM_L] * s[6] - c[CV] * wL
    tauR = c[KM_R] * s[7] - c[CV] * wR
    xdd, thdd, psidd = _mech(c, sloped, th, psi, xd, thd, psid, tauL, tauR, F)
    sn = math.sin(th)
    co = math.cos(th)
    h = height
    a_h = xdd + h * (thdd * co - (thd * thd + psid * psid) * sn)
    a_n = xd * psid + h * (2.0 * thd * psid * co + psidd * sn)
    a_z = -h * (thdd * sn + thd * thd * co)
    f_h = a_h + g * sa * math.cos(psi)
    f_n = a_n - g * sa * math.sin(psi)
    f_z = a_z + g * ca
    return (f_h * co - f_z * sn, f_n, f_h * sn + f_z * co)


@_jit
def _clip(v, vmax):
    return vmax if v > vmax else (-vmax if v < -vmax else v)


@_jit
def _ina(i, std, n, rng, lsb):
    """twipr_sim.sensors.Ina219.sample with the normal n already drawn."""
    v = i + std * n
    v = rng if v > rng else (-rng if v < -rng else v)
    return np.rint(v / lsb) * lsb  # = round(v/lsb)·lsb: half to even, exact below 2^53


@_jit
def _pi(kp, kits, u_min, u_max, integ, i_ref, i_meas):
    """twipr_control.current_pi.DiscretePI.step -> (u, new integral); a NaN setpoint is
    the outer loop's "no command" (disarmed): 0 V and the integral cleared."""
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


@_jit
def current_loop(s, c, sloped, lawson, nsub, pi, ina, noise_l, noise_r,
                 sp0_l, sp0_r, sp1_l, sp1_r, k0, n, log, nd, ring, vin, force):
    """Steps k0 … k0+n−1 of the runner's 4 kHz loop; returns (state, steps done).

    Step k: INA219 samples of the true currents with noise_l[k], noise_r[k]; both PIs
    on them with the setpoints sp0 at the first step and sp1 after it (the LQR's new
    setpoint acts from the step after its tick); log[k] = (measured L, R, true L, R,
    setpoint L, R, voltage L, R) with the voltages the PIs computed at t_k. The current
    loop's delay n_d + f (robot.current_loop_delay_samples): the voltages of step k − nd
    take over at f·dt into step k (`_step`, f = c[F_SW]), the ones in force before stay
    until then. ring (max(nd, 1), 2): the PI voltages not yet in force, u_j in row
    j % nd (zeros before the first); vin (2,): the clipped voltages in force at the
    start of step k0. Both are updated in place, like pi (PI_SIZE,), which holds both
    PIs' gains and their integrators. force (≥ k0+n,): the push [N] during each step.
    Stops early, returning the steps done, when a measured current is not finite (the
    Python INA219 model raises there: round(nan)).
    """
    integ_l = pi[8]
    integ_r = pi[9]
    vmax = c[VMAX]
    in_l = vin[0]
    in_r = vin[1]
    done = n
    for j in range(n):
        k = k0 + j
        i_ml = _ina(s[6], ina[0], noise_l[k], ina[1], ina[2])
        i_mr = _ina(s[7], ina[3], noise_r[k], ina[4], ina[5])
        if not (math.isfinite(i_ml) and math.isfinite(i_mr)):
            done = j
            break
        if j == 0:
            sp_l = sp0_l
            sp_r = sp0_r
        else:
            sp_l = sp1_l
            sp_r = sp1_r
        v_l, integ_l = _pi(pi[0], pi[1], pi[2], pi[3], integ_l, sp_l, i_ml)
        v_r, integ_r = _pi(pi[4], pi[5], pi[6], pi[7], integ_r, sp_r, i_mr)
        log[k, 0] = i_ml
        log[k, 1] = i_mr
        log[k, 2] = s[6]
        log[k, 3] = s[7]
        log[k, 4] = sp_l
        log[k, 5] = sp_r
        log[k, 6] = v_l
        log[k, 7] = v_r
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
