"""LQR node (paper Sec. 4): reference + state feedback every 2.5 ms on each /odom.

Each estimate goes through `twipr_control.outer_loop.OuterLoopCore`, the ROS-free
runner's own per-tick logic (goals, plan, balance first, LQR, disarm); this node maps
messages onto it and reports what it did. On every /odom estimate stamped t_k it samples
the reference r(t_k)
(`twipr_control.reference.ReferenceGenerator`), expresses the estimate in the
reference's LQR coordinates (`lqr_state`) and publishes the two current setpoints
`i = u_ff − K (q − q_ref)` (`LqrController`, u = −K x convention) stamped t_k on
/motors/current_setpoints. K comes from `lqr.design` on `twipr_sim.plant.linearize` of
the controller's model (the `model` section), built by
`twipr_control.lqr.make_outer_loop` as in the ROS-free runner.

Goals: /goal_pose (geometry_msgs/PoseStamped in frame odom, RViz "2D Goal Pose").
A goal is accepted at the next estimate: at that tick t_k the generator plans from the
estimated pose of t_k (as the runner does at its goal tick), and the plan is published
on /plan (nav_msgs/Path, latched, stamped t_k = the plan's start). If no estimate has
arrived yet (the plant holds time at 0 until the first goal with wait_for_goal), a
provisional plan from the initial pose is published at once so the plant can start;
it is replaced by the real plan at the first tick.

Falls (docs/safety.md): when the estimated |pitch| passes `safety.crash_angle` the node
disarms: it publishes NaN setpoints (the ros2_control "no command": the current loops
output 0 V), reports `twipr_lqr: fall` ERROR "fallen ..." on /diagnostics at once,
rejects goals, and stays so until /twipr/reset_event. The estimated pitch is measured
from gravity (the estimator's tilt is the accelerometer's), so it needs no floor slope.
On a reset it clears the goal and, at the first estimate stamped at or after the reset,
holds where the robot stands and arms again. A node that joins a running graph (its
first estimate is stamped after t = 0, a respawn) also holds where the robot stands.

Balance first (docs/lqr_reference.md): when the motors saturate or the tracking error
leaves its bound the plan stops (a new /plan), `twipr_lqr: balance` turns WARN with the
reason, and the goal is planned anew (OK again) once the robot is balanced.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from twipr_control.goals import GoalRejectedError, goal_fields, validate_goal
from twipr_control.lqr import LqrParams, make_outer_loop
from twipr_control.outer_loop import BalanceParams, LqrNodeParams, OuterLoopCore, TickEvents
from twipr_control.ports import wire_outer_loop_ports
from twipr_control.reference import ReferenceParams, plan_path
from twipr_control.velocity import CmdVelParams, check_command
from twipr_msgs_py import convert
from twipr_msgs_py.health import ERROR, OK, WARN, Status
from twipr_msgs_py.node import (
    PERIOD_NS,
    GraphNode,
    ReadyGate,
    declare_sections,
    run_node,
)
from twipr_msgs_py.node.reset import NEVER, ResetHook
from twipr_msgs_py.topics import (
    CMD_VEL,
    CMD_VEL_STAMPED,
    GOAL_POSE,
    LQR,
    PI_PERIOD,
)
from twipr_sim.model import ModelParams
from twipr_sim.safety import SafetyParams

_DEG = math.pi / 180.0





class LqrNode(GraphNode):
    """Reference generator + LQR, event driven on /odom (400 Hz)."""

    def __init__(self, node_name: str = LQR, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)  # sim time from /clock
        values = declare_sections(self, [ModelParams, LqrParams, ReferenceParams,
                                         BalanceParams, CmdVelParams, LqrNodeParams,
                                         SafetyParams])
        self.crash_angle: float = SafetyParams.from_mapping(values["safety"]).crash_angle
        # the factory twipr_bringup.offline.runner builds its outer loop with, from the
        # controller's model (the `model` section), never from the simulated `robot`
        self.outer = make_outer_loop(ModelParams.from_mapping(values["model"]), values["lqr"],
                                     values["reference"])
        self.lqr_params, self.reference_params = self.outer.lqr, self.outer.reference
        self.A, self.B, self.design = self.outer.A, self.outer.B, self.outer.design
        self.plan_resolution: float = values["plan_resolution"]
        self.plan_max_poses: int = values["plan_max_poses"]
        # goals, plan, balance first, LQR and disarm: the runner's own core
        self.cmd_vel = CmdVelParams.from_mapping(values["cmd_vel"])
        self.core = OuterLoopCore(self.outer, self.crash_angle,
                                  BalanceParams.from_mapping(values["balance"]),
                                  cmd_vel=self.cmd_vel)
        self.controller = self.core.controller
        self.reference = self.core.generator
        wire_outer_loop_ports(self)  # /odom, /goal_pose -> setpoints, /plan
        cmd = CMD_VEL_STAMPED if self.cmd_vel.stamped else CMD_VEL
        self.sub_cmd_vel = self.create_subscription(cmd.msg_class, cmd.name, self._on_cmd_vel,
                                                    cmd.qos())
        self._commands: list[tuple[int, float, float]] = []  # (stamp [ns], v, w) waiting
        self.commands_taken = 0
        self.commands_clipped = 0
        self._mode_status = Status("mode", OK, "goal: holding (no goal yet)")
        self._last_stamp = -1
        self._last_bytes = b""
        self.goals_accepted = 0
        self.goals_rejected = 0
        self.goals_duplicate = 0  # re-deliveries of the goal last taken, ignored
        self._last_goal_msg: tuple[Any, ...] | None = None  # (stamp, frame, pose) taken
        self._robot_xy = (0.0, 0.0)  # newest estimated position [m] (goals are measured from it)
        self._goal_status = Status("goal", OK, "no goal yet")
        self.health.add(lambda: self._goal_status)
        self._fall_status = Status("fall", OK, "armed: upright")
        self.health.add(lambda: self._fall_status)
        self._balance_status = Status("balance", OK, "following the plan")
        self.health.add(lambda: self._balance_status)
        self.health.add(lambda: self._mode_status)
        self.reset_hook = ResetHook(self)
        self._hold_next = False  # hold where the robot stands at the next estimate
        self._goal_reset_ns = -1  # reset_hook.last_ns when the waiting goal was accepted
        self.ready_gate = ReadyGate(self, [self.pub_sp, (self.reset_hook.pub, 0)],
                                    [self.sub_odom])

    def _on_goal(self, msg: Any) -> None:
        """Validate a goal at the door; a rejected one leaves the robot doing what it did
        and is reported on /diagnostics at once (twipr-goal waits for that)."""
        frame, position, orientation = convert.pose_stamped_fields(msg)
        key = (convert.stamp_to_ns(msg.header.stamp), frame, tuple(position),
               tuple(orientation))
        if key == self._last_goal_msg:
            # the same message again (a sender re-sends until it sees /plan): taking it
            # would replan mid-move, so the trajectory would depend on the host's speed
            self.goals_duplicate += 1
            return
        try:
            goal = validate_goal(frame, position, orientation, self._robot_xy,
                                 self.reference_params.max_goal_distance)
            if not self.armed and self.reset_hook.pending_ns == NEVER:
                raise GoalRejectedError("controller", "disarmed: the robot has fallen; "
                                        "reset it first (twipr-reset)")
        except GoalRejectedError as exc:
            self.goals_rejected += 1
            door = self.health.watch(GOAL_POSE.name)  # counted on /diagnostics (inputs)
            door.rejected, door.last_reason = door.rejected + 1, f"goal rejected: {exc}"
            self.get_logger().warning(f"goal from {self.senders(GOAL_POSE.name)} "
                                      f"rejected: {exc}")
            self._goal_status = Status("goal", WARN, f"goal rejected: {exc}",
                                       goal_fields(frame, position, orientation, key[0]))
            self.health.publish()
            return
        self._goal_status = Status("goal", OK, f"goal X={goal[0]:.3f} m, Y={goal[1]:.3f} m, "
                                   f"yaw={goal[2]:.3f} rad accepted",
                                   goal_fields(frame, position, orientation, key[0]))
        # the goal's readers as this node knows them: a sender that has not discovered the
        # recorder yet learns from here that it must wait for the recorder's confirmation
        self._goal_status.values["goal readers"] = ",".join(sorted(
            {i.node_name for i in self.get_subscriptions_info_by_topic(GOAL_POSE.name)}))
        self.health.publish()
        self.core.take_goal(goal)
        self._last_goal_msg = key
        self._goal_reset_ns = self.reset_hook.last_ns  # the newest reset it came after
        self.get_logger().info(f"goal X={goal[0]:.3f} m, Y={goal[1]:.3f} m, "
                               f"yaw={goal[2]:.3f} rad received from "
                               f"{self.senders(GOAL_POSE.name)}")
        if self._last_stamp < 0:
            # Sim time has not started: announce acceptance with a provisional plan
            # (from the initial pose) so a plant with wait_for_goal starts.
            provisional = self.outer.generator()
            self._publish_plan(0, provisional.plan(0.0, (0.0, 0.0, 0.0), goal))

    def _on_cmd_vel(self, msg: Any) -> None:
        """A velocity command at the door: finite and within cmd_vel.reject_* (else
        ValueError: rejected and counted on /diagnostics); ignored while fallen. Taken at
        the next estimate (stamped: at the first one stamped at or after its stamp)."""
        twist = msg.twist if self.cmd_vel.stamped else msg
        v, w = float(twist.linear.x), float(twist.angular.z)
        check_command(v, w, self.cmd_vel)
        if not self.armed:
            raise ValueError("disarmed: the robot has fallen; reset it first (twipr-reset)")
        stamp = convert.stamp_to_ns(msg.header.stamp) if self.cmd_vel.stamped else -1
        self._commands.append((stamp, v, w))

    def _take_commands(self, stamp: int) -> None:
        """Hand the commands due at this estimate to the core (the newest one wins)."""
        due = [c for c in self._commands if c[0] <= stamp]
        if due:
            self._commands = [c for c in self._commands if c[0] > stamp]
            _, v, w = due[-1]
            self.core.take_velocity(v, w)
            self.commands_taken += len(due)

    def _publish_plan(self, stamp_ns: int, plan: Any) -> None:
        span = max(plan.arrival_time - plan.t0, 0.0)
        resolution = max(self.plan_resolution, span / (self.plan_max_poses - 1))
        poses = plan_path(plan, resolution)
        self.pub_plan.publish(convert.path(stamp_ns, poses))

    def _on_odom(self, data: bytes) -> None:
        stamp, fields = self._odom_reader.read(data)
        self.check_stamp(stamp, "estimate")
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:  # re-sent by a stalled plant: answer again
                self.pub_sp.publish(self._last_bytes)
            return
        values = convert.odometry_fields_values(*fields)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite estimate {values}")
        X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate = values
        self._robot_xy = (X, Y)
        t = (stamp // PERIOD_NS) * PI_PERIOD  # t_k = k·Ts [s], the runner's float
        if stamp >= self.reset_hook.pending_ns:
            self._rearm(stamp)
        elif self._last_stamp < 0 and stamp > 0:
            self._hold_next = True  # joined a running graph (respawned)
            self.get_logger().info(f"joined at t = {t:.4f} s: holding where the robot stands")
        if self._hold_next:  # a reset or a respawn: the new (empty) plan goes on /plan
            self._hold_next = False
            self._publish_plan(stamp, self.core.hold(t, (X, Y, yaw)))
        if self._commands:
            self._take_commands(stamp)
        taking_goal = self.core.goal_waiting and self.core.armed
        i_l, i_r, ev = self.core.tick(t, X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate)
        self._last_stamp = stamp
        self._last_bytes = self._sp_t.pack(stamp, i_l, i_r)  # NaN, NaN: "no command"
        self.pub_sp.publish(self._last_bytes)
        self._report(stamp, t, ev, taking_goal)

    def _report(self, stamp: int, t: float, ev: TickEvents, taking_goal: bool) -> None:
        """Publish a new plan, log and put on /diagnostics what the core's tick did."""
        if ev.fell is not None:
            self._disarm(t, ev.fell)
        if ev.rejected:
            self.get_logger().error(f"goal rejected: {ev.rejected}")
        if ev.command is not None or ev.mode or ev.timed_out:
            self._report_velocity(t, ev)
        if ev.plan is not None:
            self._publish_plan(stamp, ev.plan)
            plan = ev.plan
            if ev.retimed:
                text = (f"balance first: plan stopped at t = {t:.4f} s ({ev.retimed}); "
                        f"the goal is planned anew once the robot is balanced")
                self._balance_status = Status("balance", WARN, text,
                                              {"stops": str(self.core.retimes)})
                self.get_logger().warning(text)
                self.health.publish()
            elif ev.resumed:
                text = f"balanced again at t = {t:.4f} s: goal planned anew"
                self._balance_status = Status("balance", OK, text,
                                              {"stops": str(self.core.retimes)})
                self.get_logger().info(text + f", arrival at t={plan.arrival_time:.3f} s")
                self.health.publish()
            elif taking_goal:
                self.goals_accepted += 1
                self.get_logger().info(
                    f"planned to {plan.goal} from t={t:.4f} s, arrival at "
                    f"t={plan.arrival_time:.3f} s")

    def _report_velocity(self, t: float, ev: TickEvents) -> None:
        """The mode, clipping and the timeout of velocity commands, logged and on
        /diagnostics (`twipr_lqr: mode`)."""
        log = self.get_logger()
        if ev.mode == "velocity":
            log.info(f"velocity mode at t = {t:.4f} s (a goal being followed is cancelled)")
        elif ev.mode == "goal":
            log.info(f"velocity mode ended at t = {t:.4f} s: stopped, holding where it stands")
        if ev.timed_out:
            log.info(f"no /cmd_vel for {self.cmd_vel.timeout:g} s at t = {t:.4f} s: stopping")
        if ev.clipped:
            self.commands_clipped += 1
            log.warning(f"/cmd_vel clipped: {ev.clipped}", throttle_duration_sec=2.0)
        level = WARN if ev.clipped else OK
        if self.core.mode == "velocity":
            v, w = self.core.velocity.target if self.core.velocity else (0.0, 0.0)
            text = f"velocity: v = {v:+.3f} m/s, w = {w:+.3f} rad/s"
            if ev.clipped:
                text += f" (clipped: {ev.clipped})"
            elif ev.timed_out:
                text = "velocity: no command for the timeout, stopping"
        else:
            text = "goal: holding where it stopped" if ev.mode == "goal" else "goal"
        values = {"commands taken": str(self.commands_taken),
                  "commands clipped": str(self.commands_clipped)}
        changed = level != self._mode_status.level or ev.mode or ev.timed_out
        self._mode_status = Status("mode", level, text, values)
        if changed:
            self.health.publish()

    @property
    def armed(self) -> bool:
        """The outer loop commands the motors (False: fallen, disarmed until a reset)."""
        return self.core.armed

    @property
    def fallen_at(self) -> float | None:
        """Sim time [s] of the fall that disarmed it (None: armed)."""
        return self.core.fallen_at

    def _disarm(self, t: float, pitch: float) -> None:
        """The robot fell (the core disarmed): ERROR "fallen" on /diagnostics."""
        text = (f"fallen: |pitch| {abs(pitch) / _DEG:.2f} deg > crash angle "
                f"{self.crash_angle / _DEG:.2f} deg at t = {t:.4f} s; disarmed (0 A, motors "
                "0 V) until a reset (twipr-reset)")
        self._fall_status = Status("fall", ERROR, text, {
            "fallen at [s]": repr(t), "pitch [rad]": repr(pitch),
            "crash angle [rad]": repr(self.crash_angle)})
        self.get_logger().error(text)
        self.health.publish()

    def _rearm(self, stamp: int) -> None:
        """The first estimate stamped at or after a reset: goal cleared, hold where the
        robot stands, armed."""
        t_reset = self.reset_hook.apply()
        if self._goal_reset_ns < t_reset:  # sent before the reset: cleared
            self.core.take_goal(None)
        self._hold_next = True
        was = self.armed
        self._fall_status = Status("fall", OK, f"armed again by the reset at "
                                   f"t = {t_reset * 1e-9:.4f} s", {"reset at [s]":
                                                                    repr(t_reset * 1e-9)})
        self.get_logger().info(f"reset at t = {t_reset * 1e-9:.4f} s applied: "
                               f"{'re-armed, ' if not was else ''}holding where the robot "
                               "stands")
        self.health.publish()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-lqr."""
    return run_node(lambda: LqrNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
