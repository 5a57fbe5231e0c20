"""The runner's LQR ticks of the common case in one compiled call (no rclpy): many ticks
of IMU, encoders, estimator, the /odom round trip, reference, LQR and the tick's ten
current-loop steps, run by numba without returning to CPython.

The common case: the project's LQR (no controller of your own), armed, following a plan
(no velocity command, no goal waiting), no reset and no push in the run, the MPU6050
without its filter delay. Every block is the text the nodes run, called as a helper:
twipr_sim.kernel (`_specific_force`, `_imu_reading`, `_current_loop`),
twipr_estimation.kernel (`_estimator_update`), twipr_msgs_py.geometry (the quaternion
round trip), twipr_control.kernel (`lqr_step`'s text `_lqr_step`, `horner`,
`wrap_angle`); what this file adds is the schedule of `ClosedLoop.lqr_tick` and the
common path of `OuterLoopCore.tick` (`Plan.sample`, `lqr_state`, balance first's checks)
on plain arrays, in the same operations.

A tick whose outer loop would do anything else (a fall, balance first stopping the plan)
is not run here: `ticks` returns before it, with every state as it was before that tick,
and the runner runs it in CPython; so the RunLog is the per-tick path's bit for bit
(tests/bringup/test_runner.py). The cache is safe across files: `KERNEL` hashes every
source file it calls into (twipr_msgs_py.jit).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from twipr_control import kernel as control_kernel
from twipr_control.kernel import _lqr_step, horner, wrap_angle
from twipr_estimation import kernel as estimation_kernel
from twipr_estimation.kernel import _estimator_update
from twipr_msgs_py.geometry import quaternion_to_yaw_pitch, yaw_pitch_to_quaternion
from twipr_msgs_py.jit import Kernel
from twipr_msgs_py.topics import LQR_DECIMATION, PERIOD_NS
from twipr_sim import kernel as sim_kernel
from twipr_sim.kernel import _consts, _current_loop, _imu_reading, _specific_force

__all__ = ["KERNEL", "FusedTicks"]

KERNEL = Kernel(depends=(sim_kernel.compiled, estimation_kernel.KERNEL, control_kernel.KERNEL),
                foreign=(_current_loop, _estimator_update, _lqr_step,
                         quaternion_to_yaw_pitch, yaw_pitch_to_quaternion))

# IMU floats: height [m], g [m/s²], sin α, cos α, bias walk [rad/s/√s], encoder counts per
# rad, plant step [s], plant t0 [s]
I_H, I_G, I_SA, I_CA, I_WALK, I_ENC, I_DT, I_T0 = range(8)
# IMU state: gyro bias x, y, z [rad/s], t of the last sample [s] (NaN: none), gyro and
# accelerometer normals used, bias-walk normals used
S_B, S_TLAST, S_NUSED, S_WUSED = 0, 3, 4, 5
# outer-loop floats: crash angle [rad], LQR dt [s], balance on, saturation_time [s],
# pitch_error [rad], position_error [m], motor envelope known, R [Ω], L [H], K_m [V s/rad],
# r [m], d [m], supply [V], cross-track gain [rad/m], Ts [s]
(O_CRASH, O_DT, O_BAL, O_SAT_T, O_PITCH, O_POS, O_ENV, O_R, O_L, O_KM, O_RW, O_D, O_VS,
 O_CT, O_TS) = range(15)
# outer-loop state: ξ [m s], saturated, last setpoints L, R [A], saturated for [s],
# setpoints in force L, R [A], X, Y [m], yaw [rad] of the last estimate
(Q_XI, Q_SAT, Q_LAST, Q_SATFOR, Q_SP, Q_POSE) = 0, 1, 2, 4, 5, 7
# plan phases: kind (0 hold, 1 turn, 2 drive), X0, Y0 [m], heading [rad], v_scale [m/s],
# forward, first piece, pieces
P_KIND, P_X0, P_Y0, P_HEAD, P_VS, P_FWD, P_FIRST, P_N = range(8)
# the tick log's columns: t, state (10), estimate (7), q_ref (6), u_ff (2), setpoints (2)
LOG_WIDTH = 28


@KERNEL.helper
def _counts(c, s, scale):
    """The encoders' counts of state s (`SensorSuite.encoders`): floor(φ·counts/rad)."""
    x = s[0]
    th = s[1]
    psi = s[2]
    hd = c[sim_kernel.C_HD]
    r_inv = c[sim_kernel.C_R]
    if c[sim_kernel.SLIP_S] != 0.0:  # the wheels also turned by their slip distances
        return (math.floor(((x - psi * hd + s[14]) * r_inv - th) * scale),
                math.floor(((x + psi * hd + s[15]) * r_inv - th) * scale))
    return (math.floor(((x - psi * hd) * r_inv - th) * scale),
            math.floor(((x + psi * hd) * r_inv - th) * scale))


