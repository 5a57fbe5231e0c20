"""The estimator's per-sample arithmetic, written once (no rclpy): the tilt Kalman cycle
(paper eq. 9-12), the wheel odometry and the whole `StateEstimator.update` (the lag-matched
tilt measurement, the yaw filter, the complementary forward speed) on one state vector.

One text, run two ways (twipr_msgs_py.jit): as written by CPython, the reference
(`KERNEL.python`, `StateEstimator(..., compiled=False)`), and compiled by numba
(`KERNEL.compiled()`, njit(cache=True), the default of the estimator node and the
ROS-free runner). `TiltKalman.update` and `WheelOdometry.update` call the helpers
`kalman_cycle` and `odometry_step` of this file, and `StateEstimator.update` the entry
point `estimator_update`, so every caller runs the same operations: no fastmath, the C
library's math functions in both runs, bit-identical floats (tests/estimation compare
them with ==). All helpers of the entry point live in this file (numba's disk cache is
keyed per file).

State vector `st` (float64 array compiled, a list of floats in CPython; `ST_SIZE`), the
indices below: the pitch filter ([θ, b] `TiltKalman`), the yaw filter (same layout), the
odometry, then the estimator's own filters; flags are 1.0 / 0.0. Parameter vector `p`
(`P_SIZE`): the filters' variances, the geometry, the filter constants.
"""

from __future__ import annotations

import math

from twipr_msgs_py.jit import Kernel

__all__ = ["KERNEL", "P_SIZE", "ST_SIZE", "kalman_cycle", "odometry_step"]

KERNEL = Kernel()

# a Kalman filter's state (at offset KF_PITCH or KF_YAW): priors ẑ⁻ [rad, rad/s], the
# updated ẑ [rad, rad/s], the bias-corrected rate [rad/s], P⁻ (p00, p01, p11)
K_THP, K_BIP, K_TH, K_BI, K_RATE, K_P00, K_P01, K_P11 = range(8)
KF_PITCH, KF_YAW = 0, 8
# the odometry: X, Y [m], ψ0, ψ [rad], x [m], ẋ [m/s], ψ̇ [rad/s], φ_L, φ_R [rad], first
O_X, O_Y, O_PSI0, O_PSI, O_XP, O_XD, O_PSID, O_PHL, O_PHR, O_FIRST = range(16, 26)
# the estimator: θ_g [rad], H·x [m] and its rate [m/s], H·(tilt − θ_g) [rad] and its
# rate [rad/s], samples seen, x_first, init_pending, yaw_first, û [m/s], previous
# horizontal acceleration [m/s²], u_first
(E_THG, E_XF, E_XFD, E_GAP, E_GAPD, E_SEEN, E_XFIRST, E_INIT, E_YFIRST, E_UHAT, E_UACC,
 E_UFIRST) = range(26, 38)
ST_SIZE = 38

# parameters: the pitch filter's q_angle, q_bias, r; the yaw filter's; then
P_QA, P_QB, P_R, P_YQA, P_YQB, P_YR = range(6)
# dt [s], wheel radius r [m], track d [m], rad per count, the speed low-pass α,
# compensation on (1.0), ω² [1/s²], 2ω [1/s], g [m/s²], IMU height h [m], warm-up
# samples, yaw filter on (1.0), û's α, the anchor's time constant τ [s]
(P_DT, P_RW, P_D, P_RPC, P_ALPHA, P_COMP, P_W2, P_2W, P_G, P_H, P_WARM, P_YAW, P_UA,
 P_ANCH) = range(6, 20)
P_SIZE = 20


@KERNEL.helper
def kalman_cycle(thp, bip, p00, p01, p11, r, dt, q_angle, q_bias, gyro, angle):
    """One cycle of the [θ, b] Kalman filter (twipr_estimation.kalman's docstring, steps
    1-4) from the priors ẑ⁻ = (thp [rad], bip [rad/s]), P⁻ = (p00, p01, p11), with gyro ζ
    [rad/s] and the measured angle [rad]; r, q_angle, q_bias the variances, dt [s].

    Returns (θ̂ [rad], b̂ [rad/s], rate ζ − b̂ [rad/s], the new priors θ⁻, b⁻ and P⁻)."""
    # 1. gain (10): C = [1 0] ⇒ S = p00 + R, K = [p00, p01] / S
    s = p00 + r
    k0 = p00 / s
    k1 = p01 / s
    # 2. update (9)
    innov = angle - thp
    theta = thp + k0 * innov
    bias = bip + k1 * innov
    # 3. covariance (11): P = (I − K C) P⁻
    q00 = p00 - k0 * p00
    q01 = p01 - k0 * p01
    q11 = p11 - k1 * p01
    rate = gyro - bias
    # 4. project ahead (12): ẑ⁻ = A ẑ + B ζ,  P⁻ = A P Aᵀ + Q
    return (theta, bias, rate, theta + (gyro - bias) * dt, bias,
            q00 - 2.0 * dt * q01 + dt * dt * q11 + q_angle, q01 - dt * q11, q11 + q_bias)


