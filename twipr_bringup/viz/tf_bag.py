"""The viewer's topics in every bag: the recorder hands each message it writes to
`BagViz`, which writes /tf, /tf_static, /robot_description and /twipr/markers next to
it (twipr_bringup.viz.scene derives them), at the message's log time.

A message the scene cannot read is counted (`errors`) and skipped: the recording goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from twipr_bringup.viz.robot import params_of_run
from twipr_bringup.viz.scene import DEFAULT_TF_RATE, Scene
from twipr_msgs_py.topics import GOAL_POSE, GROUND_TRUTH, JOINT_STATES, PLAN, TopicSpec

__all__ = ["DEFAULT_TF_RATE", "BagViz"]

_INPUTS = frozenset({GROUND_TRUTH.name, JOINT_STATES.name, GOAL_POSE.name, PLAN.name})


class BagViz:
    """Derived viewer topics for a `BagWriter`.

    Parameters
    ----------
    writer : the bag's writer (add_topic, write).
    run_info : the run context (the robot's parameters); None = the default robot.
    tf_rate : /tf per second of sim time [Hz] (> 0).
    wanted : which derived topic names to write (the recorder's topic selection).
    """

    def __init__(self, writer: Any, run_info: Mapping[str, Any] | None,
                 tf_rate: float = DEFAULT_TF_RATE,
                 wanted: Callable[[str], bool] = lambda _name: True) -> None:
        params = params_of_run(run_info)
        self.scene = Scene(params.robot, params.sensors, tf_rate)
        self._writer = writer
        self._wanted = wanted
        self._channels: dict[str, int | None] = {}
        self._static_done = False
        self.errors = 0  # input messages the scene could not read
        self.last_error = ""

    def feed(self, topic: str, data: bytes, log_ns: int) -> None:
        """Derive from one written message (raw CDR of `topic`, logged at `log_ns`)."""
        if topic not in _INPUTS:
            return
        try:
            out = self.scene.feed(topic, data)
        except Exception as exc:  # a bad message costs its derivation only
            self.errors += 1
            self.last_error = f"{topic}: {type(exc).__name__}: {exc}"
            return
        if out and not self._static_done:
            self._static_done = True
            out = self.scene.static(log_ns) + out
        for spec, payload in out:
            self._write(spec, payload, log_ns)

    def _write(self, spec: TopicSpec, payload: bytes, log_ns: int) -> None:
        if spec.name not in self._channels:
            self._channels[spec.name] = (
                self._writer.add_topic(spec.name, spec.type, [spec.qos()])
                if self._wanted(spec.name) else None)
        channel = self._channels[spec.name]
        if channel is not None:
            self._writer.write(channel, payload, log_ns, log_ns)
