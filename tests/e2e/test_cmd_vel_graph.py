"""Velocity commands through the real graph: the runner's trajectory, bit for bit.

The composed graph in lockstep with `cmd_vel.stamped: true` takes TwistStamped commands
sent ahead of sim time and applies each at its stamp's tick, so the same command schedule
must give the ROS-free runner's trajectory exactly (both run `OuterLoopCore`)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from twipr_msgs_py import convert
from twipr_msgs_py import topics as tp

pytestmark = pytest.mark.e2e

SEED = 3
COMMANDS = [(0.5 + 0.1 * i, 0.3, 0.4) for i in range(10)]  # (t [s], v, w), then silence
END = 3.5  # [s] sim time: the timeout, the stop and the hold are inside


def test_stamped_commands_give_the_runners_trajectory():
    from test_e2e_graph import WALL_TIMEOUT, GraphRun

    from twipr_bringup.offline.runner import ClosedLoop

    run = GraphRun(["--composed", "--wait-for-goal", "--seed", str(SEED),
                    "--set", "cmd_vel.stamped=true"], [tp.GROUND_TRUTH],
                   keep=(tp.GROUND_TRUTH.name,))
    try:
        pub = run.probe.node.create_publisher(tp.CMD_VEL_STAMPED.msg_class,
                                              tp.CMD_VEL_STAMPED.name,
                                              tp.CMD_VEL_STAMPED.qos())
        end = time.monotonic() + WALL_TIMEOUT
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        # sim time waits for the goal: the commands go out (a few times over, since a
        # reader may match after a writer's first messages, REFERENCE §10) before it; a
        # repeat is the same command at the same stamp and changes nothing
        for _ in range(5):
            for t, v, w in COMMANDS:
                msg = tp.CMD_VEL_STAMPED.msg_class()
                msg.header.stamp = convert.ns_to_stamp(round(t * 1e9))
                msg.twist.linear.x, msg.twist.angular.z = v, w
                pub.publish(msg)
            time.sleep(0.2)  # the sender's pacing; nothing waits on it
        run.goal("0.0", "0.0", "--wait")  # sim time starts: hold at the start pose
        assert run.until_sim(END, timeout=WALL_TIMEOUT), run.output[-3000:]
        run.stop()
    finally:
        run.close()
    assert "velocity mode at" in run.output and "velocity mode ended" in run.output
    raw = run.probe.raw[tp.GROUND_TRUTH.name]
    msgs = [deserialize_message(d, tp.GROUND_TRUTH.msg_class) for d in raw]
    stamps = np.array([convert.stamp_to_ns(m.header.stamp) for m in msgs])
    keep = np.concatenate([[True], np.diff(stamps) > 0])  # a re-sent sample once
    msgs = [m for m, k in zip(msgs, keep, strict=True) if k]
    stamps = stamps[keep]
    got = np.array([(m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x,
                     m.twist.twist.angular.y, m.twist.twist.angular.z) for m in msgs])
    # the probe may miss samples on a starved host (it is not part of lockstep): every
    # sample it got, spread over the whole run, is compared with the runner's at its stamp
    assert len(msgs) > 0.5 * END / tp.LQR_PERIOD and stamps[-1] >= (END - 0.5) * 1e9
    log = ClosedLoop(seed=SEED).run((0.0, 0.0, 0.0), float(stamps[-1]) * 1e-9 + tp.LQR_PERIOD,
                                    velocity=COMMANDS)
    t_ns = np.round(log.t * 1e9).astype(np.int64)
    idx = np.searchsorted(t_ns, stamps)
    assert np.array_equal(t_ns[idx], stamps)
    np.testing.assert_array_equal(got, log.state[idx][:, [8, 9, 3, 4, 5]])
    assert got[:, 0].max() > 0.1  # it drove
