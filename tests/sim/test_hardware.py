"""The robot as hardware (twipr_sim.kernel, docs/plant.md): each effect's closed form,
the ideal robot bit for bit with every effect off, and bad hardware parameters."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_control.lqr import design_lqr
from twipr_sim.params import (
    LI_ION_OCV,
    ParameterError,
    RobotParams,
    SensorParams,
    SimParams,
    TwiprParams,
    load_params,
    params_from_mapping,
)
from twipr_sim.plant import STATE_NAMES, TwiprPlant, energy, linearize, mechanics_rhs
from twipr_sim.sensors import Mpu6050

HARDWARE = Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"


def _voltages(n: int, seed: int) -> np.ndarray:
    """Voltages [V] that jump every step and saturate now and then (±11.1 V)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.25e-3
    return np.stack([14 * np.sin(2 * np.pi * 7 * t) + rng.uniform(-3, 3, n),
                     9 * np.cos(2 * np.pi * 5 * t) + rng.uniform(-3, 3, n)], axis=1)


def test_rotor_inertia_changes_the_linearisation_as_the_closed_form_says() -> None:
    jr, n = 3e-7, 34.0
    p = RobotParams(rotor_inertia=jr, gear_ratio=n)
    A, B = linearize(p)
    # T gains j (ẋ/r − θ̇)²/2 + j (ψ̇ d/(2r))²/2 with j = 2 n² J_r: the mass matrix at θ = 0
    j = 2.0 * n * n * jr
    r, d, M, l = p.r, p.d, p.M, p.l  # noqa: E741 - paper symbols
    m11 = M + 2 * p.m + 2 * p.J / r**2 + j / r**2
    m22 = M * l**2 + p.I2 + j
    m12 = M * l - j / r
    m33 = p.I3 + 2 * p.K + p.m * d**2 / 2 + p.J * d**2 / (2 * r**2) + j * d**2 / (4 * r**2)
    det = m11 * m22 - m12**2
    mgl, km = M * p.g * l, p.Km
    assert A[3, 1] == pytest.approx(-m12 * mgl / det, rel=1e-6)
    assert A[4, 1] == pytest.approx(m11 * mgl / det, rel=1e-6)
    assert B[3, 0] == pytest.approx((m22 * km / r + m12 * km) / det, rel=1e-6)
    assert B[4, 0] == pytest.approx((-m11 * km - m12 * km / r) / det, rel=1e-6)
    assert B[5, 1] == pytest.approx(km * d / (2 * r) / m33, rel=1e-6)
    # with the nominal LQR (eq. 32's gains), 1e-3 kg m^2 reflected per wheel turns the
    # fastest real closed-loop pole (−159 1/s) into a lightly damped pair near −4.2 ± 11.7j
    K = design_lqr(*linearize(RobotParams())).K
    A3, B3 = linearize(RobotParams(rotor_inertia=1e-3 / n**2, gear_ratio=n))
    ev = np.linalg.eigvals(A3 - B3 @ K)
    pair = ev[np.argmax(ev.imag)]
    assert pair.real == pytest.approx(-4.18, abs=0.05)
    assert pair.imag == pytest.approx(11.67, abs=0.05)
    # energy carries the same coupling: conserved without friction and inputs
    q = [0.0, 0.3, 0.0, 0.4, -1.0, 2.0]
    pf = RobotParams(rotor_inertia=jr, viscous_friction=0.0)
    e0, h, qq = energy(pf, q), 1e-4, np.array(q)
    for _ in range(200):  # RK4 on the mechanics, 20 ms
        k1 = mechanics_rhs(pf, qq, 0, 0)
        k2 = mechanics_rhs(pf, qq + h / 2 * k1, 0, 0)
        k3 = mechanics_rhs(pf, qq + h / 2 * k2, 0, 0)
        k4 = mechanics_rhs(pf, qq + h * k3, 0, 0)
        qq = qq + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert abs(energy(pf, qq) - e0) < 1e-9 * abs(e0)


def test_every_effect_off_is_the_ideal_robot_bit_for_bit() -> None:
    # the effects off, their other knobs anywhere: the same floats as the paper's robot
    off = RobotParams(rotor_inertia=0.0, gear_ratio=50.0, gear_efficiency=1.0,
                      coulomb_friction=0.0, friction_smoothing_speed=3.0,
                      stiction_torque=0.0, stribeck_speed=2.0, battery_cells=0,
                      battery_state_of_charge=1.0, battery_internal_resistance=0.3,
                      pwm_levels=0, pwm_frequency=1e5, driver_dead_time=0.0,
                      driver_on_resistance=0.0, current_loop_delay_samples=0.5)
    ideal = RobotParams(current_loop_delay_samples=0.5)
    s0 = [0.0, 0.05, 0.1, 0.2, -0.3, 1.0, 0.1, -0.2, 0.0, 0.0]
    a = TwiprPlant(TwiprParams(robot=off), state0=s0, compiled=False)
    b = TwiprPlant(TwiprParams(robot=ideal), state0=s0, compiled=False)
    for v in _voltages(300, 3):
        assert a.step(*v) == b.step(*v)
    assert linearize(off)[0].tolist() == linearize(ideal)[0].tolist()


