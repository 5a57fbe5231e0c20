"""Health of a node on /diagnostics: input accounting, status providers, the reporter.

Every `GraphNode` has a `Health`: it counts what arrives on each subscribed topic, how
much of it was rejected at the door (malformed, non-finite, out of range), and once a
second of wall time it publishes a `diagnostic_msgs/DiagnosticArray` on /diagnostics with
one status per aspect, named `<node>: <aspect>`, with the standard levels
(OK, WARN, ERROR, STALE). Nodes add their own aspects with `Health.add`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from twipr_msgs_py.topics import DIAGNOSTICS, TOPICS

__all__ = ["ERROR", "LEVEL_NAMES", "OK", "STALE", "WARN", "Health", "Status"]

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
REPORT_PERIOD = 1.0  # [s] of wall time between two /diagnostics arrays of a node
RATE_TOLERANCE = 0.1  # an input rate this far from nominal (relative) is a warning
_NOMINAL = {t.name: t.rate_hz for t in TOPICS}


@dataclass
class Status:
    """One aspect of a node's health (plain values; no ROS types)."""

    aspect: str
    level: int = OK
    message: str = "ok"
    values: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Input:
    received: int = 0
    rejected: int = 0
    last_reason: str = ""
    mark: int = 0  # received at the last report


class Health:
    """Input counters, status providers and the 1 Hz /diagnostics publisher of a node.

    Parameters
    ----------
    node : the rclpy node (a `GraphNode`).
    sim_time : function returning the node's sim time [s] (its /clock, or the plant's
        own step count).
    """

    def __init__(self, node: Any, sim_time: Callable[[], float]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        self._node = node
        self._sim_time = sim_time
        self._msg = (DiagnosticArray, DiagnosticStatus, KeyValue)
        self.inputs: dict[str, _Input] = {}
        self._providers: list[Callable[[], Status | None]] = [self._inputs_status]
        self._mark_sim = sim_time()
        self._mark_wall = time.monotonic()
        self.publisher = node.create_publisher(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                               DIAGNOSTICS.qos())

    # --- inputs -------------------------------------------------------------------------
    def watch(self, topic: str) -> _Input:
        """The counters of a subscribed topic (created on first use)."""
        return self.inputs.setdefault(topic, _Input())

    def reject(self, topic: str, reason: str) -> None:
        """Count a message of `topic` rejected at the door and log why (throttled)."""
        entry = self.watch(topic)
        entry.rejected += 1
        entry.last_reason = reason
        self._node.get_logger().warning(f"rejected a message on {topic}: {reason}",
                                        throttle_duration_sec=5.0)

    def _inputs_status(self) -> Status:
        now_sim = self._sim_time()
        d_sim = now_sim - self._mark_sim
        self._mark_sim = now_sim
        st = Status("inputs")
        worst = OK
        notes = []
        for topic, entry in sorted(self.inputs.items()):
            n = entry.received - entry.mark
            entry.mark = entry.received
            nominal = _NOMINAL.get(topic)
            st.values[f"{topic} received"] = entry.received
            st.values[f"{topic} rejected"] = entry.rejected
            if nominal and d_sim > 0:
                rate = n / d_sim
                st.values[f"{topic} rate [Hz, sim time]"] = round(rate, 3)
                st.values[f"{topic} nominal [Hz]"] = nominal
                if abs(rate - nominal) > RATE_TOLERANCE * nominal:
                    worst = max(worst, WARN)
                    notes.append(f"{topic} at {rate:.0f} Hz of {nominal:.0f}")
            if entry.rejected:
                worst = max(worst, WARN)
                notes.append(f"{entry.rejected} rejected on {topic} ({entry.last_reason})")
        st.values["sim time [s]"] = round(now_sim, 6)
        if d_sim <= 0:
            notes.append("sim time not advancing")
        st.level = worst
        st.message = "; ".join(notes) if notes else "all inputs at their nominal rates"
        return st

    # --- statuses -----------------------------------------------------------------------
    def add(self, provider: Callable[[], Status | None]) -> None:
        """Add an aspect: `provider()` returns its current Status (None: nothing to say)."""
        self._providers.append(provider)

    def statuses(self) -> list[Status]:
        out = []
        for provider in self._providers:
            try:
                st = provider()
            except Exception as exc:  # a broken provider must not stop the report
                st = Status("health", ERROR, f"status provider failed: {exc!r}")
            if st is not None:
                out.append(st)
        return out

    def publish(self, extra: list[Status] | None = None) -> None:
        """Publish one DiagnosticArray now: every aspect (and `extra` ones)."""
        array_cls, status_cls, kv_cls = self._msg
        arr = array_cls()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        name = self._node.get_name()
        for st in [*self.statuses(), *(extra or [])]:
            arr.status.append(status_cls(
                level=bytes([st.level]), name=f"{name}: {st.aspect}", message=st.message,
                hardware_id=name,
                values=[kv_cls(key=str(k), value=str(v)) for k, v in st.values.items()]))
        self.publisher.publish(arr)


def status_values(values: Mapping[str, Any]) -> dict[str, str]:
    """KeyValue pairs as a plain dict (for readers of /diagnostics)."""
    return {str(k): str(v) for k, v in values.items()}
