"""The Foxglove WebSocket side of the viz node, on foxglove-sdk's server (no rclpy).

Every channel carries ROS 2 CDR with the topic type's `ros2msg` schema, the same text a
bag's schema holds (twipr_bringup.bag.schema), so the Foxglove app decodes it natively.
A latched topic's last message is kept and logged again whenever a client subscribes,
so a late client still gets the robot description, the plan and the run config.
Clients may advertise `/goal_pose` (client-publish, CDR of geometry_msgs/PoseStamped):
its messages are queued for the node, which checks them at the goal door; anything
else a client sends is counted and answered with a status message, never acted on.

The server's callbacks run on foxglove-sdk's own threads: they only append to bounded
queues and counters, so a client that misbehaves or vanishes never reaches the graph.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from twipr_bringup.bag.schema import message_definition, normalize_type
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import GOAL_POSE, TopicSpec

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "LAYOUT_FILE",
    "BridgeError",
    "FoxgloveBridge",
    "VizNodeParams",
    "free_port",
    "port_free",
]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


@dataclass(frozen=True)
class VizNodeParams(Section):
    """Parameters of the viz node itself (top-level names)."""

    view_rate: float = param(30.0, "Hz", "wall-clock rate of the live view: markers, /tf and "
                        "every periodic topic forwarded to Foxglove", 1.0, 1000.0)
    foxglove: bool = param(False, "", "run the Foxglove WebSocket server")
    foxglove_host: str = param(DEFAULT_HOST, "", "address the Foxglove server listens on")
    foxglove_port: int = param(DEFAULT_PORT, "", "TCP port of the Foxglove server", 1, 65535)
LAYOUT_FILE = "foxglove_layout.json"  # the shipped layout, package data of twipr_bringup.viz
GOAL_QUEUE = 32  # client goals waiting for the node; more are dropped and counted


class BridgeError(TwiprError, RuntimeError):
    """The Foxglove server cannot start (the port is in use, a bad host)."""


def port_free(host: str, port: int) -> str | None:
    """None if a server can listen on host:port, else why not (one line)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        return f"cannot resolve {host}: {exc}"
    family, kind, proto, _name, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        try:
            s.bind(addr)
        except OSError as exc:
            return f"{host}:{port} is not free ({exc.strerror or exc})"
    return None


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port free on `host` now (the kernel's pick)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class _Listener:
    """foxglove-sdk's ServerListener (mixed in at start): runs on the server's threads."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self._bridge = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        b = self._bridge
        with b._lock:
            b._subscribers[channel.topic] = b._subscribers.get(channel.topic, 0) + 1
        b._resend_latched(channel.topic)

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        b = self._bridge
        ok = (channel.topic == GOAL_POSE.name and channel.encoding == "cdr"
              and normalize_type(channel.schema_name or "x/x") == GOAL_POSE.type)
        with b._lock:
            b._client_channels[(client.id, channel.id)] = ok
        if not ok:
            b._refuse(f"client channel {channel.topic!r} ({channel.encoding}, "
                      f"{channel.schema_name}) not accepted: only {GOAL_POSE.name} as cdr "
                      f"{GOAL_POSE.type}")

    def on_unsubscribe(self, client: Any, channel: Any) -> None:  # or it disconnected
        b = self._bridge
        with b._lock:
            b._subscribers[channel.topic] = max(b._subscribers.get(channel.topic, 0) - 1, 0)

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        with self._bridge._lock:
            self._bridge._client_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        b = self._bridge
        with b._lock:
            ok = b._client_channels.get((client.id, client_channel_id))
        if not ok:
            b._refuse(f"message on client channel {client_channel_id}: not an accepted "
                      f"{GOAL_POSE.name} channel")
            return
        if len(b.goals) >= GOAL_QUEUE:
            b._refuse("too many client goals at once: dropped")
            return
        b.goals.append(bytes(data))


class FoxgloveBridge:
    """A foxglove-sdk WebSocket server with one channel per topic.

    Parameters
    ----------
    specs : the topics to offer (TopicSpec: name, ROS type, latched).
    host, port : where to listen.

    Raises
    ------
    BridgeError : the server cannot listen there, or a topic has no schema.
    """

    def __init__(self, specs: Iterable[TopicSpec], host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT) -> None:
        import foxglove
        from foxglove.websocket import ServerListener

        self._lock = threading.Lock()
        self._client_channels: dict[tuple[int, int], bool] = {}
        self._latched: dict[str, bytes] = {}
        self._subscribers: dict[str, int] = {}  # topic -> clients subscribed
        self.goals: collections.deque[bytes] = collections.deque()
        self.refused = 0  # client input refused (bad channels, garbage, overflow)
        self.last_refusal = ""
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._latched_topics: set[str] = set()
        for spec in specs:
            schema = foxglove.Schema(name=normalize_type(spec.type), encoding="ros2msg",
                                     data=message_definition(spec.type).encode())
            self._channels[spec.name] = foxglove.Channel(
                spec.name, message_encoding="cdr", schema=schema, context=self._ctx)
            if spec.latched:
                self._latched_topics.add(spec.name)
        try:
            self.server = foxglove.start_server(
                name="twipr", host=host, port=port, context=self._ctx,
                capabilities=[foxglove.Capability.ClientPublish, foxglove.Capability.Time],
                supported_encodings=["cdr"],
                server_listener=type("Listener", (_Listener, ServerListener), {})(self))
        except Exception as exc:  # foxglove-sdk raises RuntimeError (FoxgloveError)
            raise BridgeError(f"Foxglove server on {host}:{port}: {exc}") from exc
        self.port = self.server.port

    def log(self, topic: str, data: bytes, log_ns: int) -> None:
        """Send the CDR bytes of `topic` (sim time `log_ns` [ns]) to its subscribers."""
        channel = self._channels.get(topic)
        if channel is None:
            return
        if topic in self._latched_topics:
            with self._lock:
                self._latched[topic] = bytes(data)
        channel.log(bytes(data), log_time=max(int(log_ns), 0))

    def watched(self) -> set[str]:
        """The topics some client is subscribed to now."""
        with self._lock:
            return {t for t, n in self._subscribers.items() if n > 0}

    def _resend_latched(self, topic: str) -> None:
        with self._lock:
            data = self._latched.get(topic)
        if data is not None:  # every subscriber gets it again: harmless for a latched one
            self._channels[topic].log(data)

    def _refuse(self, why: str) -> None:
        import foxglove

        self.refused += 1
        self.last_refusal = why
        try:
            self.server.publish_status(why, foxglove.StatusLevel.Warning)
        except Exception:  # a status that cannot be sent is not worth more
            pass

    def status(self, message: str, error: bool = False) -> None:
        """Tell every client something (a goal refused at the door)."""
        import foxglove

        level = foxglove.StatusLevel.Error if error else foxglove.StatusLevel.Info
        self.server.publish_status(message, level)

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        self.server.stop()
