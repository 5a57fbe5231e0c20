"""Wheel odometry against closed-form motions (straight line, spin, arc, pure pitch)."""

from __future__ import annotations

import math

import pytest

from twipr_estimation.odometry import OdometryError, WheelOdometry

R = 0.033  # wheel radius [m]
D = 0.16  # track width [m]
N_C = 1768  # counts per wheel revolution
DT = 2.5e-3  # [s]
RAD_PER_COUNT = 2.0 * math.pi / N_C


def counts(x: float, psi: float, theta: float) -> tuple[int, int]:
    """Encoder counts of path x [m], yaw ψ [rad], pitch θ [rad] (relative to the body)."""
    phi_l = (x - psi * D / 2) / R - theta
    phi_r = (x + psi * D / 2) / R - theta
    return round(phi_l / RAD_PER_COUNT), round(phi_r / RAD_PER_COUNT)


def drive(odo: WheelOdometry, xs, psis, thetas):
    est = None
    for x, p, th in zip(xs, psis, thetas, strict=True):
        est = odo.update(*counts(x, p, th), th)
    return est


def test_straight_line_1m():
    odo = WheelOdometry(R, D, N_C, DT)
    n = 1000  # 2.5 s at 0.4 m/s
    xs = [0.4 * DT * k for k in range(n + 1)]
    est = drive(odo, xs, [0.0] * (n + 1), [0.0] * (n + 1))
    assert est.x == pytest.approx(1.0, abs=R * RAD_PER_COUNT)  # one count = 0.117 mm
    assert est.X == pytest.approx(1.0, abs=R * RAD_PER_COUNT)
    assert est.Y == 0.0 and est.psi == 0.0
    # raw count difference: speed is right on average, quantised to 4.69 cm/s steps
    assert abs(est.x_dot - 0.4) <= R * odo.quantum_rate + 1e-12
    assert odo.quantum_rate == pytest.approx(1.4215, abs=1e-4)


def test_turn_on_the_spot_keeps_position():
    odo = WheelOdometry(R, D, N_C, DT)
    n = 400
    psis = [math.pi / 2 * k / n for k in range(n + 1)]
    est = drive(odo, [0.0] * (n + 1), psis, [0.0] * (n + 1))
    assert est.psi == pytest.approx(math.pi / 2, abs=2 * R * RAD_PER_COUNT / D)
    assert abs(est.X) < 1e-12 and abs(est.Y) < 1e-12


def test_circle_arc_quarter():
    # radius 0.5 m quarter circle, counter-clockwise: ends at (0.5, 0.5), heading 90°
    rho, n = 0.5, 2000
    arc = rho * math.pi / 2
    odo = WheelOdometry(R, D, N_C, DT)
    xs = [arc * k / n for k in range(n + 1)]
    psis = [x / rho for x in xs]
    est = drive(odo, xs, psis, [0.0] * (n + 1))
    print(f"\narc end: X={est.X:.5f} Y={est.Y:.5f} psi={math.degrees(est.psi):.3f} deg")
    assert est.X == pytest.approx(rho, abs=1e-3)
    assert est.Y == pytest.approx(rho, abs=1e-3)
    assert est.psi == pytest.approx(math.pi / 2, abs=2e-3)


def test_pitch_without_wheel_motion_does_not_move():
    # the body rocks ±0.2 rad while the wheels stay on the ground spot: the encoders
    # count (relative to the body) but x, X, Y must stay put once θ is added back
    odo = WheelOdometry(R, D, N_C, DT)
    n = 800
    thetas = [0.2 * math.sin(2 * math.pi * k / 200) for k in range(n + 1)]
    max_x = 0.0
    for th in thetas:
        cl, cr = counts(0.0, 0.0, th)
        assert cl == cr and (abs(th) < RAD_PER_COUNT or cl != 0)  # the encoders do count
        est = odo.update(cl, cr, th)
        max_x = max(max_x, abs(est.x), abs(est.X))
        assert est.Y == 0.0 and est.psi == 0.0
    assert max_x <= R * RAD_PER_COUNT / 2 + 1e-12  # only the counts' rounding remains


def test_low_pass_reduces_quantisation_noise():
    speeds = {}
    for tau in (0.0, 0.02):
        odo = WheelOdometry(R, D, N_C, DT, speed_tau=tau)
        vals = []
        for k in range(2001):
            est = odo.update(*counts(0.3 * DT * k, 0.0, 0.0), 0.0)
            if k > 400:
                vals.append(est.x_dot)
        mean = sum(vals) / len(vals)
        speeds[tau] = (mean, math.sqrt(sum((v - 0.3) ** 2 for v in vals) / len(vals)))
    print(f"\nx_dot RMS error raw {speeds[0.0][1]:.4f} m/s, tau=20 ms {speeds[0.02][1]:.4f} m/s")
    assert speeds[0.0][0] == pytest.approx(0.3, abs=2e-3)
    assert speeds[0.02][0] == pytest.approx(0.3, abs=2e-3)
    assert speeds[0.02][1] < 0.4 * speeds[0.0][1]


