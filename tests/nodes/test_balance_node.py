"""The LQR node runs the runner's outer-loop core: balance first on a private Context."""

from __future__ import annotations

from harness import FILE_ARGS, Harness
from rclpy.context import Context

from twipr_msgs_py import convert
from twipr_msgs_py.health import WARN
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.topics import CLOCK, CURRENT_SETPOINTS, DIAGNOSTICS, GOAL_POSE, ODOM, PLAN

GOAL = (1.0, 0.0, 0.0)
PUSH = (1.0, 2.0, 0.1)  # [s, N, s] during the 1 m move


def test_lqr_node_stops_and_resumes_the_plan_exactly_as_the_runner(ctx: Context) -> None:
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_control.lqr_node import LqrNode
    from twipr_control.outer_loop import OuterLoopCore

    loop = ClosedLoop()
    log = loop.run(GOAL, 2.9, pushes=[PUSH])
    kinds = [what for _, what in loop.events]
    assert len(kinds) == 2 and kinds[1] == "resumed", loop.events  # a stop, then a resume

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, goal, clock = h.pub(ODOM), h.pub(GOAL_POSE), h.pub(CLOCK)
    sps, plans, diags = h.listen(CURRENT_SETPOINTS), h.listen(PLAN), h.listen(DIAGNOSTICS)
    h.also_subscribe(CURRENT_SETPOINTS)
    assert h.spin_until(lambda: node.ready_gate.ready and goal.get_subscription_count() > 0)
    goal.publish(convert.goal_pose(*GOAL))
    assert h.spin_until(lambda: len(plans) == 1)  # provisional plan before t = 0
    core = OuterLoopCore(loop.outer, loop.crash_angle, loop.balance, loop.lqr_dt)
    core.take_goal(GOAL)
    for j, est in enumerate(log.estimate):
        msg = convert.odometry(j * 10 * PERIOD_NS, *est)
        if j % 40 == 0:  # sim time, as the plant serves it (stamps stay within 1 s of it)
            clock.publish(CLOCK.msg_class(clock=convert.ns_to_stamp(j * 10 * PERIOD_NS)))
        odom.publish(msg)
        assert h.spin_until(lambda j=j: len(sps) == j + 1)
        i_l, i_r, _ = core.tick(j * 10 * 0.25e-3, *convert.odometry_values(msg))
        assert tuple(sps[-1].effort) == (i_l, i_r), j
    # the runner's estimates went through /odom once more (a second quaternion round trip
    # moves their last bits), so the runner's own setpoints are not the reference here;
    # the graph equals the runner bit for bit in tests/e2e/test_multihost.py
    assert node.core.retimes == 1 and core.retimes == 1 and not core.stopped_for
    assert len(plans) == 4  # provisional, the goal's, the stop, the resumed goal
    warned = [s.message for d in diags for s in d.status
              if s.level[0] == WARN and s.message.startswith("balance first")]
    assert warned and ("saturated" in warned[0] or "pitch error" in warned[0]), \
        [s.message for d in diags for s in d.status]
    node.destroy_node()
