"""twipr_recorder: record graph topics (raw CDR, no deserialization) to a rosbag2 MCAP bag.

``twipr-record DIR [--topics T ...] [--regex R] [--exclude R] [--all]`` or, in one process
with the other nodes, ``RecorderNode(output_dir, topics=None, regex=None, exclude=None)``.

Design notes: docs/internals.md (twipr_bringup.rosbag.recorder_node).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from twipr_bringup.bag import run_info as ri
from twipr_bringup.bag.reader import RUN_RECORD
from twipr_bringup.bag.schema import SchemaError, message_definition, normalize_type
from twipr_bringup.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter
from twipr_bringup.rosbag.receiver import SETTLE, BatchReceiver
from twipr_bringup.viz.tf_bag import DEFAULT_TF_RATE, BagViz
from twipr_control.goals import goal_fields
from twipr_msgs_py.cdr import leading_stamp_ns
from twipr_msgs_py.cli import OneLineParser, exit_now, finite, quiet_cli
from twipr_msgs_py.convert import pose_stamped_fields
from twipr_msgs_py.health import ERROR, OK, REPORT_PERIOD, Health, Status
from twipr_msgs_py.msg_types import MessageTypeError, message_class
from twipr_msgs_py.node.graph_node import steady_timer
from twipr_msgs_py.signals import on_stop_signals
from twipr_msgs_py.start_gate import wait_for_start
from twipr_msgs_py.topics import (
    CLOCK,
    GOAL_POSE,
    PLAN,
    READY,
    RECORDER_PROGRESS,
    RELIABLE_DEPTH,
    RESET_ACK,
    RESET_EVENT,
    TOPICS,
    TopicSpec,
)

NODE_NAME = "twipr_recorder"
_SPECS = {s.name: s for s in TOPICS}
PROGRESS_STEP_NS = 10_000_000  # [ns] sim time between two progress reports
# messages received but not yet written, at most (beyond: dropped and counted, ERROR):
# about 10 s of the whole graph's traffic, some tens of MiB
QUEUE_LIMIT = 150_000
_NOT_GRAPH_PUBLISHERS = ("user", "every node")  # topics the recorder does not wait for


def _has_leading_stamp(type_name: str) -> bool:
    """True if the CDR payload starts with a Time (std_msgs/Header first, or Clock)."""
    try:
        text = message_definition(type_name)
    except SchemaError:
        return False
    for line in text.splitlines():
        s = line.split("#", 1)[0].strip()
        if s:
            first = s.split()[0]
            return first in ("std_msgs/Header", "Header", "builtin_interfaces/Time")
    return False


def select_topics(
    candidates: Iterable[str],
    topics: Sequence[str] | None = None,
    regex: str | None = None,
    exclude: str | None = None,
) -> list[str]:
    """Topic selection like ``ros2 bag record``: explicit names and/or a regex (search),
    minus names matching ``exclude``; with neither names nor regex, every candidate."""
    inc = re.compile(regex) if regex else None
    exc = re.compile(exclude) if exclude else None
    chosen = []
    names = set(topics or ())
    for name in candidates:
        if names or inc:
            if name not in names and not (inc and inc.search(name)):
                continue
        if exc and exc.search(name):
            continue
        chosen.append(name)
    for name in topics or ():
        if name not in chosen and not (exc and exc.search(name)):
            chosen.append(name)
    return chosen


class _Rec:
    __slots__ = ("channel", "dropped", "gates", "is_clock", "last_ns", "msg_class", "name",
                 "newest_ns", "received", "record", "refused", "spec", "stamped", "sub",
                 "type", "written", "zero_ok")

    def __init__(self, name: str, type_name: str, record: bool, spec: TopicSpec | None,
                 msg_class: Any = None) -> None:
        self.name, self.type, self.record, self.spec = name, type_name, record, spec
        self.msg_class = msg_class
        self.stamped = _has_leading_stamp(type_name)
        self.is_clock = name == CLOCK.name
        # periodic graph topics are stamped with sim time, where 0 is a real instant; on
        # other topics a zero stamp means "not set" (e.g. a goal typed by hand)
        self.zero_ok = spec is not None and spec.rate_hz is not None
        # periodic graph topics gate the progress the recorder reports to the plant
        self.gates = self.zero_ok and self.stamped
        self.newest_ns = -1  # newest stamp received [ns] (gating topics)
        self.channel: int | None = None
        self.last_ns = 0
        self.received = 0
        self.written = 0
        # received but not written: by the writer (a write failure) and by the receive
        # thread (not writing any more, a full queue); each counter has one thread
        self.dropped = 0
        self.refused = 0
        self.sub: Any = None

    @property
    def lost(self) -> int:
        """Received but not written."""
        return self.dropped + self.refused


class RecorderNode(Node):
    """Node "twipr_recorder" writing the selected topics to ``output_dir`` (rosbag2 layout).

    ``topics``/``regex``/``exclude`` select among the graph's topics (twipr_msgs_py TOPICS);
    ``all_topics=True`` (or a regex) also records topics discovered at run time.
    ``expected_topics`` (default: every selected graph topic with a graph publisher) gate
    the ready message. Call `close` (or destroy the node) to finalise the bag.
    """

    def __init__(
        self,
        output_dir: str | Path,
        topics: Sequence[str] | None = None,
        regex: str | None = None,
        exclude: str | None = None,
        *,
        all_topics: bool = False,
        context: Any = None,
        node_name: str = NODE_NAME,
        use_sim_time: bool = True,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        flush_period: float = 1.0,  # [s] wall time between forced chunk flushes
        threaded: bool = True,
        expected_topics: Sequence[str] | None = None,
        stamp_horizon: float = 1.0,  # [s] how far ahead of /clock a stamp may be
        discovery_period: float = 0.5,  # [s] wall
        overwrite: bool = False,
        queue_depth: int = 20000,
        queue_limit: int = QUEUE_LIMIT,
        burst: int = 1000,
        settle: float = SETTLE,
        cli_args: list[str] | None = None,
        run_info: dict[str, Any] | None = None,
        max_bag_size: int = 0,
        max_bag_duration: float = 0.0,
        resume: bool = False,
        tf_rate: float = DEFAULT_TF_RATE,
    ) -> None:
        self._queue_depth = max(int(queue_depth), RELIABLE_DEPTH)
        self._queue_limit = max(int(queue_limit), 1)
        self._burst = max(1, int(burst))  # messages taken per topic and wake-up, at most
        super().__init__(
            node_name, context=context, cli_args=cli_args,
            parameter_overrides=[Parameter("use_sim_time", value=bool(use_sim_time))],
        )
        self._sim = bool(use_sim_time)
        if self._sim:
            # The node's clock follows the /clock messages the receive thread takes (at
            # each wake-up, `_on_batches`), not rclpy's own /clock subscription: the
            # executor would run one Python callback per /clock message (400 per sim
            # second), and that thread, holding the GIL, capped the graph near real time.
            for sub in list(self.subscriptions):
                if sub.topic_name == CLOCK.name:
                    self.destroy_subscription(sub)
        self._horizon_ns = int(stamp_horizon * 1e9)
        self._flush_period = float(flush_period)
        self._regex, self._exclude = regex, exclude
        self._names = list(topics) if topics else None
        self._discover = bool(all_topics or regex)
        # run context: what bringup says (or nothing), plus what this recorder knows
        self.run_info: dict[str, Any] = dict(run_info or {})
        self.run_info.setdefault("version", ri.project_version())
        self.run_info["recorder"] = node_name
        self.run_info.setdefault("goals", [])
        self._goals: list[dict[str, Any]] = []
        self._plan_goals: list[dict[str, Any]] = []
        custom = {
            "twipr_recorder": node_name,
            "twipr_log_time": "sim time: header stamp if valid, else last /clock",
            **ri.to_custom_data(self.run_info),
        }
        self.writer = BagWriter(output_dir, chunk_size=chunk_size, compression=compression,
                                overwrite=overwrite, library=f"{node_name} (twipr)",
                                max_bag_size=max_bag_size, max_bag_duration=max_bag_duration,
                                custom_data=custom, resume=resume,
                                records={RUN_RECORD: ri.to_record(self.run_info)})
        self.output_dir = Path(output_dir)
        # /tf, /tf_static, /robot_description, markers from what is written (viz.tf_bag)
        self._viz = BagViz(self.writer, self.run_info, tf_rate, lambda name: name in
                           select_topics([name], self._names, regex, exclude)
                           ) if tf_rate > 0 else None
        self._recs: list[_Rec] = []
        self._by_name: dict[str, _Rec] = {}
        self._offered: dict[str, list[Any]] = {}
        # batches received, not yet written; the counters: messages (one writer each)
        self._queue: collections.deque[tuple[_Rec, list[bytes]]] = collections.deque()
        self._enqueued = 0  # by the receive thread
        self._dequeued = 0  # by the writer
        self.error: str | None = None  # why writing stopped (the bag ends there)
        self.disk_counts: dict[str, int] | None = None  # per topic, read back after close
        self._goal_status: Status | None = None  # the last /goal_pose recorded
        self._written_ns = -1  # newest log time written [ns] (the lag on /diagnostics)
        self._clock_ns = 0
        self._seen_clock = False
        self._stamp_clock = 0  # newest valid stamp of a periodic graph topic [ns]
        self._closed = False
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threaded = bool(threaded)
        self._writer_cpu = 0.0  # [s] CPU time of the writer thread, once it ended
        self._last_flush = time.monotonic()
        # the recorded subscriptions: every message ready on any of them taken at each
        # wake-up of one thread (the executor runs the rest: timers, reset, discovery)
        self._rx = BatchReceiver(self.context, self._on_batches, burst=self._burst,
                                 settle=settle, name="twipr_recorder_receive")

        # its own progress reports are not part of the run
        wanted = select_topics([s.name for s in TOPICS if s is not RECORDER_PROGRESS],
                               self._names, regex, exclude)
        if self._sim:
            self._add(CLOCK.name, CLOCK.type, record=CLOCK.name in wanted)
        for name in wanted:
            spec = _SPECS.get(name)
            if spec is not None:
                self._add(name, spec.type, record=True)
        if expected_topics is None:
            expected_topics = [r.name for r in self._recs if r.record and r.spec is not None
                               and r.spec.publisher not in _NOT_GRAPH_PUBLISHERS]
        self._expected = list(expected_topics)
        self.ready_sent = False
        self._ready_pub = self.create_publisher(READY.msg_class, READY.name, READY.qos())
        self._progress_pub = self.create_publisher(RECORDER_PROGRESS.msg_class,
                                                   RECORDER_PROGRESS.name,
                                                   RECORDER_PROGRESS.qos())
        self._progress_ns = -1  # last progress published [ns]
        # a reset: the plant waits for every expected node's acknowledgement, the
        # recorder's included (it has recorded the event; nothing to re-arm)
        self._reset_ack = self.create_publisher(RESET_ACK.msg_class, RESET_ACK.name,
                                                RESET_ACK.qos())
        self.resets_acked = 0
        self.create_subscription(RESET_EVENT.msg_class, RESET_EVENT.name, self._on_reset,
                                 RESET_EVENT.qos())
        self._progress_cls = RECORDER_PROGRESS.msg_class
        # every graph topic is in the bag from its first file on, with or without messages
        # (a killed or failed recorder's bag lists it too)
        for rec in self._recs:
            if rec.record and rec.spec is not None:
                rec.channel = self.writer.add_topic(rec.name, rec.type, [rec.spec.qos()])
        self._health_lock = threading.Lock()
        self.health = Health(self, self._sim_now)
        self.health.add(self._recording_status)
        self.health.add(lambda: self._goal_status)
        self._health_timer = steady_timer(self, REPORT_PERIOD, self._publish_health)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.05, self._on_timer, clock=wall)
        self._discovery_period = discovery_period
        self._last_discovery = 0.0
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="twipr_recorder_writer",
                                            daemon=True)
            self._thread.start()
        self._rx.start()
        self.get_logger().info(
            f"recording {len([r for r in self._recs if r.record])} topics to {self.writer.path}"
        )

    # -- subscriptions -------------------------------------------------------------------
    def _add(self, name: str, type_name: str, record: bool, qos: QoSProfile | None = None
             ) -> None:
        if name in self._by_name:
            self._by_name[name].record = self._by_name[name].record or record
            return
        spec = _SPECS.get(name)
        try:
            msg_class = message_class(normalize_type(type_name))
        except (MessageTypeError, SchemaError) as exc:
            self.get_logger().warning(f"not recording {name}: type {type_name} unknown ({exc})")
            return
        if qos is None:
            base = spec.qos() if spec is not None else QoSProfile(depth=RELIABLE_DEPTH)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                             depth=max(base.depth, self._queue_depth),
                             reliability=base.reliability, durability=base.durability)
        rec = _Rec(name, normalize_type(type_name), record, spec, msg_class)
        # taken by the receive thread (`_on_batches`); an executor never runs this callback
        # (the receiver's callback group), it would record the message all the same
        rec.sub = self.create_subscription(
            msg_class, name, lambda data, rec=rec: self._on_batches([(rec, [data])]), qos,
            raw=True, callback_group=self._rx.group)
        self._recs.append(rec)
        self._by_name[name] = rec
        # /clock last in each wake-up: an unstamped message is logged at the newest /clock
        # taken before it, so that clock does not run ahead of the message's arrival
        self._rx.add(rec, rec.sub, last=rec.is_clock)

    def _on_batches(self, batches: list[tuple[_Rec, list[bytes]]]) -> None:
        """What one wake-up of the receive thread took: queued for the writer thread (or
        written here when unthreaded); the gating topics' newest stamps move the progress."""
        gated = False
        clock = None
        for rec, batch in batches:
            n = len(batch)
            rec.received += n
            if not self._threaded:
                for data in batch:
                    self._write_inline(rec, data)
            elif self.error is None and self._enqueued - self._dequeued + n <= self._queue_limit:
                self._queue.append((rec, batch))
                self._enqueued += n
            else:  # not writing, or the writer far behind: bounded memory, counted
                rec.refused += n
            if rec.gates:
                rec.newest_ns = leading_stamp_ns(batch[-1])
                gated = True
                if rec.is_clock:
                    clock = rec.newest_ns
        if clock is not None and self._sim:
            self.get_clock().set_ros_time_override(Time(nanoseconds=clock,
                                                        clock_type=ClockType.ROS_TIME))
        if gated:
            self._report_progress()
        if not self._threaded and not self._closed and (
            time.monotonic() - self._last_flush > self._flush_period
        ):
            self.writer.flush()
            self._last_flush = time.monotonic()

    def _on_reset(self, _msg: Any) -> None:
        self._reset_ack.publish(RESET_ACK.msg_class(data=self.get_name()))
        self.resets_acked += 1

    def report_published(self) -> None:
        """Log ``published: /topic=N ...`` for the recorded topics it publishes itself, as
        every graph node does at its end (bringup tallies these lines against the bag)."""
        self.get_logger().info(f"published: {READY.name}={int(self.ready_sent)} "
                               f"{RESET_ACK.name}={self.resets_acked}")

    def _report_progress(self) -> None:
        """Publish the sim time up to which every gating topic seen so far has arrived,
        when it moved on by 10 ms of sim time or more (the plant's recorder_lag gate)."""
        progress = min((r.newest_ns for r in self._recs if r.gates and r.newest_ns >= 0),
                       default=-1)
        if progress >= self._progress_ns + PROGRESS_STEP_NS:
            self._progress_ns = progress
            sec, nanosec = divmod(progress, 1_000_000_000)
            self._progress_pub.publish(self._progress_cls(sec=sec, nanosec=nanosec))

    def _discover_topics(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._by_name or not types:
                continue
            if not select_topics([name], self._names, self._regex, self._exclude):
                continue
            infos = self.get_publishers_info_by_topic(name)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=self._queue_depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                else DurabilityPolicy.VOLATILE,
            )
            self._add(name, types[0], record=True, qos=qos)
            self.get_logger().info(f"discovered {name} [{types[0]}], recording it")

    def _on_timer(self) -> None:
        for rec in self._recs:
            if rec.name not in self._offered and rec.sub.get_publisher_count() > 0:
                infos = self.get_publishers_info_by_topic(rec.name)
                if infos:
                    self._offered[rec.name] = [i.qos_profile for i in infos]
        if self._discover and time.monotonic() - self._last_discovery > self._discovery_period:
            self._last_discovery = time.monotonic()
            self._discover_topics()
        if not self.ready_sent and all(
            self._by_name[n].sub.get_publisher_count() > 0
            for n in self._expected if n in self._by_name
        ):
            self._ready_pub.publish(READY.msg_class(data=self.get_name()))
            self.ready_sent = True
            self.get_logger().info("all recorded topics matched: ready")

    # -- writing -------------------------------------------------------------------------
    def _write(self, rec: _Rec, data: bytes) -> None:
        stamp = -1
        if rec.stamped and len(data) >= 12:
            stamp = leading_stamp_ns(data)
            if rec.is_clock:
                self._clock_ns = stamp
                self._seen_clock = True
        now = self._clock_ns if (self._sim or self._seen_clock) else time.time_ns()
        # A stamp is valid up to `horizon` ahead of the newest time known: /clock, or a
        # valid stamp of a periodic graph topic (when /clock, taken one per executor
        # cycle, lags behind a busy recorder's other queues, stamps stay valid; a bogus
        # jump of more than the horizon still is not).
        ref = now if now > self._stamp_clock else self._stamp_clock
        valid = (0 < stamp or (stamp == 0 and rec.zero_ok)) and stamp <= ref + self._horizon_ns
        if valid and rec.zero_ok and stamp > self._stamp_clock:
            self._stamp_clock = stamp
        log = stamp if valid else now
        if log < rec.last_ns:
            log = rec.last_ns
        rec.last_ns = log
        if self._viz is not None:
            self._viz.feed(rec.name, data, log)
        if not rec.record:
            return
        if rec.channel is None:
            offered = self._offered.get(rec.name) or ([rec.spec.qos()] if rec.spec else [])
            rec.channel = self.writer.add_topic(rec.name, rec.type, offered)
        self.writer.write(rec.channel, data, log, stamp if valid else log)
        rec.written += 1
        if log > self._written_ns:
            self._written_ns = log
        if rec.name in (GOAL_POSE.name, PLAN.name):
            self._note_goal(rec, data, log)

    def _note_goal(self, rec: _Rec, data: bytes, log_ns: int) -> None:
        """Keep the goals for the run context (/goal_pose; /plan end poses as fallback)."""
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(data, rec.msg_class)
            if rec.name == GOAL_POSE.name:
                self._goals.append(ri.goal_entry(log_ns, msg))
            elif len(msg.poses):
                entry = ri.goal_entry(log_ns, msg.poses[-1], PLAN.name)
                if not ri.same_goal(self._plan_goals[-1] if self._plan_goals else None,
                                    entry):
                    self._plan_goals.append(entry)
        except Exception as exc:  # a goal we cannot read must not stop the recording
            self.get_logger().warning(f"cannot read a {rec.name} message: {exc}")
            return
        if rec.name == GOAL_POSE.name:  # what a goal sender waits for (twipr-goal)
            self._goal_status = Status("goals", OK, f"{len(self._goals)} goals recorded", {
                "goals recorded": len(self._goals),
                **goal_fields(*pose_stamped_fields(msg))})
        self.run_info["goals"] = self._goals or self._plan_goals
        self.writer.records[RUN_RECORD] = ri.to_record(self.run_info)
        self.writer.custom_data.update(ri.to_custom_data(self.run_info))
        if rec.name == GOAL_POSE.name and not self._closed:
            self._publish_health()

    def _write_inline(self, rec: _Rec, data: bytes) -> None:
        if self._closed or self.error is not None:
            rec.dropped += 1
            return
        try:
            self._write(rec, data)
        except Exception as exc:  # a full disk, an I/O error: say so, keep memory bounded
            rec.dropped += 1
            self._fail(exc)

    def drain(self) -> int:
        """Write everything queued so far (from the writer thread; at the close)."""
        n = 0
        q = self._queue
        with self._lock:
            if self.writer.closed or self.error is not None:
                self._drop_queued()  # not writing any more: what is left is counted
                return 0
            write = self._write
            try:
                while True:
                    try:
                        rec, batch = q.popleft()
                    except IndexError:
                        break
                    done = 0
                    try:
                        for data in batch:
                            write(rec, data)
                            done += 1
                    except Exception:
                        rec.dropped += len(batch) - done
                        raise
                    finally:
                        self._dequeued += len(batch)
                        n += done
                if n and time.monotonic() - self._last_flush > self._flush_period:
                    self.writer.flush()
                    self._last_flush = time.monotonic()
            except Exception as exc:  # a full disk, an I/O error, a vanished folder
                self._fail(exc)
                self._drop_queued()
        return n

    def _drop_queued(self) -> None:
        q = self._queue
        while q:
            rec, batch = q.popleft()
            rec.dropped += len(batch)
            self._dequeued += len(batch)

    def _fail(self, exc: BaseException) -> None:
        """Writing failed: stop writing (the bag ends at its last finished chunk), report
        ERROR on /diagnostics from now on, and drop what comes (counted)."""
        if self.error is not None:
            return
        reason = f"{type(exc).__name__}: {exc}"
        self.error = reason
        self.writer.abort()
        self.get_logger().error(
            f"cannot write the bag any more ({reason}); recording stopped at "
            f"{max(self._written_ns, 0) * 1e-9:.3f} s of log time, messages from now on "
            "are dropped and counted")

    # -- health --------------------------------------------------------------------------
    def _sim_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish_health(self) -> None:
        """Publish /diagnostics now (the 1 Hz timer, and the writer thread when it has
        recorded a goal: the goal's sender waits for that)."""
        with self._health_lock:
            for rec in self._recs:  # the input counters of /diagnostics (sim-time rates)
                self.health.watch(rec.name).received = rec.received
            self.health.publish()

    @property
    def dropped(self) -> dict[str, int]:
        """Messages received but not written, per topic (a write failure, a full queue)."""
        return {r.name: r.lost for r in self._recs if r.lost}

    def _recording_status(self) -> Status:
        written = sum(r.written for r in self._recs)
        newest = max((r.newest_ns for r in self._recs if r.gates), default=-1)
        lag = max(0.0, (newest - self._written_ns) * 1e-9) if self._written_ns >= 0 else 0.0
        dropped = sum(r.lost for r in self._recs)
        values = {"messages written": written, "bytes written": self.writer.bytes_written,
                  "messages dropped": dropped,
                  "queue [messages]": self._enqueued - self._dequeued,
                  "queue limit [messages]": self._queue_limit,
                  "lag [s, sim time]": round(lag, 6), "bag": str(self.output_dir)}
        if self._rx.failure is not None and self.error is None:
            values["error"] = f"receiving failed: {self._rx.failure!r}"
            return Status("recording", ERROR, f"RECEIVING FAILED ({self._rx.failure!r}): "
                          "nothing is recorded any more", values)
        if self.error is not None:
            values["error"] = self.error
            return Status("recording", ERROR, f"WRITE FAILED ({self.error}): the bag ends "
                          f"at {max(self._written_ns, 0) * 1e-9:.3f} s; {dropped} messages "
                          "dropped since", values)
        if dropped:
            return Status("recording", ERROR, f"{dropped} messages dropped: the writer fell "
                          f"{self._queue_limit} messages behind", values)
        return Status("recording", OK, f"{written} messages written "
                      f"({values['bytes written'] / 2**20:.1f} MiB), lag {lag:.3f} s", values)

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.drain():
                time.sleep(0.001)
        self.drain()
        self._writer_cpu = time.thread_time()

    # -- results and shutdown --------------------------------------------------------------
    @property
    def received(self) -> dict[str, int]:
        """Messages received per recorded topic."""
        return {r.name: r.received for r in self._recs if r.record}

    @property
    def written(self) -> dict[str, int]:
        """Messages written per recorded topic."""
        return {r.name: r.written for r in self._recs if r.record}

    def close(self) -> dict[str, Any]:
        """Drain, finalise the MCAP (summary, indexes, statistics), write metadata.yaml,
        then count what is on disk (`disk_counts`) and log it against what was received.
        After a write failure the bag is left as it is (`error`)."""
        if self._closed:
            return self.writer.metadata()
        # nothing is received from here on: what was is written, and counted against disk
        if not self._rx.stop():
            self.get_logger().error("the receive thread did not stop")
        self._closed = True
        self._timer.cancel()
        self._health_timer.cancel()
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.drain()
        info: dict[str, Any] = {}
        if self.error is None:
            for rec in self._recs:  # discovered topics without messages appear too
                if rec.record and rec.channel is None:
                    offered = self._offered.get(rec.name) or (
                        [rec.spec.qos()] if rec.spec else [])
                    rec.channel = self.writer.add_topic(rec.name, rec.type, offered)
            custom = {"twipr_received_counts": json.dumps(self.received, sort_keys=True)}
            trimmed = self.writer.trimmed  # bytes after the CDR encoding, cut by the writer
            if self.writer.untrimmable:
                self.get_logger().warning(f"written as received (encoded length unknown): "
                                          f"{self.writer.untrimmable}")
            if trimmed:
                custom["twipr_trimmed_counts"] = json.dumps(trimmed, sort_keys=True)
            try:
                info = self.writer.close(custom)
            except Exception as exc:  # the summary or metadata.yaml did not fit
                self._fail(exc)
        else:
            self.writer.abort()
        self.disk_counts = self._count_on_disk()
        rx = self._rx
        self.get_logger().info(
            f"received {rx.taken} messages in {rx.wakeups} wake-ups "
            f"({rx.taken / max(rx.wakeups, 1):.1f} per wake-up); CPU: receive thread "
            f"{rx.cpu:.2f} s" + (f", writer thread {self._writer_cpu:.2f} s"
                                 if self._threaded else " (writing included)"))
        self._log_closed()
        return info

    def _count_on_disk(self) -> dict[str, int] | None:
        """Messages per topic in this recorder's files as they are on disk now (None if
        they cannot be read)."""
        import warnings

        from twipr_bringup.bag.reader import BagError, BagTruncatedWarning, McapFile

        counts: dict[str, int] = {}
        for path in self.writer.paths:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", BagTruncatedWarning)
                    f = McapFile(path)
            except (BagError, OSError):
                return None
            for name, t in f.topics.items():
                counts[name] = counts.get(name, 0) + t.message_count
        return counts

    @property
    def verified(self) -> bool:
        """Every message received is on disk (read back after close), nothing failed."""
        disk = self.disk_counts
        return (self.error is None and self._rx.failure is None and disk is not None
                and all(disk.get(n, 0) == r for n, r in self.received.items()))

    def _log_closed(self) -> None:
        disk = self.disk_counts
        lines = ", ".join(f"{n}: {c}" for n, c in sorted((disk or {}).items()))
        total = sum((disk or {}).values())
        where = f"bag {self.output_dir}"
        if self.verified:
            files = len(self.writer.paths)
            self.get_logger().info(
                f"{where} closed: {total} messages on disk"
                + (f" in {files} files" if files > 1 else "") + f" ({lines}); every "
                "message received is on disk"
                + (f"; trimmed to the exact CDR length: {self.writer.trimmed}"
                   if self.writer.trimmed else ""))
            return
        short = {n: r - (disk or {}).get(n, 0) for n, r in self.received.items()
                 if r != (disk or {}).get(n, 0)}
        self.get_logger().error(
            f"{where} INCOMPLETE: "
            + (f"writing failed ({self.error}); " if self.error else "")
            + ("the files cannot be read back; " if disk is None else
               f"{total} messages on disk ({lines}); ")
            + f"received but NOT on disk: {short}")

    @property
    def receiver(self) -> BatchReceiver:
        """The receive thread's piece (its counters: wake-ups, messages taken)."""
        return self._rx

    @property
    def receiving(self) -> bool:
        """The receive thread still runs (before `close`, or stuck in rcl after it)."""
        return self._rx.alive

    def destroy_node(self) -> None:
        self.close()
        if self._rx.alive:  # it may still use the subscriptions: leave them (main exits)
            return
        self._rx.destroy()
        super().destroy_node()


