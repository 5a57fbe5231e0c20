"""`CommandGate`: a node takes a command topic only from the publisher the graph expects.

Which publisher that is, is learned when the graph forms: the run's own (its messages
carry the run id, `twipr_msgs_py.topics`), and among the topic's publishers
(`get_publishers_info_by_topic`, with their GIDs) those present when the node announced
itself ready under the expected node name. Per message the check is one bytes compare:
the CDR frame id segment of the header against the run id's (the 4 kHz path); the graph is
asked only when a message fails it, or once a second for the report. Every other
publisher's messages are ignored and counted, and its node is named on /diagnostics at
ERROR (`<node>: commanders`), published at once on the first one.

rclpy 7.1 (Jazzy, the PyPI wheels) leaves the publisher's GID out of a message's info
(`take_message` returns only timestamps and sequence numbers), so the run id in the
message is the per-message identity, and the GIDs name the publishers.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Sequence
from typing import Any

from twipr_msgs_py.health import ERROR, OK, WARN, Status
from twipr_msgs_py.topics import COMMANDED

__all__ = ["CommandGate", "CommandGates", "frame_id_segment", "gid_hex"]

_FRAME_AT = 12  # CDR: 4 bytes encapsulation, header.stamp (8 bytes), then frame_id
NAME_PERIOD = 1.0  # [s] of wall time between two graph queries of one topic


def frame_id_segment(frame_id: str) -> bytes:
    """The CDR bytes of a header's frame id (u32 length with the NUL, chars, NUL)."""
    raw = frame_id.encode()
    return struct.pack("<I", len(raw) + 1) + raw + b"\0"


def read_frame_id(data: bytes) -> str:
    """The header frame id of a raw CDR message with a std_msgs/Header first ("" if the
    bytes are too short)."""
    if len(data) < _FRAME_AT + 4:
        return ""
    (n,) = struct.unpack_from("<I", data, _FRAME_AT)
    return bytes(data[_FRAME_AT + 4:_FRAME_AT + 3 + n]).decode(errors="replace")


def gid_hex(gid: Sequence[int]) -> str:
    """A GID as hex (the first 12 bytes: the participant's and the endpoint's prefix)."""
    return bytes(gid[:16]).hex()