@KERNEL.helper
def odometry_step(X, Y, psi0, psi_prev, x_prev, x_dot, psi_dot, phl_prev, phr_prev, first,
                  r, d, rad_per_count, dt, alpha, count_l, count_r, theta, theta_rate,
                  has_rate):
    """One odometry period (twipr_estimation.odometry.WheelOdometry.update) from its state
    (X, Y [m], ψ0, ψ [rad], x [m], ẋ [m/s], ψ̇ [rad/s], φ_L, φ_R [rad], first) with the
    counts and θ [rad] of t_k; theta_rate [rad/s] used when has_rate.

    Returns the new state (X, Y, ψ, x, ẋ, ψ̇, φ_L, φ_R) (first is False afterwards)."""
    phi_l = count_l * rad_per_count  # wheel angle rel. to body [rad]
    phi_r = count_r * rad_per_count
    x = r * (0.5 * (phi_l + phi_r) + theta)  # path coordinate [m]
    psi = psi0 + r * (phi_r - phi_l) / d  # yaw [rad]
    dx = x - x_prev
    dpsi = psi - psi_prev
    half = 0.5 * dpsi
    heading = psi_prev + half  # mid-point heading [rad]
    # chord of a constant-curvature arc of length dx: dx·sin(h)/h (exact for arcs)
    chord = dx * math.sin(half) / half if abs(half) > 1e-9 else dx
    X = X + chord * math.cos(heading)
    Y = Y + chord * math.sin(heading)
    if not first:  # the first call has no previous sample: speeds stay 0
        if has_rate:
            dphi = 0.5 * ((phi_l - phl_prev) + (phi_r - phr_prev))
            x_dot_raw = r * (dphi / dt + theta_rate)
        else:
            x_dot_raw = dx / dt
        x_dot = x_dot + alpha * (x_dot_raw - x_dot)
        psi_dot = psi_dot + alpha * (dpsi / dt - psi_dot)
    return X, Y, psi, x, x_dot, psi_dot, phi_l, phi_r


@KERNEL.helper
def _kalman_in(st, off, p, iq, gyro, angle):
    """`kalman_cycle` on the filter stored at st[off:off + 8] (variances at p[iq:iq + 3]),
    written back; returns θ̂ [rad]."""
    out = kalman_cycle(st[off + K_THP], st[off + K_BIP], st[off + K_P00], st[off + K_P01],
                       st[off + K_P11], p[iq + 2], p[P_DT], p[iq], p[iq + 1], gyro, angle)
    st[off + K_TH] = out[0]
    st[off + K_BI] = out[1]
    st[off + K_RATE] = out[2]
    st[off + K_THP] = out[3]
    st[off + K_BIP] = out[4]
    st[off + K_P00] = out[5]
    st[off + K_P01] = out[6]
    st[off + K_P11] = out[7]
    return out[0]


@KERNEL.helper
def _kalman_reset(st, off, theta0):
    """A filter's priors back to θ⁻ = θ̂ = theta0 (the bias and P⁻ as they are: the reset
    of a fresh filter, whose P⁻ is still its prior)."""
    st[off + K_THP] = theta0
    st[off + K_TH] = theta0


@KERNEL.helper
def _svf(p, u, y, y_dot):
    """One step of H = ω²/(s + ω)² on input u from state (y, ẏ) = (H·u, its rate).

    Returns (ÿ, y', ẏ'). Semi-implicit Euler: ÿ is the central second difference of y
    around this sample, so ÿ (= s²H·u) and the state y passed in (= H·u) belong to the
    same instant."""
    acc = p[P_W2] * (u - y) - p[P_2W] * y_dot
    y_dot = y_dot + acc * p[P_DT]
    return acc, y + y_dot * p[P_DT], y_dot


