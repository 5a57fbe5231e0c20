"""The ROS-free closed loop (paper Sec. 5) and the run metrics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twipr_bringup.metrics import (
    METRIC_KEYS,
    PAPER_BAR,
    MetricsError,
    check_bar,
    run_metrics,
    saturation_fraction,
)
from twipr_bringup.offline.runner import ClosedLoop, RunnerError


def _fmt(m: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in m.items())


# --- metrics on closed-form trajectories ------------------------------------------------

def test_metrics_reach_time_is_last_entry_into_tolerance():
    t = np.arange(0.0, 5.0, 0.01)
    X = np.clip(t / 3.0, 0.0, 1.0)  # reaches 1 m at 3 s
    X[(t > 3.5) & (t < 3.6)] = 0.95  # leaves the 2 cm band once
    m = run_metrics(t, X, 0 * t, 0 * t, np.radians(2.0) * np.sin(t), (1.0, 0.0, 0.0))
    assert tuple(m) == METRIC_KEYS
    assert m["reach_time_s"] == pytest.approx(3.6, abs=1e-9)
    assert m["final_position_error_m"] == pytest.approx(0.0)
    assert m["pitch_max_deg"] == pytest.approx(2.0, abs=1e-3)
    assert m["fallen"] is False
    # counted from the goal's arrival
    assert run_metrics(t, X, 0 * t, 0 * t, 0 * t, (1.0, 0.0, 0.0), t_goal=1.0)[
        "reach_time_s"] == pytest.approx(2.6, abs=1e-9)


def test_metrics_yaw_wraps_and_fall():
    t = np.linspace(0.0, 1.0, 101)
    yaw = np.linspace(0.0, math.radians(359.5), 101)  # ends 0.5° short of a full turn
    yaw_wrapped = (yaw + math.pi) % (2 * math.pi) - math.pi
    m = run_metrics(t, 0 * t, 0 * t, yaw_wrapped, 0 * t, (0.0, 0.0, 0.0))
    assert m["final_yaw_error_deg"] == pytest.approx(0.5, abs=1e-9)
    assert m["yaw_max_deg"] == pytest.approx(359.5, abs=1e-9)  # unwrapped
    assert m["reach_time_s"] == pytest.approx(1.0)
    pitch = np.where(t > 0.5, math.radians(80.0), 0.0)
    m = run_metrics(t, 0 * t, 0 * t, 0 * t, pitch, (0.0, 0.0, 0.0))
    assert m["fallen"] is True and m["reach_time_s"] is None


def test_metrics_bad_input():
    with pytest.raises(MetricsError):
        run_metrics([], [], [], [], [], (0, 0, 0))
    with pytest.raises(MetricsError):
        run_metrics([0, 1], [0], [0, 0], [0, 0], [0, 0], (0, 0, 0))
    with pytest.raises(MetricsError):
        run_metrics([0], [0], [0], [0], [0], (math.nan, 0, 0))
    assert saturation_fraction([11.1, -11.1, 0.0, 5.0], 11.1) == 0.5


# --- the closed loop --------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_runs():
    """The paper's 1 m move with each current-loop design (seed 0)."""
    return {pi: ClosedLoop(pi=pi, seed=0).run(goal=(1.0, 0.0, 0.0), duration=5.0)
            for pi in ("robust", "mo", "ga")}


def test_paper_sec5_move_headline(paper_runs):
    log = paper_runs["robust"]
    m = log.metrics()
    est_err = np.degrees(np.sqrt(np.mean((log.estimate[:, 3] - log.state[:, 1]) ** 2)))
    print(f"\nSec. 5 move, robust PI: {_fmt(m)}; pitch-estimate RMS error {est_err:.3f} deg")
    assert check_bar(m) == []  # the paper's bar: 2 cm by 3.6 s, |pitch| 3°, |yaw| 0.3°
    assert m["pitch_max_deg"] > 1.5  # it really moved with the shaped reference
    assert est_err < 0.5


def test_three_pi_designs_balance_and_move(paper_runs):
    for pi, log in paper_runs.items():
        m = log.metrics()
        track = float(np.sqrt(np.mean((log.current_ref - log.current_true) ** 2)))
        print(f"\n{pi}: {_fmt(m)}; current tracking RMS {track * 1e3:.1f} mA")
        assert m["fallen"] is False
        assert m["reach_time_s"] is not None and m["reach_time_s"] <= PAPER_BAR.reach_time_s
        assert max(-m["pitch_min_deg"], m["pitch_max_deg"]) <= PAPER_BAR.pitch_abs_deg
        assert track < 0.15


