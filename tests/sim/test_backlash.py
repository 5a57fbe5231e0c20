"""The gear's backlash (twipr_sim.kernel, docs/plant.md "Gear backlash"): off is today's
kernel bit for bit, the motor side crosses the gap in the closed form's time, the impact
keeps the momentum and loses the closed form's energy, compiled is the Python text, and
a bad backlash is refused in one line."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from kernel_cases import HARDWARE, S0, voltages, with_robot
from scipy.linalg import expm
from scipy.optimize import brentq

from twipr_sim import kernel
from twipr_sim.params import (
    ParameterError,
    RobotParams,
    TwiprParams,
    load_params,
    params_from_mapping,
)
from twipr_sim.plant import TwiprPlant, energy, linearize

# sha256 of the 10 state entries of 600 steps, taken from the kernel before the backlash
# existed (hardware.yaml without it, and the ideal robot): backlash 0 must give them
BEFORE = {"hardware": "93e6bc5b16c5258a3efd99214808dc3e905ee038c5c06e9bc3c132eb86bfe24c",
          "ideal": "031397490f10e1bc2de970a6e35f375786277403185a249e33ad60be20cc728d"}


@pytest.mark.parametrize("compiled", [True, False])
def test_no_backlash_is_the_kernel_before_it_bit_for_bit(compiled) -> None:
    hw = with_robot(load_params(HARDWARE), gear_backlash=0.0, floor_friction=0.0)  # no slip then
    for name, p in (("hardware", hw), ("ideal", TwiprParams())):
        plant = TwiprPlant(p, state0=S0, compiled=compiled)
        digest = hashlib.sha256()
        for v in voltages(600, 7):
            s = plant.step(*v)
            digest.update(np.array(s[:10]).tobytes())
        assert digest.hexdigest() == BEFORE[name], name
        assert plant.gear_state == (0.0, 0.0, 0.0, 0.0)


def test_compiled_step_equals_the_python_text_with_backlash() -> None:
    hw = load_params(HARDWARE)
    assert hw.robot.gear_backlash > 0.0
    fast, ref = TwiprPlant(hw, state0=S0), TwiprPlant(hw, state0=S0, compiled=False)
    beta = hw.robot.gear_backlash / 2.0
    ends = inside = 0
    for k, v in enumerate(voltages(1500, 4)):
        a, b = fast.step(*v), ref.step(*v)
        assert a == b, (k, [i for i in range(kernel.STATE_SIZE) if a[i] != b[i]])
        ends += sum(abs(d) == beta for d in a[10:12])
        inside += sum(abs(d) < beta for d in a[10:12])
        if k % 100 == 0:
            assert fast.accel_body(0.1) == ref.accel_body(0.1)
    assert ends > 100 and inside > 100  # in mesh and in the gap, both
    assert np.all(np.isfinite(fast.kernel_state))


def test_the_motor_side_crosses_the_gap_in_the_closed_form_time() -> None:
    """The wheel at rest (the body upright, still: no gear torque on it in the gap), the
    motor side pressed on the gap's +end, the voltage reversed: i, ω_m, δ follow the
    linear ODE L i' = v − R i − K_m ω_m, J ω_m' = K_m i − C ω_m, δ' = ω_m until δ = −β,
    reached in the substep after the closed form's instant. The gear's efficiency is
    below 1: its load loss does not act in the gap."""
    b, jr, n = 0.035, 3e-7, 34.0
    p = TwiprParams(robot=RobotParams(rotor_inertia=jr, gear_ratio=n, gear_backlash=b,
                                      gear_efficiency=0.75, current_loop_delay_samples=0.0))
    r = p.robot
    J, beta, v = n**2 * jr, b / 2.0, -1.0
    plant = TwiprPlant(p, state0=[0.0] * 10 + [beta, beta, 0.0, 0.0], compiled=False)
    A = np.array([[-r.R / r.L, -r.Km / r.L, 0.0], [r.Km / J, -r.C / J, 0.0], [0.0, 1.0, 0.0]])
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[0, 3] = A, v / r.L

    def exact(t: float) -> np.ndarray:  # (i, ω_m, δ) at t [s]
        return (expm(aug * t) @ np.array([0.0, 0.0, beta, 1.0]))[:3]

    t_cross = brentq(lambda t: exact(t)[2] + beta, 1e-4, 0.2)
    dt, h = plant.dt, plant.dt / p.sim.substeps
    k = 0
    while plant.gear_state[0] > -beta:
        s = plant.step(v, v)
        k += 1
        if plant.gear_state[0] > -beta:  # still in the gap: the closed form
            i, w, d = exact(k * dt)  # to the integrator's error (4th order in h)
            assert s[6] == pytest.approx(i, abs=1e-5)
            assert s[12] == pytest.approx(w, abs=1e-4)
            assert s[10] == pytest.approx(d, abs=1e-6)
            assert s[:6] == (0.0,) * 6 and s[11] == s[10]  # the wheel held, both alike
    assert t_cross <= k * dt < t_cross + dt + h  # in the substep after it
    assert 0.01 < t_cross < 0.1  # the gap takes tens of ms here


def _momentum(c: tuple[float, ...], s: tuple[float, ...]) -> np.ndarray:
    """The generalised momentum of body, wheels and motor sides: M0 q̇ + J_m Σ g_w ω_m,w."""
    th, xd, thd, psid, mL, mR = s[1], s[3], s[4], s[5], s[12], s[13]
    a12, jm, r_inv = c[kernel.ML] * math.cos(th), c[kernel.J_M], c[kernel.C_R]
    m33 = c[kernel.M33_00] + c[kernel.DI] * math.sin(th) ** 2
    return np.array([c[kernel.M11_0] * xd + a12 * thd + jm * (mL + mR) * r_inv,
                     a12 * xd + c[kernel.M22_0] * thd - jm * (mL + mR),
                     m33 * psid + jm * c[kernel.D2R] * (mR - mL)])


@pytest.mark.parametrize("both", [False, True])
def test_the_impact_keeps_the_momentum_and_loses_the_closed_form_energy(both) -> None:
    p = TwiprParams(robot=RobotParams(rotor_inertia=3e-7, gear_backlash=0.035))
    plant = TwiprPlant(p, compiled=False)
    c, beta = plant._cp, 0.0175
    # the body tilted and turning, the left motor side closing on its +end at 6 rad/s
    # relative to its wheel (the right in the gap, or closing on its −end too)
    s = (0.0, 0.2, 0.1, 0.3, -0.5, 0.8, 0.0, 0.0, 0.0, 0.0, beta + 1e-4,
         -beta - 1e-4 if both else 0.0, 0.0, 0.0)
    w = TwiprPlant(p, state0=s, compiled=False).wheel_rates()
    s = (*s[:12], w[0] + 6.0, w[1] - 4.0 if both else 3.0, 0.0, 0.0, 0.0, 0.0)  # no slip
    after = kernel._gear_touch(c, s)
    assert after[10] == beta and after[11] == (-beta if both else 0.0)
    w_after = TwiprPlant(p, state0=after, compiled=False).wheel_rates()
    assert after[12] == w_after[0] and (after[13] == w_after[1]) == both
    if not both:
        assert after[13] == s[13]  # the one in the gap: untouched
    assert _momentum(c, after) == pytest.approx(_momentum(c, s), rel=1e-12, abs=1e-15)
    e0 = energy(p, s[:6], motor_speeds=s[12:14])
    e1 = energy(p, after[:6], motor_speeds=after[12:14])
    assert e1 < e0
    if not both:  # one wheel: ½ μ v_rel² with μ = J_m / (1 + J_m G_ww)
        S, Y = kernel._mesh_gains(c, s[1])[:2]
        jm = c[kernel.J_M]
        assert e0 - e1 == pytest.approx(0.5 * jm / (1.0 + jm * (S + Y)) * 6.0**2, rel=1e-9)


def test_a_resting_mesh_stays_in_mesh_and_the_linearisation_is_the_rigid_gear() -> None:
    """Pressed on its end, the motor side turns with the wheel (the rigid gear's motion,
    with its load loss, to the integrator's rounding) and `linearize` is the rigid gear's
    (the gears in mesh)."""
    rigid = TwiprParams(robot=RobotParams(rotor_inertia=3e-7, gear_efficiency=0.75,
                                          current_loop_delay_samples=0.0))
    bl = with_robot(rigid, gear_backlash=0.035)
    beta = 0.0175
    a = TwiprPlant(rigid, state0=[0.0] * 10, compiled=False)
    b = TwiprPlant(bl, state0=[0.0] * 10 + [beta, beta, 0.0, 0.0], compiled=False)
    # 30 ms of +2 V: the motor sides press on the +end throughout (later the body's fall
    # turns the wheels faster than the motor sides can follow, and the mesh opens)
    for _ in range(120):
        sa, sb = a.step(2.0, 2.0), b.step(2.0, 2.0)
    assert sb[10] == sb[11] == beta and sb[12] == pytest.approx(a.wheel_rates()[0], rel=1e-9)
    assert sb[:8] == pytest.approx(sa[:8], rel=1e-7, abs=1e-12)
    assert linearize(bl)[0].tolist() == linearize(rigid)[0].tolist()
    assert linearize(bl)[1].tolist() == linearize(rigid)[1].tolist()


@pytest.mark.parametrize("robot,words", [
    ({"gear_backlash": -0.01}, "robot.gear_backlash = -0.01"),
    ({"gear_backlash": 0.03}, "robot.rotor_inertia must be > 0"),
])
def test_an_impossible_backlash_is_refused_in_one_line(robot, words) -> None:
    with pytest.raises(ParameterError) as exc:
        params_from_mapping({"robot": robot})
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_twipr_simulate_refuses_a_negative_backlash_with_one_line(capsys) -> None:
    from twipr_bringup.offline.simulate import main

    assert main(["--params", str(HARDWARE), "--set", "robot.gear_backlash=-0.01"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.gear_backlash = -0.01" in err
