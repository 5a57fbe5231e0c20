"""twipr_sim.plant: linearisation vs the paper, integrator accuracy, physics, motors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from twipr_sim import kernel
from twipr_sim.params import RobotParams, SimParams, TwiprParams
from twipr_sim.plant import STATE_NAMES, TwiprPlant, energy, linearize, mechanics_rhs
from twipr_sim.safety import pitch_from_gravity

# eq. (28)-(29) as printed, and REFERENCE §4 (corrected model, more digits)
PAPER = {(3, 1): -11.4, (3, 3): -40.8, (3, 4): 1.35, (4, 1): 176.8, (4, 3): 403.4,
         (4, 4): -13.31, (5, 5): -8.1}
PAPER_B = {(3, 0): 55.5, (4, 0): -548.6, (5, 0): -138.9}
REFERENCE = {(3, 1): -11.407, (3, 3): -40.842, (3, 4): 1.348, (4, 1): 176.808,
             (4, 3): 403.48, (4, 4): -13.315, (5, 5): -8.17}
REFERENCE_B = {(3, 0): 55.531, (4, 0): -548.598, (5, 0): -138.9}


def _wiggly_voltages(n: int, seed: int = 1) -> np.ndarray:
    """ZOH voltage sequence [V] with steps every sample (like a PI output) and tones."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.25e-3
    return np.stack([3 * np.sin(2 * np.pi * 50 * t) + rng.uniform(-2, 2, n),
                     2 * np.cos(2 * np.pi * 30 * t) + rng.uniform(-2, 2, n)], axis=1)


def test_state_names_follow_the_contract() -> None:
    assert STATE_NAMES == ("x", "theta", "psi", "x_dot", "theta_dot", "psi_dot",
                           "i_L", "i_R", "X", "Y")


def test_linearisation_matches_eq_28_29() -> None:
    A, B = linearize(RobotParams())
    for (i, j), v in PAPER.items():
        assert A[i, j] == pytest.approx(v, rel=0.015), (i, j)
    for (i, j), v in REFERENCE.items():
        assert A[i, j] == pytest.approx(v, rel=5e-4), (i, j)
    for (i, j), v in PAPER_B.items():
        assert B[i, j] == pytest.approx(v, rel=0.015), (i, j)
        assert B[i, 1] == pytest.approx(-B[i, 0] if i == 5 else B[i, 0], rel=1e-9)
    for (i, j), v in REFERENCE_B.items():
        assert B[i, j] == pytest.approx(v, rel=5e-4), (i, j)
    # kinematic rows and the structural zeros of eq. (23)-(24)
    expected_nonzero = set(PAPER) | {(0, 3), (1, 4), (2, 5)}
    for i in range(6):
        for j in range(6):
            if (i, j) not in expected_nonzero:
                assert abs(A[i, j]) < 1e-7, (i, j, A[i, j])
    assert A[0, 3] == A[1, 4] == A[2, 5] == 1.0
    assert np.abs(B[:3]).max() == 0.0
    poles = np.linalg.eigvals(A).real
    assert poles.max() == pytest.approx(8.07, abs=0.02)  # paper's A gives +8.075
    assert np.sum(poles > 1e-6) == 1


def test_linearisation_is_consistent_with_the_closed_form_lambda() -> None:
    # a52 = M g l (2J + M r^2 + 2 m r^2) / Λ (eq. 23 with the typos fixed)
    p = RobotParams()
    M, m, l, r, g, J, I2 = p.M, p.m, p.l, p.r, p.g, p.J, p.I2  # noqa: E741
    lam = (2 * I2 * J + 2 * J * M * l**2 + I2 * M * r**2 + 2 * I2 * m * r**2
           + 2 * M * l**2 * m * r**2)
    A, B = linearize(p)
    assert A[4, 1] == pytest.approx(M * g * l * (2 * J + M * r**2 + 2 * m * r**2) / lam, rel=1e-7)
    assert B[3, 0] == pytest.approx(p.Km * r * ((M * l**2 + I2) + M * l * r) / lam, rel=1e-7)