def test_log_shapes_and_latency(paper_runs):
    log = paper_runs["robust"]
    n = log.t.size
    assert n == 2000 and log.t_fast.size == 20000
    assert log.state.shape == (n, 10) and log.estimate.shape == (n, 7)
    assert log.reference.shape == (n, 6) and log.setpoints.shape == (n, 2)
    assert log.current_meas.shape == (20000, 2) and log.voltage.shape == (20000, 2)
    # the setpoint computed at t_k acts from step k+1 (one current-loop sample later)
    fast = log.current_ref
    assert np.array_equal(fast[1::10][: n], log.setpoints)
    assert np.array_equal(fast[0], [0.0, 0.0])
    assert np.array_equal(fast[10], log.setpoints[0])  # held for steps 1 … 10


def test_deterministic_for_a_seed():
    a = ClosedLoop(seed=7).run(duration=0.5)
    b = ClosedLoop(seed=7).run(duration=0.5)
    c = ClosedLoop(seed=8).run(duration=0.5)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.voltage, b.voltage)
    assert not np.array_equal(a.state, c.state)


def test_turn_goal():
    log = ClosedLoop(seed=0).run(goal=(0.5, 0.5, math.radians(90.0)), duration=7.0)
    m = log.metrics()
    print(f"\nturn goal (0.5, 0.5, 90 deg): {_fmt(m)}")
    assert m["fallen"] is False
    assert m["final_position_error_m"] <= 0.03
    assert m["final_yaw_error_deg"] <= 2.0
    assert m["reach_time_s"] is not None


@pytest.mark.parametrize("kw", [{"goal": (math.nan, 0.0, 0.0)}, {"duration": -1.0},
                                {"goal": (1.0, 0.0)}])
def test_bad_run_input(kw):
    with pytest.raises(RunnerError):
        ClosedLoop(seed=0).run(**kw)


def test_unknown_pi():
    with pytest.raises(RunnerError, match="pid"):
        ClosedLoop(pi="pid")


@pytest.mark.parametrize("seed", [2, 4, 8])
def test_pitch_bar_holds_from_the_start(seed):
    """Seeds whose start-up was bad (2, 4: first accelerometer sample 0.6-0.9° off;
    8: 0.016 rad/s gyro bias) keep the paper's ±3° bar with margin, from t = 0 on.

    Before the lag-matched, growing-memory tilt measurement of StateEstimator the pitch
    peaked at 3.01° / 3.05° 0.2 s into seeds 2 / 4 (estimate 0.7° below the truth)."""
    log = ClosedLoop(seed=seed).run(goal=(1.0, 0.0, 0.0), duration=4.0)
    m = log.metrics()
    err = np.degrees(np.abs(log.estimate[:, 3] - log.state[:, 1]))
    print(f"\nseed {seed}: {_fmt(m)}; max pitch-estimate error after 0.1 s "
          f"{err[40:].max():.3f} deg")
    assert m["fallen"] is False
    assert max(-m["pitch_min_deg"], m["pitch_max_deg"]) <= 2.9  # plan 2.6°, 0.1° to the bar
    assert max(-m["yaw_min_deg"], m["yaw_max_deg"]) <= 0.3
    assert m["reach_time_s"] is not None and m["reach_time_s"] <= 3.7
    assert m["final_position_error_m"] <= 0.02
    assert err[40:].max() < 0.45  # the start-up error is gone within 0.1 s


# --- the fused (compiled) loop against the plain per-step Python loop --------------------

def _assert_same_log(a, b):
    for name in ("t", "state", "estimate", "reference", "feedforward", "setpoints", "t_fast",
                 "current_meas", "current_true", "current_ref", "voltage"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=True), (name, np.argwhere(x != y)[:3])
    assert a.goal == b.goal and a.t_goal == b.t_goal and a.info == b.info


