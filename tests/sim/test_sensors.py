"""twipr_sim.sensors: noise statistics, bias drift, quantisation, encoders, reproducibility."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twipr_sim.params import STANDARD_GRAVITY, RobotParams, SensorParams, TwiprParams
from twipr_sim.plant import TwiprPlant
from twipr_sim.sensors import Ina219, QuadratureEncoder, SensorSuite

DPS = math.pi / 180.0  # [rad/s per deg/s]
QUIET = SensorParams(gyro_bias_std=0.0, gyro_bias_walk=0.0, accel_bias_std=0.0)


def _imu_samples(suite: SensorSuite, plant: TwiprPlant, n: int, period: float = 2.5e-3
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n IMU samples of a plant held at its state, the clock advancing by `period` [s]."""
    state = plant.state
    gyro, accel, bias = [], [], []
    for k in range(n):
        plant.reset(state, t=k * period)  # the real plant, time moved on, state unchanged
        g, a = suite.imu(plant)
        gyro.append(g)
        accel.append(a)
        bias.append(suite.mpu.gyro_bias)
    return np.array(gyro), np.array(accel), np.array(bias)


def test_gyro_and_accel_white_noise_have_the_datasheet_std() -> None:
    suite = SensorSuite(QUIET, seed=1)
    gyro, accel, _ = _imu_samples(suite, TwiprPlant(TwiprParams()), 6000)
    # density * sqrt(400 Hz / 2): 0.005 deg/s/√Hz -> 0.0707 deg/s; 400 ug/√Hz -> 5.66 mg
    assert gyro.std(axis=0) == pytest.approx([0.005 * math.sqrt(200) * DPS] * 3, rel=0.05)
    assert accel.std(axis=0) == pytest.approx(
        [400e-6 * math.sqrt(200) * STANDARD_GRAVITY] * 3, rel=0.05)
    assert np.abs(gyro.mean(axis=0)).max() < 5e-5
    assert accel.mean(axis=0) == pytest.approx([0.0, 0.0, 9.81], abs=2e-3)


def test_gyro_bias_starts_random_and_drifts_as_a_random_walk() -> None:
    p = SensorParams(gyro_bias_std=0.01, gyro_bias_walk=2e-4)
    # initial bias: std over many seeds
    b0 = np.array([SensorSuite(p, seed=s).mpu.gyro_bias for s in range(400)])
    assert b0.std() == pytest.approx(0.01, rel=0.1)
    suite = SensorSuite(p, seed=3)
    gyro, _, bias = _imu_samples(suite, TwiprPlant(TwiprParams()), 4000)
    steps = np.diff(bias, axis=0)  # 2.5 ms apart: std = walk * sqrt(2.5 ms)
    assert steps.std() == pytest.approx(2e-4 * math.sqrt(2.5e-3), rel=0.05)
    assert np.abs(bias[-1] - bias[0]).max() > 0.0
    # the reading follows the drifting bias (upright at rest: true rate 0)
    assert (gyro - bias).std(axis=0) == pytest.approx([0.005 * math.sqrt(200) * DPS] * 3,
                                                       rel=0.1)


def test_imu_reads_the_motion_of_the_body() -> None:
    suite = SensorSuite(dataclasses.replace(QUIET, noise_enabled=False), seed=0)
    plant = TwiprPlant(TwiprParams(), state0=[0, 0.2, 0, 0, 0.5, 1.0])
    gyro, accel = suite.imu(plant)
    lsb = DPS / 131.0
    assert gyro == pytest.approx([-1.0 * math.sin(0.2), 0.5, 1.0 * math.cos(0.2)], abs=lsb / 2)
    f = plant.accel_body(0.10)  # IMU 0.1 m above the axle
    assert accel == pytest.approx(f, abs=STANDARD_GRAVITY / 16384 / 2 + 1e-12)