class CommandGate:
    """The expected publisher of one command topic, for one subscribing node.

    Parameters
    ----------
    node : GraphNode
        The subscriber; its `run_id` is the identity commands must carry ("": no run,
        every message passes: a node started without bringup).
    topic : str
        A topic of `twipr_msgs_py.topics.COMMANDED`.
    """

    def __init__(self, node: Any, topic: str) -> None:
        self._node = node
        self.topic = topic
        expected = COMMANDED[topic]  # the graph node(s) that publish it
        self.expected = expected if isinstance(expected, str) else " or ".join(expected)
        # several publishers (the acks of every node): each one of those names is the
        # run's own, and the run id in each message tells another run's apart
        self._names = (expected,) if isinstance(expected, str) else tuple(expected)
        self._by_name = not isinstance(expected, str)
        self.ignored = 0  # messages from another publisher
        self.learned: set[str] = set()  # GIDs (hex) of the expected publisher(s)
        self.foreign: dict[str, str] = {}  # GID (hex) -> "node (why)" of the others
        self.gone: set[str] = set()  # the same of other publishers no longer there
        self._asked = 0.0  # when the graph was last asked [s, monotonic]
        self._tag = b""
        self._end = 0
        self.retag()

    def retag(self) -> None:
        """Take the node's run id as the identity (on start, and when a host without the
        plant learns it)."""
        run_id = self._node.run_id
        self._tag = frame_id_segment(run_id) if run_id else b""
        self._end = _FRAME_AT + len(self._tag)

    # --- per message ---------------------------------------------------------------------
    def passes(self, data: bytes) -> bool:
        """Raw CDR with a header first: True if the run's own publisher sent it (one bytes
        compare); otherwise counted, reported and False."""
        if not self._tag or data[_FRAME_AT:self._end] == self._tag:
            return True
        self.ignore(read_frame_id(data))
        return False

    def passes_run(self, run: str, untagged: bool = False) -> bool:
        """The same for the run id a deserialized message carries (a header's frame id,
        an ack's tag); `untagged`: one without any passes (a tool that does not know
        runs)."""
        if not self._tag or run == self._node.run_id or (untagged and not run):
            return True
        self.ignore(run)
        return False

    def ignore(self, tag: str) -> None:
        """Count a message of another publisher (tagged `tag`) and name its node."""
        self.ignored += 1
        if self.ignored > 1 and time.monotonic() - self._asked < NAME_PERIOD:
            return  # the 4 kHz case: counted; the graph is asked at most once a second
        known = set(self.foreign)
        self.name_publishers(tag)
        if self.ignored == 1 or set(self.foreign) != known:  # news: said at once
            self._node.get_logger().error(
                f"ignoring {self.topic} from {self.senders()}: only {self.expected} of "
                f"run {self._node.run_id} commands this node")
            self._node.health.publish()

    # --- the graph -----------------------------------------------------------------------
    def learn(self) -> None:
        """When the graph forms (the node is ready): the publishers of the topic named as
        expected are the run's own."""
        for info in self._node.get_publishers_info_by_topic(self.topic):
            if info.node_name in self._names:
                self.learned.add(gid_hex(info.endpoint_gid))

    def name_publishers(self, tag: str = "") -> None:
        """Ask the graph who else publishes the topic (at most once per NAME_PERIOD)."""
        self._asked = time.monotonic()
        infos = self._node.get_publishers_info_by_topic(self.topic)
        gids = {gid_hex(i.endpoint_gid) for i in infos}
        if not self.learned & gids:  # not known when the graph formed (its name was not
            self.learned.clear()  # yet), or gone (a respawn): the one of that name now
            for info in infos:
                if info.node_name in self._names and gid_hex(info.endpoint_gid) \
                        not in self.foreign:
                    self.learned.add(gid_hex(info.endpoint_gid))
        for info in infos:  # described anew each time: a name the graph did not know yet
            gid = gid_hex(info.endpoint_gid)  # (_NODE_NAME_UNKNOWN_) is known later
            if gid in self.learned:
                continue
            if info.node_name in self._names and (self._by_name or not self.learned):
                continue  # the graph has not formed yet: the run's own, presumably
            why = "another run's" if info.node_name in self._names else "not the graph's"
            self.foreign[gid] = f"{info.node_name} ({why}, GID {gid[:8]})"
        for gid in [g for g in self.foreign if g not in gids]:  # gone: history, not now
            self.gone.add(self.foreign.pop(gid))
        if tag and not self.foreign:
            self.gone.add(f"a publisher tagged {tag!r}")

    def senders(self) -> str:
        """The other publishers there now (else the ones gone), for a status line."""
        return ", ".join(sorted(self.foreign.values())) or (
            ", ".join(sorted(self.gone)) + " (gone)" if self.gone else "an unknown publisher")


class CommandGates:
    """A node's gates, one per command topic it takes, and their /diagnostics aspect
    (`<node>: commanders`; ERROR naming every other publisher, OK otherwise)."""

    def __init__(self, node: Any) -> None:
        self._node = node
        self.gates: dict[str, CommandGate] = {}
        node.health.add(self.status)

    def gate(self, topic: str) -> CommandGate:
        return self.gates.setdefault(topic, CommandGate(self._node, topic))

    def learn(self) -> None:
        for g in self.gates.values():
            g.learn()

    def retag(self) -> None:
        for g in self.gates.values():
            g.retag()

    def status(self) -> Status | None:
        if not self.gates or not self._node.run_id:
            return None  # no run (a node started without bringup): every message passes
        values: dict[str, Any] = {}
        bad, past = [], []
        for topic, g in sorted(self.gates.items()):
            if g.learned and time.monotonic() - g._asked >= NAME_PERIOD:
                g.name_publishers()  # a publisher that sends nothing is named too
            values[f"{topic} ignored"] = g.ignored
            if g.foreign or g.gone:
                values[f"{topic} other publishers"] = g.senders()
                (bad if g.foreign else past).append(
                    f"{topic}: {g.ignored} message(s) ignored from {g.senders()}")
        if bad:
            return Status("commanders", ERROR, "other commanders: " + "; ".join(bad + past),
                          values)
        if past:  # they went: said, but no longer an error
            return Status("commanders", WARN, "other commanders were there: "
                          + "; ".join(past), values)
        who = ", ".join(f"{t} from {g.expected}" for t, g in sorted(self.gates.items()))
        return Status("commanders", OK, f"commands only from the run's own: {who}", values)
