"""`ResetHook`: the consumer side of the reset protocol (/twipr/reset_event, _ack).

The plant stands the robot up at a step boundary t_r, publishes /twipr/reset_event
(std_msgs/Header stamped t_r, latched) and waits for every expected node's name on
/twipr/reset_ack before it steps on. A consumer records the event and acknowledges at
once; it *applies* the reset to the first of its inputs stamped ≥ t_r (`pending_ns`,
one integer compare per message), so what it computes does not depend on when the
event arrived relative to older messages still in flight: lockstep stays
deterministic. A latched event replayed to a node that joins later (a respawn) is
acknowledged and applied to its first input, which is where that node starts anyway.
Only the run's own plant resets a node: the event carries the run id in frame_id (an
event of another run is ignored and counted, `twipr_msgs_py.node.commander`), and the
acknowledgement is "<node> <run id>" (`tag_run`).
"""

from __future__ import annotations

from typing import Any

from std_msgs.msg import String

from twipr_msgs_py.topics import NEVER, RESET_ACK, RESET_EVENT, tag_run


class ResetHook:
    """Subscribe /twipr/reset_event, acknowledge on /twipr/reset_ack, track the reset.

    Parameters
    ----------
    node : GraphNode
        The consumer (its door guards the event subscription; its name is the ack).
    """

    def __init__(self, node: Any) -> None:
        self._node = node
        self.pending_ns = NEVER  # stamp [ns] of a reset not applied yet
        self.last_ns = -1  # stamp [ns] of the newest event received
        self.applied = 0  # resets applied so far
        self.pub = node.create_publisher(RESET_ACK.msg_class, RESET_ACK.name, RESET_ACK.qos())
        self.gate = node.commands.gate(RESET_EVENT.name)
        self.sub = node.create_subscription(RESET_EVENT.msg_class, RESET_EVENT.name,
                                            self._on_event, RESET_EVENT.qos())

    def _on_event(self, msg: Any) -> None:
        if not self.gate.passes_run(msg.frame_id):
            return  # not the run's own plant (another graph's latched event, a tool)
        stamp = msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec
        if msg.stamp.sec < 0 or msg.stamp.nanosec >= 1_000_000_000:
            raise ValueError(f"reset event stamp {msg.stamp.sec} s {msg.stamp.nanosec} ns")
        self._node.check_stamp(stamp, "reset event")
        if stamp > self.last_ns:  # a new reset (a re-sent one is only acknowledged again)
            self.last_ns = stamp
            self.pending_ns = stamp
            self._node.get_logger().info(
                f"reset at t = {stamp * 1e-9:.4f} s: re-arming from the first input "
                "stamped then")
        self.pub.publish(String(data=tag_run(self._node.get_name(), self._node.run_id)))

    def apply(self) -> int:
        """Mark the pending reset applied; returns its stamp t_r [ns]."""
        t_reset, self.pending_ns = self.pending_ns, NEVER
        self.applied += 1
        return t_reset