@pytest.mark.parametrize("delay", [0.0, 0.5, 1.3])
def test_integrator_error_against_a_fine_reference(delay: float) -> None:
    """Against DOP853 on each zero-order-hold segment: with the current loop's delay
    n + f the step's voltage takes over at f·Ts, the previous one holds before."""
    n = 400  # 0.1 s of 0.25 ms steps, voltages jumping every step
    vs = _wiggly_voltages(n)
    s0 = [0.0, 0.05, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    p = TwiprParams(robot=RobotParams(current_loop_delay_samples=delay))
    plant = TwiprPlant(p, state0=s0)  # default: Lawson RK4, 2 substeps
    f = delay - math.floor(delay)
    assert plant.switch_fraction == pytest.approx(f) and plant.delay_steps == int(delay)
    y = np.array(s0)
    worst = np.zeros(10)
    v_prev = np.zeros(2)
    for k in range(n):
        t_sw = f * 0.25e-3
        for (t0, t1), v in (((0.0, t_sw), v_prev), ((t_sw, 0.25e-3), vs[k])):
            if t1 > t0:
                sol = solve_ivp(lambda _t, s, v=v: plant.rhs(s, *v), (t0, t1), y,
                                method="DOP853", rtol=1e-10, atol=1e-12)
                y = sol.y[:, -1]
        v_prev = vs[k]
        plant.step(*vs[k])
        worst = np.maximum(worst, np.abs(plant.state - y))
    i_peak = np.abs(y[6:8]).max()
    assert i_peak > 0.3  # the currents really were driven
    assert worst[1] < 1e-6  # pitch [rad]
    assert worst[0] < 1e-7 and worst[2] < 1e-6  # x [m], yaw [rad]
    assert worst[6:8].max() < 5e-5  # currents [A], well below the INA219 LSB of 0.1 mA


def test_the_delayed_voltage_takes_over_at_its_instant() -> None:
    """Locked rotor, 6 V from the first command on: with the delay 0.5 the current rises
    from t = 0.5·Ts, i(kTs) = v/R (1 − e^{−(k − 0.5)Ts/T}); a delay of 1.5 in the plant
    is the 0.5 switch plus one whole step, which the caller provides (0 V at step 0)."""
    base = dict(body_mass=1e4, wheel_mass=1e4)
    for delay, first in ((0.5, 0), (1.5, 1)):
        p = TwiprParams(robot=RobotParams(**base, current_loop_delay_samples=delay))
        plant = TwiprPlant(p)
        assert plant.delay_steps == first and plant.switch_fraction == 0.5
        R, T, ts = p.robot.R, p.robot.T, 0.25e-3
        i_l = []
        for k in range(12):
            plant.step(6.0 if k >= first else 0.0, 0.0)
            i_l.append(plant.true_currents()[0])
        t_on = (np.arange(1, 13) - 0.5 - first) * ts
        expect = np.where(t_on > 0, 6.0 / R * (1 - np.exp(-np.maximum(t_on, 0) / T)), 0.0)
        assert np.array(i_l) == pytest.approx(expect, rel=1e-5, abs=1e-12)
        assert plant.v_applied == (6.0, 0.0)


def test_plain_rk4_misses_the_electrical_pole_lawson_does_not() -> None:
    # one 0.25 ms step is 2 electrical time constants: plain RK4 cannot follow it
    for integrator, tol in (("rk4", None), ("lawson_rk4", 1e-4)):
        p = TwiprParams(robot=RobotParams(body_mass=1e4, wheel_mass=1e4,
                                          current_loop_delay_samples=0.0),
                        sim=SimParams(integrator=integrator, substeps=1))
        plant = TwiprPlant(p)
        plant.step(6.0, 6.0)
        exact = 6.0 / p.robot.R * (1 - math.exp(-0.25e-3 / p.robot.T))
        err = abs(plant.true_currents()[0] - exact) / exact
        if tol is None:
            assert err > 0.2  # 25 % short after one step
        else:
            assert err < tol


def test_upright_equilibrium_stays_exactly() -> None:
    plant = TwiprPlant(TwiprParams())
    for _ in range(2000):
        plant.step(0.0, 0.0)
    assert np.all(plant.state == 0.0)
    assert plant.t == pytest.approx(0.5)


def test_small_forward_tilt_falls_forward_and_wheels_roll_back() -> None:
    plant = TwiprPlant(TwiprParams(), state0=[0, 0.01, 0, 0, 0, 0])
    thetas = []
    for _ in range(1200):  # 0.3 s, motors short-circuited (v = 0)
        plant.step(0.0, 0.0)
        thetas.append(plant.state[1])
    assert np.all(np.diff(thetas) > 0)  # keeps accelerating forward
    assert thetas[-1] > 0.03
    s = plant.state
    assert s[4] > 0  # θ̇ > 0
    assert abs(s[2]) < 1e-12 and abs(s[5]) < 1e-12  # symmetric: no yaw
    # without currents the wheels roll back under the falling body, as the linear model says
    p = RobotParams()
    qd = mechanics_rhs(p, [0, 0.01, 0, 0, 0, 0], 0.0, 0.0)
    A, _ = linearize(p)
    assert qd[3] < 0 and qd[4] > 0
    assert qd[3:] == pytest.approx(A[3:, 1] * 0.01, rel=1e-3)


def test_energy_is_conserved_without_friction_and_inputs() -> None:
    # full 3-DOF motion, large angles: the pitch-yaw coupling terms must be consistent
    p = RobotParams(viscous_friction=0.0)
    q0 = np.array([0.0, 0.4, 0.0, 0.3, -1.0, 3.0])
    sol = solve_ivp(lambda _t, q: mechanics_rhs(p, q, 0.0, 0.0), (0.0, 0.5), q0,
                    method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
    e0 = energy(p, q0)
    drift = max(abs(energy(p, sol.sol(t)) - e0) for t in np.linspace(0, 0.5, 51))
    assert drift < 1e-8 * abs(e0)
    assert np.ptp(sol.y[5]) > 0.1  # yaw rate really changed: coupling exercised


def test_energy_never_grows_with_shorted_motors() -> None:
    # v = 0: dE/dt = −R Σi² − C Σω_rel² ≤ 0 (back-EMF currents brake the wheels)
    p = TwiprParams()
    plant = TwiprPlant(p, state0=[0, 0.3, 0, 0.5, -2.0, 4.0, 0, 0, 0, 0])
    e_prev = energy(p, plant.q, plant.true_currents())
    e_start = e_prev
    for _ in range(800):
        plant.step(0.0, 0.0)
        e = energy(p, plant.q, plant.true_currents())
        assert e <= e_prev + 1e-9
        e_prev = e
    assert e_prev < e_start - 1e-3


def test_locked_rotor_current_and_time_constant() -> None:
    # a 10 t robot does not move in 3 ms: the motor sees a locked rotor (ideal loop:
    # each step's voltage from the step's start)
    p = TwiprParams(robot=RobotParams(body_mass=1e4, wheel_mass=1e4,
                                      current_loop_delay_samples=0.0))
    plant = TwiprPlant(p)
    R, T = p.robot.R, p.robot.T
    currents = []
    for _ in range(12):
        plant.step(6.0, -3.0)
        currents.append(plant.true_currents())
    i_L = np.array([c[0] for c in currents])
    t = np.arange(1, 13) * 0.25e-3
    assert i_L == pytest.approx(6.0 / R * (1 - np.exp(-t / T)), rel=1e-5)
    assert currents[-1][0] == pytest.approx(6.0 / R, rel=1e-5)  # v/R = 0.835 A
    assert currents[-1][1] == pytest.approx(-3.0 / R, rel=1e-5)
    T_est = -0.25e-3 / math.log(1 - i_L[0] / (6.0 / R))
    assert T_est == pytest.approx(1.23e-4, rel=1e-4)


def test_voltage_is_clipped_to_the_supply() -> None:
    p = TwiprParams(robot=RobotParams(body_mass=1e4, wheel_mass=1e4))
    plant = TwiprPlant(p)
    for _ in range(20):
        plant.step(100.0, -50.0)
    assert plant.v_applied == (11.1, -11.1)
    i_L, i_R = plant.true_currents()
    assert i_L == pytest.approx(11.1 / p.robot.R, rel=1e-5)
    assert i_R == pytest.approx(-11.1 / p.robot.R, rel=1e-5)


def test_turning_sign_and_odom_position() -> None:
    plant = TwiprPlant(TwiprParams(), state0=[0, 0, 0, 0, 0, 0])
    for _ in range(400):
        plant.step(-1.0, 1.0)  # right wheel forward: counter-clockwise (REP-103)
    s = plant.state
    assert s[5] > 0 and s[2] > 0
    assert abs(s[0]) < 1e-9 and abs(s[1]) < 1e-9  # pure turn: no pitch, no travel
    # heading 90°: forward speed goes into +Y only
    plant = TwiprPlant(TwiprParams(), state0=[0, 0, math.pi / 2, 0.5, 0, 0, 0, 0, 0, 0])
    for _ in range(400):
        plant.step(0.0, 0.0)
    s = plant.state
    assert s[9] == pytest.approx(s[0], rel=1e-9) and abs(s[8]) < 1e-12


def test_wheel_angles_are_relative_to_the_body() -> None:
    p = RobotParams()
    plant = TwiprPlant(p, SimParams(), state0=[0.1, 0.2, 0.3, 0, 0, 0])
    phi_L, phi_R = plant.wheel_angles()
    assert phi_L == pytest.approx((0.1 - 0.3 * 0.08) / 0.033 - 0.2, rel=1e-12)
    assert phi_R == pytest.approx((0.1 + 0.3 * 0.08) / 0.033 - 0.2, rel=1e-12)


def _body_axes(theta: float, psi: float) -> np.ndarray:
    """Rows: body x, y, z axes in the floor frame (yaw ψ then pitch θ)."""
    c, s, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[c * cp, c * sp, -s], [-sp, cp, 0.0], [s * cp, s * sp, c]])


