"""Host node: your own per-tick outer-loop controller in the graph, in the LQR's place.

`twipr-bringup --replace twipr_lqr=MODULE:CLASS` starts this node under the name
twipr_lqr with the parameter `controller` = MODULE:CLASS (a factory of the per-tick
contract, `twipr_bringup.controller.contract`). It keeps the graph's side of the
contract (docs/controller_contract.md) so the controller only computes:

- /odom (400 Hz, reliable) → `controller.step(t_k, estimate)` → /motors/current_setpoints
  stamped with the estimate's t_k; an estimate stamped as the last one (a stalled plant
  re-sending) gets the same answer again;
- /goal_pose, checked at the door (`twipr_control.goals.validate_goal`, a re-delivered
  goal ignored), taken at the next estimate: `controller.goal(t_k, pose, goal)`, its poses
  on /plan (latched; before sim time runs a provisional one, so a plant with
  wait_for_goal starts);
- the ready gate (/twipr/ready once /odom and the setpoint readers are matched), resets
  (/twipr/reset_event acknowledged on /twipr/reset_ack, applied at the first estimate
  stamped at or after it: `controller.reset`), falls (|pitch| over safety.crash_angle:
  NaN setpoints, "no command", until a reset) and /diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from twipr_bringup.controller.contract import Estimate, load_controller
from twipr_control.goals import GoalRejectedError, validate_goal
from twipr_control.ports import wire_outer_loop_ports
from twipr_control.reference import ReferenceParams
from twipr_msgs_py import convert
from twipr_msgs_py.health import ERROR, OK, WARN, Status
from twipr_msgs_py.node import PERIOD_NS, GraphNode, ReadyGate, declare_sections, run_node
from twipr_msgs_py.node.reset import ResetHook
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import (
    LQR,
    LQR_PERIOD,
    PI_PERIOD,
)
from twipr_sim.model import ModelParams
from twipr_sim.safety import SafetyParams

_NAN = math.nan


@dataclass(frozen=True)
class ControllerHostParams(Section):
    """Parameters of the controller host node itself."""

    controller: str = param("", "", "MODULE:CLASS of the per-tick outer-loop controller it "
                            "runs (twipr_bringup.controller.contract; set by twipr-bringup "
                            "--replace)")


class ControllerHostNode(GraphNode):
    """Runs a per-tick controller on each /odom estimate (400 Hz)."""

    def __init__(self, node_name: str = LQR, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)  # sim time from /clock
        values = declare_sections(self, [ControllerHostParams, ModelParams, SafetyParams,
                                         ReferenceParams])
        target = values["controller"]
        self.crash_angle: float = SafetyParams.from_mapping(values["safety"]).crash_angle
        self.max_goal_distance: float = values["reference"]["max_goal_distance"]
        factory = load_controller(target)
        self.model = ModelParams.from_mapping(values["model"])
        self.controller = factory(self.model, LQR_PERIOD)
        wire_outer_loop_ports(self)  # /odom, /goal_pose -> setpoints, /plan
        self._goal: tuple[float, float, float] | None = None  # taken at the next estimate
        self._last_goal_msg: tuple[Any, ...] | None = None
        self._last_stamp = -1
        self._last_bytes = b""
        self._robot_xy = (0.0, 0.0)
        self.armed = True
        self._status = Status("controller", OK, f"{target} armed")
        self.health.add(lambda: self._status)
        self.reset_hook = ResetHook(self)
        self.ready_gate = ReadyGate(self, [self.pub_sp, (self.reset_hook.pub, 0)],
                                    [self.sub_odom])

    def _on_goal(self, msg: Any) -> None:
        frame, position, orientation = convert.pose_stamped_fields(msg)
        key = (convert.stamp_to_ns(msg.header.stamp), frame, tuple(position),
               tuple(orientation))
        if key == self._last_goal_msg:
            return  # re-delivered (a sender re-sends until it sees /plan)
        try:
            goal = validate_goal(frame, position, orientation, self._robot_xy,
                                 self.max_goal_distance)
            if not self.armed:
                raise GoalRejectedError("controller", "disarmed: the robot has fallen; "
                                        "reset it first (twipr-reset)")
        except GoalRejectedError as exc:
            self._status = Status("controller", WARN, f"goal rejected: {exc}")
            self.health.publish()
            return
        self._goal, self._last_goal_msg = goal, key
        if self._last_stamp < 0:  # sim time has not started: a provisional plan
            self.pub_plan.publish(convert.path(0, [(0.0, 0.0, 0.0), goal]))

    def _on_odom(self, data: bytes) -> None:
        stamp, fields = self._odom_reader.read(data)
        self.check_stamp(stamp, "estimate")
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:  # re-sent by a stalled plant: answer again
                self.pub_sp.publish(self._last_bytes)
            return
        est = Estimate(*convert.odometry_fields_values(*fields))
        if not all(math.isfinite(v) for v in est):
            raise ValueError(f"non-finite estimate {tuple(est)}")
        t = (stamp // PERIOD_NS) * PI_PERIOD  # t_k [s], the runner's float
        pose = (est.X, est.Y, est.yaw)
        self._robot_xy = pose[:2]
        if self._last_stamp < 0 or stamp >= self.reset_hook.pending_ns:
            if stamp >= self.reset_hook.pending_ns:
                self.reset_hook.apply()
                self._goal = None
                self.armed = True
                self._status = Status("controller", OK, "armed again by a reset")
            self.controller.reset(t, pose)
        if self.armed and abs(est.pitch) > self.crash_angle:
            self.armed = False
            self._goal = None
            self._status = Status("controller", ERROR, f"fallen at t = {t:.4f} s: disarmed "
                                  "(no command) until a reset (twipr-reset)")
            self.health.publish()
        i_l = i_r = _NAN
        if self.armed:
            if self._goal is not None:
                goal, self._goal = self._goal, None
                try:
                    poses = self.controller.goal(t, pose, goal)
                except ValueError as exc:
                    self._status = Status("controller", WARN, f"goal {goal} rejected: {exc}")
                else:
                    self.pub_plan.publish(convert.path(stamp, list(poses)))
            i_l, i_r = (float(v) for v in self.controller.step(t, est))
        self._last_stamp = stamp
        self._last_bytes = self._sp_t.pack(stamp, i_l, i_r)
        self.pub_sp.publish(self._last_bytes)


def main(args: Sequence[str] | None = None) -> int:
    """`python -m twipr_bringup.controller.host_node --ros-args -p controller:=MODULE:CLASS`."""
    return run_node(lambda: ControllerHostNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
