"""The wheels' slip on the floor (twipr_sim.kernel, docs/plant.md "Wheel slip"): off is
the kernel before it bit for bit, compiled is the Python text, a driven wheel on ice
accelerates as Newton-Euler's free bodies say, a wheel that stops slipping sticks again,
a floor that holds is the rolling robot, `linearize` knows no slip, and a negative
friction is refused in one line."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from kernel_cases import HARDWARE, S0, voltages, with_robot

from twipr_sim import kernel
from twipr_sim.params import ParameterError, TwiprParams, load_params, params_from_mapping
from twipr_sim.plant import TwiprPlant, linearize

# sha256 of the 14 state entries (the gear's included) of 600 steps, taken from the
# kernel before the slip existed (hardware.yaml, backlash on, and the ideal robot)
BEFORE = {"hardware": "43b98f1953fbeeeaca406ba19b96ad2b21656b6b8322d6c01f1ce7b4933d765f",
          "ideal": "71d63850524e2b72bf971846d2eec0d00f11c00a3bbb6b1505010f08502a95ad"}


@pytest.mark.parametrize("compiled", [True, False])
def test_no_slip_is_the_kernel_before_it_bit_for_bit(compiled) -> None:
    hw = with_robot(load_params(HARDWARE), floor_friction=0.0)
    for name, p in (("hardware", hw), ("ideal", TwiprParams())):
        plant = TwiprPlant(p, state0=S0, compiled=compiled)
        digest = hashlib.sha256()
        for v in voltages(600, 7):
            s = plant.step(*v)
            digest.update(np.array(s[:14]).tobytes())
        assert digest.hexdigest() == BEFORE[name], name
        assert plant.slip_state == (0.0, 0.0, 0.0, 0.0)


def test_compiled_step_equals_the_python_text_with_slip() -> None:
    hw = load_params(HARDWARE)
    assert hw.robot.floor_friction > 0.0 and hw.robot.gear_backlash > 0.0
    fast, ref = TwiprPlant(hw, state0=S0), TwiprPlant(hw, state0=S0, compiled=False)
    slipping = sticking = 0
    for k, v in enumerate(voltages(1500, 4)):
        a, b = fast.step(*v), ref.step(*v)
        assert a == b, (k, [i for i in range(kernel.STATE_SIZE) if a[i] != b[i]])
        slipping += sum(w != 0.0 for w in a[16:18])
        sticking += sum(w == 0.0 for w in a[16:18])
        if k % 100 == 0:
            assert fast.accel_body(0.1) == ref.accel_body(0.1)
            assert fast.wheel_angles() == ref.wheel_angles()
    assert slipping > 100 and sticking > 100  # both wheels' both modes
    assert np.all(np.isfinite(fast.kernel_state))


def test_a_driven_wheel_on_ice_follows_newton_euler() -> None:
    """Upright at rest, 2 A in each motor, mu = 0.05: both wheels slip at once. The free
    bodies: (M + 2m) ẍ + M l θ̈ = 2F, (M l² + I2) θ̈ + M l ẍ = −2τ, J Ω̇ = τ − F r with
    F = mu (M/2 + m) g, and the slip accelerates at σ̈ = r Ω̇ − ẍ."""
    mu = 0.05
    p = with_robot(TwiprParams(), floor_friction=mu)
    rp = p.robot
    plant = TwiprPlant(p, compiled=False)
    s = (0.0,) * 6 + (2.0, 2.0) + (0.0,) * 10
    d = plant.rhs(s, 0.0, 0.0)
    tau = rp.Km * 2.0  # [N m] at rest: no viscous share
    F = mu * (0.5 * rp.M + rp.m) * rp.g
    A = np.array([[rp.M + 2 * rp.m, rp.M * rp.l], [rp.M * rp.l, rp.M * rp.l**2 + rp.I2]])
    xdd, thdd = np.linalg.solve(A, [2 * F, -2 * tau])
    sdd = rp.r * (tau - F * rp.r) / rp.J - xdd
    assert d[3] == pytest.approx(xdd, rel=1e-12) and d[4] == pytest.approx(thdd, rel=1e-12)
    assert d[16] == pytest.approx(sdd, rel=1e-12) and d[17] == pytest.approx(sdd, rel=1e-12)
    assert d[5] == 0.0 and sdd > 0.0
    # 2 A in the left motor only, on a floor of mu = 0.8: the left wheel slips alone, the
    # right one rolls, and the heading turns far less than on a floor that holds
    one = TwiprPlant(with_robot(TwiprParams(), floor_friction=0.8), compiled=False).rhs(
        (0.0,) * 6 + (2.0,) + (0.0,) * 11, 0.0, 0.0)
    grip = TwiprPlant(TwiprParams(), compiled=False).rhs((0.0,) * 6 + (2.0,) + (0.0,) * 11,
                                                      0.0, 0.0)
    assert one[16] > 0.0 and one[17] == 0.0
    assert grip[5] < one[5] < 0.0 and abs(one[5]) < 0.5 * abs(grip[5])


def test_a_slipping_wheel_sticks_again_and_stays() -> None:
    """Wheels spinning 0.1 m/s faster than they roll, no voltage: the floor's kinetic
    traction (and the back-EMF's braking) end the slip, the wheels stick (σ̇ = 0
    exactly) and roll from then on; the traction has pushed the robot forward."""
    p = with_robot(TwiprParams(), floor_friction=0.3)
    plant = TwiprPlant(p, state0=[0.0] * 16 + [0.1, 0.1], compiled=False)
    stuck = None
    for k in range(400):
        s = plant.step(0.0, 0.0)
        if stuck is None and s[16] == 0.0 and s[17] == 0.0:
            stuck = k
        elif stuck is not None:
            assert s[16] == 0.0 and s[17] == 0.0, k
    assert stuck is not None and stuck < 200
    assert plant.q[3] > 0.0 and plant.slip_state[0] > 0.0


def test_a_floor_that_holds_is_the_rolling_robot() -> None:
    hold = TwiprPlant(with_robot(TwiprParams(), floor_friction=3.0), state0=S0, compiled=False)
    roll = TwiprPlant(TwiprParams(), state0=S0, compiled=False)
    for v in voltages(300, 3) * 0.3:
        a, b = hold.step(*v), roll.step(*v)
    assert hold.slip_state == (0.0, 0.0, 0.0, 0.0)
    assert a[:10] == pytest.approx(b[:10], rel=1e-9, abs=1e-12)
    hw = load_params(HARDWARE)
    off = with_robot(hw, floor_friction=0.0)
    for got, want in zip(linearize(hw), linearize(off), strict=True):
        assert np.asarray(got).tolist() == np.asarray(want).tolist()


def test_a_negative_friction_is_refused_in_one_line() -> None:
    with pytest.raises(ParameterError) as exc:
        params_from_mapping({"robot": {"floor_friction": -0.1}})
    assert "robot.floor_friction = -0.1" in str(exc.value) and "\n" not in str(exc.value)


def test_twipr_simulate_refuses_a_negative_friction_with_one_line(capsys) -> None:
    from twipr_bringup.offline.simulate import main

    assert main(["--params", str(HARDWARE), "--set", "robot.floor_friction=-0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.floor_friction = -0.1" in err


def test_sticking_again_keeps_the_generalized_momentum() -> None:
    """A wheel whose slip speed crossed 0 in a substep sticks (σ̇ = 0) and the body takes
    up its share: M q̇ + Σ b_w σ̇_w stays, b_w = (J_s/r², −J_c/r, ∓J_s d/(2r²))."""
    p = with_robot(TwiprParams(), rotor_inertia=3e-7, floor_friction=0.5)
    rp = p.robot
    c = TwiprPlant(p, compiled=False)._cp
    js, jc = rp.J + rp.gear_ratio**2 * rp.rotor_inertia, rp.gear_ratio**2 * rp.rotor_inertia

    def momentum(s: tuple[float, ...]) -> np.ndarray:
        th, xd, thd, psid, vl, vr = s[1], s[3], s[4], s[5], s[16], s[17]
        a12 = c[kernel.ML] * np.cos(th) - c[kernel.J_X]
        m33 = c[kernel.M33_0] + c[kernel.DI] * np.sin(th) ** 2
        bx, bt, bp = js / rp.r**2, -jc / rp.r, js * rp.d / (2 * rp.r**2)
        return np.array([c[kernel.M11] * xd + a12 * thd + bx * (vl + vr),
                         a12 * xd + c[kernel.M22] * thd + bt * (vl + vr),
                         m33 * psid + bp * (vr - vl)])

    s0 = (0.0, 0.2, 0.1, 0.3, -0.5, 0.8) + (0.0,) * 10 + (0.02, -0.01)
    s = (*s0[:16], -1e-3, -0.01)  # the left crossed 0, the right still slips
    after = kernel._slip_touch(c, s0, s)
    assert after[16] == 0.0 and after[17] == -0.01
    assert momentum(after) == pytest.approx(momentum(s), rel=1e-12, abs=1e-15)
    assert after[3] != s[3] and after[5] != s[5]
    assert kernel._slip_touch(c, s0, s0) is s0  # no crossing: untouched
