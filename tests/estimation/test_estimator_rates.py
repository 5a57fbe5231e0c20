"""Gyro yaw rate and complementary forward speed of StateEstimator (beyond the paper).

The paper's ψ̇ and ẋ are encoder count differences: one count per 2.5 ms is 0.29 rad/s of
ψ̇ (one wheel) and 2.35 cm/s of ẋ, i.e. 0.19 A and 0.05 A through the LQR gains. The
estimator now takes ψ̇ from the gyro's z axis (bias tracked against the encoder heading)
and ẋ from the accelerometer at high frequencies (docs/estimation.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_estimation.odometry import EstimationParams, OdometryError, StateEstimator

R = 0.033  # wheel radius [m]
D = 0.16  # track width [m]
N_C = 1768  # counts per wheel revolution
DT = 2.5e-3  # [s]
G = 9.81  # [m/s²]
H = 0.1  # IMU height [m]
RAD_PER_COUNT = 2.0 * math.pi / N_C


def counts(x: float, psi: float, theta: float) -> tuple[int, int]:
    """Encoder counts (floor, as twipr_sim's encoders) of x [m], ψ [rad], θ [rad]."""
    phi_l = (x - psi * D / 2) / R - theta
    phi_r = (x + psi * D / 2) / R - theta
    return math.floor(phi_l / RAD_PER_COUNT), math.floor(phi_r / RAD_PER_COUNT)


def spin(est: StateEstimator, rate: float, theta: float, bias_z: float, seconds: float):
    """Turn on the spot at ψ̇ = rate with constant pitch θ, noise-free sensors whose gyro
    z axis has a constant bias. Returns (t, ψ̂, ψ̇̂) arrays."""
    s, c = math.sin(theta), math.cos(theta)
    accel = (-G * s, 0.0, G * c)  # at rest in pitch: the specific force is gravity's
    gyro = (-rate * s, 0.0, rate * c + bias_z)  # body ω = (−ψ̇ sinθ, θ̇, ψ̇ cosθ) + bias
    n = round(seconds / DT)
    t = np.arange(n) * DT
    psi = np.empty(n)
    psi_dot = np.empty(n)
    for k in range(n):
        e = est.update(gyro, accel, *counts(0.0, rate * t[k], theta))
        psi[k], psi_dot[k] = e.yaw, e.yaw_rate
    return t, psi, psi_dot


def test_yaw_rate_from_gyro_converges_to_the_true_rate_without_quantisation_steps():
    rate, theta, bias_z = 1.0, 0.05, 0.02  # [rad/s, rad, rad/s]
    est = StateEstimator(R, D, N_C, DT, EstimationParams(), G, H)
    t, psi, psi_dot = spin(est, rate, theta, bias_z, 8.0)
    late = t >= 3.0
    assert np.max(np.abs(psi_dot[late] - rate)) < 1e-3
    assert np.max(np.abs(psi[late] - rate * t[late])) < 2e-3  # heading tracks the encoders
    # the bias of ψ̇ = ω_z/cos θ is b_z/cos θ
    assert est.yaw_kalman.bias == pytest.approx(bias_z / math.cos(theta), abs=1e-3)
    # no count steps: successive ψ̇ differences stay far below one count (0.29 rad/s)
    assert np.max(np.abs(np.diff(psi_dot[t >= 0.5]))) < 1e-3

    # the paper's estimate (encoder differences) steps by a count every few samples
    raw = StateEstimator(R, D, N_C, DT, EstimationParams(yaw_gyro=False), G, H)
    _, _, raw_dot = spin(raw, rate, theta, bias_z, 1.0)
    quantum = R * RAD_PER_COUNT / DT / D  # one count of one wheel [rad/s]
    assert np.max(np.abs(np.diff(raw_dot[1:]))) > 0.9 * quantum


def test_forward_speed_follows_a_constant_acceleration_without_quantisation_steps():
    """At rest for 0.5 s (the estimator starts at rest), then a constant acceleration;
    kinematic: upright body, the accelerometer reads (a, 0, g)."""
    a, t0 = 0.3, 0.5  # [m/s², s]
    est = StateEstimator(R, D, N_C, DT, EstimationParams(), G, H)
    n = round(3.0 / DT)
    t = np.arange(n) * DT
    x_dot = np.empty(n)
    v = a * np.maximum(t - t0, 0.0)
    for k in range(n):
        acc = a if t[k] >= t0 else 0.0
        x = 0.5 * a * max(t[k] - t0, 0.0) ** 2
        x_dot[k] = est.update((0.0, 0.0, 0.0), (acc, 0.0, G), *counts(x, 0.0, 0.0)).x_dot
    assert np.max(np.abs(x_dot - v)) < 3e-3  # [m/s]
    assert np.max(np.abs(np.diff(x_dot))) < 3e-3  # one count is 23.5 mm/s of ẋ
    late = t >= t0 + 1.0
    assert np.max(np.abs(x_dot[late] - v[late])) < 1.5e-3


def test_rate_parameters_are_checked():
    with pytest.raises(OdometryError):
        StateEstimator(R, D, N_C, DT, EstimationParams(speed_accel_hz=-1.0))
    with pytest.raises(OdometryError):
        StateEstimator(R, D, N_C, DT, EstimationParams(speed_accel_hz=100.0))
    with pytest.raises(OdometryError):
        EstimationParams.from_mapping({"yaw_gyro": 1})
    assert EstimationParams.from_mapping({"yaw_gyro": False}).yaw_gyro is False


def _setpoint_stats(config=None):
    from twipr_bringup.offline.runner import ClosedLoop

    log = ClosedLoop(pi="robust", seed=0, config=config).run(goal=(1.0, 0.0, 0.0),
                                                             duration=5.0)
    d = np.diff(log.setpoints, axis=0)
    track = log.current_true - log.current_ref
    return log, int(np.sum(np.abs(d) >= 0.05)), float(np.sqrt(np.mean(d ** 2))), \
        float(np.max(np.abs(track)))


def test_closed_loop_setpoints_are_no_longer_spiky():
    """Seeds 0-9, 1 m move: with encoder differences 2010-2090 setpoint steps ≥ 50 mA
    (both wheels), RMS step 0.15-0.17 A, tracking error max 0.43-0.55 A; with the gyro
    yaw rate and the complementary ẋ: 0 steps, RMS 2 mA, max 10-53 mA."""
    from twipr_bringup.graph import DEFAULT_PARAMS_FILE
    from twipr_msgs_py.params.file import read_params_file

    log, n_big, rms, track_max = _setpoint_stats()
    assert n_big <= 20 and rms < 0.01 and track_max < 0.15
    est, st = log.estimate, log.state
    assert np.sqrt(np.mean((est[:, 6] - st[:, 5]) ** 2)) < 0.01  # ψ̇ [rad/s]
    assert np.sqrt(np.mean((est[:, 4] - st[:, 3]) ** 2)) < 0.005  # ẋ [m/s]
    m = log.metrics()
    assert m["reach_time_s"] is not None and m["reach_time_s"] <= 3.7
    assert max(-m["pitch_min_deg"], m["pitch_max_deg"]) <= 2.8
    assert max(-m["yaw_min_deg"], m["yaw_max_deg"]) <= 0.3

    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    cfg["estimation"] = {**cfg["estimation"], "yaw_gyro": False, "speed_accel_hz": 0.0}
    _, n_paper, rms_paper, _ = _setpoint_stats(cfg)
    assert n_paper > 1000 and rms_paper > 0.1  # the paper's encoder differences
