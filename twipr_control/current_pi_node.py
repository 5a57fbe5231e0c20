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
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from math import isfinite as _isfinite
from math import isnan as _isnan
from typing import Any

from twipr_control.current_pi import (
    DESIGN_NAMES,
    CurrentPiConfig,
    InputWatchdog,
    current_pi_for_model,
)
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, JointStateReader
from twipr_msgs_py.health import OK, WARN, Status
from twipr_msgs_py.node import (
    LQR_PERIOD_NS,
    PERIOD_NS,
    GraphNode,
    MissCounter,
    ReadyGate,
    declare_sections,
    run_node,
)
from twipr_msgs_py.node.reset import ResetHook
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import (
    CLOCK_MODES,
    CURRENT_PI,
    CURRENT_SETPOINTS,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    PI_PERIOD,
)
from twipr_sim.model import ModelParams
from twipr_sim.params import DriverDelay

ARMED = InputWatchdog.ARMED


@dataclass(frozen=True)
class CurrentPiNodeParams(Section):
    """Parameters of the current-PI node itself."""

    design: str = param("", "", "current PI design (empty: current_pi.design)",
                        choices=("", *DESIGN_NAMES))
    clock_mode: str = param("lockstep", "", "lockstep, realtime: wait for the setpoint the "
                            "latency model names; freerun: use the newest", choices=CLOCK_MODES)
    stale_timeout: float = param(0.02, "s", "a setpoint older than this (sim time) at a "
                                 "step is stale: the voltages ramp to 0 V", 1e-3, 10.0)
    stale_ramp_rate: float = param(100.0, "V/s", "rate at which stale input ramps the "
                                   "voltages to 0 V", 1e-3, 1e6)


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
        # designed from the model; of `robot` only the driver's own delay (model: -1)
        model = ModelParams.from_mapping(values["model"])
        delay = DriverDelay.from_mapping(values["robot"]).current_loop_delay_samples
        self.pis = tuple(current_pi_for_model(model, config, PI_PERIOD, self.design,
                                              driver_delay=delay) for _ in range(2))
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
        # setpoints received but not yet in force: (stamp [ns], (left, right) [A])
        self._queue: deque[tuple[int, tuple[float, ...]]] = deque()
        self._sp_stamp = -1  # stamp of the setpoints in force [ns] (-1: none yet, 0 A)
        self._sp: tuple[float, ...] = (0.0, 0.0)  # setpoints in force [A]
        self._pending: tuple[int, tuple[float, ...]] | None = None  # (stamp [ns], samples [A])
        self._last_stamp = -1  # stamp of the last voltages published [ns]
        self._last_bytes = b""
        self.late = MissCounter(self, "steps computed with a setpoint older than the model's",
                                enabled=not self.lockstep)
        self.watchdog = InputWatchdog(values["stale_timeout"], values["stale_ramp_rate"],
                                      PI_PERIOD)
        self._v = (0.0, 0.0)  # last voltages published [V]
        self._cur_stamp = -1  # newest current sample's stamp [ns]
        self.stale_steps = 0  # steps computed on a stale setpoint (ramped)
        self.disarmed_steps = 0  # steps at 0 V because the LQR disarmed
        self.reset_hook = ResetHook(self)
        self.health.add(self._output_status)
        self.ready_gate = ReadyGate(self, [self.pub, (self.reset_hook.pub, 0)],
                                    [self.sub_i, self.sub_sp])

    def _setpoint_age(self) -> str:
        if self._sp_stamp < 0:
            return "no setpoint in force yet"
        return f"newest setpoint from {self._sp_stamp * 1e-9:.4f} s"

    def _output_status(self) -> Status:
        """`<node>: output` on /diagnostics: armed, stale (ramping to 0 V) or disarmed."""
        wd = self.watchdog
        values = {"stale steps": self.stale_steps, "disarmed steps": self.disarmed_steps,
                  "resets": self.reset_hook.applied,
                  "setpoint stamp [s]": self._sp_stamp * 1e-9,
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
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:  # the plant re-sent its step: answer again
                self.pub.publish(self._last_bytes)
            return
        self._pending = (stamp, values)
        self._compute()

    def _on_setpoint(self, data: bytes) -> None:
        if not self._sp_gate.passes(data):  # one bytes compare: the run's own LQR?
            return
        stamp, values = self._sp_reader.read(data)
        _check_setpoint(values)
        self.check_stamp(stamp, "current setpoint")
        if (self._queue and stamp <= self._queue[-1][0]) or stamp <= self._sp_stamp:
            return  # duplicate (re-sent) setpoint
        self._queue.append((stamp, values))
        if self._pending is not None:
            self._compute()

    def _compute(self) -> None:
        stamp, (i_left, i_right) = self._pending  # type: ignore[misc]
        prev = stamp - PERIOD_NS  # t_{k−1} [ns]
        q = self._queue
        while q and q[0][0] <= prev:
            self._sp_stamp, self._sp = q.popleft()
        if prev >= 0:
            need = (prev // LQR_PERIOD_NS) * LQR_PERIOD_NS  # LQR tick the model names
            if self._sp_stamp < need:
                # lockstep waits for it (it arrives via _on_setpoint), unless a newer one
                # is queued: then it was published before this node joined (a respawn)
                if self.lockstep and not (q and q[0][0] > need):
                    return
                self.late.count += 1
        self.late.total += 1
        self._pending = None
        if stamp >= self.reset_hook.pending_ns:
            self._apply_reset()
        sp_left, sp_right = self._sp
        pi_left, pi_right = self.pis
        wd = self.watchdog
        if sp_left == sp_left and (stamp - self._sp_stamp <= wd.timeout_ns
                                   or not wd.stale(stamp, self._sp_stamp)):
            v_left = pi_left.step(sp_left, i_left)  # the common case: armed, fresh
            v_right = pi_right.step(sp_right, i_right)
            wd.state = ARMED
        elif sp_left != sp_left:  # NaN (both, checked at the door): the LQR disarmed
            v_left = v_right = 0.0
            pi_left.reset()
            pi_right.reset()
            wd.state = wd.DISARMED
            self.disarmed_steps += 1
        else:  # stale: ramp the last voltages to 0 V
            v_left, v_right = wd.ramp(self._v[0]), wd.ramp(self._v[1])
            pi_left.reset()
            pi_right.reset()
            if wd.state != wd.STALE:
                self.get_logger().warning(
                    f"setpoint stale at t = {stamp * 1e-9:.4f} s ({self._setpoint_age()}): "
                    "ramping the voltages to 0 V")
            wd.state = wd.STALE
            self.stale_steps += 1
        self._v = (v_left, v_right)
        self._cur_stamp = stamp
        self._last_stamp = stamp
        self._last_bytes = self._template.pack(stamp, v_left, v_right)
        self.pub.publish(self._last_bytes)

    def _apply_reset(self) -> None:
        """The first step stamped at or after a reset: integrals cleared, setpoints from
        before the reset void (0 A) until the LQR's next ones."""
        t_reset = self.reset_hook.apply()
        for pi in self.pis:
            pi.reset()
        self._queue = deque((st, (0.0, 0.0)) if st < t_reset else (st, v)
                            for st, v in self._queue)
        if self._sp_stamp < t_reset:
            self._sp = (0.0, 0.0)
        self._v = (0.0, 0.0)

    def destroy_node(self) -> None:
        if not self.lockstep:
            self.late.report(final=True)
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-current-pi."""
    return run_node(lambda: CurrentPiNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
