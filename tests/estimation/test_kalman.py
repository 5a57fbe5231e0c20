"""Tilt Kalman filter (paper eq. 7-12): noise rejection, bias tracking, closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_estimation.kalman import KalmanError, TiltKalman, accel_tilt

DT = 2.5e-3  # [s]
G = 9.81  # [m/s²]
H_IMU = 0.08  # IMU height above the axle [m]
SIGMA_GYRO = 1.2e-3  # MPU6050 gyro white noise at 400 Hz [rad/s] (0.005 °/s/√Hz)
SIGMA_ACC = 0.055  # MPU6050 accelerometer white noise at 400 Hz [m/s²] (400 µg/√Hz)
FILTER = {"q_angle": 1e-9, "q_bias": 1e-9, "r_angle": 1e-2}  # defaults of twipr.yaml


def test_accel_tilt_sign_and_value():
    for th in (-0.3, -0.05, 0.0, 0.1, 0.5):
        f = (-G * math.sin(th), 0.0, G * math.cos(th))  # specific force, body frame, at rest
        assert accel_tilt(*f) == pytest.approx(th, abs=1e-12)
        assert accel_tilt(f) == pytest.approx(th, abs=1e-12)
    # leaning forward (θ > 0): gravity pulls along −x in the body frame
    assert accel_tilt(-1.0, 0.0, 9.7) > 0.0


def test_one_step_matches_paper_equations():
    # eq. (9)-(12) by hand with numpy matrices
    kf = TiltKalman(DT, 1e-5, 1e-6, 4e-3, theta0=0.01, bias0=0.002, p0=(2e-3, 3e-4))
    A = np.array([[1.0, -DT], [0.0, 1.0]])
    B = np.array([DT, 0.0])
    C = np.array([[1.0, 0.0]])
    Q = np.diag([1e-5, 1e-6])
    z, P = np.array([0.01, 0.002]), np.diag([2e-3, 3e-4])
    for gyro, angle in [(0.3, 0.02), (-0.1, 0.015), (0.05, -0.01)]:
        K = P @ C.T / (C @ P @ C.T + 4e-3)
        z = z + (K * (angle - C @ z)).ravel()
        P = (np.eye(2) - K @ C) @ P
        theta = kf.update(gyro, angle)
        assert theta == pytest.approx(z[0], abs=1e-15)
        assert kf.bias == pytest.approx(z[1], abs=1e-15)
        assert kf.rate == pytest.approx(gyro - z[1], abs=1e-15)
        z = A @ z + B * gyro
        P = A @ P @ A.T + Q
        assert np.allclose(kf.covariance, (P[0, 0], P[0, 1], P[1, 1]), rtol=1e-12, atol=0)


def _moving_run(seed: int, bias: float, duration: float = 20.0):
    """Pitch oscillation ±3° with the quasi-static acceleration that goes with it."""
    rng = np.random.default_rng(seed)
    n = int(duration / DT)
    t = np.arange(n) * DT
    w1, w2 = 2 * np.pi * 0.4, 2 * np.pi * 1.3  # [rad/s]
    th = math.radians(3) * (0.6 * np.sin(w1 * t) + 0.4 * np.sin(w2 * t + 1))
    thd = np.gradient(th, DT)
    thdd = np.gradient(thd, DT)
    a = th / 0.154  # forward acceleration that holds this pitch [m/s²] (REFERENCE §7)
    gyro = thd + bias + SIGMA_GYRO * rng.standard_normal(n)
    fx = a * np.cos(th) - G * np.sin(th) + H_IMU * thdd + SIGMA_ACC * rng.standard_normal(n)
    fz = a * np.sin(th) + G * np.cos(th) - H_IMU * thd**2 + SIGMA_ACC * rng.standard_normal(n)
    return th, gyro, fx, fz


def test_kalman_beats_raw_accelerometer():
    th, gyro, fx, fz = _moving_run(seed=3, bias=0.01)
    kf = TiltKalman(DT, **FILTER)
    raw = np.array([accel_tilt(x, 0.0, z) for x, z in zip(fx, fz, strict=True)])
    est = np.array([kf.update(w, a) for w, a in zip(gyro, raw, strict=True)])
    half = len(th) // 2  # after the start-up transient
    rms_raw = math.degrees(float(np.sqrt(np.mean((raw[half:] - th[half:]) ** 2))))
    rms_kf = math.degrees(float(np.sqrt(np.mean((est[half:] - th[half:]) ** 2))))
    print(f"\ntilt RMS error: raw accelerometer {rms_raw:.3f} deg, Kalman {rms_kf:.3f} deg")
    assert rms_raw > 0.5  # the motion makes the accelerometer angle wrong by ~0.85°
    assert rms_kf < 0.4 * rms_raw


def test_tracks_constant_gyro_bias():
    rng = np.random.default_rng(4)
    bias = 0.02  # [rad/s] (1.15 °/s, a typical uncalibrated MPU6050 offset)
    kf = TiltKalman(DT, **FILTER)
    n = int(10.0 / DT)
    b = np.empty(n)
    for k in range(n):
        kf.update(bias + SIGMA_GYRO * rng.standard_normal(),
                  accel_tilt(SIGMA_ACC * rng.standard_normal(), 0.0,
                             G + SIGMA_ACC * rng.standard_normal()))
        b[k] = kf.bias
    outside = np.flatnonzero(np.abs(b - bias) > 0.1 * bias)
    t_conv = (outside[-1] + 1) * DT
    print(f"\nbias within 10 % after {t_conv:.2f} s, final {kf.bias:.5f} rad/s, "
          f"theta {math.degrees(kf.theta):.3f} deg")
    assert t_conv < 5.0
    assert kf.bias == pytest.approx(bias, rel=0.05)
    assert abs(kf.theta) < math.radians(0.2)


@pytest.mark.parametrize("kw", [{"dt": 0.0}, {"r_angle": 0.0}, {"q_bias": -1.0},
                                {"q_angle": math.inf}, {"p0": (-1.0, 0.0)}])
def test_bad_parameters(kw):
    args = {"dt": DT, **FILTER} | kw
    with pytest.raises(KalmanError):
        TiltKalman(**args)