def test_imu_quantisation_and_saturation() -> None:
    suite = SensorSuite(SensorParams(), seed=5)
    plant = TwiprPlant(TwiprParams(), state0=[0, 0.1, 0, 0, 0.3, 0])
    gyro, accel = suite.imu(plant)
    g_lsb, a_lsb = DPS / 131.0, STANDARD_GRAVITY / 16384.0
    assert np.allclose(gyro / g_lsb, np.round(gyro / g_lsb), atol=1e-6)
    assert np.allclose(accel / a_lsb, np.round(accel / a_lsb), atol=1e-6)
    # 10 rad/s = 573 deg/s is beyond ±250 deg/s: the int16 code saturates
    quiet = SensorSuite(dataclasses.replace(QUIET, noise_enabled=False), seed=0)
    fast = TwiprPlant(TwiprParams(), state0=[0, 0, 0, 0, 10.0, -10.0])
    g, _ = quiet.imu(fast)
    assert g[1] == pytest.approx(32767 * g_lsb) and g[2] == pytest.approx(-32768 * g_lsb)
    # a rate of 7.6 LSB reads 8 LSB
    slow = TwiprPlant(TwiprParams(), state0=[0, 0, 0, 0, 7.6 * g_lsb, 0])
    assert quiet.imu(slow)[0][1] == pytest.approx(8 * g_lsb, rel=1e-12)


def test_encoder_counts_are_integers_1768_per_revolution() -> None:
    enc = QuadratureEncoder()
    step = 2 * math.pi / 1768
    assert enc.counts(0.5 * step) == 0 and enc.counts(-0.5 * step) == -1  # floor
    rng = np.random.default_rng(0)
    for n in rng.integers(-5000, 5000, 50):
        angle = (int(n) + 0.5) * step
        c = enc.counts(angle)
        assert isinstance(c, int) and c == n
        assert enc.counts(angle + 2 * math.pi) - c == 1768
    # via the plant: wheel angle relative to the body
    suite = SensorSuite(SensorParams(), seed=0)
    r = RobotParams()
    plant = TwiprPlant(r, state0=[0.05, 0.1, 0.2, 0, 0, 0])
    cl, cr = suite.encoders(plant)
    assert (cl, cr) == (math.floor(((0.05 - 0.2 * 0.08) / 0.033 - 0.1) * 1768 / (2 * math.pi)),
                        math.floor(((0.05 + 0.2 * 0.08) / 0.033 - 0.1) * 1768 / (2 * math.pi)))
    assert isinstance(cl, int) and isinstance(cr, int)


def test_current_sensor_noise_quantisation_and_range() -> None:
    p = SensorParams()
    ina = Ina219(p, np.random.default_rng(0))
    samples = np.array([ina.sample(0.5) for _ in range(8000)])
    assert samples.std() == pytest.approx(1e-3, rel=0.05)
    assert samples.mean() == pytest.approx(0.5, abs=5e-5)
    codes = samples / 1e-4
    assert np.allclose(codes, np.round(codes), atol=1e-6)  # 0.1 mA LSB
    assert ina.sample(10.0) == pytest.approx(3.2) and ina.sample(-10.0) == pytest.approx(-3.2)
    exact = Ina219(dataclasses.replace(p, noise_enabled=False), np.random.default_rng(0))
    assert exact.sample(0.123456) == pytest.approx(0.1235, abs=1e-12)


def test_suite_currents_from_the_plant() -> None:
    p = TwiprParams(robot=RobotParams(body_mass=1e4, wheel_mass=1e4))
    plant = TwiprPlant(p)
    for _ in range(20):
        plant.step(6.0, -6.0)
    suite = SensorSuite(p)
    iL = np.array([suite.currents(plant) for _ in range(2000)])
    true = plant.true_currents()
    assert iL.mean(axis=0) == pytest.approx(true, abs=1e-4)
    assert iL.std(axis=0) == pytest.approx([1e-3, 1e-3], rel=0.1)
    assert abs(np.corrcoef(iL.T)[0, 1]) < 0.1  # independent noise sources