@pytest.mark.parametrize("case", [
    dict(pi="robust", seed=0, goal=(1.0, 0.0, 0.0), duration=2.0, t_goal=0.0, slope=0.0,
         delay=0.5),
    # goal mid-run, duration not a whole number of LQR ticks, on a 3° slope, turning
    dict(pi="mo", seed=5, goal=(0.4, -0.3, -1.0), duration=1.23456, t_goal=0.2013,
         slope=math.radians(3.0), delay=0.0),
    dict(pi="ga", seed=9, goal=(-0.2, 0.0, 0.5), duration=0.7501, t_goal=0.0, slope=0.0,
         delay=1.5),
    dict(pi="robust", seed=2, goal=(0.5, 0.1, 0.0), duration=0.8, t_goal=0.0, slope=0.0,
         delay=1.0),
    dict(pi="robust", seed=3, goal=(0.5, 0.0, 0.0), duration=0.5, t_goal=0.1, slope=0.02,
         delay=2.25),
])
def test_fused_loop_is_bit_identical_to_the_per_step_python_loop(case):
    from dataclasses import replace

    base = ClosedLoop(seed=case["seed"])
    robot = replace(base.params.robot, floor_slope=case["slope"],
                    current_loop_delay_samples=case["delay"])
    params = replace(base.params, robot=robot)
    kw = dict(goal=case["goal"], duration=case["duration"], t_goal=case["t_goal"])
    fast = ClosedLoop(params, pi=case["pi"], seed=case["seed"]).run(**kw)
    ref = ClosedLoop(params, pi=case["pi"], seed=case["seed"], compiled=False).run(**kw)
    _assert_same_log(fast, ref)
    assert np.abs(fast.voltage).max() > 0.5  # the loops really worked


def test_compiled_loop_equals_the_cores_past_a_fall_and_resets():
    """A push topples the robot, the outer loop disarms (NaN setpoints: 0 V), a reset
    inside an LQR tick and one on a tick re-arm it: the compiled loop, split at the
    resets, is the per-step loop over the nodes' cores bit for bit (a pipelined delay of
    1.5 samples: the voltage queue and the switch inside the step both see the resets)."""
    loop = ClosedLoop()
    robot = dataclasses.replace(loop.params.robot, current_loop_delay_samples=1.5)
    params = dataclasses.replace(loop.params, robot=robot)
    kw = dict(goal=(1.0, 0.0, 0.0), duration=0.7, pushes=((0.05, 40.0, 0.05),),
              resets=(0.4013, 0.6))
    fast = ClosedLoop(params).run(**kw)
    ref = ClosedLoop(params, compiled=False).run(**kw)
    _assert_same_log(fast, ref)
    what = [e[1] for e in fast.info["events"]]
    assert what[-3:] == ["fallen", "reset", "reset"]
    assert fast.info["resets"] == [0.4015, 0.6]  # the next step boundary, as the plant
    k = np.searchsorted(fast.t, 0.4015)
    assert np.isnan(fast.setpoints[k - 1]).all() and np.isfinite(fast.setpoints[k:]).all()
    assert abs(fast.state[-1, 1]) < 0.05  # standing again [rad]


def test_ina_noise_is_the_sensors_own_stream():
    from twipr_sim.sensors import _BLOCK, SensorSuite

    a, b = SensorSuite(ClosedLoop().params.sensors, 3), SensorSuite(ClosedLoop().params.sensors, 3)
    for _ in range(17):  # a part-used buffer first
        assert a.ina_left.sample(0.1) == b.ina_left.sample(0.1)
    n = 3 * _BLOCK + 5
    drawn = a.ina_left.noise(n)  # what the runner's compiled loop draws
    assert np.array_equal(drawn, [b.ina_left._normals.next() for _ in range(n)])
    # and the sensor goes on in step afterwards
    assert [a.ina_left.sample(0.2) for _ in range(_BLOCK)] == [
        b.ina_left.sample(0.2) for _ in range(_BLOCK)]
    assert a.ina_right.noise(0).size == 0


