"""/cmd_vel at the LQR node on a private Context: the runner's core, the door, the mode."""

from __future__ import annotations

import math

from harness import FILE_ARGS, Harness
from rclpy.context import Context

from twipr_msgs_py import convert
from twipr_msgs_py.health import OK, WARN
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.topics import (
    CLOCK,
    CMD_VEL,
    CMD_VEL_STAMPED,
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    ODOM,
)

TICK_NS = 10 * PERIOD_NS
COMMANDS = [(0.2 + 0.1 * i, 0.3, 0.5) for i in range(8)]  # (t [s], v, w): 0.8 s of commands


def _twist_stamped(t: float, v: float, w: float) -> object:
    msg = CMD_VEL_STAMPED.msg_class()
    msg.header.stamp = convert.ns_to_stamp(round(t * 1e9))
    msg.twist.linear.x, msg.twist.angular.z = v, w
    return msg


def _statuses(diags: list, name: str) -> list[tuple[int, str]]:
    return [(s.level[0], s.message) for d in diags for s in d.status if s.name == name]


def test_stamped_commands_act_at_their_tick_as_in_the_runner(ctx: Context) -> None:
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_control.lqr_node import LqrNode
    from twipr_control.outer_loop import OuterLoopCore

    loop = ClosedLoop()
    log = loop.run(None, 2.0, velocity=COMMANDS)  # the estimates of a run that drives
    node = LqrNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "cmd_vel.stamped:=true"])
    h = Harness(ctx, [node])
    odom, cmd, clock = h.pub(ODOM), h.pub(CMD_VEL_STAMPED), h.pub(CLOCK)
    sps, diags = h.listen(CURRENT_SETPOINTS), h.listen(DIAGNOSTICS)
    h.also_subscribe(CURRENT_SETPOINTS)
    assert h.spin_until(lambda: node.ready_gate.ready and cmd.get_subscription_count() > 0)
    for c in COMMANDS:  # all sent ahead: each acts at the first tick at or after its stamp
        cmd.publish(_twist_stamped(*c))
    assert h.spin_until(lambda: len(node._commands) == len(COMMANDS))
    core = OuterLoopCore(loop.outer, loop.crash_angle, loop.balance, loop.lqr_dt,
                         loop.cmd_vel)
    due = {math.ceil(t / loop.lqr_dt - 1e-9): (v, w) for t, v, w in COMMANDS}
    for j, est in enumerate(log.estimate):
        msg = convert.odometry(j * TICK_NS, *est)
        if j % 40 == 0:
            clock.publish(CLOCK.msg_class(clock=convert.ns_to_stamp(j * TICK_NS)))
        odom.publish(msg)
        assert h.spin_until(lambda j=j: len(sps) == j + 1)
        if j in due:
            core.take_velocity(*due[j])
        i_l, i_r, _ = core.tick(j * loop.lqr_dt, *convert.odometry_values(msg))
        assert tuple(sps[-1].effort) == (i_l, i_r), j
    assert node.core.mode == "velocity" and node.commands_taken == len(COMMANDS)
    modes = _statuses(diags, f"{node.get_name()}: mode")
    assert any(level == OK and msg.startswith("velocity: v = +0.300") for level, msg in modes)
    node.destroy_node()


def test_garbage_commands_are_rejected_and_counted_and_limits_reported(ctx: Context) -> None:
    from twipr_control.lqr_node import LqrNode

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, cmd = h.pub(ODOM), h.pub(CMD_VEL)
    sps, diags = h.listen(CURRENT_SETPOINTS), h.listen(DIAGNOSTICS)
    h.also_subscribe(CURRENT_SETPOINTS)
    assert h.spin_until(lambda: node.ready_gate.ready and cmd.get_subscription_count() > 0)
    bad = [(math.nan, 0.0), (math.inf, 0.0), (1e9, 0.0), (0.0, math.nan), (0.0, -1e9)]
    for v, w in bad:
        msg = CMD_VEL.msg_class()
        msg.linear.x, msg.angular.z = v, w
        cmd.publish(msg)
    door = node.health.watch(CMD_VEL.name)
    assert h.spin_until(lambda: door.rejected == len(bad))
    assert not node._commands
    too_fast = CMD_VEL.msg_class()
    too_fast.linear.x = 1.0  # within the door, beyond the envelope: clipped, reported
    cmd.publish(too_fast)
    assert h.spin_until(lambda: len(node._commands) == 1)
    odom.publish(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0))
    assert h.spin_until(lambda: len(sps) == 1)  # it keeps answering
    assert node.core.mode == "velocity" and node.commands_clipped == 1
    assert h.spin_until(lambda: any(level == WARN and "clipped" in msg for level, msg in
                                    _statuses(diags, f"{node.get_name()}: mode")))
    assert door.rejected == len(bad)
    node.destroy_node()
