"""Current PI node (paper Sec. 3): one motor's current loop at 4 kHz.

Launched twice from this class (parameter `side` = left | right; node names
twipr_current_pi_left / twipr_current_pi_right). Subscribes /motors/currents (INA219
samples of both motors, every 0.25 ms step) and /motors/current_setpoints (LQR, every
2.5 ms); publishes /motors/<side>/voltage. The PI core comes from
`twipr_control.current_pi.current_pi_for_robot`, the factory the ROS-free runner uses.

Latency model (docs/architecture.md): the voltage of step k uses the current sample of
t_k and the newest setpoint stamped ≤ t_{k−1}. In lockstep the node *waits* for that
setpoint (the one of LQR tick ⌊(k−1)/10⌋·10) if it is not there yet, so the result never
depends on scheduling (so does paced realtime); in freerun it uses the newest setpoint it
has and counts the step as late if that is older than the model says.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

from twipr_control.current_pi import DESIGN_NAMES, CurrentPiConfig, current_pi_for_robot
from twipr_msgs_py import convert
from twipr_msgs_py.node_common import (
    LQR_PERIOD_NS,
    PERIOD_NS,
    PI_LEFT,
    CdrTemplate,
    GraphNode,
    JointStateReader,
    MissCounter,
    ParamInfo,
    ReadyGate,
    declare_tree,
    robot_params,
    robot_tree,
    run_node,
    section_defaults,
    section_infos,
)
from twipr_msgs_py.topics import (
    CLOCK_MODES,
    CURRENT_SETPOINTS,
    LEFT_JOINT,
    MOTOR_CURRENTS,
    PI_PERIOD,
    RIGHT_JOINT,
)
from twipr_msgs_py.topics import voltage_topic as _voltage_topic

CURRENT_PI_INFO: dict[str, ParamInfo] = {
    "current_pi.design": ParamInfo("current PI design of both loops", choices=DESIGN_NAMES),
    "current_pi.settling_time": ParamInfo("robust PI target 2 % settling time [s]", 1e-5, 1.0),
    "current_pi.band": ParamInfo("settling band of the robust PI (0.02 = 2 %)", 1e-4, 0.5),
}


class CurrentPiNode(GraphNode):
    """One motor's discrete current PI, driven by /motors/currents (4 kHz)."""

    def __init__(self, node_name: str = PI_LEFT, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)  # sim time from /clock
        default_side = "right" if self.get_name().endswith("right") else "left"
        shared = declare_tree(self, {
            "robot": robot_tree(), "current_pi": section_defaults(CurrentPiConfig()),
        }, section_infos(CURRENT_PI_INFO))
        mine = declare_tree(self, {
            "side": default_side,
            "design": shared["current_pi"]["design"],
            "clock_mode": "lockstep",
        }, {
            "side": ParamInfo("which motor this loop drives", choices=("left", "right")),
            "design": ParamInfo("current PI design (default current_pi.design)",
                                choices=DESIGN_NAMES),
            "clock_mode": ParamInfo("lockstep, realtime: wait for the setpoint the latency "
                                    "model names; freerun: use the newest",
                                    choices=CLOCK_MODES),
        })
        self.side: str = mine["side"]
        self.design: str = mine["design"]
        # lockstep and paced realtime wait for the model's setpoint; freerun takes the newest
        self.lockstep = mine["clock_mode"] != "freerun"
        # the factory twipr_bringup.runner builds its two PIs with
        self.pi = current_pi_for_robot(robot_params(shared), shared["current_pi"], PI_PERIOD,
                                       self.design)
        self._index = 0 if self.side == "left" else 1
        joint = LEFT_JOINT if self.side == "left" else RIGHT_JOINT
        vt = _voltage_topic(self.side)
        self._template = CdrTemplate(convert.joint_state(0, [joint], effort=[0.0]),
                                     ["effort[0]"])
        wheel = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0])
        self._reader = JointStateReader(wheel)
        self._sp_reader = JointStateReader(wheel)
        self.pub = self.create_publisher(vt.msg_class, vt.name, vt.qos())
        self.sub_i = self.create_subscription(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name,
                                              self._on_current, MOTOR_CURRENTS.qos(), raw=True)
        self.sub_sp = self.create_subscription(
            CURRENT_SETPOINTS.msg_class, CURRENT_SETPOINTS.name, self._on_setpoint,
            CURRENT_SETPOINTS.qos(), raw=True)
        # setpoints received but not yet in force: (stamp [ns], value [A])
        self._queue: deque[tuple[int, float]] = deque()
        self._sp_stamp = -1  # stamp of the setpoint in force [ns] (-1: none yet, 0 A)
        self._sp = 0.0  # setpoint in force [A]
        self._pending: tuple[int, float] | None = None  # (stamp [ns], sample [A])
        self._last_stamp = -1  # stamp of the last voltage published [ns]
        self._last_bytes = b""
        self.late = MissCounter(self, "steps computed with a setpoint older than the model's",
                                enabled=not self.lockstep)
        self.ready_gate = ReadyGate(self, [self.pub], [self.sub_i, self.sub_sp])

    def _on_current(self, data: bytes) -> None:
        stamp, values = self._reader.read(data)
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:  # the plant re-sent its step: answer again
                self.pub.publish(self._last_bytes)
            return
        self._pending = (stamp, values[self._index])
        self._compute()

    def _on_setpoint(self, data: bytes) -> None:
        stamp, values = self._sp_reader.read(data)
        if (self._queue and stamp <= self._queue[-1][0]) or stamp <= self._sp_stamp:
            return  # duplicate (re-sent) setpoint
        self._queue.append((stamp, values[self._index]))
        if self._pending is not None:
            self._compute()

    def _compute(self) -> None:
        stamp, i_meas = self._pending  # type: ignore[misc]
        prev = stamp - PERIOD_NS  # t_{k−1} [ns]
        q = self._queue
        while q and q[0][0] <= prev:
            self._sp_stamp, self._sp = q.popleft()
        if prev >= 0:
            need = (prev // LQR_PERIOD_NS) * LQR_PERIOD_NS  # LQR tick the model names
            if self._sp_stamp < need:
                if self.lockstep:
                    return  # wait for it (arrives via _on_setpoint)
                self.late.count += 1
        self.late.total += 1
        self._pending = None
        v = self.pi.step(self._sp, i_meas)
        self._last_stamp = stamp
        self._last_bytes = self._template.pack(stamp, v)
        self.pub.publish(self._last_bytes)

    def destroy_node(self) -> None:
        if not self.lockstep:
            self.late.report(final=True)
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-current-pi (use -p side:=right -r __node:=twipr_current_pi_right)."""
    return run_node(lambda: CurrentPiNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