def test_fused_pi_and_ina219_match_the_classes_at_their_limits():
    """The kernel's copies of DiscretePI.step and Ina219.sample, on inputs that saturate
    the PI (both anti-windup branches) and the INA219 range, and on half-LSB ties."""
    from twipr_control.current_pi import current_pi_for_robot
    from twipr_control.pi_design import DESIGN_NAMES
    from twipr_sim import kernel
    from twipr_sim.sensors import SensorSuite

    p = ClosedLoop().params
    rng = np.random.default_rng(12)
    for design in DESIGN_NAMES:
        pi = current_pi_for_robot(p.robot, None, p.sim.dt, design)
        kp, kits, lo, hi = pi.kernel_gains()
        integ, clipped = 0.0, 0
        for _ in range(3000):
            r, m = rng.uniform(-4.0, 4.0), rng.uniform(-4.0, 4.0) * rng.integers(0, 2)
            u_ref = pi.step(r, m)
            u, integ = kernel._pi(kp, kits, lo, hi, integ, r, m)
            assert (u, integ) == (u_ref, pi.integral), design
            clipped += abs(u) == hi
        assert clipped > 100, design
    for std in (None, 0.0):  # the sensor's own noise, and none (exact ties reach round)
        a, b = SensorSuite(p.sensors, 2), SensorSuite(p.sensors, 2)
        ina, twin = a.ina_right, b.ina_right
        if std is not None:
            ina.std = twin.std = std
        currents = np.concatenate([rng.uniform(-1.2, 1.2, 2000) * ina.range,
                                   (np.arange(-50, 50) + 0.5) * ina.lsb,
                                   [ina.range, -ina.range, 2 * ina.range, 0.0, -0.0]])
        noise = twin.noise(currents.size)
        for i, n in zip(currents, noise, strict=True):
            assert ina.sample(float(i)) == kernel._ina(float(i), twin.std, n, twin.range,
                                                      twin.lsb)


# --- the current loop's delay (robot.current_loop_delay_samples) ------------------------

def _with_delay(delay: float) -> ClosedLoop:
    from dataclasses import replace

    base = ClosedLoop(seed=0)
    robot = replace(base.params.robot, current_loop_delay_samples=delay)
    return ClosedLoop(replace(base.params, robot=robot), seed=0)


def test_default_run_uses_the_hardware_model():
    loop = ClosedLoop()
    assert loop.params.robot.current_loop_delay_samples == 0.5
    from twipr_control.current_pi import current_pi_for_robot

    pi = current_pi_for_robot(loop.params.robot, loop.pi_config, loop.ts)
    assert pi.gains.method == "delay"  # the robust PI designed for that delay


@pytest.mark.parametrize("delay", [0.0, 0.5, 1.0, 1.5])
def test_the_plant_runs_on_the_logged_voltages_shifted_by_the_delay(delay):
    """Replaying the log: the plant fed u_{k−n} (0 V before) at step k reproduces the
    run's true states and currents exactly, and the PI's voltages are those of t_k."""
    from twipr_sim.plant import TwiprPlant

    loop = _with_delay(delay)
    log = loop.run(goal=(1.0, 0.0, 0.0), duration=0.3)
    plant = TwiprPlant(loop.params)
    n = int(delay)
    assert plant.delay_steps == n
    states, currents = [], []
    for k in range(log.t_fast.size):
        if k % 10 == 0:
            states.append(plant.state)
        currents.append(plant.true_currents())
        plant.step(*(log.voltage[k - n] if k >= n else (0.0, 0.0)))
    assert np.array_equal(np.array(states), log.state)
    assert np.array_equal(np.array(currents), log.current_true)


def test_delays_differ_and_zero_is_the_ideal_loop():
    logs = {d: _with_delay(d).run(duration=0.3) for d in (0.0, 0.5, 1.0)}
    assert not np.array_equal(logs[0.0].current_true, logs[0.5].current_true)
    assert not np.array_equal(logs[0.5].current_true, logs[1.0].current_true)
    # delay 0: each voltage acts on its own step, the PI output = what the plant held
    ideal = logs[0.0]
    from twipr_sim.plant import TwiprPlant

    plant = TwiprPlant(_with_delay(0.0).params)
    for k in range(20):
        assert plant.true_currents() == tuple(ideal.current_true[k])
        plant.step(*ideal.voltage[k])


@pytest.mark.parametrize("delay", [1.0, 1.5])
def test_pipelined_model_meets_the_paper_bar(delay):
    m = _with_delay(delay).run(goal=(1.0, 0.0, 0.0), duration=5.0).metrics()
    print(f"\ndelay {delay}: {_fmt(m)}")
    assert m["fallen"] is False
    assert m["reach_time_s"] is not None and m["reach_time_s"] <= PAPER_BAR.reach_time_s
    assert max(-m["pitch_min_deg"], m["pitch_max_deg"]) <= PAPER_BAR.pitch_abs_deg
    assert m["final_position_error_m"] <= PAPER_BAR.position_tol_m
