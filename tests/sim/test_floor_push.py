"""twipr_sim.plant: the body's floor contact, pushes on the body, per-motor errors.

The checks are independent of the plant's own derivation where they can be: the push's
generalised forces against virtual work on a numerically differenced centre of mass,
with the mass matrix taken from `energy` (the kinetic energy) by finite differences; the
body lying on the floor against a reduced model integrated by solve_ivp.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from twipr_sim.params import RobotParams, SimParams, TwiprParams
from twipr_sim.plant import (
    STATE_NAMES,
    TwiprPlant,
    check_pushes,
    energy,
    force_per_step,
    mechanics_rhs,
    push_messages,
)
from twipr_sim.safety import pitch_from_gravity, upright_pitch

TS = 0.25e-3  # [s]


def _mass_matrix_xt(p: RobotParams, theta: float) -> np.ndarray:
    """The (x, θ) block of the mass matrix from the kinetic energy, by finite
    differences of `energy` in the velocities (the potential does not depend on them)."""
    h = 1e-3

    def T(xd: float, thd: float) -> float:
        return energy(p, [0.0, theta, 0.0, xd, thd, 0.0])

    Mm = np.empty((2, 2))
    Mm[0, 0] = (T(h, 0) - 2 * T(0, 0) + T(-h, 0)) / h**2
    Mm[1, 1] = (T(0, h) - 2 * T(0, 0) + T(0, -h)) / h**2
    Mm[0, 1] = Mm[1, 0] = (T(h, h) - T(h, -h) - T(-h, h) + T(-h, -h)) / (4 * h**2)
    return Mm


@pytest.mark.parametrize("theta,payload", [(0.0, 0.0), (0.4, 0.0), (-0.9, 0.0), (0.3, 0.25)])
def test_push_enters_as_the_virtual_work_of_a_force_at_the_centre_of_mass(
        theta: float, payload: float) -> None:
    """Q = Jᵀ F ĥ with J the Jacobian of the centre of mass (x + l sinθ, l cosθ) in
    (x, θ), differenced numerically; M Δq̈ = Q where Δq̈ is what the push adds."""
    p = RobotParams(viscous_friction=0.0, payload_mass=payload, payload_height=0.12)
    F = 2.5  # [N]
    q = [0.1, theta, 0.3, 0.2, -0.4, 0.0]  # no yaw rate: the (x, θ) block decouples
    base = mechanics_rhs(p, q, 0.1, -0.05)
    pushed = mechanics_rhs(p, q, 0.1, -0.05, force=F)
    d_qdd = (pushed - base)[3:5]
    eps = 1e-6

    def com(x: float, th: float) -> np.ndarray:
        return np.array([x + p.l * math.sin(th), p.l * math.cos(th)])  # (heading, up)

    J = np.stack([(com(eps, theta) - com(-eps, theta)) / (2 * eps),
                  (com(0.0, theta + eps) - com(0.0, theta - eps)) / (2 * eps)], axis=1)
    Q = J.T @ np.array([F, 0.0])
    assert _mass_matrix_xt(p, theta) @ d_qdd == pytest.approx(Q, rel=1e-5, abs=1e-9)
    assert (pushed - base)[[0, 1, 2, 5]] == pytest.approx(np.zeros(4), abs=0.0)
    # and the closed form: Q_x = F, Q_θ = F l cosθ
    assert Q == pytest.approx([F, F * p.l * math.cos(theta)], rel=1e-6)


def test_a_push_forward_tips_the_upright_body_forward() -> None:
    plant = TwiprPlant(TwiprParams())
    plant.force = 3.0
    for _ in range(40):
        plant.step(0.0, 0.0)
    s = plant.state
    assert s[1] > 0 and s[4] > 0  # the body leans and turns forward
    # upright at rest: m11 ẍ + Ml θ̈ = F, Ml ẍ + m22 θ̈ = F l ⇒ ẍ = F I2/det,
    # θ̈ = F l (m11 − M)/det: the body tips, and drags the wheels forward a little
    p = RobotParams()
    xdd, thdd, _ = mechanics_rhs(p, [0, 0, 0, 0, 0, 0], 0, 0, force=3.0)[3:]
    m11 = p.M + 2 * p.m + 2 * p.J / p.r**2
    m22 = p.M * p.l**2 + p.I2
    det = m11 * m22 - (p.M * p.l) ** 2
    assert xdd == pytest.approx(3.0 * p.I2 / det, rel=1e-12) and xdd > 0
    assert thdd == pytest.approx(3.0 * p.l * (m11 - p.M) / det, rel=1e-12) and thdd > 0
    with pytest.raises(ValueError, match="finite"):
        plant.force = math.nan


def _fall(plant: TwiprPlant, steps: int, v: tuple[float, float] = (0.0, 0.0)
          ) -> list[tuple[float, ...]]:
    return [plant.step(*v) for _ in range(steps)]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_body_falls_onto_the_floor_and_rests_there(sign: float) -> None:
    p = TwiprParams()
    robot = p.robot
    plant = TwiprPlant(p, state0=[0, sign * 0.05, 0, 0, 0, 0])
    thc = robot.body_contact_pitch
    states = _fall(plant, 4000)  # 1 s, shorted motors
    th = np.array([s[1] for s in states])
    assert np.all(np.abs(th) <= thc)  # never through the floor
    k_hit = int(np.argmax(np.abs(th) >= thc))
    assert k_hit > 0 and th[k_hit] == sign * thc
    after = states[k_hit:]
    assert all(s[1] == sign * thc and s[4] == 0.0 for s in after)  # rests, exactly
    # the impact keeps the x momentum m11 ẋ + Ml cosθ θ̇ (the floor pushes on θ only)
    m11 = robot.M + 2 * robot.m + 2 * robot.J / robot.r**2
    Ml = robot.M * robot.l

    def px(s: tuple[float, ...]) -> float:
        return m11 * s[3] + Ml * math.cos(s[1]) * s[4]
    before = states[k_hit - 1]
    assert before[4] * sign > 1.0  # it really hit with speed
    assert px(states[k_hit]) == pytest.approx(px(before), rel=0.02)
    # the wheels keep obeying their dynamics (braked by the shorted motors' back-EMF)
    assert abs(after[-1][3]) < abs(after[0][3])
    assert plant.on_floor() and plant.is_fallen()


def test_on_the_floor_the_wheels_follow_the_reduced_model() -> None:
    """Lying at θ_c with no yaw, the robot is a cart: m11 ẍ = Σ(K_m i − C ω)/r with
    ω = ẋ/r, L di/dt = v − R i − K_m ω, integrated independently by solve_ivp."""
    robot = RobotParams(current_loop_delay_samples=0.0)
    thc = robot.body_contact_pitch
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0, thc, 0, 0, 0, 0, 0, 0, 0, 0])
    v = -2.0  # [V] wheels backwards: pushes the body further into the floor (stays)
    n = 400  # 0.1 s
    for _ in range(n):
        plant.step(v, v)
    s = plant.state
    assert s[1] == thc and s[4] == 0.0
    m11 = robot.M + 2 * robot.m + 2 * robot.J / robot.r**2
    r, Km, C, R, L = robot.r, robot.Km, robot.C, robot.R, robot.L

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        _x, xd, i = y
        w = xd / r
        return [xd, 2 * (Km * i - C * w) / r / m11, (v - R * i - Km * w) / L]
    sol = solve_ivp(rhs, (0.0, n * TS), [0.0, 0.0, 0.0], method="DOP853", rtol=1e-11,
                    atol=1e-13)
    x, xd, i = sol.y[:, -1]
    assert abs(xd) > 0.05  # it moved
    assert (s[0], s[3], s[6], s[7]) == pytest.approx((x, xd, i, i), rel=1e-5)


def test_driving_the_wheels_forward_lifts_the_body_off_the_floor() -> None:
    robot = RobotParams()
    thc = robot.body_contact_pitch
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0, thc, 0, 0, 0, 0, 0, 0, 0, 0])
    states = _fall(plant, 200, (11.0, 11.0))  # the axle torque turns the body backwards
    th = [s[1] for s in states]
    assert min(th) < thc - 0.01 and min(s[4] for s in states) < 0.0
    assert th[0] < thc  # at once: the first step's torque is enough


def test_contact_pitch_is_from_the_floor_normal_on_a_slope() -> None:
    robot = RobotParams(floor_slope=0.1, body_contact_pitch=1.2)
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0, -0.2, 0, 0, 0, 0])
    states = _fall(plant, 4000)  # falls backwards, downhill
    assert states[-1][1] == -1.2 and plant.contact_pitch == 1.2


def test_stand_up_at_rest_where_it_lies() -> None:
    robot = RobotParams(floor_slope=0.05)
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0.3, 1.2, 0.6, 0.4, 0.0, 0.2,
                                                         0.3, -0.1, 0.25, 0.17])
    plant.force = 1.0
    plant.step(1.0, 1.0)
    before = plant.state
    k = plant.steps
    s = plant.stand_up()
    assert (s[0], s[2], s[8], s[9]) == (before[0], before[2], before[8], before[9])
    assert s[1] == upright_pitch(s[2], 0.05) and s[1] > 0  # leaning uphill
    assert pitch_from_gravity(s[1], s[2], 0.05) == 0.0
    assert s[3:8] == (0.0,) * 5
    assert plant.force == 0.0 and plant.v_applied == (0.0, 0.0) and plant.steps == k
    assert not plant.is_fallen()


def test_is_fallen_is_measured_from_gravity() -> None:
    robot = RobotParams(floor_slope=0.2)
    # 0.5 rad from the floor normal facing uphill is only 0.3 rad from upright
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0, 0.5, 0, 0, 0, 0])
    assert not plant.is_fallen(0.35) and plant.is_fallen(0.25)
    plant = TwiprPlant(TwiprParams(robot=robot), state0=[0, 0.5, math.pi, 0, 0, 0])
    assert plant.is_fallen(0.6)  # downhill: 0.7 rad from upright


def test_per_motor_resistance_gives_each_motor_its_own_current_and_time_constant() -> None:
    """Locked rotor (a 10 t robot): i(kTs) = v/R_w (1 − e^{−kTs R_w/L}) per motor."""
    robot = RobotParams(body_mass=1e4, wheel_mass=1e4, current_loop_delay_samples=0.0,
                        left_motor_resistance_scale=1.15, right_motor_resistance_scale=0.9)
    plant = TwiprPlant(TwiprParams(robot=robot))
    i = np.array([plant.step(6.0, 6.0)[6:8] for _ in range(12)])
    t = np.arange(1, 13) * TS
    for col, R_w in ((0, robot.R * 1.15), (1, robot.R * 0.9)):
        assert i[:, col] == pytest.approx(6.0 / R_w * (1 - np.exp(-t * R_w / robot.L)),
                                          rel=1e-5)
    assert (robot.R_L, robot.R_R) == (robot.R * 1.15, robot.R * 0.9)
    assert robot.R == RobotParams().R and robot.k == RobotParams().k  # nominal stays


def test_per_motor_torque_constant_turns_the_robot() -> None:
    robot = RobotParams(left_torque_constant_scale=0.9, right_torque_constant_scale=1.1)
    i = 0.2  # [A] the same current in both motors
    qd = mechanics_rhs(robot, [0, 0, 0, 0, 0, 0], i, i)
    m33 = robot.I3 + 2 * robot.K + robot.m * robot.d**2 / 2 + robot.J * robot.d**2 / (
        2 * robot.r**2)
    assert qd[5] == pytest.approx((1.1 - 0.9) * robot.Km * i * robot.d / (2 * robot.r) / m33,
                                  rel=1e-12)
    # the back-EMF uses the same constant: a free wheel at ω settles where v = K_m,w ω
    plant = TwiprPlant(TwiprParams(robot=RobotParams(left_torque_constant_scale=0.8)),
                       state0=[0, 0, 0, 0.33, 0, 0, 0, 0, 0, 0])  # ω = 10 rad/s both
    wL, wR = plant.wheel_rates()
    d = plant.rhs(plant.state, 0.0, 0.0)
    assert d[6] == pytest.approx(-0.8 * robot.Km * wL / robot.L, rel=1e-12)
    assert d[7] == pytest.approx(-robot.Km * wR / robot.L, rel=1e-12)


def test_push_schedule_is_the_steps_starting_inside_the_window() -> None:
    f = force_per_step([(0.01, 2.0, 0.002), (0.0201, -1.0, 0.0005)], 100, TS)
    on = np.flatnonzero(f)
    # [0.01, 0.012): steps 40..47; [0.0201, 0.0206): t_k = 0.02025 … 0.0205 → 81, 82
    assert on.tolist() == [*range(40, 48), 81, 82]
    assert set(f[40:48]) == {2.0} and set(f[81:83]) == {-1.0}
    assert push_messages([(0.01, 2.0, 0.002)]) == [(10_000_000, 2.0), (12_000_000, 0.0)]
    # one push ending as the next starts: the start wins that step
    f = force_per_step([(0.0, 1.0, 0.001), (0.001, 3.0, 0.001)], 10, TS)
    assert f.tolist() == [1.0] * 4 + [3.0] * 4 + [0.0] * 2
    for bad, match in (([(0.0, 1.0, 0.0)], "duration"), ([(-1.0, 1.0, 0.1)], "t >= 0"),
                       ([(0.0, math.inf, 0.1)], "finite"), ([(0.0, 1.0)], "a push is"),
                       ([(0.0, 1.0, 0.2), (0.1, 1.0, 0.1)], "overlap")):
        with pytest.raises(ValueError, match=match):
            check_pushes(bad)


@pytest.mark.parametrize("slope,delay,integrator,substeps", [
    (0.0, 0.5, "lawson_rk4", 2), (0.06, 0.0, "rk4", 1), (0.06, 1.3, "lawson_rk4", 2)])
def test_compiled_step_stays_bit_identical_with_floor_pushes_and_motor_errors(
        slope: float, delay: float, integrator: str, substeps: int) -> None:
    robot = RobotParams(floor_slope=slope, current_loop_delay_samples=delay,
                        left_motor_resistance_scale=1.12, right_motor_resistance_scale=0.93,
                        left_torque_constant_scale=0.88, right_torque_constant_scale=1.05,
                        body_contact_pitch=1.3)
    p = TwiprParams(robot=robot, sim=SimParams(integrator=integrator, substeps=substeps))
    s0 = [0.0, 0.2, 0.4, 0.1, 0.5, 0.8, 0.0, 0.0, 0.0, 0.0]
    fast, ref = TwiprPlant(p, state0=s0), TwiprPlant(p, state0=s0, compiled=False)
    rng = np.random.default_rng(7)
    n = 3000
    v = rng.uniform(-8.0, 8.0, (n, 2))
    v[1500:2000] = (-11.1, -11.1)  # hold it on the floor, then let it go
    forces = np.where((np.arange(n) // 300) % 2 == 1, rng.uniform(-4.0, 4.0, n), 0.0)
    rests = 0
    for k in range(n):
        fast.force = ref.force = forces[k]
        a, b = fast.step(*v[k]), ref.step(*v[k])
        assert a == b, (k, [STATE_NAMES[i] for i in range(10) if a[i] != b[i]])
        rests += fast.on_floor()
        if k % 50 == 0:
            assert fast.accel_body(0.1) == ref.accel_body(0.1), k
    assert rests > 300  # the contact was exercised