@KERNEL.helper
def _reference(starts, ph, pc, coef, t, ct_gain):
    """`Plan.sample(t, ct_gain)` on the packed plan: (q_ref 6, u_ff 2, frame 3, drive,
    cross-track gain)."""
    i = 0
    while i < starts.shape[0] and starts[i] <= t:  # bisect_right
        i += 1
    i = i - 1 if i > 0 else 0
    kind = ph[i, P_KIND]
    X0 = ph[i, P_X0]
    Y0 = ph[i, P_Y0]
    head = ph[i, P_HEAD]
    n = int(ph[i, P_N])
    if kind == 0.0 or n == 0:
        return ((0.0, 0.0, head, 0.0, 0.0, 0.0), (0.0, 0.0), (X0, Y0, head), False, 0.0)
    k0 = int(ph[i, P_FIRST])
    k = 0
    while k + 1 < n and t >= pc[k0 + k + 1, 0]:
        k += 1
    t_a = pc[k0 + k, 0]
    t_b = pc[k0 + k, 1]
    s = t - t_a
    if 0.0 > s:  # max(s, 0.0), as CPython's max picks
        s = 0.0
    if t_b - t_a < s:  # min(s, t_b − t_a)
        s = t_b - t_a
    ch = coef[k0 + k]
    if kind == 2.0:
        x = horner(ch[0], s)
        th = horner(ch[1], s)
        xd = horner(ch[2], s)
        thd = horner(ch[3], s)
        ic = horner(ch[4], s)
        g = 0.0
        if ph[i, P_VS] > 0.0:  # steer with the speed; backwards the lateral error flips
            if ph[i, P_FWD] != 0.0:
                v = 0.0 if 0.0 > xd else xd
            else:
                v = 0.0 if 0.0 < xd else xd
            g = ct_gain * v / ph[i, P_VS]
        return ((x, th, head, xd, thd, 0.0), (ic, ic), (X0, Y0, head), True, g)
    psi = horner(ch[0], s)
    psid = horner(ch[1], s)
    i_d = horner(ch[2], s)
    return ((0.0, 0.0, psi, 0.0, 0.0, psid), (-i_d, i_d), (X0, Y0, psi), False, 0.0)


@KERNEL.helper
def _over_supply(of, saturated, last_l, last_r, q):
    """`OuterLoopCore._over_supply`: the LQR clipped, or R i + L·0 + K_m ω beyond the
    supply at the estimated wheel speeds."""
    if saturated:
        return True
    if of[O_ENV] == 0.0:
        return False
    r = of[O_RW]
    half = 0.5 * of[O_D]
    w_l = (q[3] - q[5] * half) / r - q[4]
    w_r = (q[3] + q[5] * half) / r - q[4]
    v_l = abs(of[O_R] * last_l + of[O_L] * 0.0 + of[O_KM] * w_l)
    v_r = abs(of[O_R] * last_r + of[O_L] * 0.0 + of[O_KM] * w_r)
    m = v_r if v_r > v_l else v_l  # CPython's max(v_l, v_r)
    return m > of[O_VS]