def test_compiled_step_equals_the_python_text_with_every_effect_on() -> None:
    hw = load_params(HARDWARE)
    assert hw.robot.rotor_inertia > 0 and hw.robot.battery_cells == 3
    s0 = [0.01, 0.04, 0.7, 0.2, -0.3, 1.5, 0.1, -0.2, 0.3, -0.1]
    fast, ref = TwiprPlant(hw, state0=s0), TwiprPlant(hw, state0=s0, compiled=False)
    for k, v in enumerate(_voltages(1500, 4)):
        a, b = fast.step(*v), ref.step(*v)
        assert a == b, (k, [STATE_NAMES[i] for i in range(10) if a[i] != b[i]])
        if k % 50 == 0:
            assert fast.accel_body(0.1) == ref.accel_body(0.1)
    assert np.all(np.isfinite(fast.state)) and abs(fast.state[6]) > 0.0


def test_gear_efficiency_and_coulomb_friction_act_against_the_wheels_motion() -> None:
    eta, tc = 0.8, 0.02
    hw = RobotParams(gear_efficiency=eta, coulomb_friction=tc)
    q = [0.0, 0.0, 0.0, 5.0 * hw.r, 0.0, 0.0]  # both wheels at ω_rel = 5 rad/s (tanh = 1)
    for i, scale in ((0.5, eta), (-0.5, 2.0 - eta)):  # driving: η K_m i; braking: (2−η)
        # the same accelerations as the ideal robot with the net torque K_m' i − τ_c
        km = (scale * hw.Km * i - tc) / i  # > 0 in both cases
        qd = mechanics_rhs(hw, q, i, i)
        ref = mechanics_rhs(RobotParams(torque_constant=km), q, i, i)
        assert qd[3:] == pytest.approx(ref[3:], rel=1e-12, abs=1e-12)
    # at rest a small current is met by the smooth friction's zero: no torque lost
    assert mechanics_rhs(hw, [0.0] * 6, 0.1, 0.1).tolist() == \
        mechanics_rhs(RobotParams(), [0.0] * 6, 0.1, 0.1).tolist()


def test_stiction_adds_the_breakaway_torque_near_rest_only() -> None:
    tc, ts = 0.01, 0.03
    st = RobotParams(coulomb_friction=tc, stiction_torque=ts, stribeck_speed=0.5)
    co = RobotParams(coulomb_friction=tc)
    # well above the Stribeck speed: the Coulomb friction alone (exp(-400) ~ 0)
    fast = [0.0, 0.0, 0.0, 10.0 * st.r, 0.0, 0.0]
    assert mechanics_rhs(st, fast, 0.5, 0.5) == pytest.approx(
        mechanics_rhs(co, fast, 0.5, 0.5), rel=1e-12, abs=1e-12)
    # near rest (0.2 rad/s, tanh(2) of the way): the excess τ_s − τ_c brakes it more
    slow = [0.0, 0.0, 0.0, 0.2 * st.r, 0.0, 0.0]
    a_st, a_co = mechanics_rhs(st, slow, 0.0, 0.0), mechanics_rhs(co, slow, 0.0, 0.0)
    ideal = RobotParams()
    extra = (ts - tc) * math.exp(-(0.2 / 0.5) ** 2) * math.tanh(0.2 / 0.1)
    km = extra / 1.0  # the same accelerations as −extra/K_m of current in both motors
    ref = mechanics_rhs(ideal, slow, -km / ideal.Km, -km / ideal.Km) - \
        mechanics_rhs(ideal, slow, 0.0, 0.0)
    assert a_st[3:] - a_co[3:] == pytest.approx(ref[3:], rel=1e-9)
    with pytest.raises(ParameterError, match="stiction_torque"):
        RobotParams(coulomb_friction=0.02, stiction_torque=0.01)


