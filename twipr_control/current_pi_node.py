"""Current PI node (paper Sec. 3): both motors' current loops at 4 kHz, one node.

One dual-channel node, as one motor-driver board runs both H-bridges: it subscribes
/motors/currents (INA219 samples of both motors, every 0.25 ms step) and
/motors/current_setpoints (LQR, every 2.5 ms) and publishes both voltage commands in one
JointState on /motors/voltages. Each wheel has its own PI core from
`twipr_control.current_pi.current_pi_for_model`, the factory the ROS-free runner uses.

Latency model (docs/architecture.md): the voltages of step k use the current samples of
t_k and the newest setpoints stamped ≤ t_{k−1}. In lockstep (and paced realtime) the node
*waits* for that setpoint (the one of LQR tick ⌊(k−1)/10⌋·10) if it is not there yet, so
the result never depends on scheduling; in freerun it uses the newest setpoint it has and
counts the step as late if that is older than the model says.

Safety (docs/safety.md): a setpoint pair of NaN is the LQR's "no command" (disarmed,
after a fall; the ros2_control convention): it passes the door, and while it is in force
the node outputs 0 V with the integrals cleared. A setpoint older than `stale_timeout`
[s, sim time] at a step (freerun, or an LQR that died) ramps the voltages to 0 at
`stale_ramp_rate` [V/s]; fresh input re-arms. On /twipr/reset_event the integrals are
cleared and setpoints from before the reset void (0 A) from the first sample stamped at
or after the reset on, and the node acknowledges on /twipr/reset_ack.

All of this per-sample logic is `twipr_control.current_loop.CurrentLoopCore`, the core the
ROS-free runner calls too; the node decodes, calls it and encodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import isfinite as _isfinite
from math import isnan as _isnan
from typing import Any

from twipr_control.current_loop import CurrentLoopCore
from twipr_control.current_loop import CurrentPiNodeParams as CurrentPiNodeParams
from twipr_control.current_pi import CurrentPiConfig, InputWatchdog, current_pi_for_model
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, JointStateReader
from twipr_msgs_py.health import OK, WARN, Status
from twipr_msgs_py.node import (
    GraphNode,
    MissCounter,
    ReadyGate,
    declare_sections,
    run_node,
)
from twipr_msgs_py.node.reset import ResetHook
from twipr_msgs_py.topics import (
    CURRENT_PI,
    CURRENT_SETPOINTS,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    PI_PERIOD,
)
from twipr_sim.model import ModelParams
from twipr_sim.params import DriverDelay

ARMED = InputWatchdog.ARMED


def _check_finite(what: str, values: tuple[float, ...]) -> None:
    """Reject a message with a non-finite value at the door (ValueError: the subscription
    guard counts it and reports it on /diagnostics; the PI state is left untouched)."""
    left, right = values  # both wheels, in template order (4 kHz: no generator here)
    if not (_isfinite(left) and _isfinite(right)):
        raise ValueError(f"non-finite {what} {tuple(values)}")


def _check_setpoint(values: tuple[float, ...]) -> None:
    """The door of the setpoints: finite, or NaN on both wheels (the LQR disarmed: "no
    command"); ±inf and a single NaN are garbage (ValueError)."""
    left, right = values
    if not (_isfinite(left) and _isfinite(right)) and not (_isnan(left) and _isnan(right)):
        raise ValueError(f"non-finite current setpoint {tuple(values)} (only NaN on both "
                         "wheels means disarmed)")


class CurrentPiNode(GraphNode):
    """Both motors' discrete current PIs, driven by /motors/currents (4 kHz)."""

    def __init__(self, node_name: str = CURRENT_PI, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)  # sim time from /clock
        values = declare_sections(self, [ModelParams, DriverDelay, CurrentPiConfig,
                                         CurrentPiNodeParams])
        config = CurrentPiConfig.from_mapping(values["current_pi"])
        self.design: str = values["design"] or config.design
        # lockstep and paced realtime wait for the model's setpoint; freerun takes the newest
        self.lockstep = values["clock_mode"] != "freerun"
        # the factory twipr_bringup.offline.runner builds its two PIs with (left, right):
        # designed from the model; of `robot` only the driver's own delay of each wheel
        # (model: -1; fitted, or derived per wheel from the driver's timing)
        model = ModelParams.from_mapping(values["model"])
        d_l, d_r = DriverDelay.from_mapping(values["robot"]).delays  # [samples]
        pis = (current_pi_for_model(model, config, PI_PERIOD, self.design, driver_delay=d_l),
               current_pi_for_model(model, config, PI_PERIOD, self.design, driver_delay=d_r))
        wheels = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0])
        self._reader = JointStateReader(wheels)  # the plant's samples (untagged)
        # commands carry the run id in header.frame_id: the voltages it sends, and the
        # setpoints it takes (only the run's own LQR's; `twipr_msgs_py.node.commander`)
        self._template = self.tagged(
            convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0]),
            lambda m: CdrTemplate(m, ["effort[0]", "effort[1]"]))
        self._sp_reader = self.tagged(
            convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0]), JointStateReader)
        self._sp_gate = self.commands.gate(CURRENT_SETPOINTS.name)
        self.pub = self.create_publisher(MOTOR_VOLTAGES.msg_class, MOTOR_VOLTAGES.name,
                                         MOTOR_VOLTAGES.qos())
        self.sub_i = self.create_subscription(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name,
                                              self._on_current, MOTOR_CURRENTS.qos(), raw=True)
        self.sub_sp = self.create_subscription(
            CURRENT_SETPOINTS.msg_class, CURRENT_SETPOINTS.name, self._on_setpoint,
            CURRENT_SETPOINTS.qos(), raw=True)
        self.late = MissCounter(self, "steps computed with a setpoint older than the model's",
                                enabled=not self.lockstep)
        self.watchdog = InputWatchdog(values["stale_timeout"], values["stale_ramp_rate"],
                                      PI_PERIOD)
        self._last_bytes = b""
        self._cur_stamp = -1  # newest current sample's stamp [ns]
        self.reset_hook = ResetHook(self)
        # the per-sample logic (setpoint queue, watchdog, reset): the runner's own core
        self.core = CurrentLoopCore(pis, self.watchdog, self.lockstep, self.reset_hook,
                                    self.late)
        self.pis = pis
        self.health.add(self._output_status)
        self.ready_gate = ReadyGate(self, [self.pub, (self.reset_hook.pub, 0)],
                                    [self.sub_i, self.sub_sp])

    @property
    def stale_steps(self) -> int:
        """Steps computed on a stale setpoint (ramped)."""
        return self.core.stale_steps

    @property
    def disarmed_steps(self) -> int:
        """Steps at 0 V because the LQR disarmed."""
        return self.core.disarmed_steps

    def _setpoint_age(self) -> str:
        if self.core.sp_stamp < 0:
            return "no setpoint in force yet"
        return f"newest setpoint from {self.core.sp_stamp * 1e-9:.4f} s"

    def _output_status(self) -> Status:
        """`<node>: output` on /diagnostics: armed, stale (ramping to 0 V) or disarmed."""
        wd = self.watchdog
        values = {"stale steps": self.stale_steps, "disarmed steps": self.disarmed_steps,
                  "resets": self.reset_hook.applied,
                  "setpoint stamp [s]": self.core.sp_stamp * 1e-9,
                  "current sample stamp [s]": self._cur_stamp * 1e-9}
        age = self.sim_time() - max(self._cur_stamp, 0) * 1e-9
        if self._cur_stamp >= 0 and age > wd.timeout_ns * 1e-9:
            return Status("output", WARN, f"stale: no current sample for {age:.3f} s of sim "
                          "time (the plant holds the voltage, then 0 V)", values)
        if wd.state == wd.STALE:
            return Status("output", WARN, f"stale: {self._setpoint_age()}; voltages ramped "
                          "to 0 V", values)
        if wd.state == wd.DISARMED:
            return Status("output", WARN, "disarmed by the LQR (NaN setpoints): 0 V", values)
        return Status("output", OK, "armed", values)

    def _on_current(self, data: bytes) -> None:
        stamp, values = self._reader.read(data)
        _check_finite("current sample", values)  # the door: a NaN would poison the PI
        self.check_stamp(stamp, "current sample")
        if not self.core.offer_sample(stamp, values):
            if stamp == self.core.last_stamp:  # the plant re-sent its step: answer again
                self.pub.publish(self._last_bytes)
            return
        self._compute()

    def _on_setpoint(self, data: bytes) -> None:
        if not self._sp_gate.passes(data):  # one bytes compare: the run's own LQR?
            return
        stamp, values = self._sp_reader.read(data)
        _check_setpoint(values)
        self.check_stamp(stamp, "current setpoint")
        if self.core.offer_setpoint(stamp, values) and self.core.pending is not None:
            self._compute()

    def _compute(self) -> None:
        out = self.core.compute()
        if out is None:
            return  # lockstep: waits for the setpoint the model names
        stamp, v_left, v_right = out
        if self.core.became_stale:
            self.get_logger().warning(
                f"setpoint stale at t = {stamp * 1e-9:.4f} s ({self._setpoint_age()}): "
                "ramping the voltages to 0 V")
        self._cur_stamp = stamp
        self._last_bytes = self._template.pack(stamp, v_left, v_right)
        self.pub.publish(self._last_bytes)

    def destroy_node(self) -> None:
        if not self.lockstep:
            self.late.report(final=True)
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-current-pi."""
    return run_node(lambda: CurrentPiNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