@KERNEL.entry
def _ticks(k0, k_stop, n_fast, s, c, sloped, lawson, nsub, pi, ina, noise_l, noise_r, log,
           nd, ring, vin, forces, imf, ims, imu, gn, an, gw, st, p, starts, ph, pc, coef,
           g, of, qs, tlog, st_next):
    """The LQR ticks k0, k0 + N, … before k_stop (N = 10 steps each) of `ClosedLoop.run`'s
    compiled path: returns (the first tick not run, the state s there, status: 0 all
    run, 1 stopped before a tick the outer loop must run in CPython, 2 a NaN current in
    the steps of the last tick run, `_current_loop`'s steps done there).

    s, c, sloped, lawson, nsub, pi … forces: `_current_loop`'s; imf, ims, imu, gn, an, gw:
    the MPU6050 (module constants; imu its vector, gn, an, gw the pre-drawn normals);
    st, p: the estimator's state and parameters; starts, ph, pc, coef: the plan packed
    (`pack_plan`); g: the LQR's gains vector; of, qs: the outer loop's floats and state;
    tlog: the ticks' log rows (LOG_WIDTH), row k // N; st_next: scratch of st's size (the
    estimator's state after a tick, before it is kept). Updated in place."""
    N = 10
    k = k0
    ts = of[O_TS]
    c = _consts(c)  # a tuple of floats for the helpers (twipr_sim.kernel._consts)
    while k < k_stop:
        t_k = k * ts
        # 1. the MPU6050 and the encoders at t_k
        t = imf[I_T0] + k * imf[I_DT]
        b0 = ims[S_B]
        b1 = ims[S_B + 1]
        b2 = ims[S_B + 2]
        t_last = ims[S_TLAST]
        wu = int(ims[S_WUSED])
        walk = imf[I_WALK]
        if t_last == t_last and t > t_last and walk > 0.0:
            sw = walk * math.sqrt(t - t_last)
            b0 = b0 + sw * gw[wu]
            b1 = b1 + sw * gw[wu + 1]
            b2 = b2 + sw * gw[wu + 2]
            wu += 3
        nu = int(ims[S_NUSED])
        th = s[1]
        psid = s[5]
        f0, f1, f2 = _specific_force(s, c, sloped, imf[I_H], imf[I_G], imf[I_SA],
                                     imf[I_CA], 0.0)
        r = _imu_reading(-psid * math.sin(th), s[4], psid * math.cos(th), f0, f1, f2,
                         b0, b1, b2, imu, gn[nu], gn[nu + 1], gn[nu + 2], an[nu],
                         an[nu + 1], an[nu + 2])
        c_l, c_r = _counts(c, s, imf[I_ENC])
        # 2. the estimator (on a copy in st_next: kept only if the tick runs here) and /odom
        st2 = st_next
        st2[:] = st
        X, Y, yaw_e, pitch_e, x_dot, pitch_rate, yaw_rate = _estimator_update(
            st2, p, r[1], r[2], r[3], r[5], c_l, c_r)
        qx, qy, qz, qw = yaw_pitch_to_quaternion(yaw_e, pitch_e)
        yaw, pitch = quaternion_to_yaw_pitch(qx, qy, qz, qw)
        # 3. OuterLoopCore.tick's common path: armed, a plan, balance first's checks
        if abs(pitch) > of[O_CRASH]:
            return k, s, 1, 0
        q_ref, u_ff, frame, drive, ct = _reference(starts, ph, pc, coef, t_k, of[O_CT])
        X0, Y0, h = frame
        dX = X - X0
        dY = Y - Y0
        ch = math.cos(h)
        sh = math.sin(h)
        x = dX * ch + dY * sh
        q_psi = q_ref[2] + wrap_angle(yaw - q_ref[2])
        if ct != 0.0:
            q_psi = q_psi + ct * (dY * ch - dX * sh)
        q = (x, pitch, q_psi, x_dot, pitch_rate, yaw_rate)
        sat_for = qs[Q_SATFOR]
        if of[O_BAL] != 0.0:
            if not drive:
                sat_for = 0.0
            else:
                if _over_supply(of, qs[Q_SAT] != 0.0, qs[Q_LAST], qs[Q_LAST + 1], q):
                    sat_for = sat_for + of[O_DT]
                else:
                    sat_for = 0.0
                if (sat_for > of[O_SAT_T] + 1e-12 or abs(q[1] - q_ref[1]) > of[O_PITCH]
                        or abs(q[0] - q_ref[0]) > of[O_POS]):
                    return k, s, 1, 0  # balance first stops the plan: CPython's tick
        i_l, i_r, sat, xi = _lqr_step(g, qs[Q_XI], q[0], q[1], q[2], q[3], q[4], q[5],
                                      q_ref[0], q_ref[1], q_ref[2], q_ref[3], q_ref[4],
                                      q_ref[5], u_ff[0], u_ff[1])
        # the tick runs here: commit it
        st[:] = st2
        ims[S_B] = b0
        ims[S_B + 1] = b1
        ims[S_B + 2] = b2
        ims[S_TLAST] = t
        ims[S_NUSED] = nu + 3
        ims[S_WUSED] = wu
        qs[Q_XI] = xi
        qs[Q_SAT] = 1.0 if sat else 0.0
        qs[Q_LAST] = i_l
        qs[Q_LAST + 1] = i_r
        qs[Q_SATFOR] = sat_for
        qs[Q_POSE] = X
        qs[Q_POSE + 1] = Y
        qs[Q_POSE + 2] = yaw_e
        row = tlog[k // N]
        row[0] = t_k
        for j in range(10):
            row[1 + j] = s[j]
        row[11] = X
        row[12] = Y
        row[13] = yaw
        row[14] = pitch
        row[15] = x_dot
        row[16] = pitch_rate
        row[17] = yaw_rate
        for j in range(6):
            row[18 + j] = q_ref[j]
        row[24] = u_ff[0]
        row[25] = u_ff[1]
        row[26] = i_l
        row[27] = i_r
        # 4.-5. the tick's current-loop steps: the new setpoints act from step k + 1
        n = N if n_fast - k > N else n_fast - k
        s, done = _current_loop(s, c, sloped, lawson, nsub, pi, ina, noise_l, noise_r,
                                qs[Q_SP], qs[Q_SP + 1], i_l, i_r, k, n, log, nd, ring, vin,
                                forces)
        qs[Q_SP] = i_l
        qs[Q_SP + 1] = i_r
        if done < n:
            return k + N, s, 2, done
        k += N
    return k, s, 0, 0


def pack_plan(plan: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A `twipr_control.reference.Plan` as `_reference` reads it: (starts (n_ph,), phases
    (n_ph, 8), pieces (n_pc, 2) t_a, t_b [s], coefficients (n_pc, 5, m)), the channels'
    coefficients padded with zeros at the high-order end (Horner then starts with +0.0,
    as it does unpadded)."""
    kinds = {"hold": 0.0, "turn": 1.0, "drive": 2.0}
    phases: list[tuple[float, ...]] = []
    pieces: list[tuple[float, float]] = []
    chans: list[tuple[tuple[float, ...], ...]] = []
    for p in plan.phases:
        phases.append((kinds[p.kind], p.origin[0], p.origin[1], p.heading, p.v_scale,
                       1.0 if p.forward else 0.0, float(len(pieces)), float(len(p.pieces))))
        for t_a, t_b, _y, ch in p.pieces:
            pieces.append((t_a, t_b))
            chans.append(ch)
    m = max((len(c) for ch in chans for c in ch), default=1)
    coef = np.zeros((max(len(chans), 1), 5, m))
    for i, ch in enumerate(chans):
        for j, c in enumerate(ch):
            coef[i, j, :len(c)] = c
    return (np.array(plan._starts, dtype=float).reshape(-1), np.array(phases, dtype=float),
            np.array(pieces, dtype=float).reshape(-1, 2), coef)


class _Draws:
    """Normals of one `twipr_sim.sensors._Normals` stream drawn ahead for the compiled
    ticks, then given back: the stream left where the ticks run would leave it."""

    def __init__(self, normals: Any, n: int) -> None:
        self.normals = normals
        self.saved = normals.mark()
        self.drawn = n
        self.values = normals.take(n) if n else np.zeros(1)

    def used(self, n: int) -> None:
        """Only n were used: restore the stream, then take those n again (all of them:
        the stream is where it is already)."""
        if n == self.drawn:
            return
        nm = self.normals
        nm.restore(self.saved)
        if n:
            nm.take(n)


class FusedTicks:
    """The common case's ticks of one `ClosedLoop.run`, run by `ticks` (compiled), and
    the state the cores hold synchronised back after each call.

    stepper (PlantStepper: its plant and sensors), est (EstimatorCore), core
    (OuterLoopCore): the run's cores; n_fast: the run's steps; ts [s]: Ts; log_rows(rows):
    appends the compiled ticks' rows (LOG_WIDTH columns) to the runner's LQR-rate log.
    """

    def __init__(self, stepper: Any, est: Any, core: Any, n_fast: int, ts: float,
                 log_rows: Callable[[np.ndarray], None]) -> None:
        plant, sensors = stepper.plant, stepper.sensors
        self.stepper, self.plant, self.sensors = stepper, plant, sensors
        self.est, self.core = est, core
        self.n_fast, self.ts, self.log_rows = n_fast, ts, log_rows
        mpu = sensors.mpu
        self.mpu = mpu
        self.imf = np.array([mpu.params.imu_height, plant._g, plant._sa, plant._ca,
                             mpu._walk, sensors.encoder._scale, plant.dt, plant._t0])
        self.tlog = np.empty((-(-n_fast // LQR_DECIMATION), LOG_WIDTH))
        env = core.outer.motor
        b = core.balance
        self.of = np.array([
            core.crash_angle, core.dt, 1.0 if b.enabled else 0.0, b.saturation_time,
            b.pitch_error, b.position_error, 0.0 if env is None else 1.0,
            *((env.resistance, env.inductance, env.torque_constant, env.wheel_radius,
               env.track_width, env.supply_voltage) if env is not None else (0.0,) * 6),
            core.generator.params.cross_track_gain, ts])
        self._plan: Any = None
        self._packed: tuple[np.ndarray, ...] = ()
        self.ticks_run = 0  # ticks the compiled loop ran

    @staticmethod
    def applies(runner: Any, user: Any, reset_steps: set[int], pushes: Any) -> bool:
        """The run is of the common case: compiled, the project's LQR, no reset, no push,
        the MPU6050 without filter delay."""
        s = runner.params.sensors
        return (runner.compiled and user is None and not reset_steps and not pushes
                and s.gyro_filter_delay == 0.0 and s.accel_filter_delay == 0.0)

    def ready(self) -> bool:
        """The outer loop's next tick is the common path: armed, a plan, nothing
        waiting, not stopped by balance first, no estimator reset frame."""
        core = self.core
        return (core.armed and core._command is None and core.velocity is None
                and core._goal is None and core.stopped_for is None
                and self.est._shift is None and not self.plant.force)

    def run(self, k: int, k_stop: int, s: tuple[float, ...], sp: tuple[float, float],
            loop: Any) -> tuple[int, tuple[float, ...], tuple[float, float]]:
        """Ticks k … before k_stop (or before one the cores must run in CPython); loop:
        the current loop's arrays (`ClosedLoop._fused_loop`). Returns the first tick not
        run, the state and the setpoints in force there."""
        core, plant, mpu = self.core, self.plant, self.mpu
        plan = core.generator.current_plan
        if plan is not self._plan:
            self._plan, self._packed = plan, pack_plan(plan)
        m = -(-(k_stop - k) // LQR_DECIMATION)  # ticks at most
        draws = [_Draws(mpu._gn, 3 * m), _Draws(mpu._an, 3 * m), _Draws(mpu._gw, 3 * m)]
        b = mpu._gyro_bias
        t_last = mpu._t_last
        ims = np.array([b[0], b[1], b[2], math.nan if t_last is None else t_last, 0.0, 0.0])
        ctl = core.controller
        qs = np.array([ctl.xi, 1.0 if ctl.saturated else 0.0, *core._last,
                       core._saturated_for, *sp, 0.0, 0.0, 0.0])
        est = self.est.estimator
        k_end, s_new, status, done = compiled().ticks(
            k, k_stop, self.n_fast, s, loop.c, loop.sloped, loop.lawson, loop.nsub, loop.pi,
            loop.ina, loop.noise_l, loop.noise_r, loop.log, loop.nd, loop.ring, loop.vin,
            loop.forces, self.imf, ims, mpu._imu, draws[0].values, draws[1].values,
            draws[2].values, est._st, est._p, *self._packed, ctl._g, self.of, qs, self.tlog,
            np.empty_like(est._st))
        ticks = (k_end - k) // LQR_DECIMATION
        self.ticks_run += ticks
        nu, wu = int(ims[S_NUSED]), int(ims[S_WUSED])
        draws[0].used(nu)
        draws[1].used(nu)
        draws[2].used(wu)
        if ticks:
            b[0], b[1], b[2] = float(ims[0]), float(ims[1]), float(ims[2])
            mpu._t_last = float(ims[S_TLAST])
            ctl.xi, ctl.saturated = float(qs[Q_XI]), bool(qs[Q_SAT])
            core._last = (float(qs[Q_LAST]), float(qs[Q_LAST + 1]))
            core._saturated_for = float(qs[Q_SATFOR])
            k_last = k_end - LQR_DECIMATION
            core.sample = core.generator.sample(k_last * self.ts)
            self.est.pose = (float(qs[Q_POSE]), float(qs[Q_POSE + 1]), float(qs[Q_POSE + 2]))
            self.est.last_stamp = k_last * PERIOD_NS
            self.log_rows(self.tlog[k // LQR_DECIMATION:k_end // LQR_DECIMATION])
        s_new = tuple(map(float, s_new))
        steps = min(k_end, self.n_fast) - k if status != 2 else (k_end - LQR_DECIMATION - k
                                                                  + done)
        plant.advance(s_new, steps)
        self.stepper.advanced(steps)
        if status == 2:
            raise ValueError("cannot convert float NaN to integer")
        return k_end, s_new, (float(qs[Q_SP]), float(qs[Q_SP + 1]))


def compiled() -> Any:
    """`KERNEL.compiled()`: the entry point `ticks`."""
    return KERNEL.compiled()
