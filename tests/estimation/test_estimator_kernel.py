"""The estimator's kernel (twipr_estimation.kernel): compiled by numba and run as written
by CPython, the same estimate bit for bit, on every branch of the estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_estimation.kalman import TiltKalman
from twipr_estimation.odometry import EstimationParams, StateEstimator

R, D, N_C, DT, G, H = 0.033, 0.2, 1768, 2.5e-3, 9.81, 0.1


def samples(n: int, seed: int):
    """Noisy IMU samples and counts of a robot that leans and drives (a turn too)."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        gyro = 0.05 * rng.standard_normal(3) + (0.0, 0.02, 0.3 if k > n // 2 else 0.0)
        accel = np.array([0.3, 0.0, G]) + 0.1 * rng.standard_normal(3)
        yield gyro, accel, int(1.3 * k) + int(rng.integers(0, 3)), int(1.1 * k)


@pytest.mark.parametrize("est", [
    EstimationParams(),
    EstimationParams(yaw_gyro=False, speed_accel_hz=0.0),
    EstimationParams(accel_comp_hz=0.0, init_from_accel=False, speed_tau=0.01, theta0=0.01),
], ids=["default", "paper-rates", "no-compensation"])
def test_compiled_estimator_equals_python_bit_for_bit(est):
    python = StateEstimator(R, D, N_C, DT, est, G, H, compiled=False)
    numba = StateEstimator(R, D, N_C, DT, est, G, H, compiled=True)
    for k, (gyro, accel, c_l, c_r) in enumerate(samples(400, 3)):
        assert python.update(gyro, accel, c_l, c_r) == numba.update(gyro, accel, c_l, c_r), k
    assert python.kalman.state() == numba.kalman.state()
    assert python.odometry.state() == numba.odometry.state()


def test_the_filter_objects_run_the_kernels_text():
    """TiltKalman on its own (the kernel's `kalman_cycle`) is the estimator's pitch filter
    when the measurement is the raw tilt: no compensation, no start from the accelerometer."""
    est = EstimationParams(accel_comp_hz=0.0, init_from_accel=False)
    numba = StateEstimator(R, D, N_C, DT, est, G, H, compiled=True)
    kf = TiltKalman(DT, est.q_angle, est.q_bias, est.r_angle, est.theta0, est.bias0,
                    (est.p0_angle, est.p0_bias))
    for gyro, accel, c_l, c_r in samples(50, 4):
        theta = kf.update(float(gyro[1]), math.atan2(-float(accel[0]), float(accel[2])))
        assert numba.update(gyro, accel, c_l, c_r).pitch == theta
