"""The ROS 2 nodes on a private rclpy Context with real topics (Fast DDS, loopback).

Each node gets the messages the latency model names and must publish what its core
computes; the composed graph in lockstep must reproduce the ROS-free runner exactly.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from harness import FILE_ARGS, Harness
from rclpy.context import Context
from rclpy.serialization import deserialize_message, serialize_message

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, JointStateReader, encoded_size
from twipr_msgs_py.node import (
    PERIOD_NS,
)
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    GOAL_POSE,
    GROUND_TRUTH,
    IMU_RAW,
    JOINT_STATES,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    ODOM,
    PLAN,
    READY,
)

pytestmark = pytest.mark.ros
DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", "45"))


@pytest.fixture
def ctx() -> Iterator[Context]:
    c = Context()
    rclpy.init(context=c, domain_id=DOMAIN)
    yield c
    c.try_shutdown()


def test_cdr_template_is_the_standard_encoding() -> None:
    m = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0])
    t = CdrTemplate(m, ["effort[0]", "effort[1]"])
    data = t.pack(3_000_250_000, 0.125, -1.5e-7)
    ref = convert.joint_state(3_000_250_000, convert.WHEEL_JOINTS, effort=[0.125, -1.5e-7])
    back = deserialize_message(data, type(m))
    assert back.header.stamp.sec == 3 and back.header.stamp.nanosec == 250_000
    assert list(back.effort) == [0.125, -1.5e-7] and list(back.name) == convert.WHEEL_JOINTS
    assert len(data) == encoded_size(ref)  # exact: no tail of rclpy's serializer
    r = JointStateReader(m)
    assert r.read(data) == (3_000_250_000, (0.125, -1.5e-7))
    # another joint order (any ROS tool) falls back to name matching
    other = convert.joint_state(7, list(reversed(convert.WHEEL_JOINTS)), effort=[1.0, 2.0])
    assert r.read(serialize_message(other)) == (7, (2.0, 1.0))


def test_pi_node_drives_both_motors_and_waits_for_the_setpoint_the_model_names(
        ctx: Context) -> None:
    from twipr_bringup.graph import DEFAULT_PARAMS_FILE
    from twipr_control.current_pi import CurrentPiConfig, make_current_pi
    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_msgs_py.params.file import read_params_file
    from twipr_sim.params import load_params

    node = CurrentPiNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "design:=robust"])
    h = Harness(ctx, [node])
    cur, sp = h.pub(MOTOR_CURRENTS), h.pub(CURRENT_SETPOINTS)
    volts = h.listen(MOTOR_VOLTAGES)
    assert h.spin_until(lambda: node.ready_gate.ready)
    robot = load_params().robot
    cfg = CurrentPiConfig.from_mapping(read_params_file(DEFAULT_PARAMS_FILE)["current_pi"])
    # the robust PI designed for the modelled current-loop delay (robot section)
    cores = [make_current_pi("robust", robot.k, robot.T, 0.25e-3, robot.supply_voltage,
                             settling_time=cfg.settling_time, band=cfg.band,
                             delay=robot.current_loop_delay_samples,
                             robust_method=cfg.robust_method) for _ in "lr"]
    assert cores[0].gains.method == ("delay" if robot.current_loop_delay_samples else "cancel")
    left = [0.0, -0.02, -0.04, -0.05]  # left-motor samples of steps 0..3 [A]
    meas = [0.0, 0.01, 0.05, 0.08]  # right-motor samples [A]
    expect = [(cores[0].step(0.0, left[0]), cores[1].step(0.0, meas[0]))]
    expect += [(cores[0].step(-0.1, a), cores[1].step(0.3, b))
               for a, b in zip(left[1:], meas[1:], strict=True)]
    # step 0 needs no setpoint; step 1 needs the one stamped t_0
    cur.publish(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[left[0], meas[0]]))
    assert h.spin_until(lambda: len(volts) == 1)
    cur.publish(convert.joint_state(PERIOD_NS, convert.WHEEL_JOINTS,
                                    effort=[left[1], meas[1]]))
    h.spin_for(0.2)
    assert len(volts) == 1  # waits: the setpoint of t_0 has not arrived
    sp.publish(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[-0.1, 0.3]))
    assert h.spin_until(lambda: len(volts) == 2)
    for k in (2, 3):
        cur.publish(convert.joint_state(k * PERIOD_NS, convert.WHEEL_JOINTS,
                                        effort=[left[k], meas[k]]))
        assert h.spin_until(lambda k=k: len(volts) == k + 1)
    assert all(list(v.name) == convert.WHEEL_JOINTS for v in volts)
    got = [tuple(v.effort) for v in volts]
    assert got == expect  # bit-identical to the cores, each wheel its own
    assert [convert.stamp_to_ns(v.header.stamp) for v in volts] == [0, 250_000, 500_000,
                                                                      750_000]
    assert expect[1][1] > 0.0 > expect[1][0]  # the error's sign gives the voltage's
    node.destroy_node()


def test_estimator_node_publishes_the_core_estimate(ctx: Context) -> None:
    from twipr_estimation.estimator_node import EstimatorNode
    from twipr_estimation.odometry import EstimationParams, StateEstimator
    from twipr_msgs_py.params.file import read_params_file
    from twipr_sim.params import load_params

    node = EstimatorNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    imu, enc = h.pub(IMU_RAW), h.pub(JOINT_STATES)
    odom = h.listen(ODOM)
    assert h.spin_until(lambda: node.ready_gate.ready)
    p = load_params()
    core = StateEstimator(p.robot.r, p.robot.d, 1768, 2.5e-3,
                          EstimationParams.from_mapping(read_params_file(DEFAULT_PARAMS_FILE)["estimation"]),
                          p.robot.g, p.sensors.imu_height)
    rpc = 2 * math.pi / 1768
    samples = [((0.0, 0.01, 0.0), (-0.2, 0.0, 9.8), 0, 0),
               ((0.0, -0.05, 0.02), (-0.3, 0.01, 9.79), 3, 5)]
    for k, (gyro, accel, cl, cr) in enumerate(samples):
        stamp = k * 10 * PERIOD_NS
        enc.publish(convert.joint_state(stamp, convert.WHEEL_JOINTS,
                                        position=[cl * rpc, cr * rpc], velocity=[0.0, 0.0]))
        imu.publish(convert.imu(stamp, gyro, accel))
        assert h.spin_until(lambda k=k: len(odom) == k + 1)
        e = core.update(gyro, accel, cl, cr)
        X, Y, yaw, pitch, xd, pr, yr = convert.odometry_values(odom[-1])
        assert (X, Y, xd, pr, yr) == (e.X, e.Y, e.x_dot, e.pitch_rate, e.yaw_rate)
        assert yaw == pytest.approx(e.yaw, abs=1e-15) and pitch == pytest.approx(e.pitch,
                                                                                  abs=1e-15)
        assert convert.stamp_to_ns(odom[-1].header.stamp) == stamp
        assert odom[-1].header.frame_id == "odom" and odom[-1].child_frame_id == "base_link"
    assert odom[-1].pose.pose.position.y != 0.0 or samples[1][2] == samples[1][3]
    assert abs(convert.odometry_values(odom[-1])[2]) > 0.0  # 3 vs 5 counts: a yaw
    node.destroy_node()


def test_lqr_node_answers_a_goal_with_plan_and_setpoints(ctx: Context) -> None:
    from twipr_control.lqr import LqrController, load_lqr_params
    from twipr_control.lqr_node import LqrNode
    from twipr_control.reference import ReferenceGenerator, load_reference_params, lqr_state
    from twipr_msgs_py.params.file import read_params_file
    from twipr_sim.params import load_params
    from twipr_sim.plant import linearize

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, goal = h.pub(ODOM), h.pub(GOAL_POSE)
    sps, plans = h.listen(CURRENT_SETPOINTS), h.listen(PLAN)
    h.also_subscribe(CURRENT_SETPOINTS)  # the second current loop: the LQR waits for both
    assert h.spin_until(lambda: node.ready_gate.ready and goal.get_subscription_count() > 0)
    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    A, B = linearize(load_params().robot)
    lp = load_lqr_params(cfg["lqr"])
    ctrl = LqrController(lp.design(A, B).K, lp.current_limit)
    ref = ReferenceGenerator(A, B, params=load_reference_params(cfg["reference"]))
    goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
    assert h.spin_until(lambda: len(plans) == 1)  # provisional plan: accepted before t=0
    est = [(0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0), (0.001, 0.0, 0.0, 0.012, 0.02, 0.1, 0.0)]
    for j, e in enumerate(est):
        odom.publish(convert.odometry(j * 10 * PERIOD_NS, *e))
        assert h.spin_until(lambda j=j: len(sps) == j + 1)
        t = j * 10 * 0.25e-3
        if j == 0:
            ref.plan(t, (e[0], e[1], e[2]), (1.0, 0.0, 0.0))
        X, Y, yaw, pitch, xd, pr, yr = convert.odometry_values(convert.odometry(0, *e))
        s = ref.sample(t)
        expect = ctrl.step(lqr_state(X, Y, yaw, xd, pitch, pr, yr, s), s.q_ref, s.u_ff)
        assert tuple(sps[-1].effort) == expect
    assert len(plans) == 2  # the real plan, from the estimate of the first tick
    path = plans[-1]
    assert path.header.frame_id == "odom" and len(path.poses) > 10
    assert path.poses[-1].pose.position.x == pytest.approx(1.0, abs=1e-6)
    i_l, i_r = sps[0].effort  # straight move: equal currents (to rounding), forward
    assert i_l == pytest.approx(i_r, rel=1e-12) and i_l > 0.0
    # the same goal message again (twipr-goal re-sends until it sees /plan): ignored, no
    # replanning mid-move; the next tick follows the first plan
    goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
    assert h.spin_until(lambda: node.goals_duplicate == 1)
    odom.publish(convert.odometry(2 * 10 * PERIOD_NS, *est[1]))
    assert h.spin_until(lambda: len(sps) == 3)
    h.spin_for(0.2)
    assert len(plans) == 2
    node.destroy_node()


def test_plant_node_lockstep_steps_only_on_the_voltages_of_its_step(ctx: Context) -> None:
    from twipr_sim.plant_node import PlantNode

    node = PlantNode(context=ctx, cli_args=[*FILE_ARGS, "-p",
                                            "expected_nodes:=[twipr_test]"])
    h = Harness(ctx, [node])
    volts = h.pub(MOTOR_VOLTAGES)
    ready = h.pub(READY)
    cur, imu, enc, gt = (h.listen(s) for s in (MOTOR_CURRENTS, IMU_RAW, JOINT_STATES,
                                                 GROUND_TRUTH))
    assert h.spin_until(lambda: node.ready_gate.ready)
    h.spin_for(0.1)
    assert not node.running and cur == []  # waits for twipr_test
    from std_msgs.msg import String

    ready.publish(String(data="twipr_test"))
    assert h.spin_until(lambda: len(cur) == 1)
    n_steps = 25
    for k in range(n_steps):
        stamp = k * PERIOD_NS
        if k == 0:  # voltages of another step are not enough
            volts.publish(convert.joint_state(stamp + PERIOD_NS, convert.WHEEL_JOINTS,
                                              effort=[1.0, 1.0]))
            h.spin_for(0.02)
            assert len(cur) == 1 and node.k == 0
        volts.publish(convert.joint_state(stamp, convert.WHEEL_JOINTS, effort=[1.0, 1.0]))
        assert h.spin_until(lambda k=k: len(cur) == k + 2)
    assert node.k == n_steps
    stamps = [convert.stamp_to_ns(m.header.stamp) for m in cur]
    assert stamps == [k * PERIOD_NS for k in range(n_steps + 1)]
    assert h.spin_until(lambda: len(imu) == 3 and len(gt) == 3)
    assert [convert.stamp_to_ns(m.header.stamp) for m in imu] == [0, 2_500_000, 5_000_000]
    assert len(enc) == 3
    # the same core run by hand: the published samples are bit-identical
    from twipr_sim.params import load_params
    from twipr_sim.plant import TwiprPlant
    from twipr_sim.sensors import SensorSuite

    p = load_params()
    plant, sensors = TwiprPlant(p), SensorSuite(p.sensors, p.seed)
    expect = []
    for k in range(n_steps + 1):
        expect.append(sensors.currents(plant))
        if k % 10 == 0:
            sensors.imu(plant)
            sensors.encoders(plant)
        plant.step(1.0, 1.0)
    assert [tuple(m.effort) for m in cur] == expect
    assert expect[-1][0] > 0.01  # 1 V drives a positive current
    # encoder angles are whole counts
    for m in enc:
        for a in m.position:
            c = a * 1768 / (2 * math.pi)
            assert abs(c - round(c)) < 1e-9
    node.destroy_node()


@pytest.mark.parametrize("delay", [0.5, 1.0, 1.5, 2.0])
def test_plant_node_takes_the_voltages_the_delay_names_and_pipelines_from_one_sample(
        ctx: Context, delay: float) -> None:
    """Delay n + f: step k takes the voltages stamped t_{k−n} (none before step n, so
    the plant runs n steps ahead of the PI's answers: the pipeline), switching to them
    at f·Ts into the step; voltages sent ahead wait their turn. The published samples
    equal the core run by hand with the same shift."""
    from std_msgs.msg import String

    from twipr_sim.params import load_params
    from twipr_sim.plant import TwiprPlant
    from twipr_sim.plant_node import PlantNode
    from twipr_sim.sensors import SensorSuite

    node = PlantNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "expected_nodes:=[twipr_test]",
                                            "-p", f"robot.current_loop_delay_samples:={delay}"])
    n = int(delay)
    assert node.delay_steps == n and node.plant.switch_fraction == delay - n
    h = Harness(ctx, [node])
    volts, ready = h.pub(MOTOR_VOLTAGES), h.pub(READY)
    cur = h.listen(MOTOR_CURRENTS)
    h.also_subscribe(IMU_RAW)
    h.also_subscribe(JOINT_STATES)
    assert h.spin_until(lambda: node.ready_gate.ready)
    ready.publish(String(data="twipr_test"))
    # steps 0 … n−1 need no voltages: the plant publishes the samples up to t_n at once
    # (but for t_2, which waits for the answer to t_1: see below)
    assert h.spin_until(lambda: node.k == n and len(cur) == n + 1 - node._deferred)
    h.spin_for(0.05)
    assert node.k == n and len(cur) == n + 1 - (n == 2) and node._deferred == (n == 2)
    u = [(0.5 + 0.1 * j, -0.3 * j) for j in range(30)]  # the PI's answer to sample j
    for j, v in enumerate(u):
        volts.publish(convert.joint_state(j * PERIOD_NS, convert.WHEEL_JOINTS,
                                          effort=list(v)))
        if j == 3:  # two answers at once (the second one before it is needed): queued
            continue
        # as far as u_0 … u_j take it; pipelined, the sample after a tick's first PI
        # step (t_2, t_12, …) waits for that step's answer, and the plant with it
        gated = [g for g in range(2, j + n + 2) if n and g % 10 == 2 and g - 1 > j]
        k_exp = gated[0] if gated else j + n + 1
        assert h.spin_until(lambda k=k_exp: node.k == k)
        h.spin_for(0.02)
        assert node.k == k_exp and node._deferred == bool(gated)  # never a step ahead
        assert h.spin_until(lambda: len(cur) == node.k + 1 - node._deferred)
    stamps = [convert.stamp_to_ns(m.header.stamp) for m in cur]
    assert stamps == [k * PERIOD_NS for k in range(len(cur))]
    p = load_params()
    p = type(p)(robot=node.params.robot, sensors=p.sensors, sim=p.sim, seed=p.seed)
    plant, sensors = TwiprPlant(p), SensorSuite(p.sensors, p.seed)
    expect = []
    for k in range(len(cur)):
        expect.append(sensors.currents(plant))
        if k % 10 == 0:
            sensors.imu(plant)
            sensors.encoders(plant)
        if k - n < len(u):
            plant.step(*(u[k - n] if k >= n else (0.0, 0.0)))
    assert [tuple(m.effort) for m in cur] == expect
    node.destroy_node()


def test_pipelined_plant_and_pi_node_wait_for_a_late_setpoint_without_losing_a_step(
        ctx: Context) -> None:
    """Delay 1.0 with the real PI node: at sample j·10+1 the PI waits for the setpoint of
    tick j·10 (it holds one waiting sample); the plant then holds sample j·10+2 back
    until the PI has answered j·10+1, so no step's voltages are skipped however late
    the setpoint comes (here: the test sends it by hand, long after)."""
    from std_msgs.msg import String

    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_sim.plant_node import PlantNode

    delay = ["-p", "robot.current_loop_delay_samples:=1.0"]
    pi = CurrentPiNode(context=ctx, cli_args=[*FILE_ARGS, *delay])
    plant = PlantNode(context=ctx, cli_args=[*FILE_ARGS, *delay,
                                             "-p", "expected_nodes:=[twipr_test]"])
    h = Harness(ctx, [pi, plant])
    sp, ready = h.pub(CURRENT_SETPOINTS), h.pub(READY)
    cur, volts = h.listen(MOTOR_CURRENTS), h.listen(MOTOR_VOLTAGES)
    h.also_subscribe(MOTOR_CURRENTS)  # the second consumer the plant's gate asks for
    h.also_subscribe(IMU_RAW)
    h.also_subscribe(JOINT_STATES)
    assert h.spin_until(lambda: plant.ready_gate.ready and pi.ready_gate.ready)
    ready.publish(String(data="twipr_test"))

    def stamps(msgs: list) -> list[int]:
        return [convert.stamp_to_ns(m.header.stamp) // PERIOD_NS for m in msgs]

    for tick in (0, 10, 20):
        # the PI answered every sample up to the tick's first step minus one, then waits
        assert h.spin_until(lambda t=tick: plant.k == t + 2 and len(volts) == t + 1)
        h.spin_for(0.2)
        assert plant.k == tick + 2 and plant._deferred  # sample t+2 held back
        assert stamps(cur) == list(range(tick + 2)) and stamps(volts) == list(range(tick + 1))
        sp.publish(convert.joint_state(tick * PERIOD_NS, convert.WHEEL_JOINTS,
                                       effort=[0.05, 0.05]))
    assert h.spin_until(lambda: plant.k == 32 and len(volts) == 31)
    assert stamps(volts) == list(range(31)) and stamps(cur) == list(range(32))
    for n in (plant, pi):
        n.destroy_node()


def test_plant_node_resends_a_lost_step_and_the_last_tick_after_the_stall_timeout(
        ctx: Context) -> None:
    """A sample lost in lockstep (here: nobody answers step 0) is sent again, with the
    IMU/encoder samples of the last LQR tick, so the chain recovers instead of hanging."""
    from std_msgs.msg import String

    from twipr_sim.plant_node import PlantNode

    node = PlantNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "expected_nodes:=[twipr_test]",
                                            "-p", "stall_timeout:=0.2"])
    h = Harness(ctx, [node])
    volts, ready = h.pub(MOTOR_VOLTAGES), h.pub(READY)
    cur, imu = h.listen(MOTOR_CURRENTS), h.listen(IMU_RAW)
    h.also_subscribe(MOTOR_CURRENTS)
    h.also_subscribe(JOINT_STATES)
    assert h.spin_until(lambda: node.ready_gate.ready)
    ready.publish(String(data="twipr_test"))
    assert h.spin_until(lambda: len(cur) == 1)
    assert h.spin_until(lambda: node.resends >= 2, timeout=5.0)
    assert node.k == 0
    assert {convert.stamp_to_ns(m.header.stamp) for m in cur} == {0}
    assert len(imu) >= 2 and {convert.stamp_to_ns(m.header.stamp) for m in imu} == {0}
    assert len({tuple(m.effort) for m in cur}) == 1  # the same sample, not a new draw
    volts.publish(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.5, 0.5]))
    assert h.spin_until(lambda: convert.stamp_to_ns(cur[-1].header.stamp) == PERIOD_NS)
    assert node.k == 1
    node.destroy_node()


def test_composed_graph_reproduces_the_runner_and_moves_to_the_goal(ctx: Context) -> None:
    _composed_equals_runner(ctx, 1.0, None)


@pytest.mark.parametrize("delay", [1.0, 1.5])
def test_pipelined_composed_graph_reproduces_the_runner(ctx: Context, delay: float) -> None:
    """Current-loop delay >= 1 sample: the plant steps without waiting for the answer to
    the sample it just published; still the runner's trajectory, bit for bit."""
    _composed_equals_runner(ctx, 0.5, delay)


def test_composed_graph_on_hardware_reproduces_the_runner(ctx: Context) -> None:
    """hardware.yaml (every hardware effect on: rotor, gear losses and backlash, battery,
    driver, IMU filter delay): the graph still gives the runner's trajectory bit for bit."""
    _composed_equals_runner(ctx, 0.5, None,
                            params_file=str(Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"))


def _composed_equals_runner(ctx: Context, duration: float, delay: float | None,
                            params_file: str | None = None) -> None:
    """The composed graph (`params_file`, None = the default; `delay` set on the plant and
    the PI node when not None) for `duration` [s] with the 1 m goal equals ClosedLoop's
    run."""
    from dataclasses import replace

    from twipr_bringup.launch.composed import build_nodes
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_msgs_py.params.file import read_params_file
    from twipr_sim.params import params_from_mapping

    over: dict[str, dict[str, object]] = {
        "twipr_plant": {"duration": duration, "wait_for_goal": True}, "twipr_current_pi": {}}
    if delay is not None:
        for node_over in over.values():
            node_over["robot.current_loop_delay_samples"] = delay
    nodes = build_nodes(params_file, over, context=ctx)
    plant = nodes[-1]
    h = Harness(ctx, nodes)
    goal = h.pub(GOAL_POSE)
    gt = h.listen(GROUND_TRUTH)
    assert h.spin_until(lambda: plant.ready_gate.ready and goal.get_subscription_count() > 0)
    h.spin_for(0.1)
    assert not plant.running  # wait_for_goal: time holds at 0
    goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
    try:
        h.spin_until(lambda: plant.finished, timeout=40.0)
    except Exception:  # the plant shut the context down at `duration`
        pass
    assert plant.finished and plant.k == round(duration / 0.25e-3)
    if delay is not None:
        assert plant.plant.delay_samples == delay and plant.delay_steps == int(delay)
    if params_file is not None:  # hardware.yaml: each wheel's delay derived from the timing
        d_l, d_r = params_from_mapping(read_params_file(params_file)).robot.current_loop_delays
        assert plant.plant.delays == (d_l, d_r) and d_l < d_r
        pi_node = next(n for n in nodes if hasattr(n, "pis"))  # each wheel's PI for its delay
        assert pi_node.pis[0].gains != pi_node.pis[1].gains
    for n in nodes:
        n.destroy_node()
    rec = np.array([(convert.stamp_to_ns(m.header.stamp), m.pose.pose.position.x,
                     m.pose.pose.position.y, m.twist.twist.linear.x, m.twist.twist.angular.y,
                     m.twist.twist.angular.z) for m in gt])
    if params_file is None:
        loop = ClosedLoop()
    else:
        cfg = read_params_file(params_file)
        loop = ClosedLoop(params_from_mapping(cfg), config=cfg)
    if delay is not None:
        robot = replace(loop.params.robot, current_loop_delay_samples=delay)
        loop = ClosedLoop(replace(loop.params, robot=robot))
    log = loop.run((1.0, 0.0, 0.0), duration)
    ticks = round(duration / 2.5e-3)
    assert len(rec) == len(log.t) == ticks
    assert np.array_equal(rec[:, 0], np.arange(ticks) * 10 * PERIOD_NS)
    # same classes, same order, same float64 values through the messages: identical
    np.testing.assert_array_equal(rec[:, 1:], log.state[:, [8, 9, 3, 4, 5]])
    X = rec[:, 1]
    assert X[-1] > 0.01 and rec[-1, 3] > 0.1  # moving towards the 1 m goal
    pitch = log.state[:, 1]
    # and balancing within the paper's 3° (the robot as hardware leans to 3.8°: docs/plant.md)
    assert np.max(np.abs(pitch)) < math.radians(3.0 if params_file is None else 5.0)


def test_node_process_exits_cleanly_on_sigterm(ctx: Context) -> None:
    from rclpy.node import Node

    from twipr_msgs_py.node import make_executor

    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "twipr_control.current_pi_node",
                             *FILE_ARGS], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    listener = Node("twipr_test_sigterm", context=ctx)
    heard: list[str] = []
    listener.create_subscription(
        DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
        lambda m: heard.extend(st.name for st in m.status), DIAGNOSTICS.qos())
    ex = make_executor("events", context=ctx)
    ex.add_node(listener)
    try:
        # its /diagnostics come from its executor: it spins, its stop signals are set
        end = time.monotonic() + 60.0
        while not any(n.startswith("twipr_current_pi:") for n in heard):
            assert proc.poll() is None and time.monotonic() < end, \
                proc.stdout.read().decode() if proc.stdout else ""
            ex.spin_once(timeout_sec=0.1)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        listener.destroy_node()
    assert rc == 0
