"""Falls, disarm, the stale-input watchdog and the consumer side of the reset.

Node tests on a private rclpy Context with real topics: the LQR disarms past the crash
angle (NaN setpoints, ERROR "fallen" on /diagnostics, goals rejected), the current PI
turns NaN setpoints into exactly 0 V with cleared integrals and ramps a stale setpoint's
voltage to 0 at its rate, and on /twipr/reset_event every consumer acknowledges on
/twipr/reset_ack and re-arms consistently from its first input stamped at the reset.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
from harness import FILE_ARGS, Harness
from rclpy.context import Context

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_msgs_py import convert
from twipr_msgs_py.health import ERROR, OK, WARN
from twipr_msgs_py.node import LQR_PERIOD_NS, PERIOD_NS
from twipr_msgs_py.params.file import read_params_file
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    GOAL_POSE,
    IMU_RAW,
    JOINT_STATES,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    ODOM,
    PLAN,
    RESET_ACK,
    RESET_EVENT,
)
from twipr_sim.safety import SafetyParams

pytestmark = pytest.mark.ros

WHEELS = convert.WHEEL_JOINTS
NAN = math.nan
CRASH = SafetyParams().crash_angle  # [rad]


def _status(diags: list[Any], name: str) -> Any:
    """The newest status called `name` heard on /diagnostics (None if none)."""
    for arr in reversed(diags):
        for st in arr.status:
            if st.name == name:
                return st
    return None


def _reset_event(stamp_ns: int) -> Any:
    msg = RESET_EVENT.msg_class()
    msg.stamp.sec, msg.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return msg


def _odom(k: int, X: float = 0.0, Y: float = 0.0, yaw: float = 0.0,
          pitch: float = 0.0) -> Any:
    return convert.odometry(k * LQR_PERIOD_NS, X, Y, yaw, pitch, 0.0, 0.0, 0.0)


def test_lqr_disarms_past_the_crash_angle_and_a_reset_rearms_it(ctx: Context) -> None:
    from twipr_control.lqr_node import LqrNode

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, goal, event = h.pub(ODOM), h.pub(GOAL_POSE), h.pub(RESET_EVENT)
    sps, diags, acks = h.listen(CURRENT_SETPOINTS), h.listen(DIAGNOSTICS), h.listen(RESET_ACK)
    plans = h.listen(PLAN)
    assert node.crash_angle == CRASH
    assert h.spin_until(lambda: node.ready_gate.ready and goal.get_subscription_count() > 0
                        and event.get_subscription_count() > 0)
    odom.publish(_odom(0))
    odom.publish(_odom(1, pitch=0.9 * CRASH))  # leaning, still armed
    assert h.spin_until(lambda: len(sps) == 2)
    assert all(math.isfinite(v) for sp in sps for v in sp.effort)
    odom.publish(_odom(2, pitch=-1.01 * CRASH))  # past it: disarmed at once
    assert h.spin_until(lambda: len(sps) == 3)
    assert all(math.isnan(v) for v in sps[2].effort)  # "no command": the PIs output 0 V
    assert not node.armed
    assert h.spin_until(lambda: (st := _status(diags, "twipr_lqr: fall")) is not None
                        and st.level[0] == ERROR)
    st = _status(diags, "twipr_lqr: fall")
    assert "fallen" in st.message and "twipr-reset" in st.message
    assert {kv.key: kv.value for kv in st.values}["fallen at [s]"] == repr(2 * 2.5e-3)
    # stays disarmed, upright or not, and rejects goals
    odom.publish(_odom(3))
    goal.publish(convert.goal_pose(0.5, 0.0, 0.0, frame_id="odom"))
    assert h.spin_until(lambda: len(sps) == 4 and node.goals_rejected == 1)
    assert all(math.isnan(v) for v in sps[3].effort)
    verdict = _status(diags, "twipr_lqr: goal")
    assert h.spin_until(lambda: (v := _status(diags, "twipr_lqr: goal")) is not None
                        and v.level[0] == WARN)
    verdict = _status(diags, "twipr_lqr: goal")
    assert "disarmed" in verdict.message
    # the reset: acknowledged at once, applied from the first estimate stamped at it
    t_reset = 4 * LQR_PERIOD_NS + 3 * PERIOD_NS  # any step boundary
    event.publish(_reset_event(t_reset))
    assert h.spin_until(lambda: [a.data for a in acks] == ["twipr_lqr"])
    odom.publish(_odom(4))  # stamped before the reset: still disarmed
    assert h.spin_until(lambda: len(sps) == 5)
    assert all(math.isnan(v) for v in sps[4].effort)
    pose = (0.3, -0.2, 0.4)  # where the plant stood the robot up
    odom.publish(_odom(5, *pose, pitch=0.01))
    assert h.spin_until(lambda: len(sps) == 6)
    assert node.armed and node.reset_hook.applied == 1
    # it holds where the robot stands: exactly what a fresh loop holding that pose says
    from twipr_control.lqr import make_outer_loop
    from twipr_control.reference import lqr_state
    from twipr_sim.params import load_params

    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    outer = make_outer_loop(load_params().robot, cfg["lqr"], cfg["reference"])
    ref, ctrl = outer.generator(), outer.controller()
    t5 = 5 * 10 * 0.25e-3
    ref.reset(t5, pose)
    sample = ref.sample(t5)
    q = lqr_state(*pose[:2], pose[2], 0.0, 0.01, 0.0, 0.0, sample)
    assert tuple(sps[5].effort) == ctrl.step(q, sample.q_ref, sample.u_ff)
    assert h.spin_until(lambda: _status(diags, "twipr_lqr: fall").level[0] == OK)
    # /plan shows the hold at the robot (RViz no longer shows the goal of before the fall)
    assert h.spin_until(lambda: len(plans) == 1)
    assert [convert.goal_values(p) for p in plans[0].poses] == [pytest.approx(pose)]
    # and the next goal is served
    goal.publish(convert.goal_pose(0.5, 0.0, 0.0, frame_id="odom"))
    assert h.spin_until(lambda: node.core.goal_waiting)
    odom.publish(_odom(6, *pose))
    assert h.spin_until(lambda: node.goals_accepted == 1 and len(plans) == 2)
    assert convert.goal_values(plans[1].poses[-1]) == pytest.approx((0.5, 0.0, 0.0), abs=1e-6)
    node.destroy_node()


def _pi_node(ctx: Context, clock_mode: str) -> Any:
    from twipr_control.current_pi_node import CurrentPiNode

    return CurrentPiNode(context=ctx, cli_args=[*FILE_ARGS, "-p", f"clock_mode:={clock_mode}"])


def _fresh_pis() -> list[Any]:
    from twipr_control.current_pi import CurrentPiConfig, current_pi_for_robot
    from twipr_sim.params import load_params

    cfg = CurrentPiConfig.from_mapping(read_params_file(DEFAULT_PARAMS_FILE)["current_pi"])
    return [current_pi_for_robot(load_params().robot, cfg, 0.25e-3) for _ in "lr"]


def test_pi_outputs_0_v_on_nan_setpoints_and_a_reset_clears_it(ctx: Context) -> None:
    node = _pi_node(ctx, "lockstep")
    h = Harness(ctx, [node])
    cur, sp, event = h.pub(MOTOR_CURRENTS), h.pub(CURRENT_SETPOINTS), h.pub(RESET_EVENT)
    volts, acks, diags = h.listen(MOTOR_VOLTAGES), h.listen(RESET_ACK), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready and event.get_subscription_count() > 0)
    # garbage is still rejected: ±inf, a single NaN
    for bad in ([math.inf, 0.0], [NAN, 0.1], [0.0, -math.inf]):
        sp.publish(convert.joint_state(0, WHEELS, effort=bad))
    assert h.spin_until(lambda: node.health.inputs[CURRENT_SETPOINTS.name].rejected == 3)
    pis = _fresh_pis()
    expect = []

    def step(k: int, i: tuple[float, float]) -> None:
        cur.publish(convert.joint_state(k * PERIOD_NS, WHEELS, effort=list(i)))
        assert h.spin_until(lambda: len(volts) == k + 1), (k, len(volts))

    sp.publish(convert.joint_state(0, WHEELS, effort=[0.5, -0.4]))
    assert h.spin_until(lambda: len(node.core.queue) == 1)
    for k in range(1, 10 + 1):  # steps 0…10 on 0 A, then 0.5/−0.4 A (stamp 0 in force)
        if k == 1:
            step(0, (0.0, 0.0))
            expect.append((pis[0].step(0.0, 0.0), pis[1].step(0.0, 0.0)))
        step(k, (0.01 * k, -0.01 * k))
        expect.append((pis[0].step(0.5, 0.01 * k), pis[1].step(-0.4, -0.01 * k)))
    assert [tuple(v.effort) for v in volts] == expect
    assert node.pis[0].integral != 0.0
    # the LQR disarms at the tick of step 10: from step 11 on 0 V, integrals cleared
    sp.publish(convert.joint_state(10 * PERIOD_NS, WHEELS, effort=[NAN, NAN]))
    for k in range(11, 14):
        step(k, (0.3, 0.3))  # back-EMF currents: still exactly 0 V
        assert tuple(volts[-1].effort) == (0.0, 0.0)
    assert node.pis[0].integral == 0.0 and node.pis[1].integral == 0.0
    assert node.health.inputs[CURRENT_SETPOINTS.name].rejected == 3  # NaN pair accepted
    assert h.spin_until(lambda: (st := _status(diags, "twipr_current_pi: output"))
                        is not None and "disarmed" in st.message)
    # a reset at step 14: acknowledged; from the sample stamped 14 on, old setpoints void
    event.publish(_reset_event(14 * PERIOD_NS))
    assert h.spin_until(lambda: [a.data for a in acks] == ["twipr_current_pi"])
    pis = _fresh_pis()
    step(14, (0.02, -0.01))
    assert tuple(volts[-1].effort) == (pis[0].step(0.0, 0.02), pis[1].step(0.0, -0.01))
    assert node.reset_hook.applied == 1
    node.destroy_node()


def test_a_stale_setpoint_ramps_the_voltage_to_0_and_fresh_input_rearms(ctx: Context) -> None:
    node = _pi_node(ctx, "freerun")  # freerun: the PI goes on with the newest setpoint
    h = Harness(ctx, [node])
    cur, sp = h.pub(MOTOR_CURRENTS), h.pub(CURRENT_SETPOINTS)
    volts, diags = h.listen(MOTOR_VOLTAGES), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready)
    timeout = node.get_parameter("stale_timeout").value  # [s]
    rate = node.get_parameter("stale_ramp_rate").value  # [V/s]
    n_fresh = round(timeout / 0.25e-3)  # steps the setpoint of t = 0 stays fresh
    sp.publish(convert.joint_state(0, WHEELS, effort=[1.5, -1.5]))
    assert h.spin_until(lambda: len(node.core.queue) == 1)
    k = 0

    def step(i: float = 0.0) -> tuple[float, float]:
        nonlocal k
        cur.publish(convert.joint_state(k * PERIOD_NS, WHEELS, effort=[i, -i]))
        k += 1
        assert h.spin_until(lambda: len(volts) == k)
        return tuple(volts[-1].effort)

    for _ in range(n_fresh + 1):  # t_k − 0 ≤ timeout: the PI's own voltage
        v = step()
    assert node.watchdog.state == "armed" and v[0] > 1.0 and v[1] < -1.0
    ramp = []
    while k < n_fresh + 2000 and (v := step()) != (0.0, 0.0):
        ramp.append(v)
    assert node.watchdog.state == "stale" and ramp, ramp
    d = rate * 0.25e-3  # [V per step]
    first = ramp[0]
    assert first[0] == pytest.approx(volts[n_fresh].effort[0] - d, abs=1e-12)
    assert all(a[0] - b[0] == pytest.approx(d, abs=1e-9) for a, b in itertools.pairwise(ramp))
    assert all(b[1] - a[1] == pytest.approx(d, abs=1e-9) for a, b in itertools.pairwise(ramp))
    assert step() == (0.0, 0.0) and node.pis[0].integral == 0.0
    assert h.spin_until(lambda: (st := _status(diags, "twipr_current_pi: output"))
                        is not None and st.level[0] == WARN and "stale" in st.message)
    # fresh input re-arms: a fresh PI's output (the integrals were cleared)
    sp.publish(convert.joint_state(k * PERIOD_NS - PERIOD_NS, WHEELS, effort=[0.2, 0.1]))
    assert h.spin_until(lambda: len(node.core.queue) == 1)
    pis = _fresh_pis()
    assert step(0.05) == (pis[0].step(0.2, 0.05), pis[1].step(0.1, -0.05))
    assert node.watchdog.state == "armed"
    node.destroy_node()


def test_estimator_reinitialises_at_the_pose_it_had_on_a_reset(ctx: Context) -> None:
    from twipr_estimation.estimator_node import EstimatorNode
    from twipr_estimation.odometry import make_state_estimator
    from twipr_sim.params import params_from_mapping

    node = EstimatorNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    imu, enc, event = h.pub(IMU_RAW), h.pub(JOINT_STATES), h.pub(RESET_EVENT)
    odom, acks = h.listen(ODOM), h.listen(RESET_ACK)
    assert h.spin_until(lambda: node.ready_gate.ready and event.get_subscription_count() > 0)
    rpc = 2 * math.pi / 1768

    def sample(k: int, gyro: tuple[float, ...], accel: tuple[float, ...], cl: int,
               cr: int) -> tuple[float, ...]:
        stamp = k * LQR_PERIOD_NS
        enc.publish(convert.joint_state(stamp, WHEELS, position=[cl * rpc, cr * rpc],
                                        velocity=[0.0, 0.0]))
        imu.publish(convert.imu(stamp, gyro, accel))
        n = len(odom)
        assert h.spin_until(lambda: len(odom) == n + 1)
        return convert.odometry_values(odom[-1])

    # a drive and a fall (counts grow, the accelerometer tilts)
    for k in range(20):
        before = sample(k, (0.0, 0.2, 0.05), (-3.0, 0.0, 9.3), 40 * k, 44 * k)
    X0, Y0, yaw0 = before[:3]
    assert X0 > 0.1 and yaw0 > 0.0
    event.publish(_reset_event(20 * LQR_PERIOD_NS))
    assert h.spin_until(lambda: [a.data for a in acks] == ["twipr_estimator"])
    # stood up at rest: the counts jumped (θ changed, x kept); the accelerometer reads g
    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    fresh = make_state_estimator(params_from_mapping(cfg), cfg["estimation"], 2.5e-3)
    after = []
    for j, k in enumerate(range(20, 25)):
        after.append(sample(k, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81), 900 + j, 980 + j))
        e = fresh.update((0.0, 0.0, 0.0), (0.0, 0.0, 9.81), j, j)
        assert after[-1][3] == pytest.approx(e.pitch, abs=1e-12)  # pitch as at start-up
        assert after[-1][4] == e.x_dot and after[-1][5] == e.pitch_rate
    assert after[0][:3] == pytest.approx((X0, Y0, yaw0), abs=1e-12)  # where it was
    assert node.reset_hook.applied == 1
    node.destroy_node()


def test_every_consumer_rejects_and_counts_a_bad_reset_event(ctx: Context) -> None:
    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_control.lqr_node import LqrNode
    from twipr_estimation.estimator_node import EstimatorNode

    nodes = [LqrNode(context=ctx, cli_args=FILE_ARGS),
             CurrentPiNode(context=ctx, cli_args=FILE_ARGS),
             EstimatorNode(context=ctx, cli_args=FILE_ARGS)]
    h = Harness(ctx, nodes)
    event, acks = h.pub(RESET_EVENT), h.listen(RESET_ACK)
    assert h.spin_until(lambda: event.get_subscription_count() >= len(nodes))
    event.publish(b"\x00\x01\x00\x00\xff")  # not a std_msgs/Header: counted at the door
    event.publish(_reset_event(10**15))  # a stamp far ahead of sim time
    inputs = [n.health.inputs[RESET_EVENT.name] for n in nodes]
    assert h.spin_until(lambda: all(i.rejected == 2 for i in inputs)), inputs
    assert all("ahead of sim time" in i.last_reason for i in inputs)
    assert acks == [] and all(n.reset_hook.last_ns == -1 for n in nodes)
    for n in nodes:
        n.destroy_node()


def test_twipr_reset_without_a_plant_exits_3_with_a_clear_line() -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.reset", "--timeout", "0.5"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3, r
    assert r.stdout == ""
    assert r.stderr.strip().splitlines()[-1] == (
        "twipr-reset: no /twipr/reset service within 0.5 s (is twipr-bringup running on "
        "this ROS_DOMAIN_ID?)")