def test_theta_rate_path_gives_speed_with_pitch_motion():
    # standing still while pitching: with the gyro rate, ẋ = r(φ̇ + θ̇) is ~0
    odo = WheelOdometry(R, D, N_C, DT)
    worst = 0.0
    for k in range(400):
        th = 0.1 * math.sin(2 * math.pi * k / 400)
        th_dot = 0.1 * 2 * math.pi / (400 * DT) * math.cos(2 * math.pi * k / 400)
        est = odo.update(*counts(0.0, 0.0, th), th, theta_rate=th_dot)
        if k:
            worst = max(worst, abs(est.x_dot))
    assert worst <= R * odo.quantum_rate + 1e-9


@pytest.mark.parametrize("kw", [{"wheel_radius": 0.0}, {"track_width": -1.0},
                                {"dt": math.nan}, {"speed_tau": -0.1}])
def test_bad_parameters(kw):
    args = {"wheel_radius": R, "track_width": D, "counts_per_rev": N_C, "dt": DT} | kw
    with pytest.raises(OdometryError):
        WheelOdometry(**args)


def _lean_into_ramp(est, g: float = 9.81) -> float:
    """Noise-free quasi-static lean into a 0.2 s smoothstep acceleration ramp (IMU on the
    axle); worst |θ̂ − θ| [deg] after 0.05 s of 1 s."""
    a_max, t_ramp = g * math.tan(math.radians(2.5)), 0.2  # [m/s²], [s]
    x = v = worst = 0.0
    for k in range(400):
        t = k * DT
        s = min(t / t_ramp, 1.0)
        a = a_max * s * s * (3.0 - 2.0 * s)
        th = math.atan2(a, g)  # leaning into the specific force
        th_dot = a_max * 6.0 * s * (1.0 - s) / t_ramp / g / (1.0 + (a / g) ** 2)
        fx = a * math.cos(th) - g * math.sin(th)  # = 0: the raw tilt reads 0
        fz = a * math.sin(th) + g * math.cos(th)
        e = est.update((0.0, th_dot, 0.0), (fx, 0.0, fz), *counts(x, 0.0, th))
        if t > 0.05:
            worst = max(worst, abs(math.degrees(e.pitch - th)))
        x += v * DT + 0.5 * a * DT * DT
        v += a * DT
    return worst


def test_state_estimator_tilt_has_no_lag_error_in_a_pitch_ramp():
    """The paper's move starts like this: the raw accelerometer angle stays 0 while the
    body leans 2.5°, and the encoder acceleration lags the truth by ≈ 0.1 s. Adding
    that lagged acceleration to the raw tilt left 0.5-0.9° of error in the ramp; the
    lag-matched measurement keeps θ̂ within 0.15° (the rest is the start-up mean)."""
    from twipr_estimation.odometry import EstimationParams, StateEstimator

    est = StateEstimator(R, D, N_C, DT, EstimationParams(r_angle=1e-3), 9.81, 0.0)
    assert _lean_into_ramp(est) < 0.15


def test_state_estimator_takes_r_d_g_from_the_model_when_given():
    """The node and the runner pass the controllers' model: a wheel radius or track width
    in `robot` only is unknown to the odometry (docs/robustness.md)."""
    from dataclasses import replace

    from twipr_estimation.odometry import make_state_estimator
    from twipr_sim.model import ModelParams
    from twipr_sim.params import TwiprParams

    p = TwiprParams()
    truth = replace(p, robot=replace(p.robot, wheel_radius=0.035, track_width=0.2))
    est = make_state_estimator(truth, None, 2.5e-3, model=ModelParams())
    ref = make_state_estimator(p, None, 2.5e-3)  # the nominal robot itself
    wrong = make_state_estimator(truth, None, 2.5e-3)  # without a model: the robot's
    counts = [(0, 0), (177, 120), (400, 350)]
    for c in counts:
        a = est.update((0.0, 0.0, 0.0), (0.0, 0.0, 9.81), *c)
        b = ref.update((0.0, 0.0, 0.0), (0.0, 0.0, 9.81), *c)
        w = wrong.update((0.0, 0.0, 0.0), (0.0, 0.0, 9.81), *c)
    assert a == b and a.X != w.X
