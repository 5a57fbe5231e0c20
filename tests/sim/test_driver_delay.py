"""The current loop's delay derived per wheel from the driver's timing (twipr_sim.params
`derived_current_loop_delays`, the kernel's three ZOH segments; docs/current_loop.md):
the formula by hand, the switch instants in closed form, compiled == Python, off is off,
and impossible timing refused at the door."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_control.current_pi import current_pi_for_model
from twipr_sim import kernel
from twipr_sim.model import ModelParams
from twipr_sim.params import (
    DriverDelay,
    ParameterError,
    RobotParams,
    TwiprParams,
    derived_current_loop_delays,
    load_params,
    params_from_mapping,
)
from twipr_sim.plant import STATE_NAMES, TwiprPlant

HARDWARE = Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"
LOCKED = dict(body_mass=1e4, wheel_mass=1e4)  # a locked rotor over a few ms


def _voltages(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-13.0, 13.0, (n, 2))  # [V], saturating now and then


def test_the_derived_delay_is_the_hand_arithmetic() -> None:
    # 9-bit conversion 84 us (half of it: 42), one read 73 us, compute 5 us, PWM 20 kHz
    # (half a period: 25 us); Ts = 250 us
    d_l, d_r = derived_current_loop_delays(84e-6, 73e-6, 5e-6, 20e3)
    assert d_l == pytest.approx((42 + 73 + 5 + 25) / 250, rel=1e-12)  # 0.58
    assert d_r == pytest.approx((42 + 2 * 73 + 2 * 5 + 25) / 250, rel=1e-12)  # 0.892
    # the one owner: the robot, the PI node's section and hardware.yaml agree
    robot = RobotParams(current_loop_delay_derived=True)
    assert robot.current_loop_delays == (d_l, d_r)
    assert DriverDelay.from_mapping({"current_loop_delay_derived": True}).delays == (d_l, d_r)
    assert load_params(HARDWARE).robot.current_loop_delays == (d_l, d_r)
    # off (twipr.yaml): the fitted delay for both wheels, an explicit one too
    assert RobotParams().current_loop_delays == (0.5, 0.5)
    assert RobotParams(current_loop_delay_samples=0.3).current_loop_delays == (0.3, 0.3)
    assert load_params(DEFAULT_PARAMS_FILE).robot.current_loop_delays == (0.5, 0.5)


@pytest.mark.parametrize("pwm,first", [(20e3, 0), (3e3, 1)])
def test_each_wheel_switches_at_its_own_instant(pwm: float, first: int) -> None:
    """Locked rotor, 6 V on both motors from the first command on: each current rises
    from its own switch instant, i(kTs) = v/R (1 − e^{−(k − D)Ts/T}), D = D_L or D_R
    (at 3 kHz PWM both delays exceed one sample: the caller supplies the whole one)."""
    p = TwiprParams(robot=RobotParams(**LOCKED, current_loop_delay_derived=True,
                                      pwm_frequency=pwm))
    plant = TwiprPlant(p)
    d_l, d_r = plant.delays
    assert d_l < d_r and plant.delay_steps == first == int(d_r)
    R, T, ts = p.robot.R, p.robot.T, 0.25e-3
    cur = []
    for k in range(12):
        v = 6.0 if k >= first else 0.0
        plant.step(v, v)
        cur.append(plant.true_currents())
    k = np.arange(1, 13)
    for wheel, d in enumerate((d_l, d_r)):
        t_on = np.maximum((k - d) * ts, 0.0)
        expect = 6.0 / R * (1.0 - np.exp(-t_on / T))
        assert np.array([c[wheel] for c in cur]) == pytest.approx(expect, rel=1e-5, abs=1e-12)


def test_the_right_wheel_first_is_the_mirror_image() -> None:
    """The kernel's other order (c[SPLIT] = −1: the right wheel's voltage first) gives the
    left-first currents with the wheels swapped (a symmetric, locked robot)."""
    plant = TwiprPlant(TwiprParams(robot=RobotParams(**LOCKED, current_loop_delay_derived=True)),
                       compiled=False)
    c, sloped, lawson, n = plant.kernel_config()
    assert c[kernel.SPLIT] == 1.0
    left_first = tuple(float(v) for v in c)
    right_first = tuple(-1.0 if i == kernel.SPLIT else v for i, v in enumerate(left_first))
    s0 = (0.0,) * 6 + (0.2, -0.1, 0.0, 0.0) + (0.0,) * 8  # no backlash, no slip
    mirror = (0.0,) * 6 + (-0.1, 0.2, 0.0, 0.0) + (0.0,) * 8
    step = kernel.PYTHON.plant_step_switched
    a = step(s0, 1.0, -2.0, 5.0, 3.0, left_first, sloped, lawson, n, 0.0)
    b = step(mirror, -2.0, 1.0, 3.0, 5.0, right_first, sloped, lawson, n, 0.0)
    assert (a[6], a[7]) == (b[7], b[6])


def test_compiled_per_wheel_step_equals_the_python_text() -> None:
    hw = load_params(HARDWARE)
    s0 = [0.01, 0.04, 0.7, 0.2, -0.3, 1.5, 0.1, -0.2, 0.3, -0.1]
    for pwm in (20e3, 3e3):  # the delays within one sample, and past it
        p = dataclasses.replace(hw, robot=dataclasses.replace(hw.robot, pwm_frequency=pwm))
        fast, ref = TwiprPlant(p, state0=s0), TwiprPlant(p, state0=s0, compiled=False)
        assert fast.switch_fractions[0] != fast.switch_fractions[1]
        for k, v in enumerate(_voltages(400, 5)):
            a, b = fast.step(*v), ref.step(*v)
            assert a == b, (pwm, k, [STATE_NAMES[i] for i in range(10) if a[i] != b[i]])


def test_derivation_off_is_the_fitted_delay_bit_for_bit() -> None:
    s0 = [0.0, 0.05, 0.1, 0.2, -0.3, 1.0, 0.1, -0.2, 0.0, 0.0]
    # off, the timing anywhere: exactly the fitted 0.5-sample robot
    off = RobotParams(ina219_conversion_time=1e-4, ina219_read_time=1e-5,
                      controller_compute_time=0.0)
    # on, but both wheels at one instant (no read, no compute): the fitted robot's two
    # segments at that delay
    same = RobotParams(current_loop_delay_derived=True, ina219_read_time=0.0,
                       controller_compute_time=0.0)
    d = same.current_loop_delays[0]
    assert same.current_loop_delays == (d, d)
    for robot, fitted in ((off, RobotParams()),
                          (same, RobotParams(current_loop_delay_samples=d))):
        a = TwiprPlant(TwiprParams(robot=robot), state0=s0, compiled=False)
        b = TwiprPlant(TwiprParams(robot=fitted), state0=s0, compiled=False)
        assert a.kernel_config()[0].tolist() == b.kernel_config()[0].tolist()
        for v in _voltages(200, 6):
            assert a.step(*v) == b.step(*v)


def test_the_delay_aware_robust_pi_is_designed_for_each_wheels_derived_delay() -> None:
    d_l, d_r = load_params(HARDWARE).robot.current_loop_delays
    model = ModelParams()
    robust = [current_pi_for_model(model, None, driver_delay=d).gains for d in (d_l, d_r)]
    assert robust[0].kp > robust[1].kp > 0.0  # the longer delay allows less gain
    published = [current_pi_for_model(model, None, design="mo", driver_delay=d).gains
                 for d in (d_l, d_r)]
    assert published[0] == published[1]  # MO (and GA) keep their published gains


@pytest.mark.parametrize("over,words", [
    ({"ina219_read_time": -1e-6}, "robot.ina219_read_time = -1e-06"),
    ({"ina219_conversion_time": 148e-6}, "longer than the current loop's period"),
    ({"pwm_frequency": 100.0}, "beyond the largest modelled"),
    ({"pwm_frequency": 5000.0}, "both sides of a whole sample"),
    ({"current_loop_delay_samples": 1.0}, "is not used while"),  # a fitted one as well
])
def test_impossible_driver_timing_is_refused_in_one_line(over, words) -> None:
    robot = {"current_loop_delay_derived": True, **over}
    for make in (lambda: params_from_mapping({"robot": robot}),
                 lambda: DriverDelay.from_mapping(robot)):  # the current PI node's door
        with pytest.raises(ParameterError) as exc:
            make()
        assert words in str(exc.value) and "\n" not in str(exc.value)
    # with the derivation off, only the ranges are checked
    if "ina219_read_time" not in over:
        d = over.get("current_loop_delay_samples", 0.5)
        assert params_from_mapping({"robot": over}).robot.current_loop_delays == (d, d)


def test_twipr_simulate_refuses_impossible_driver_timing_with_one_line(capsys) -> None:
    from twipr_bringup.offline.simulate import main

    assert main(["--params", str(HARDWARE), "--set", "robot.ina219_conversion_time=2.76e-4"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.ina219_conversion_time" in err
