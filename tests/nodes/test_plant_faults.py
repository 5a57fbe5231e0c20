"""The plant node's fault side on a private rclpy Context: pushes (/disturbance), the
fall state on /diagnostics, and the reset service with its acknowledgements.

The composed graph with pushes must still be the ROS-free runner bit for bit; the
reset holds the plant until the expected nodes acknowledge (a test node stands in for
them, and for the current PI), or until reset_ack_timeout, then says who was silent.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from harness import FILE_ARGS, Harness
from rclpy.context import Context
from std_msgs.msg import String
from std_srvs.srv import Trigger

from twipr_msgs_py import convert
from twipr_msgs_py.health import ERROR, OK, WARN
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.topics import (
    DISTURBANCE,
    GOAL_POSE,
    GROUND_TRUTH,
    IMU_RAW,
    JOINT_STATES,
    LQR,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    READY,
    RESET_ACK,
    RESET_EVENT,
    RESET_SERVICE,
)
from twipr_sim.plant import push_messages
from twipr_sim.plant_node import PlantNode

pytestmark = pytest.mark.ros

PUSHES = ((0.1, 1.5, 0.05), (0.2, -2.0, 0.0126))  # (t [s], force [N], duration [s])


def wrench(stamp_ns: int, fx: float, frame: str = "base_link", **comps: float
           ) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = convert.ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    msg.wrench.force.x = fx
    for name, v in comps.items():  # e.g. torque_z=1.0
        part, axis = name.split("_")
        setattr(getattr(msg.wrench, part), axis, v)
    return msg


def test_composed_graph_with_pushes_reproduces_the_runner(ctx: Context) -> None:
    """Pushes sent before sim time starts (as /disturbance messages, force then zero)
    act at exactly the steps the runner's `pushes` name: the same trajectory, bit for
    bit, and not the one without them."""
    from twipr_bringup.launch.composed import build_nodes
    from twipr_bringup.offline.runner import ClosedLoop

    duration = 0.3
    nodes = build_nodes(None, {"twipr_plant": {"duration": duration, "wait_for_goal": True}},
                        context=ctx)
    plant = nodes[-1]
    h = Harness(ctx, nodes)
    goal = h.pub(GOAL_POSE)
    push = h.pub(DISTURBANCE)
    gt = h.listen(GROUND_TRUTH)
    msgs = push_messages(PUSHES)
    assert h.spin_until(lambda: plant.ready_gate.ready and goal.get_subscription_count() > 0
                        and push.get_subscription_count() > 0)
    h.spin_for(0.2)  # the plant's reader side matches too (volatile topic)
    for stamp, force in msgs:
        push.publish(wrench(stamp, force))
    assert h.spin_until(lambda: len(plant.stepper.pushes) == len(msgs))
    assert plant._disturbance_status.level == OK
    goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
    try:
        h.spin_until(lambda: plant.finished, timeout=40.0)
    except Exception:  # the plant shut the context down at `duration`
        pass
    assert plant.finished and plant.pushes_applied == len(msgs)
    for n in nodes:
        n.destroy_node()
    rec = np.array([(m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x,
                     m.twist.twist.angular.y, m.twist.twist.angular.z) for m in gt])
    loop = ClosedLoop()
    log = loop.run((1.0, 0.0, 0.0), duration, pushes=PUSHES)
    assert len(rec) == len(log.t)
    np.testing.assert_array_equal(rec, log.state[:, [8, 9, 3, 4, 5]])
    calm = loop.run((1.0, 0.0, 0.0), duration).state
    k = round(PUSHES[0][0] / 2.5e-3)  # the LQR-rate sample at the push's start
    np.testing.assert_array_equal(log.state[: k + 1], calm[: k + 1])
    assert np.abs(log.state[k + 2:, 4] - calm[k + 2:, 4]).max() > 1e-3  # it was pushed


TOPPLE = ((0.05, 40.0, 0.05),)  # (t [s], force [N], duration [s]): the robot falls


def test_composed_graph_past_a_fall_and_a_reset_is_the_runner(ctx: Context) -> None:
    """A push that topples the robot, the LQR disarming, a reset requested once the plant
    reports the fall, the re-armed loop holding where it stands: the graph in lockstep is
    the runner given the same push and the reset's stamp, bit for bit."""
    from twipr_bringup.launch.composed import build_nodes
    from twipr_bringup.offline.runner import ClosedLoop

    duration = 0.75
    nodes = build_nodes(None, {"twipr_plant": {"duration": duration, "wait_for_goal": True}},
                        context=ctx)
    plant = nodes[-1]
    lqr = next(n for n in nodes if n.get_name() == LQR)
    h = Harness(ctx, nodes)
    goal, push = h.pub(GOAL_POSE), h.pub(DISTURBANCE)
    gt, events = h.listen(GROUND_TRUTH), h.listen(RESET_EVENT)
    client = h.node.create_client(Trigger, RESET_SERVICE)
    msgs = push_messages(TOPPLE)
    assert h.spin_until(lambda: plant.ready_gate.ready and goal.get_subscription_count() > 0
                        and push.get_subscription_count() > 0 and client.service_is_ready())
    h.spin_for(0.2)
    for stamp, force in msgs:
        push.publish(wrench(stamp, force))
    assert h.spin_until(lambda: len(plant.stepper.pushes) == len(msgs))
    goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
    assert h.spin_until(lambda: not lqr.armed, timeout=40.0)  # fallen: disarmed
    assert plant._fallen
    fut = client.call_async(Trigger.Request())
    try:
        h.spin_until(lambda: plant.finished, timeout=40.0)
    except Exception:  # the plant shut the context down at `duration`
        pass
    assert plant.finished and fut.done() and fut.result().success and plant.resets == 1
    for n in nodes:
        n.destroy_node()
    t_r = convert.stamp_to_ns(events[0].stamp)
    assert t_r < (duration - 0.1) * 1e9  # time to re-arm and hold before the end
    rec = np.array([(m.pose.pose.position.x, m.pose.pose.position.y,
                     m.pose.pose.orientation.y, m.twist.twist.linear.x,
                     m.twist.twist.angular.y) for m in gt])
    log = ClosedLoop().run((1.0, 0.0, 0.0), duration, pushes=TOPPLE, resets=(t_r * 1e-9,))
    assert [e[1] for e in log.info["events"]][-2:] == ["fallen", "reset"]
    assert len(rec) == len(log.t)
    qy = np.array([convert.yaw_pitch_to_quaternion(s[2], s[1])[1] for s in log.state])
    np.testing.assert_array_equal(rec, np.column_stack([log.state[:, [8, 9]], qy,
                                                        log.state[:, [3, 4]]]))
    after = log.t > t_r * 1e-9 + 0.05
    assert np.abs(log.state[after, 1]).max() < math.radians(3.0)  # standing again