@pytest.mark.parametrize("slope", [0.0, 0.1])
def test_accelerometer_and_gyro_match_finite_differences(slope: float) -> None:
    # IMU point 0.1 m up the body axis; its world position differenced twice
    h, dt = 0.1, 5e-6
    robot = RobotParams(floor_slope=slope, current_loop_delay_samples=0.0)
    sim = SimParams(substeps=1)
    q0 = [0, 0.3, 0.5, 0.4, -1.5, 2.0]
    v = (2.0, 1.0)  # [V]; currents start at their quasi-steady value (v − K_m ω)/R
    w = TwiprPlant(robot, sim, state0=q0, dt=dt).wheel_rates()
    i0 = [(v[k] - robot.Km * w[k]) / robot.R for k in range(2)]
    plant = TwiprPlant(robot, sim, state0=[*q0, *i0, 0, 0], dt=dt)
    states, forces, rates = [], [], []
    for _ in range(3):
        states.append(plant.state)
        forces.append(plant.accel_body(h))
        rates.append(plant.angular_velocity_body())
        plant.step(*v)
    pos = [np.array([s[8], s[9], 0.0]) + h * _body_axes(s[1], s[2])[2] for s in states]
    acc = (pos[2] - 2 * pos[1] + pos[0]) / dt**2
    g_vec = np.array([-9.81 * math.sin(slope), 0.0, -9.81 * math.cos(slope)])
    f_fd = _body_axes(states[1][1], states[1][2]) @ (acc - g_vec)
    assert np.asarray(forces[1]) == pytest.approx(f_fd, abs=2e-4)
    # gyro: skew(ω) = Rᵀ Ṙ with R = body axes as columns
    Rm = [_body_axes(s[1], s[2]).T for s in states]
    W = Rm[1].T @ (Rm[2] - Rm[0]) / (2 * dt)
    assert np.array([W[2, 1], W[0, 2], W[1, 0]]) == pytest.approx(rates[1], abs=1e-6)


