"""Wheel odometry from the two quadrature encoders (paper Sec. 2.2.2).

The encoders sit on the motor shafts, which are fixed to the body, so a count measures
the wheel angle *relative to the body* (docs/architecture.md):

    φ_L = count_L·2π/N_c = (x − ψ d/2)/r − θ,    φ_R = count_R·2π/N_c = (x + ψ d/2)/r − θ

with N_c = 1768 counts per wheel revolution. The wheels' rotation relative to the ground
is φ + θ, hence

    x = r·((φ_L + φ_R)/2 + θ),    ψ = r·(φ_R − φ_L)/d

(θ cancels in ψ). The position in the odom frame integrates the travelled path with the
mid-point heading, X += c·cos(ψ_{k−1} + Δψ/2), Y += c·sin(ψ_{k−1} + Δψ/2), where
c = Δx·sin(Δψ/2)/(Δψ/2) is the chord of an arc of length Δx: exact for straight lines,
turns on the spot and circle arcs (constant curvature over one period).

Speeds come from count differences over one period dt. One count per 2.5 ms is a wheel
rate of 2π/1768/2.5 ms = 1.42 rad/s (4.7 cm/s of ẋ with r = 33 mm, 0.59 rad/s of ψ̇),
so the raw difference is heavily quantised. `speed_tau` [s] sets an optional
first-order low-pass on ẋ and ψ̇ (α = dt/(τ + dt)): τ = 0 (default) passes the raw
difference (no delay); τ > 0 divides the quantisation noise's RMS by about
√(2τ/dt + 1) at the cost of a lag of about τ. The pitch part of ẋ (r·θ̇) is taken
from the bias-corrected gyro rate when `update` gets `theta_rate`, else from the
difference of θ.

`StateEstimator` replaces these quantised differences where the IMU does better (beyond
the paper, docs/estimation.md): ψ̇ and ψ from the gyro's z axis fused with the encoder
heading (`yaw_gyro`), ẋ from a complementary accelerometer/encoder filter
(`speed_accel_hz`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from twipr_estimation import kernel
from twipr_estimation.kalman import TiltKalman
from twipr_estimation.kernel import odometry_step
from twipr_msgs_py.errors import ParameterError, TwiprError
from twipr_msgs_py.params.schema import Section, param

if TYPE_CHECKING:  # twipr_sim is only a type here: any object with .robot/.sensors works
    from twipr_sim.params import RobotPhysics, TwiprParams

__all__ = [
    "EstimationParams",
    "OdometryError",
    "OdometryEstimate",
    "StateEstimate",
    "StateEstimator",
    "Vector3",
    "WheelOdometry",
    "make_state_estimator",
]


class Vector3(Protocol):
    """Three numbers read by index (0-2): a tuple, a list or a (3,) numpy array, as the
    IMU gives them (gyro [rad/s], accel [m/s^2])."""

    def __getitem__(self, i: int, /) -> float: ...


class OdometryError(TwiprError, ValueError):
    """Invalid odometry parameters."""


class EstimationParamsError(OdometryError, ParameterError):
    """The `estimation` section of the params file is invalid."""


@dataclass(frozen=True, slots=True)
class OdometryEstimate:
    """Pose and speeds estimated from the encoders (and the tilt estimate)."""

    X: float  # odom-frame position [m]
    Y: float  # odom-frame position [m]
    x: float  # path coordinate, the paper's x [m]
    psi: float  # yaw ψ [rad], counter-clockwise positive, unwrapped
    x_dot: float  # forward speed ẋ [m/s]
    psi_dot: float  # yaw rate ψ̇ [rad/s]


class WheelOdometry:
    """Differential-drive odometry from encoder counts relative to the body.

    Parameters
    ----------
    wheel_radius : r [m].
    track_width : d, distance between the wheels [m].
    counts_per_rev : N_c, encoder counts per wheel revolution (13·4·34 = 1768).
    dt : update period [s] (2.5 ms).
    speed_tau : time constant of the optional speed low-pass [s] (0 = raw difference).
    pose0 : initial (X [m], Y [m], ψ [rad]).
    """

    __slots__ = (
        "_X",
        "_Y",
        "_alpha",
        "_d",
        "_dt",
        "_first",
        "_init",
        "_phi_l",
        "_phi_r",
        "_psi",
        "_psi0",
        "_psi_dot",
        "_r",
        "_rad_per_count",
        "_x",
        "_x_dot",
    )

    def __init__(
        self,
        wheel_radius: float,
        track_width: float,
        counts_per_rev: int = 1768,
        dt: float = 2.5e-3,
        speed_tau: float = 0.0,
        pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        for name, v in (("wheel_radius", wheel_radius), ("track_width", track_width),
                        ("counts_per_rev", counts_per_rev), ("dt", dt)):
            if not math.isfinite(float(v)) or float(v) <= 0.0:
                raise OdometryError(f"{name} must be finite and positive, got {v!r}")
        if not math.isfinite(float(speed_tau)) or float(speed_tau) < 0.0:
            raise OdometryError(f"speed_tau must be finite and >= 0, got {speed_tau!r}")
        self._r = float(wheel_radius)
        self._d = float(track_width)
        self._rad_per_count = 2.0 * math.pi / float(counts_per_rev)
        self._dt = float(dt)
        self._alpha = self._dt / (float(speed_tau) + self._dt)
        self._init = tuple(float(p) for p in pose0)
        self.reset()

    def reset(self) -> None:
        """Back to the initial pose (counts 0 ⇔ x = 0, ψ = ψ0)."""
        self._X, self._Y, self._psi0 = self._init
        self._psi = self._psi0
        self._x = 0.0
        self._x_dot = 0.0
        self._psi_dot = 0.0
        self._phi_l = 0.0
        self._phi_r = 0.0
        self._first = True

    def state(self) -> tuple[float, ...]:
        """The odometry's state in twipr_estimation.kernel's layout (10 floats: X, Y, ψ0,
        ψ, x, ẋ, ψ̇, φ_L, φ_R, first as 1.0 / 0.0)."""
        return (self._X, self._Y, self._psi0, self._psi, self._x, self._x_dot,
                self._psi_dot, self._phi_l, self._phi_r, 1.0 if self._first else 0.0)

    def load(self, state: Sequence[float]) -> None:
        """Take over a state in the layout of `state()`."""
        v = [float(x) for x in state]
        (self._X, self._Y, self._psi0, self._psi, self._x, self._x_dot, self._psi_dot,
         self._phi_l, self._phi_r) = v[:9]
        self._first = v[9] != 0.0

    @property
    def quantum_rate(self) -> float:
        """Wheel rate of one count per period [rad/s] (1.42 rad/s at 1768 counts, 2.5 ms)."""
        return self._rad_per_count / self._dt

    def update(
        self, count_L: int, count_R: int, theta: float, theta_rate: float | None = None
    ) -> OdometryEstimate:
        """Advance by one period with the counts and pitch θ [rad] of t_k.

        `theta_rate` [rad/s] (bias-corrected gyro) gives the pitch part of ẋ; without it
        the difference of θ is used. Counts are absolute (0 at x = 0, ψ = ψ0, θ = 0, as
        the plant's encoders start); the first call has no previous sample, so its speeds
        are 0.
        """
        (self._X, self._Y, self._psi, self._x, self._x_dot, self._psi_dot, self._phi_l,
         self._phi_r) = odometry_step(
            self._X, self._Y, self._psi0, self._psi, self._x, self._x_dot, self._psi_dot,
            self._phi_l, self._phi_r, self._first, self._r, self._d, self._rad_per_count,
            self._dt, self._alpha, count_L, count_R, theta,
            0.0 if theta_rate is None else theta_rate, theta_rate is not None)
        self._first = False
        return OdometryEstimate(self._X, self._Y, self._x, self._psi, self._x_dot,
                                self._psi_dot)


# --- the estimator: Kalman tilt + odometry, as the estimator node and the runner run it --


@dataclass(frozen=True)
class EstimationParams(Section):
    """The `estimation` section of the params file (Kalman tilt filter and odometry).

    q_angle [rad²], q_bias [(rad/s)²]: Kalman process-noise variances per step; r_angle
    [rad²]: variance of the tilt measurement (the raw accelerometer angle's motion error
    is ~2° during a move, so 1e-2 without compensation; the lag-matched, compensated
    measurement is good to ~0.1°, and 1e-3 lets the filter correct a start-up error
    within ~0.1 s without following the remaining noise); theta0 [rad],
    bias0 [rad/s], p0_angle [rad²], p0_bias [(rad/s)²]: prior; speed_tau [s]: speed
    low-pass (0 = raw count difference); accel_comp_hz [Hz]: bandwidth of the encoder
    acceleration estimate that corrects the accelerometer tilt (0 = no correction);
    init_from_accel: the first accelerometer angle replaces theta0 (the robot starts at
    rest, where that angle is accurate to the 0.3° noise).

    Beyond the paper (docs/estimation.md): yaw_gyro: ψ̇ (and ψ) from the gyro's z axis,
    ψ̇ = ω_z/cos θ̂, in a second [ψ, b_z] Kalman filter whose measurement is the encoder
    heading (encoders low-frequency, gyro high-frequency, z-bias tracked); false = the
    paper's encoder differences. yaw_q_angle [rad²], yaw_q_bias [(rad/s)²]: its process
    noise per step; yaw_r_angle [rad²]: encoder-heading variance; yaw_p0_bias
    [(rad/s)²]: prior z-bias variance (the heading prior is the encoder's, exact).
    speed_accel_hz [Hz]: crossover of the complementary ẋ filter (accelerometer
    high-frequency, encoder speed low-frequency; 0 = encoder speed only).
    """

    SECTION: ClassVar[str] = "estimation"
    ERROR: ClassVar[type[ParameterError]] = EstimationParamsError

    q_angle: float = param(1e-9, "rad^2", "Kalman pitch process noise per step", 0.0, 1.0)
    q_bias: float = param(1e-9, "(rad/s)^2", "Kalman gyro-bias random walk per step",
                          0.0, 1.0)
    r_angle: float = param(1e-3, "rad^2", "Kalman accelerometer-tilt variance", 1e-12, 10.0)
    theta0: float = param(0.0, "rad", "prior pitch", -math.pi / 2, math.pi / 2)
    bias0: float = param(0.0, "rad/s", "prior gyro bias", -10.0, 10.0)
    p0_angle: float = param(1e-4, "rad^2", "prior pitch variance", 0.0, 10.0)
    p0_bias: float = param(1e-4, "(rad/s)^2", "prior bias variance", 0.0, 10.0)
    speed_tau: float = param(0.0, "s", "low-pass time constant on encoder speeds "
                             "(0 = raw difference)", 0.0, 10.0)
    accel_comp_hz: float = param(3.0, "Hz", "encoder-acceleration bandwidth correcting the "
                                 "accelerometer tilt (0 = off)", 0.0, 100.0)
    init_from_accel: bool = param(True, "", "start the filter at the first accelerometer "
                                  "angle")
    yaw_gyro: bool = param(True, "", "yaw rate and heading from the gyro z axis fused with "
                           "the encoder heading (false = encoder differences)")
    yaw_q_angle: float = param(1e-10, "rad^2", "yaw Kalman heading process noise per step",
                               0.0, 1.0)
    yaw_q_bias: float = param(1e-13, "(rad/s)^2", "yaw Kalman gyro z-bias random walk per "
                              "step", 0.0, 1.0)
    yaw_r_angle: float = param(1e-6, "rad^2", "yaw Kalman encoder-heading variance",
                               1e-12, 10.0)
    yaw_p0_bias: float = param(1e-4, "(rad/s)^2", "prior gyro z-bias variance", 0.0, 10.0)
    speed_accel_hz: float = param(2.0, "Hz", "crossover of the accelerometer/encoder "
                                  "forward-speed filter (0 = encoders only)", 0.0, 30.0)


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """What /odom carries: pose and twist of the estimate at one sample time."""

    X: float  # [m]
    Y: float  # [m]
    yaw: float  # ψ [rad]
    pitch: float  # θ [rad]
    x_dot: float  # ẋ [m/s]
    pitch_rate: float  # θ̇ [rad/s]
    yaw_rate: float  # ψ̇ [rad/s]


class StateEstimator:
    """Kalman tilt filter + wheel odometry on one IMU sample and one encoder pair.

    The estimator node and the ROS-free runner both call `update` with the raw samples
    of t_k, so both compute the identical estimate. Gyro/accel axes are the body frame
    (REP-103): the pitch rate is the gyro's y axis, the tilt comes from accel x and z.

    Acceleration compensation (`accel_comp_hz` > 0). A pendulum that accelerates
    quasi-statically leans *into* the specific force, so the raw accelerometer angle of
    the paper's move reads ≈ 0 while the body leans 2.5° (the error is atan(ẍ/g) ≈ 1.9°
    at 0.33 m/s²). Since f = Ry(θ)ᵀ (a_h, g + a_z) with a_h the horizontal acceleration
    of the IMU, θ = accel_tilt(f) + atan2(a_h, g) (a_z, second order, neglected). â_h is
    the second derivative, from a critically damped second-order state-variable filter
    H = ω²/(s + ω)² (ω = 2π·`accel_comp_hz`), of the IMU's horizontal position
    r(φ̄ + θ_g) + h·sin θ_g (encoders, h = `imu_height`), so â_h = H·a_h lags a_h by
    about 2/ω (0.1 s at 3 Hz) — adding it to the *unfiltered* tilt would leave an error
    of ≈ 1° while the pitch reference ramps. The measurement fed to the Kalman filter is
    therefore built lag-matched, as a complementary filter:

        θy = θ_g + H·(accel_tilt − θ_g) + atan2(â_h, g)

    with θ_g the bias-corrected gyro integral (anchored to θ̂ with a 5 s time constant so
    it stays near θ̂). Both motion terms pass through the same H, so they cancel without
    a lag; θ_g carries the fast part exactly and H only averages the slowly varying
    θ − θ_g and the sensor noise. θy does not depend on θ̂ within H's bandwidth, so the
    correction loop has no H delay in it and stays stable at high Kalman gains.

    Start-up. The robot starts at rest (`init_from_accel`): the filter starts at the first
    accelerometer angle, and over H's time constant 1/ω (21 samples at 3 Hz, while the
    robot has hardly moved) H's state is the running mean of accel_tilt − θ_g (a
    growing-memory start) instead of a low-pass that would remember the first sample's
    0.3° noise for 0.2 s.

    Rates beyond the paper. Yaw (`yaw_gyro`): ψ̇ = ω_z/cos θ̂ (body ω_z = ψ̇ cos θ) feeds a
    second [ψ, b_z] `TiltKalman` whose measurement is the encoder heading; the estimate
    carries its ψ̂ and ψ̇ = ω_z/cos θ̂ − b̂_z instead of the count difference (steps of
    0.29 rad/s). Forward speed (`speed_accel_hz` > 0): the IMU's horizontal speed
    u = ẋ + h cos θ̂ θ̇ integrates a_h = cos θ̂ a_x + sin θ̂ a_z and is pulled towards its
    encoder value with crossover 2π·speed_accel_hz; ẋ = û − h cos θ̂ θ̇.
    """

    __slots__ = ("_fns", "_kf", "_odo", "_p", "_st", "_yaw_kf", "compiled")

    ANCHOR_TAU = 5.0
    """Time constant [s] pulling the gyro integral θ_g towards θ̂ (keeps it bounded)."""

    def __init__(self, wheel_radius: float, track_width: float, counts_per_rev: int,
                 dt: float, est: EstimationParams | None = None, gravity: float = 9.81,
                 imu_height: float = 0.0, *, compiled: bool = True) -> None:
        est = est or EstimationParams()
        # the filters as objects validate their parameters and give their initial state
        kf = TiltKalman(dt, est.q_angle, est.q_bias, est.r_angle, est.theta0, est.bias0,
                        (est.p0_angle, est.p0_bias))
        odo = WheelOdometry(wheel_radius, track_width, counts_per_rev, dt, est.speed_tau)
        if not (math.isfinite(est.accel_comp_hz) and est.accel_comp_hz >= 0.0):
            raise OdometryError(f"accel_comp_hz must be >= 0 [Hz], got {est.accel_comp_hz!r}")
        w = 2.0 * math.pi * est.accel_comp_hz  # [rad/s]
        if w * dt > 0.5:
            raise OdometryError(f"accel_comp_hz = {est.accel_comp_hz} Hz is too high for "
                                f"dt = {dt} s (needs 2π·f·dt ≤ 0.5)")
        comp = w > 0.0
        # yaw: [ψ, b_z] Kalman filter on ω_z/cos θ̂ with the encoder heading as measurement
        ykf = (TiltKalman(dt, est.yaw_q_angle, est.yaw_q_bias, est.yaw_r_angle, 0.0, 0.0,
                          (0.0, est.yaw_p0_bias)) if est.yaw_gyro else None)
        # ẋ: complementary filter of the IMU's horizontal speed (accelerometer + encoders)
        if not (math.isfinite(est.speed_accel_hz) and est.speed_accel_hz >= 0.0):
            raise OdometryError(f"speed_accel_hz must be >= 0 [Hz], got {est.speed_accel_hz!r}")
        wu = 2.0 * math.pi * est.speed_accel_hz * dt  # [rad per step]
        if wu > 0.5:
            raise OdometryError(f"speed_accel_hz = {est.speed_accel_hz} Hz is too high for "
                                f"dt = {dt} s (needs 2π·f·dt ≤ 0.5)")
        # growing-memory start over 1/ω (only when starting at rest)
        warmup = round(1.0 / (w * dt)) if comp and est.init_from_accel else 0
        p = [0.0] * kernel.P_SIZE  # layout: twipr_estimation.kernel
        p[kernel.P_QA], p[kernel.P_QB], p[kernel.P_R] = est.q_angle, est.q_bias, est.r_angle
        p[kernel.P_YQA], p[kernel.P_YQB], p[kernel.P_YR] = (est.yaw_q_angle, est.yaw_q_bias,
                                                           est.yaw_r_angle)
        p[kernel.P_DT] = float(dt)
        p[kernel.P_RW], p[kernel.P_D] = float(wheel_radius), float(track_width)
        p[kernel.P_RPC] = 2.0 * math.pi / float(counts_per_rev)
        p[kernel.P_ALPHA] = float(dt) / (float(est.speed_tau) + float(dt))
        p[kernel.P_COMP] = 1.0 if comp else 0.0
        p[kernel.P_W2], p[kernel.P_2W] = w * w, 2.0 * w  # critically damped: 2ζω, ζ = 1
        p[kernel.P_G], p[kernel.P_H] = float(gravity), float(imu_height)
        p[kernel.P_WARM] = float(warmup)
        p[kernel.P_YAW] = 1.0 if ykf is not None else 0.0
        p[kernel.P_UA] = wu / (1.0 + wu)  # 0 = off
        p[kernel.P_ANCH] = self.ANCHOR_TAU
        st = [0.0] * kernel.ST_SIZE
        st[kernel.KF_PITCH:kernel.KF_PITCH + 8] = kf.state()
        if ykf is not None:
            st[kernel.KF_YAW:kernel.KF_YAW + 8] = ykf.state()
        st[kernel.O_X:kernel.O_FIRST + 1] = odo.state()
        st[kernel.E_THG] = float(est.theta0)  # gyro integral θ_g at the next sample [rad]
        st[kernel.E_XFIRST] = st[kernel.E_YFIRST] = st[kernel.E_UFIRST] = 1.0
        st[kernel.E_INIT] = 1.0 if est.init_from_accel else 0.0
        self._kf, self._odo, self._yaw_kf = kf, odo, ykf
        self.compiled = bool(compiled)
        self._fns = kernel.KERNEL.functions(self.compiled)
        if self.compiled:  # numba takes float64 arrays; CPython runs fastest on floats
            import numpy as np

            self._p: Any = np.array(p, dtype=float)
            self._st: Any = np.array(st, dtype=float)
            update = self._fns.estimator_update
            if not update.signatures:  # load it now, not at the first sample (a pure call)
                update(self._st.copy(), self._p, 0.0, 0.0, 0.0, 9.81, 0, 0)
        else:
            self._p, self._st = tuple(p), st

    @property
    def kalman(self) -> TiltKalman:
        """The pitch filter as it stands now (a snapshot of the state vector)."""
        self._kf.load(self._st[kernel.KF_PITCH:kernel.KF_PITCH + 8])
        return self._kf

    @property
    def odometry(self) -> WheelOdometry:
        """The odometry as it stands now (a snapshot of the state vector)."""
        self._odo.load(self._st[kernel.O_X:kernel.O_FIRST + 1])
        return self._odo

    @property
    def yaw_kalman(self) -> TiltKalman | None:
        """The [ψ, b_z] filter (None with yaw_gyro off); `.bias` is the z-bias estimate
        (a snapshot of the state vector)."""
        if self._yaw_kf is not None:
            self._yaw_kf.load(self._st[kernel.KF_YAW:kernel.KF_YAW + 8])
        return self._yaw_kf

    def update(self, gyro: Vector3, accel: Vector3, count_L: int,
               count_R: int) -> StateEstimate:
        """Estimate at t_k from gyro (3,) [rad/s], accel (3,) [m/s²] and the counts
        (twipr_estimation.kernel's `estimator_update`, compiled or as written)."""
        return StateEstimate(*self._fns.estimator_update(
            self._st, self._p, float(gyro[1]), float(gyro[2]), float(accel[0]),
            float(accel[2]), int(count_L), int(count_R)))


def make_state_estimator(params: TwiprParams,
                         est: EstimationParams | Mapping[str, Any] | None, dt: float, *,
                         model: RobotPhysics | None = None, compiled: bool = True
                         ) -> StateEstimator:
    """The estimator as the estimator node and the ROS-free runner build it.

    params: its sensors section (encoder_counts_per_rev, imu_height), and its robot
    section (r, d, g) when no model is given; est: the `estimation` section
    (EstimationParams or its nested mapping, None = defaults); dt: IMU/encoder sample
    period [s] (2.5 ms in the graph); model: the controller's model
    (twipr_sim.model.ModelParams: r, d, g as the estimator assumes them; the node and
    the runner pass it, so a wrong wheel radius in `robot` only is unknown here too);
    compiled: run twipr_estimation.kernel compiled by numba (default) or as written.
    """
    if not isinstance(est, EstimationParams):
        est = EstimationParams.from_mapping(est)
    robot = params.robot if model is None else model
    sensors = params.sensors
    return StateEstimator(robot.wheel_radius, robot.track_width,
                          sensors.encoder_counts_per_rev, dt, est, robot.gravity,
                          sensors.imu_height, compiled=compiled)