def test_disturbance_door_fall_state_and_reset(ctx: Context) -> None:
    """One plant (starting 40° tilted: fallen), a test node as its only expected node
    and current PI: bad pushes are rejected and counted, a late one acts from the next
    step, the fall is ERROR, a reset stands the robot up and holds the plant until the
    test node acknowledges, and a second, unacknowledged one times out with a WARN
    naming it."""
    node = PlantNode(context=ctx, cli_args=[
        *FILE_ARGS, "-p", "expected_nodes:=[twipr_test]", "-p", "sim.initial_pitch:=0.7",
        "-p", "max_disturbance_force:=20.0"])
    h = Harness(ctx, [node])
    volts, ready, push = h.pub(MOTOR_VOLTAGES), h.pub(READY), h.pub(DISTURBANCE)
    ack = h.pub(RESET_ACK)
    events = h.listen(RESET_EVENT)
    h.also_subscribe(IMU_RAW)
    h.also_subscribe(JOINT_STATES)
    stamps: list[int] = []
    answered = [0]

    def on_current(msg) -> None:
        stamps.append(convert.stamp_to_ns(msg.header.stamp))
    h.node.create_subscription(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name, on_current,
                               MOTOR_CURRENTS.qos())

    def pi() -> None:  # the stand-in current PI: 0 V for every sample
        while answered[0] < len(stamps):
            volts.publish(convert.joint_state(stamps[answered[0]], convert.WHEEL_JOINTS,
                                              effort=[0.0, 0.0]))
            answered[0] += 1

    def spin_until(cond, timeout: float = 10.0) -> bool:
        return h.spin_until(lambda: (pi(), cond())[1], timeout)

    client = h.node.create_client(Trigger, RESET_SERVICE)
    assert h.spin_until(lambda: node.ready_gate.ready and client.service_is_ready()
                        and push.get_subscription_count() > 0)
    h.spin_for(0.2)
    entry = node.health.watch(DISTURBANCE.name)
    # the door (before sim time starts)
    bad = [(wrench(0, math.nan), "not finite"), (wrench(0, 25.0), "max_disturbance_force"),
           (wrench(0, 1.0, frame="odom"), "frame"), (wrench(0, 1.0, torque_z=0.5), "torque.z"),
           (wrench(round(61e9), 1.0), "ahead of sim time")]
    for i, (msg, reason) in enumerate(bad, start=1):
        push.publish(msg)
        assert h.spin_until(lambda i=i: entry.rejected == i), reason
        assert node._disturbance_status.level == WARN
        assert reason in node._disturbance_status.message
    assert node.stepper.pushes == [] and node.plant.force == 0.0
    # a reset before sim time runs has nothing to stand up
    fut = client.call_async(Trigger.Request())
    assert h.spin_until(fut.done)
    assert not fut.result().success and "not started" in fut.result().message
    ready.publish(String(data="twipr_test"))
    assert spin_until(lambda: node.k >= 40)
    fall = node._fall_status()
    assert fall.level == ERROR and "fallen" in fall.message
    # a push stamped in the past acts from the next step
    k_sent = node.k
    push.publish(wrench(0, 3.0))
    assert spin_until(lambda: node.plant.force == 3.0)
    assert "next step" in node._disturbance_status.message and node.stepper.push_stamp == 0
    assert node.k > k_sent
    push.publish(wrench(PERIOD_NS, 0.0))  # newer than the one in force, also past: next step
    assert spin_until(lambda: node.plant.force == 0.0)
    push.publish(wrench(0, 5.0))  # older than the message in force: superseded
    assert spin_until(lambda: "superseded" in node._disturbance_status.message)
    assert node.plant.force == 0.0 and entry.rejected == len(bad)
    # reset: answered, announced, held until acknowledged
    fut = client.call_async(Trigger.Request())
    assert h.spin_until(fut.done)
    res = fut.result()
    assert res.success and res.message.startswith("reset at t=")
    t_r = round(float(res.message.split("=")[1].split()[0]) * 1e9)
    fut2 = client.call_async(Trigger.Request())
    assert spin_until(lambda: fut2.done() and len(events) == 1)
    assert not fut2.result().success and "already pending" in fut2.result().message
    ev = events[0]
    assert convert.stamp_to_ns(ev.stamp) == t_r and ev.frame_id == "odom"
    assert node.k * PERIOD_NS == t_r and node._reset_hold
    s = node.plant.state
    assert s[1] == 0.0 and np.all(s[3:8] == 0.0)  # upright (flat floor), at rest
    h.spin_for(0.3)  # the stand-in PI has nothing to answer: the samples of t_r wait
    assert node.k * PERIOD_NS == t_r and max(stamps) < t_r
    ack.publish(String(data="twipr_test"))
    assert spin_until(lambda: node.k * PERIOD_NS > t_r + 10 * PERIOD_NS)
    assert node._reset_status.level == OK and "acknowledged" in node._reset_status.message
    assert node._fall_status().level == OK
    # a second reset nobody acknowledges: WARN after the timeout, naming the silent node
    node.reset_ack_timeout = 0.2
    fut = client.call_async(Trigger.Request())
    assert h.spin_until(fut.done) and fut.result().success
    assert spin_until(lambda: len(events) == 2 and not node._reset_hold)
    t_r2 = convert.stamp_to_ns(events[1].stamp)
    assert spin_until(lambda: node.k * PERIOD_NS > t_r2)
    st = node._reset_status
    assert st.level == WARN and "twipr_test" in st.message and "stepped on" in st.message
    node.destroy_node()