def test_accelerometer_reads_plus_g_upright_at_rest() -> None:
    plant = TwiprPlant(TwiprParams())
    assert plant.accel_body(0.1) == pytest.approx((0.0, 0.0, 9.81), abs=1e-12)


@pytest.mark.parametrize("psi", [0.0, math.pi])
def test_static_balance_on_a_slope(psi: float) -> None:
    # uphill (ψ=0) or downhill (ψ=π) on 0.1 rad: hold with τ = (M+2m) g sinα r cosψ
    alpha = 0.1
    p = RobotParams(floor_slope=alpha)
    tau = (p.M + 2 * p.m) * p.g * math.sin(alpha) * p.r * math.cos(psi)  # total [N m]
    # pitch balance: Mgl sin(θ − α cosψ-direction) = τ
    theta = math.atan2(math.sin(alpha) * math.cos(psi), math.cos(alpha)) + math.asin(
        tau / (p.M * p.g * p.l * math.hypot(math.cos(alpha), math.sin(alpha) * math.cos(psi))))
    i = tau / (2 * p.Km)
    qd = mechanics_rhs(p, [0, theta, psi, 0, 0, 0], i, i)
    assert np.abs(qd).max() < 1e-12
    # without the holding current it rolls downhill
    qd0 = mechanics_rhs(p, [0, theta, psi, 0, 0, 0], 0.0, 0.0)
    assert qd0[3] * math.cos(psi) < 0
    # the slope argument overrides the robot's floor
    assert mechanics_rhs(p, [0, 0, 0, 0, 0, 0], 0, 0, slope=0.0) == pytest.approx(np.zeros(6))