@KERNEL.entry
def _estimator_update(st, p, gyro_y, gyro_z, accel_x, accel_z, count_l, count_r):
    """`StateEstimator.update` (twipr_estimation.odometry, its docstring for the method):
    the estimate at t_k from the gyro's y, z [rad/s], the accelerometer's x, z [m/s²] and
    the counts, on the state vector st (updated in place; module docstring).

    Returns (X [m], Y [m], ψ [rad], θ [rad], ẋ [m/s], θ̇ [rad/s], ψ̇ [rad/s])."""
    dt = p[P_DT]
    angle = math.atan2(-accel_x, accel_z)  # twipr_estimation.kalman.accel_tilt
    if st[E_INIT] != 0.0:  # the filter starts at the first accelerometer angle
        st[E_INIT] = 0.0
        _kalman_reset(st, KF_PITCH, angle)
        st[E_THG] = angle
    if p[P_COMP] != 0.0:
        th_g = st[E_THG]
        # forward acceleration â_h = H·a_h [m/s²] of the IMU from the encoders
        x = p[P_RW] * (0.5 * (count_l + count_r) * p[P_RPC] + th_g)
        x = x + p[P_H] * math.sin(th_g)  # horizontal position of the IMU [m]
        if st[E_XFIRST] != 0.0:
            st[E_XFIRST] = 0.0
            st[E_XF] = x
        a_h, xf, xf_dot = _svf(p, x, st[E_XF], st[E_XFD])
        st[E_XF] = xf
        st[E_XFD] = xf_dot
        u = angle - th_g
        st[E_SEEN] = st[E_SEEN] + 1.0
        # growing memory: running mean, H at rest
        if st[E_SEEN] <= p[P_WARM]:
            st[E_GAP] = st[E_GAP] + (u - st[E_GAP]) / st[E_SEEN]
            m = st[E_GAP]
        else:
            m = st[E_GAP]
            _, gap, gap_rate = _svf(p, u, m, st[E_GAPD])
            st[E_GAP] = gap
            st[E_GAPD] = gap_rate
        angle = th_g + m + math.atan2(a_h, p[P_G])
    theta = _kalman_in(st, KF_PITCH, p, P_QA, gyro_y, angle)
    rate = st[KF_PITCH + K_RATE]
    if p[P_COMP] != 0.0:  # θ_g at t_{k+1}: gyro of t_k, bias-corrected, anchored to θ̂
        st[E_THG] = st[E_THG] + (rate + (theta - st[E_THG]) / p[P_ANCH]) * dt
    o = odometry_step(st[O_X], st[O_Y], st[O_PSI0], st[O_PSI], st[O_XP], st[O_XD],
                      st[O_PSID], st[O_PHL], st[O_PHR], st[O_FIRST] != 0.0, p[P_RW], p[P_D],
                      p[P_RPC], dt, p[P_ALPHA], count_l, count_r, theta, rate, True)
    st[O_X] = o[0]
    st[O_Y] = o[1]
    st[O_PSI] = o[2]
    st[O_XP] = o[3]
    st[O_XD] = o[4]
    st[O_PSID] = o[5]
    st[O_PHL] = o[6]
    st[O_PHR] = o[7]
    st[O_FIRST] = 0.0
    psi = o[2]
    psi_dot = o[5]
    x_dot = o[4]
    c = math.cos(theta)
    s = math.sin(theta)
    if p[P_YAW] != 0.0:  # body ω_z = ψ̇ cos θ (twipr_sim.sensors)
        if st[E_YFIRST] != 0.0:
            st[E_YFIRST] = 0.0
            _kalman_reset(st, KF_YAW, psi)  # the encoder heading of the first sample
        psi = _kalman_in(st, KF_YAW, p, P_YQA, gyro_z / c, psi)
        psi_dot = st[KF_YAW + K_RATE]
    a = p[P_UA]
    if a > 0.0:
        # IMU horizontal speed u = ẋ + h cos θ θ̇: its rate is the accelerometer's
        # horizontal specific force, its low frequencies the encoders'
        hv = p[P_H] * c * rate
        acc = c * accel_x + s * accel_z  # [m/s²]
        u_enc = x_dot + hv
        if st[E_UFIRST] != 0.0:
            st[E_UFIRST] = 0.0
            st[E_UHAT] = u_enc
        else:
            u = st[E_UHAT] + 0.5 * (acc + st[E_UACC]) * dt
            st[E_UHAT] = u + a * (u_enc - u)
        st[E_UACC] = acc
        x_dot = st[E_UHAT] - hv
    return o[0], o[1], psi, theta, x_dot, rate, psi_dot
