"""Reference generator: feasibility (pitch, current), consistency with the linear model,
closed-loop tracking on the linear and the nonlinear model, turns and replanning."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.metrics import PAPER_BAR
from twipr_control.lqr import LqrController, design_lqr
from twipr_control.reference import (
    GoalError,
    ReferenceGenerator,
    ReferenceParams,
    ReferenceParamsError,
    load_reference_params,
    lqr_state,
    plan_path,
)
from twipr_msgs_py.params.file import read_params_file
from twipr_sim.params import RobotParams
from twipr_sim.plant import linearize, mechanics_rhs

DEG = math.pi / 180.0
TS = 2.5e-3  # LQR period [s]


@pytest.fixture(scope="module")
def model():
    A, B = linearize(RobotParams())
    K = design_lqr(A, B).K
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 8))]]) * TS)
    return A, B, K, E[:6, :6], E[:6, 6:]


def closed_loop(model, gen, duration, feedforward=True, goal_at=None):
    """Discrete LQR at 2.5 ms (ideal current loops, ZOH) on the linear model plus the
    planar kinematics. Returns times, states q (n, 6), poses (n, 3), ref poses, currents."""
    _, _, K, Ad, Bd = model
    lqr = LqrController(K, 1.5)
    s = np.zeros(6)  # [x, θ, ψ, ẋ, θ̇, ψ̇] (x = path length)
    X = Y = 0.0
    n = round(duration / TS)
    T, Qs, P, R, U = [], [], [], [], []
    for k in range(n):
        t = k * TS
        if goal_at is not None and k in goal_at:
            gen.plan(t, (X, Y, s[2]), goal_at[k])
        smp = gen.sample(t)
        q = lqr_state(X, Y, s[2], s[3], s[1], s[4], s[5], smp)
        u = lqr.step(q, smp.q_ref, smp.u_ff if feedforward else (0.0, 0.0))
        T.append(t)
        Qs.append(s.copy())
        P.append((X, Y, s[2]))
        R.append(smp.pose())
        U.append(u)
        s_new = Ad @ s + Bd @ np.array(u)
        # kinematics: trapezoidal in ẋ and ψ
        v, psi = 0.5 * (s[3] + s_new[3]), 0.5 * (s[2] + s_new[2])
        X += TS * v * math.cos(psi)
        Y += TS * v * math.sin(psi)
        s = s_new
    return np.array(T), np.array(Qs), np.array(P), np.array(R), np.array(U)


def arrival(t, dist, tol=0.02):
    """First time after which dist stays ≤ tol."""
    out = np.nonzero(dist > tol)[0]
    return t[0] if out.size == 0 else t[min(out[-1] + 1, t.size - 1)]


def test_one_metre_move_on_the_linear_closed_loop(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    plan = gen.plan(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert [ph.kind for ph in plan.phases] == ["drive", "hold"]  # straight ahead: no turns
    # a smoothed bang-bang: the bang-bang floor 2·sqrt(D κ / θ_max) plus about one ramp
    # time (not time-optimal: 2.5° of 3°, and the ramps; the LP floors are in REFERENCE §7)
    p = gen.params
    t_bb = 2.0 * math.sqrt(1.0 * gen.kappa / p.max_pitch)
    assert gen.kappa == pytest.approx(0.154, abs=0.001)  # REFERENCE §7
    assert t_bb < plan.arrival_time < t_bb + 1.5 * p.ramp_time
    t, q, pose, _, u = closed_loop(model, gen, 5.0)
    assert np.abs(q[:, 1]).max() <= 3.0 * DEG
    t_2cm = arrival(t, np.abs(pose[:, 0] - 1.0))
    assert t_2cm <= 3.8
    assert np.abs(q[-1, 3:]).max() < 1e-3 and abs(q[-1, 1]) < 1e-4  # at rest
    assert abs(pose[-1, 0] - 1.0) < 1e-3 and np.abs(pose[:, 2]).max() < 1e-9
    assert np.abs(u).max() <= p.max_feedforward_current + 0.05


def test_reference_is_feasible_and_consistent(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    gen.plan(0.0, None, (1.0, 0.0, 0.0))
    h = 1e-4
    t = np.arange(0.0, 4.2, 1e-3)
    S = [gen.sample(ti) for ti in t]
    q = np.array([s.q_ref for s in S])
    u = np.array([s.u_ff for s in S])
    pose = np.array([s.pose() for s in S])
    p = gen.params
    assert np.abs(q[:, 1]).max() <= p.max_pitch * (1 + 1e-9)
    assert np.abs(q[:, 1]).max() >= 0.999 * p.max_pitch  # the pitch limit is used
    assert np.abs(u).max() <= p.max_feedforward_current
    assert pose[0] == pytest.approx((0.0, 0.0, 0.0)) and pose[-1] == pytest.approx((1.0, 0, 0))
    # the state reference and feedforward satisfy the linear model: ż = A z + B u
    idx = [0, 1, 3, 4]
    for ti in np.linspace(0.01, 3.8, 60):
        a, b = gen.sample(ti - h), gen.sample(ti + h)
        z = np.array(gen.sample(ti).q_ref)
        zdot = (np.array(b.q_ref) - np.array(a.q_ref)) / (2 * h)
        resid = zdot - (A @ z + B @ np.array(gen.sample(ti).u_ff))
        assert np.abs(resid[idx]).max() < 1e-3 * (1 + np.abs(zdot).max())
    # end at rest: state and feedforward are exactly zero after arrival
    end = gen.sample(gen.arrival_time + 0.01)
    assert end.q_ref == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0) and end.u_ff == (0.0, 0.0)


def test_feedforward_makes_tracking_error_small(model):
    A, B, *_ = model
    errs = {}
    for ff in (True, False):
        gen = ReferenceGenerator(A, B)
        gen.plan(0.0, None, (1.0, 0.0, 0.0))
        _, _, pose, ref, _ = closed_loop(model, gen, 4.0, feedforward=ff)
        errs[ff] = np.abs(pose[:, 0] - ref[:, 0]).max()
    assert errs[True] < 1e-3  # [m] discretisation only
    assert errs[False] > 0.03
    assert errs[True] < 0.02 * errs[False]


def test_turn_goal_ends_at_the_goal_pose(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    goal = (0.5, 0.5, math.pi / 2)
    plan = gen.plan(0.0, (0.0, 0.0, 0.0), goal)
    assert [ph.kind for ph in plan.phases] == ["turn", "drive", "turn", "hold"]
    end = gen.sample(plan.arrival_time + 1.0).pose()
    assert end == pytest.approx(goal, abs=1e-9)
    # turn 45°, drive 0.707 m along 45°, turn 45°
    assert plan.phases[0].end_pose()[2] == pytest.approx(math.pi / 4)
    assert plan.phases[1].end_pose() == pytest.approx((0.5, 0.5, math.pi / 4))
    # feasible: yaw rate / pitch / current limits
    t = np.arange(0.0, plan.arrival_time, 2e-3)
    S = [gen.sample(ti) for ti in t]
    q = np.array([s.q_ref for s in S])
    assert np.abs(q[:, 5]).max() <= gen.params.max_yaw_rate + 1e-9
    assert np.abs(q[:, 1]).max() <= gen.params.max_pitch + 1e-12
    assert np.abs(np.array([s.u_ff for s in S])).max() <= gen.params.max_feedforward_current
    # reference pose is continuous over phase changes
    poses = np.array([s.pose() for s in S])
    assert np.abs(np.diff(poses, axis=0)).max() < 0.01
    # the linear closed loop (with kinematics) gets there
    _, qs, pose, _, _ = closed_loop(model, gen, plan.arrival_time + 1.0)
    assert np.hypot(pose[-1, 0] - 0.5, pose[-1, 1] - 0.5) < 0.01
    assert abs(pose[-1, 2] - math.pi / 2) < 0.5 * DEG
    assert np.abs(qs[:, 1]).max() <= 3.0 * DEG


def test_pure_rotation_and_hold(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B, pose0=(0.2, -0.1, 0.3))
    s0 = gen.sample(10.0)  # before any goal: hold the initial pose
    assert s0.pose() == pytest.approx((0.2, -0.1, 0.3)) and s0.u_ff == (0.0, 0.0)
    assert s0.phase == "hold" and gen.done(10.0)
    plan = gen.plan(1.0, None, (0.2, -0.1, 0.3 - math.pi / 2))
    assert [ph.kind for ph in plan.phases] == ["turn", "hold"]
    mid = gen.sample(0.5 * (1.0 + plan.arrival_time))
    assert mid.q_ref[0] == 0.0 and mid.q_ref[5] < 0.0  # turning clockwise, not driving
    assert mid.u_ff[0] == pytest.approx(-mid.u_ff[1]) and mid.u_ff[0] > 0.0
    assert gen.sample(plan.arrival_time).pose() == pytest.approx((0.2, -0.1, 0.3 - math.pi / 2))
    # yaw goal across ±π takes the short way
    gen = ReferenceGenerator(A, B, pose0=(0.0, 0.0, math.radians(179.0)))
    plan = gen.plan(0.0, None, (0.0, 0.0, math.radians(-179.0)))
    assert plan.goal[2] == pytest.approx(math.radians(181.0))


def test_goal_mid_motion_replans_continuously(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    gen.plan(0.0, None, (1.0, 0.0, 0.0))
    t_new = 1.2  # accelerating at full pitch
    before = gen.sample(t_new)
    plan = gen.plan(t_new, (123.0, 45.0, 6.0), (0.3, 0.6, 0.0))  # pose0 ignored mid-motion
    after = gen.sample(t_new)
    assert np.allclose(before.q_ref, after.q_ref, atol=1e-9)
    assert np.allclose(before.u_ff, after.u_ff, atol=1e-9)
    assert before.pose() == pytest.approx(after.pose(), abs=1e-9)
    assert plan.phases[0].braking
    # continuous everywhere: small steps on a fine grid
    t = np.arange(t_new, plan.arrival_time + 0.5, 1e-3)
    S = [gen.sample(ti) for ti in t]
    q = np.array([s.q_ref for s in S])
    pose = np.array([s.pose() for s in S])
    u = np.array([s.u_ff for s in S])
    assert np.abs(np.diff(pose, axis=0)).max() < 5e-3
    assert np.abs(np.diff(q[:, [1, 3, 5]], axis=0)).max() < 5e-3
    assert np.abs(np.diff(q[:, 4], axis=0)).max() < 0.05  # θ̇: |θ̈| < 50 rad/s²
    assert np.abs(np.diff(u, axis=0)).max() < 0.02
    assert np.abs(q[:, 1]).max() <= gen.params.max_pitch * 1.05
    assert pose[-1] == pytest.approx((0.3, 0.6, 0.0), abs=1e-9)
    # and the closed loop follows the switch
    gen = ReferenceGenerator(A, B)
    _, qs, pose, _, _ = closed_loop(model, gen, plan.arrival_time + 1.0,
                                    goal_at={0: (1.0, 0.0, 0.0), 480: (0.3, 0.6, 0.0)})
    assert np.hypot(pose[-1, 0] - 0.3, pose[-1, 1] - 0.6) < 0.01
    assert np.abs(qs[:, 1]).max() <= 3.0 * DEG


def test_resending_the_goal_keeps_the_plan(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    p1 = gen.plan(0.0, None, (1.0, 0.0, 0.0))
    assert gen.plan(0.7, (0.1, 0.0, 0.0), (1.0, 0.0, 0.0)) is p1


def test_limits_are_respected_and_trade_time(model):
    A, B, *_ = model
    times = []
    for deg in (1.5, 2.5, 3.5):
        gen = ReferenceGenerator(A, B, ReferenceParams(max_pitch=deg * DEG))
        plan = gen.plan(0.0, None, (1.0, 0.0, 0.0))
        th = max(abs(gen.sample(t).q_ref[1]) for t in np.arange(0, plan.arrival_time, 5e-3))
        assert th <= deg * DEG * (1 + 1e-9)
        times.append(plan.arrival_time)
    assert times[0] > times[1] > times[2]
    # a long move cruises at max_speed; a tight current bound lowers the acceleration
    gen = ReferenceGenerator(A, B, ReferenceParams(max_speed=0.4))
    plan = gen.plan(0.0, None, (3.0, 0.0, 0.0))
    assert gen.sample(0.5 * plan.arrival_time).q_ref[3] == pytest.approx(0.4, rel=1e-9)
    assert plan.arrival_time > 3.0 / 0.4
    gen = ReferenceGenerator(A, B, ReferenceParams(max_feedforward_current=0.1))
    plan = gen.plan(0.0, None, (1.0, 0.0, 0.0))
    i = max(abs(gen.sample(t).u_ff[0]) for t in np.arange(0, plan.arrival_time, 2e-3))
    assert i <= 0.1 + 1e-6 and plan.arrival_time > times[1]


def test_nonlinear_mechanics_with_ideal_current_loops(model):
    """The paper's move on mechanics_rhs (i = i_ref): 1 m by 4 s, |θ| ≤ 3°, |ψ| ≤ 0.3°."""
    A, B, K, *_ = model
    robot = RobotParams()
    gen = ReferenceGenerator(A, B)
    gen.plan(0.0, None, (1.0, 0.0, 0.0))
    lqr = LqrController(K, 1.5)
    q = np.zeros(6)
    X = Y = 0.0
    n_sub = 2
    h = TS / n_sub
    xs, ths, psis = [], [], []
    for k in range(int(4.5 / TS)):
        smp = gen.sample(k * TS)
        i_l, i_r = lqr.step(lqr_state(X, Y, q[2], q[3], q[1], q[4], q[5], smp), smp.q_ref,
                            smp.u_ff)
        for _ in range(n_sub):  # RK4 with the currents held
            k1 = mechanics_rhs(robot, q, i_l, i_r)
            k2 = mechanics_rhs(robot, q + 0.5 * h * k1, i_l, i_r)
            k3 = mechanics_rhs(robot, q + 0.5 * h * k2, i_l, i_r)
            k4 = mechanics_rhs(robot, q + h * k3, i_l, i_r)
            dq = (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
            X += h * dq[0] * math.cos(q[2])
            Y += h * dq[0] * math.sin(q[2])
            q = q + h * dq
        xs.append(X)
        ths.append(q[1])
        psis.append(q[2])
    t = np.arange(len(xs)) * TS + TS
    assert arrival(t, np.abs(np.array(xs) - 1.0)) <= PAPER_BAR.reach_time_s
    assert np.abs(ths).max() <= PAPER_BAR.pitch_abs_deg * DEG
    assert np.abs(psis).max() <= PAPER_BAR.yaw_abs_deg * DEG
    assert abs(xs[-1] - 1.0) < 0.005


def test_lqr_state_projects_on_the_segment(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B, ReferenceParams(cross_track_gain=2.0))
    gen.plan(0.0, None, (0.0, 1.0, math.pi / 2))  # turn left 90°, drive along +Y
    smp = gen.sample(gen.current_plan.phases[1].t_start + 1.0)
    assert smp.phase == "drive" and smp.frame[2] == pytest.approx(math.pi / 2)
    q = lqr_state(0.01, 0.4, math.pi / 2 + 2 * math.pi, 0.3, 0.02, 0.1, 0.0, smp)
    assert q[0] == pytest.approx(0.4)
    assert q[1:2] + q[3:] == (0.02, 0.3, 0.1, 0.0)
    # 1 cm to the right of the track (X > 0 heading +Y): steer left, i.e. q_ψ below ψ
    g = smp.cross_track_gain
    assert 0.0 < g <= 2.0
    assert q[2] == pytest.approx(math.pi / 2 - g * 0.01)  # unwrapped to near ψ_ref


def test_plan_path(model):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    plan = gen.plan(0.0, None, (0.5, 0.5, math.pi / 2))
    path = plan_path(plan, 0.05)
    assert path[0] == pytest.approx((0.0, 0.0, 0.0)) and path[-1] == pytest.approx(
        (0.5, 0.5, math.pi / 2))
    assert len(path) == math.ceil(plan.arrival_time / 0.05) + 1
    assert all(abs(X - Y) < 1e-9 for X, Y, _ in path)  # on the diagonal
    with pytest.raises(ValueError):
        plan_path(plan, 0.0)


@pytest.mark.parametrize("goal", [(float("nan"), 0, 0), (0, float("inf"), 0), (1, 2), "abc",
                                  (0, 0, -float("inf"))])
def test_bad_goals(model, goal):
    A, B, *_ = model
    gen = ReferenceGenerator(A, B)
    with pytest.raises(GoalError):
        gen.plan(0.0, None, goal)
    assert issubclass(GoalError, ValueError)


def test_params_loading_and_errors(model):
    assert load_reference_params(None) == ReferenceParams()
    p = load_reference_params(read_params_file(DEFAULT_PARAMS_FILE).get("reference"))
    assert p.max_pitch == pytest.approx(2.6 * DEG, rel=1e-4)
    assert p.ramp_time == 0.2
    for bad, match in [({"max_pitch": -1}, "> 0"), ({"ramp_time": "x"}, "number"),
                       ({"nope": 1}, "unknown"), ({"max_pitch": 1.0}, "linear"),
                       ({"cross_track_gain": -1}, ">= 0"), ({"max_speed": True}, "number")]:
        with pytest.raises(ReferenceParamsError, match=match):
            load_reference_params(bad)
    A, B, *_ = model
    with pytest.raises(ReferenceParamsError):
        ReferenceGenerator(A[:4, :4], B)
    B0 = B.copy()
    B0[5] = 0.0
    with pytest.raises(ReferenceParamsError, match="yaw"):
        ReferenceGenerator(A, B0)


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def test_plain_float_polynomials_are_numpys_floats(model):
    """The planner's polynomial arithmetic on plain floats (`_polyder`, `_polyval`, the
    channels, the peaks) gives numpy's floats bit for bit (numpy's texts as the oracle)."""
    from twipr_control.reference import _polyder, _polyval

    P = np.polynomial.polynomial
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 6, 8):
        for _ in range(20):
            c = rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, size=n)
            c[rng.random(n) < 0.2] = -0.0
            for m in range(6):
                assert _bits(_polyder(c, m)) == _bits(P.polyder(c, m)), (n, m)
            for s in (0.0, -0.0, 0.37, -1.3, 2.0):
                assert _bits(_polyval(s, c)) == _bits(P.polyval(s, c))
    A, B = model[0], model[1]
    gen = ReferenceGenerator(A, B)
    for goal in ((1.0, 0.0, 0.0), (-0.4, 0.3, 2.0), (0.0, 0.0, -1.5)):
        plan = gen.plan(0.1, (0.01, -0.02, 0.3), goal)
        for ph in plan.phases:
            for _, _, y, ch in ph.pieces:
                if ph.kind == "drive":  # numpy's texts of the channels
                    ders = [y] + [P.polyder(y, k) for k in range(1, 5)]
                    ders = [np.pad(d, (0, len(y) - len(d))) for d in ders]
                    zero = np.zeros(len(y))
                    want = [sum((gen._W[i, k] * ders[k] for k in range(4)), zero)
                            for i in range(4)]
                    want.append(sum((gen._wu[k] * ders[k] for k in range(5)), zero))
                else:
                    d1 = np.pad(P.polyder(y, 1), (0, 1))
                    d2 = np.pad(P.polyder(y, 2), (0, 2))
                    want = [y, d1, (d2 - gen.a66 * d1) / gen.b_d]
                assert [_bits(r) for r in ch] == [_bits(r) for r in want]
            if ph.pieces:
                peaks = None
                for t_a, t_b, _, ch in ph.pieces:
                    s = np.linspace(0.0, t_b - t_a, 60)
                    vals = np.array([np.abs(P.polyval(s, np.array(c))).max() for c in ch])
                    peaks = vals if peaks is None else np.maximum(peaks, vals)
                assert _bits(gen._peaks(ph)) == _bits(peaks)
    from twipr_control.lqr import make_outer_loop
    from twipr_sim.model import load_model

    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    motor = make_outer_loop(load_model(cfg), cfg.get("lqr"), cfg.get("reference")).generator()
    assert motor.motor is not None
    for goal in ((1.0, 0.0, 0.0), (-0.4, 0.3, 2.0), (0.0, 0.0, -1.5)):
        for ph in motor.plan(0.0, (0.0, 0.0, 0.0), goal).phases:
            pk, v = motor._phase_peaks(ph)  # the two peaks from one evaluation
            assert _bits(pk) == _bits(motor._peaks(ph)) and v == motor.voltage_peak(ph)


def test_fresh_generators_share_the_design_not_the_plan(model):
    A, B = model[0], model[1]
    gen = ReferenceGenerator(A, B)
    a, b = gen.fresh(), gen.fresh((0.5, 0.0, 0.0), 1.0)
    a.plan(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert b.current_plan.phases[0].kind == "hold" and b.sample(2.0).pose() == (0.5, 0.0, 0.0)
    assert gen.current_plan.phases[0].kind == "hold" and a._W is gen._W
    again = ReferenceGenerator(A, B).plan(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    for t in np.linspace(0.0, 5.0, 41):  # the same plan as a generator built anew
        mine, fresh = a.sample(float(t)), again.sample(float(t))
        assert _bits(mine.q_ref + mine.u_ff) == _bits(fresh.q_ref + fresh.u_ff)