@pytest.mark.parametrize("alpha_deg", [3.0, -3.0])
@pytest.mark.parametrize("psi", [0.0, math.pi / 2, math.pi, -2.5])
def test_a_slope_run_starts_upright_against_gravity(alpha_deg: float, psi: float) -> None:
    # θ(0) = atan(tan α cos ψ): 0 from gravity, wherever the robot faces on the slope
    alpha = math.radians(alpha_deg)
    robot = RobotParams(floor_slope=alpha)
    plant = TwiprPlant(TwiprParams(robot=robot, sim=SimParams(initial_yaw=psi)))
    s = plant.state
    assert pitch_from_gravity(s[1], s[2], alpha) == 0.0 and s[2] == psi
    assert s[1] == pytest.approx(alpha * math.cos(psi), abs=1e-4)  # small α
    assert not any(s[3:8])  # at rest, no current
    # sim.initial_pitch is a lean from gravity; −α facing uphill is perpendicular to the floor
    lean = TwiprPlant(TwiprParams(robot=robot, sim=SimParams(initial_pitch=0.02,
                                                             initial_yaw=psi))).state
    assert pitch_from_gravity(lean[1], lean[2], alpha) == pytest.approx(0.02, abs=1e-15)
    assert TwiprPlant(TwiprParams(robot=robot, sim=SimParams(initial_pitch=-alpha))
                      ).state[1] == pytest.approx(0.0, abs=1e-15)
    # near the static balance with its holding current (test_static_balance_on_a_slope):
    # ~1.4° from gravity at 3° uphill, so closer than a start perpendicular to the floor
    p = robot
    tau = (p.M + 2 * p.m) * p.g * math.sin(alpha) * p.r * math.cos(psi)  # [N m]
    hold = math.atan2(math.sin(alpha) * math.cos(psi), math.cos(alpha)) + math.asin(
        tau / (p.M * p.g * p.l * math.hypot(math.cos(alpha), math.sin(alpha) * math.cos(psi))))
    assert abs(hold - s[1]) < math.radians(1.6)
    assert abs(hold - s[1]) <= abs(hold) + 1e-15


def test_plant_constructor_forms_and_errors() -> None:
    tp = TwiprParams(sim=SimParams(initial_pitch=0.02))
    assert TwiprPlant(tp).state[1] == 0.02
    assert TwiprPlant(tp.robot, tp.sim).state[1] == 0.02
    with pytest.raises(ValueError, match="6, 10, 14 or 18 entries"):
        TwiprPlant(tp, state0=[0.0, 1.0])
    with pytest.raises(TypeError):
        TwiprPlant({"robot": {}})  # type: ignore[arg-type]
    st = TwiprPlant(tp).step(0.0, 0.0)
    assert isinstance(st, tuple) and len(st) == kernel.STATE_SIZE  # + the gear's 4, the slip's 4


# --- the compiled kernel (twipr_sim.kernel) against the pure-Python reference ----------