def _record(seed: int, pattern: int) -> tuple[list[float], list[float]]:
    """IMU and current readings of a moving plant; `pattern` extra current reads per step."""
    p = TwiprParams(seed=seed)
    plant = TwiprPlant(p, state0=[0, 0.05, 0, 0, 0, 0.5])
    suite = SensorSuite(p)
    imu_out: list[float] = []
    cur_out: list[float] = []
    for k in range(300):
        if k % 10 == 0:
            g, a = suite.imu(plant)
            imu_out += [*g, *a]
        for _ in range(pattern):
            cur_out += suite.currents(plant)
        plant.step(0.5, 0.3)
    return imu_out, cur_out


def test_same_seed_is_bit_for_bit_reproducible_and_streams_are_independent() -> None:
    a_imu, a_cur = _record(42, 1)
    b_imu, b_cur = _record(42, 1)
    assert a_imu == b_imu and a_cur == b_cur  # exact float equality
    c_imu, c_cur = _record(43, 1)
    assert c_imu != a_imu and c_cur != a_cur
    # reading the current sensors twice as often does not shift the IMU noise
    d_imu, _ = _record(42, 2)
    assert d_imu == a_imu


@pytest.mark.parametrize("delay", [0.0, 1.9e-3], ids=["no-filter", "filter-delay"])
def test_compiled_imu_equals_python_bit_for_bit(delay) -> None:
    """The MPU6050 through twipr_sim.kernel.imu_sample compiled and as written: the same
    readings and counts, while the robot drives and turns (bias walk and noise on)."""
    p = TwiprParams()
    p = dataclasses.replace(p, sensors=dataclasses.replace(
        p.sensors, gyro_filter_delay=delay, gyro_bias_walk=2e-4))
    runs = []
    for compiled in (True, False):
        plant = TwiprPlant(p, compiled=compiled)
        suite = SensorSuite(p, seed=4)
        out = []
        for k in range(60):
            for _ in range(10):
                plant.step(2.0 if k < 30 else -1.0, 1.5)
            g, a = suite.imu(plant)
            out.append((g.tolist(), a.tolist(), suite.encoders(plant)))
        runs.append(out)
    assert runs[0] == runs[1]


def test_imu_on_a_nan_state_raises_compiled_as_in_python() -> None:
    for compiled in (True, False):
        plant = TwiprPlant(TwiprParams(), compiled=compiled)
        plant.advance([0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0)
        with pytest.raises(ValueError, match="NaN"):
            SensorSuite(TwiprParams(), seed=0).imu(plant)


def test_a_noise_stream_gives_the_same_values_by_take_next_and_restore() -> None:
    """`_Normals.take` (arrays, its last block kept as an array) and `next` (a list) in any
    interleaving give one stream's values in order, also across the 4096-value blocks and
    after `restore` puts the stream back to a `mark`."""
    from twipr_sim.sensors import _Normals

    rng = np.random.default_rng(5)
    for trial in range(40):
        a, b = (_Normals(np.random.default_rng(trial)) for _ in range(2))
        for op, n in zip(rng.integers(0, 3, 10), rng.integers(0, 9000, 10), strict=True):
            n = int(n) if op != 1 else int(n) % 50
            if op == 2:  # take, put back, take again
                mark = a.mark()
                first = a.take(n)
                a.restore(mark)
                assert np.array_equal(first, a.take(n))
            got = a.take(n) if op == 0 else (np.array([a.next() for _ in range(n)])
                                             if op == 1 else None)
            want = np.array([b.next() for _ in range(n)])
            if got is not None:
                assert np.array_equal(got, want), trial
        assert a.next() == b.next()
    whole = _Normals(np.random.default_rng(0))
    assert np.array_equal(whole.take(4096), np.random.default_rng(0).standard_normal(4096))
    assert whole.next() == np.random.default_rng(0).standard_normal(8192)[4096]