def test_battery_sag_lowers_the_available_voltage() -> None:
    assert RobotParams(battery_cells=3, battery_state_of_charge=1.0
                       ).battery_open_circuit_voltage == pytest.approx(3 * 4.2)
    assert RobotParams(battery_cells=3, battery_state_of_charge=0.0
                       ).battery_open_circuit_voltage == pytest.approx(3 * 3.0)
    assert list(LI_ION_OCV) == sorted(LI_ION_OCV)
    r_int = 0.2
    p = RobotParams(battery_cells=3, battery_state_of_charge=0.5,
                    battery_internal_resistance=r_int)
    ocv = p.battery_open_circuit_voltage
    assert ocv == pytest.approx(3 * 3.73)
    at_rest = TwiprPlant(TwiprParams(robot=p), compiled=False)
    # full duty at no current: the open-circuit voltage, above the nominal 11.1 V
    assert at_rest.terminal_voltages(11.1, -11.1) == pytest.approx((ocv, -ocv), rel=1e-12)
    loaded = TwiprPlant(TwiprParams(robot=p), compiled=False,
                        state0=[0, 0, 0, 0, 0, 0, 1.0, 1.5, 0, 0])
    uL, uR = loaded.terminal_voltages(11.1, 5.55)  # duty 1 and 0.5
    vb = ocv - r_int * (1.0 * 1.0 + 0.5 * 1.5)  # V_b = V_ocv − R_int Σ δ i
    assert (uL, uR) == pytest.approx((vb, 0.5 * vb), rel=1e-12)
    assert uL < ocv
    # the on-resistance and the dead time take their share too, against the current
    drv = RobotParams(battery_cells=3, driver_on_resistance=0.5, driver_dead_time=3e-7)
    pl = TwiprPlant(TwiprParams(robot=drv), compiled=False,
                    state0=[0, 0, 0, 0, 0, 0, 1.0, -1.0, 0, 0])
    uL, uR = pl.terminal_voltages(5.0, -5.0)
    vb = drv.battery_open_circuit_voltage
    assert uL < 5.0 / 11.1 * vb - 0.5 and uR > -5.0 / 11.1 * vb + 0.5
    assert uL == pytest.approx(-uR, rel=1e-12)
    # PWM levels: the duty is quantised
    q = TwiprPlant(TwiprParams(robot=RobotParams(pwm_levels=10)), compiled=False)
    assert q.terminal_voltages(1.0, 0.4)[0] == pytest.approx(1.11)  # 1/11.1 -> 0.1


def test_imu_filter_delay_reads_the_signal_of_its_group_delay_earlier() -> None:
    class Ramp:  # the true pitch rate grows by 1 rad/s^2; the specific force by 10 m/s^3
        t = 0.0

        def angular_velocity_body(self):
            return (0.0, 1.0 * self.t, 0.0)

        def accel_body(self, height=0.0):
            return (10.0 * self.t, 0.0, 9.81)

    sp = SensorParams(noise_enabled=False, gyro_filter_delay=1.9e-3,
                      accel_filter_delay=4.0e-3)
    mpu, plant = Mpu6050(sp, np.random.default_rng(0)), Ramp()
    for k in range(12):
        plant.t = k * 2.5e-3
        gyro, accel = mpu.sample(plant)
    t = plant.t
    assert gyro[1] == pytest.approx(t - 1.9e-3, abs=mpu.gyro_lsb)
    assert accel[0] == pytest.approx(10.0 * (t - 4.0e-3), abs=mpu.accel_lsb)


@pytest.mark.parametrize("key,value,words", [
    ("gear_efficiency", 1.2, "robot.gear_efficiency = 1.2"),
    ("battery_state_of_charge", -0.1, "robot.battery_state_of_charge = -0.1"),
    ("rotor_inertia", -1e-7, "robot.rotor_inertia = -1e-07"),
    ("driver_dead_time", 2e-5, "robot.driver_dead_time = 2e-05"),
])
def test_an_impossible_hardware_parameter_is_refused_in_one_line(key, value, words) -> None:
    with pytest.raises(ParameterError) as exc:
        params_from_mapping({"robot": {key: value}})
    msg = str(exc.value)
    assert words in msg and "\n" not in msg
    # a dead time that eats half the PWM period: the pair is checked together
    with pytest.raises(ParameterError, match="of the PWM period"):
        RobotParams(driver_dead_time=5e-6, pwm_frequency=1e5)


def test_twipr_simulate_refuses_a_bad_hardware_parameter_with_one_line(capsys) -> None:
    from twipr_bringup.offline.simulate import main

    assert main(["--params", str(HARDWARE), "--set", "robot.gear_efficiency=1.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.gear_efficiency = 1.5" in err


def test_hardware_file_names_only_effects_and_keeps_the_model_nominal() -> None:
    hw, ideal = load_params(HARDWARE), TwiprParams()
    assert hw.sim == SimParams() and hw.robot.supply_voltage == ideal.robot.supply_voltage
    for name in ("body_mass", "torque_constant", "armature_resistance", "viscous_friction"):
        assert getattr(hw.robot, name) == getattr(ideal.robot, name)
    assert not math.isclose(hw.robot.gear_efficiency, 1.0)