class Spinner:
    """The recorder node's executor (timers, ready, reset, discovery: the recorded topics
    are the receive thread's) spun in a thread, with a way out that waits for it."""

    def __init__(self, node: RecorderNode) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._context = node.context
        self._spinning = threading.Event()
        self._spinning.set()
        self._thread = threading.Thread(target=self._spin, name="twipr_recorder_spin",
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:  # what executor.spin() does, with a way out that waits for it
        while self._spinning.is_set() and self._context.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop spinning, wait for the thread (at most `timeout` [s]), shut the executor
        down; True if the thread is out."""
        self._spinning.clear()
        self._thread.join(timeout=timeout)
        self.executor.shutdown(timeout_sec=timeout)
        return not self._thread.is_alive()


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = OneLineParser(
        prog="twipr-record",
        description="Record the TWIPR graph to a rosbag2 MCAP bag folder (DIR/metadata.yaml "
        "+ DIR/DIR_0.mcap) readable by ros2 bag, Foxglove and PlotJuggler.",
    )
    p.add_argument("output", help="bag folder to create (must be new or empty)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="record only these topics")
    p.add_argument("--regex", "-e", help="record topics whose name matches this regex")
    p.add_argument("--exclude", "-x", help="do not record topics matching this regex")
    p.add_argument("--all", "-a", action="store_true",
                   help="also record topics discovered at run time (not only the graph's)")
    p.add_argument("--wall-time", action="store_true",
                   help="use the system clock instead of /clock (use_sim_time false)")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, help="bytes")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.add_argument("--overwrite", action="store_true", help="replace a bag already in DIR")
    p.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES",
                   help="split the bag into files of about this size (0 = no limit)")
    p.add_argument("--max-bag-duration", type=float, default=0.0, metavar="S",
                   help="split the bag into files of at most S seconds of log time "
                   "(0 = no limit)")
    p.add_argument("--resume", action="store_true",
                   help="go on in DIR after the files already there (a respawned recorder: "
                   "the next file of the same bag)")
    p.add_argument("--tf-rate", type=finite, default=DEFAULT_TF_RATE, metavar="HZ",
                   help="/tf and robot markers per second of sim time, derived from the "
                   "ground truth (0 = none; default %(default)g)")
    p.add_argument("--run-info", default=None, metavar="JSON_OR_FILE",
                   help="run context to store in the bag (JSON object or a file holding "
                   "one; twipr-bringup passes it)")
    return p.parse_args(argv)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-record."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from twipr_bringup.bag.writer import BagWriteError
    from twipr_msgs_py.params.file import split_ros_args

    args_all, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = _parse(args_all)
    try:
        run_info = ri.load_run_info(args.run_info) if args.run_info else {}
    except ValueError as exc:
        print(f"twipr-record: error: {exc}", file=sys.stderr)
        return 2
    run_info.setdefault("command_line", ri.command_line(
        ["twipr-record", *(sys.argv[1:] if argv is None else argv)]))
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    wait_for_start()  # bringup's word, once it has looked at the domain
    rclpy.init(args=["twipr-record", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    on_stop_signals(on_signal)
    try:
        node = RecorderNode(
            args.output, args.topics, args.regex, args.exclude, all_topics=args.all,
            use_sim_time=not args.wall_time, chunk_size=args.chunk_size,
            compression=args.compression, overwrite=args.overwrite,
            cli_args=ros_args or None, run_info=run_info, max_bag_size=args.max_bag_size,
            max_bag_duration=args.max_bag_duration, resume=args.resume,
            tf_rate=args.tf_rate,
        )
    except (BagWriteError, re.error, SchemaError) as exc:
        print(f"twipr-record: error: {exc}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    spinner = Spinner(node)
    try:
        while not stop.wait(0.2):
            pass
        # let what is still in the DDS queues arrive (until quiet for 0.2 s, at most 2 s)
        deadline = time.monotonic() + 2.0
        before = -1
        while time.monotonic() < deadline:
            total = sum(node.received.values())
            if total == before:
                break
            before = total
            time.sleep(0.2)
    finally:
        # The spinner and the receive thread must be out of rcl before anything they use
        # is destroyed: rclpy's Executor.shutdown does not wait for a running callback (it
        # destroys the guard condition at once), so the spinner could still take messages
        # while the node and the context went away, and the process crashed at exit
        # (SIGSEGV). `close` stops the receive thread and waits for it likewise.
        spun_out = spinner.stop()
        node.close()
        node.report_published()
        if not spun_out or node.receiving:  # never returned from rcl: do not touch rcl
            print("twipr-record: the executor or the receive thread did not stop; exiting "
                  "without destroying the node", file=sys.stderr)
            sys.stdout.flush()
            os._exit(0 if node.verified else 1)
        node.destroy_node()
        rclpy.shutdown()
    return 0 if node.verified else 1


if __name__ == "__main__":  # threads joined, bag closed: no teardown to wait for
    exit_now(main())