def _hard_voltages(n: int, seed: int) -> np.ndarray:
    """Voltages [V] that jump every step, sweep both signs and saturate (|v| up to 20 V)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    v = np.stack([14.0 * np.sin(k * 0.011) + rng.uniform(-6.0, 6.0, n),
                  12.0 * np.cos(k * 0.007) + rng.uniform(-6.0, 6.0, n)], axis=1)
    v[n // 3: n // 3 + 200] = [20.0, -20.0]  # a long stretch hard on both limits
    return v


@pytest.mark.parametrize("slope,delay", [(0.0, 0.0), (0.06, 0.0), (0.0, 0.5), (0.06, 0.3),
                                         (0.0, 1.5), (0.06, 2.0)])
@pytest.mark.parametrize("integrator,substeps", [("lawson_rk4", 2), ("rk4", 1), ("rk4", 3)])
def test_compiled_step_is_bit_identical_to_the_python_reference(
        slope: float, delay: float, integrator: str, substeps: int) -> None:
    n = 4500
    p = TwiprParams(robot=RobotParams(floor_slope=slope, current_loop_delay_samples=delay),
                    sim=SimParams(integrator=integrator, substeps=substeps))
    # off-axis start: tilted, turning, yawed (the slope terms depend on ψ)
    s0 = [0.01, 0.04, 0.7, 0.2, -0.3, 1.5, 0.1, -0.2, 0.3, -0.1]
    fast, ref = TwiprPlant(p, state0=s0), TwiprPlant(p, state0=s0, compiled=False)
    assert fast.compiled and not ref.compiled
    vs = _hard_voltages(n, seed=int(slope * 100) + substeps)
    saturated = 0
    for k in range(n):
        a = fast.step(*vs[k])
        b = ref.step(*vs[k])
        assert type(a) is tuple and all(type(v) is float for v in a)
        assert a == b, (k, [STATE_NAMES[i] for i in range(10) if a[i] != b[i]])
        assert fast.v_applied == ref.v_applied
        saturated += abs(fast.v_applied[0]) == p.robot.supply_voltage
        if k % 25 == 0:  # what the IMU model reads (compiled too)
            for h in (0.0, 0.05):
                assert fast.accel_body(h) == ref.accel_body(h), (k, h)
    assert saturated > 300
    assert np.all(np.isfinite(fast.state)) and fast.steps == ref.steps == n
    assert fast.t == ref.t
    # it really moved: pitch, yaw and currents swept a wide range
    assert abs(fast.state[2] - s0[2]) > 0.1 and abs(fast.state[0]) > 1e-3
    # the sensor-facing accessors then agree exactly too
    assert fast.accel_body(0.05) == ref.accel_body(0.05)
    assert fast.accel_body(1) == ref.accel_body(1.0)  # an int height is a float
    assert fast.wheel_angles() == ref.wheel_angles()
    assert fast.angular_velocity_body() == ref.angular_velocity_body()


@pytest.mark.parametrize("integrator,substeps,delay", [("lawson_rk4", 2, 0.5), ("rk4", 1, 1.3)])
def test_the_rolling_state_steps_as_the_whole_state(integrator: str, substeps: int,
                                                    delay: float) -> None:
    """Without backlash and slip a segment integrates only STATE_NAMES (kernel._segment):
    the floats of the whole 18-entry state's text, which runs while a slip speed is not
    0 (the slip off: it only moves the slip distance). The other entries are kept as
    that text keeps them (x + 0.0: −0.0 becomes 0.0). Compiled and as written."""
    p = TwiprParams(robot=RobotParams(current_loop_delay_samples=delay),
                    sim=SimParams(integrator=integrator, substeps=substeps))
    c, sloped, lawson, n = TwiprPlant(p).kernel_config()
    vmax = p.robot.supply_voltage
    vs = np.clip(_hard_voltages(300, seed=3), -vmax, vmax).tolist()
    mech = (0.01, 0.04, 0.7, 0.2, -0.3, 1.5, 0.1, -0.2, 0.3, -0.1)
    rolling = (*mech, 1e-3, -0.0, 2.0, -3.0, 0.5, -0.5, 0.0, -0.0)
    whole = (*mech, *(0.0,) * 6, 0.25, -0.125)
    ends = []
    for step, cc in ((kernel.plant_step_switched, c),
                     (kernel.PYTHON.plant_step_switched, tuple(c.tolist()))):
        a, b, v0 = rolling, whole, (0.0, 0.0)
        for v in vs:
            a = step(a, *v0, *v, cc, sloped, lawson, n, 0.0)
            b = step(b, *v0, *v, cc, sloped, lawson, n, 0.0)
            v0 = v
            assert a[:10] == b[:10]
        assert a[10:] == (1e-3, 0.0, 2.0, -3.0, 0.5, -0.5, 0.0, 0.0)
        assert math.copysign(1.0, a[11]) == 1.0 and math.copysign(1.0, a[17]) == 1.0
        assert b[16:] == (0.25, -0.125) and b[14] > 0.0 > b[15]
        ends.append((tuple(a), tuple(b)))
    assert ends[0] == ends[1]
    assert abs(ends[0][0][2] - mech[2]) > 0.1  # it moved


def test_compiled_step_takes_ints_numpy_floats_and_nan_like_python() -> None:
    fast, ref = TwiprPlant(TwiprParams()), TwiprPlant(TwiprParams(), compiled=False)
    for v in ((1, -2), (np.float64(3.5), np.float32(-1.25)), (100, -100), (0.0, 0.0)):
        assert fast.step(*v) == ref.step(*v)
    a, b = fast.step(math.nan, 0.0), ref.step(math.nan, 0.0)
    assert np.array_equal(np.array(a), np.array(b), equal_nan=True)
    assert math.isnan(a[6])


def test_compiled_current_loop_equals_the_python_text_at_the_limits() -> None:
    """The fused 4 kHz loop compiled and run by CPython, on inputs that reach every
    branch of the INA219 and PI arithmetic: half-LSB ties, currents beyond the range,
    both PIs saturating both ways with their integrators clamped, the delay ring."""
    from twipr_control.current_pi import current_pi_for_robot
    from twipr_control.pi_design import DESIGN_NAMES
    from twipr_sim import kernel

    rng = np.random.default_rng(17)
    n = 3  # steps per call: the first on the crafted currents, then the setpoint switch
    saturated = 0
    for delay in (0.5, 2.0):
        p = TwiprParams(robot=RobotParams(current_loop_delay_samples=delay))
        plant = TwiprPlant(p)
        c, sloped, lawson, nsub = plant.kernel_config()
        nd = plant.delay_steps
        gains = [current_pi_for_robot(p.robot, None, p.sim.dt, d).kernel_gains()
                 for d in DESIGN_NAMES]
        lsb, full = p.sensors.current_lsb, p.sensors.current_range
        for trial in range(150):
            if trial % 3 == 0:  # ties: no noise, currents on half LSBs
                i0 = (rng.integers(-3000, 3000, 2) + 0.5) * lsb
                std = 0.0
            else:  # anywhere, also past the range, with the sensor's noise
                i0 = rng.uniform(-1.5, 1.5, 2) * full
                std = p.sensors.current_noise_std
            s0 = (0.0, rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-1, 1), rng.uniform(-3, 3),
                  rng.uniform(-2, 2), float(i0[0]), float(i0[1]), 0.0, 0.0, 0.0, 0.0, 0.0,
                  0.0, 0.0, 0.0, 0.0, 0.0)  # the gear's and the slip's state: neither
            pi = np.array([*gains[trial % 3], *gains[(trial + 1) % 3],
                           *rng.uniform(-13.0, 13.0, 2)])
            ina = np.array([std, full, lsb, std, full, lsb])
            noise = rng.standard_normal((2, n))
            sp = rng.uniform(-4.0, 4.0, 4)
            ring = rng.uniform(-12.0, 12.0, (max(nd, 1), 2))
            vin = rng.uniform(-11.1, 11.1, 2)
            force = rng.uniform(-3.0, 3.0, n) * (trial % 2)
            out = []
            for fn in (kernel.current_loop, kernel.PYTHON.current_loop):
                args = [pi.copy(), np.full((kernel.LOG_GROUPS, n, 2), np.nan), ring.copy(),
                        vin.copy()]
                s, done = fn(s0, c, sloped, lawson, nsub, args[0], ina, noise[0], noise[1],
                             *sp, 0, n, args[1], nd, args[2], args[3], force)
                out.append((tuple(s), done, *(a.tolist() for a in args)))
            assert out[0] == out[1], (delay, trial)
            saturated += sum(abs(v) == 11.1 for v in np.ravel(out[0][3][3]))
    assert saturated > 50


def test_kernel_works_without_a_writable_cache(tmp_path) -> None:
    """No usable numba cache dir (numba would raise "no locator available" at decoration
    time): the kernel compiles in memory instead and gives the same states."""
    import os
    import subprocess
    import sys

    # building the compiled namespace decorates every entry point (where numba would
    # raise); one small function through the same decorator shows the in-memory fallback
    # compiles and runs (compiling the whole step kernel here would cost 10-30 s of CPU
    # for nothing more: a disk cache does not change the machine code)
    code = ("from twipr_sim import kernel\n"
            "assert set(vars(kernel.compiled())) == set(vars(kernel.PYTHON))\n"
            "def f(x):\n    return 2.0 * x + 1.0\n"
            "assert kernel._jit(f)(3.0) == 7.0\n"
            "print('ok')\n")
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    # the only locator allowed is NUMBA_CACHE_DIR's, and that path cannot be created
    env = dict(os.environ, NUMBA_CACHE_DIR=str(blocker / "cache"),
               NUMBA_CACHE_LOCATOR_CLASSES="UserProvidedCacheLocator")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
