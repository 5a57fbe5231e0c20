"""twipr_player: republish a bag's messages (raw CDR) with their recorded timing.

Design notes: docs/internals.md (twipr_bringup.rosbag.player_node).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile

from twipr_bringup.bag.metadata import qos_from_dict
from twipr_bringup.bag.reader import BagError, BagReader
from twipr_msgs_py.cdr import leading_stamp_ns
from twipr_msgs_py.cli import OneLineParser, quiet_cli
from twipr_msgs_py.msg_types import MessageTypeError, message_class
from twipr_msgs_py.topics import (
    CLOCK,
    READY,
    RELIABLE_DEPTH,
    RUN_CONFIG,
    TOPICS,
    describe_run,
    split_run,
)

NODE_NAME = "twipr_player"
_SPECS = {s.name: s for s in TOPICS}
# --rate 0: samples per topic in flight before an ack wait (= writer depth, so an
# unacknowledged sample is never evicted and a lost one can always be repaired). Every ack
# wait may cost a HEARTBEAT period (3 s) after a repair, so waits must be rare: measured
# across processes, 3300 msgs into a recorder: window 50 -> 6-36 s, 200 -> 3-9 s,
# 1000 -> 9 s, 20000 -> 0.08-3 s (no wait while playing, one at the end).
DEFAULT_WINDOW = 20000


@dataclass
class PlayStats:
    """What a `PlayerNode.play` call published."""

    published: dict[str, int] = field(default_factory=dict)  # per output topic
    clock_messages: int = 0
    loops: int = 0
    wall_time: float = 0.0  # [s]
    bag_time: float = 0.0  # [s] span of log time played
    unacked: int = 0  # flow-control (window) ack waits that timed out (no-pacing mode)
    ack_waits: int = 0  # flow-control ack waits (no-pacing mode)
    steps: int = 0  # log-time instants confirmed on the step-ack topic
    step_timeouts: int = 0  # instants whose step ack did not come within step_timeout


def parse_remap(items: Sequence[str] | Mapping[str, str] | None) -> dict[str, str]:
    """["FROM:=TO", ...] (or a mapping) -> {FROM: TO}."""
    if not items:
        return {}
    if isinstance(items, Mapping):
        return dict(items)
    out: dict[str, str] = {}
    for item in items:
        if ":=" not in item:
            raise ValueError(f"remap must look like FROM:=TO, got {item!r}")
        src, dst = item.split(":=", 1)
        if not src.startswith("/") or not dst.startswith("/"):
            raise ValueError(f"remap topics must be absolute (/name), got {item!r}")
        out[src] = dst
    return out


class PlayerNode(Node):
    """Node "twipr_player" that replays one bag; call `play` (blocking) from any thread.

    ``rate`` > 0 scales time (1 = recorded speed); ``rate=0`` disables pacing: each
    topic's writer keeps ``window`` samples and the player waits for acks (at most
    ``ack_timeout`` [s]) whenever that many are outstanding, and once at the end.
    ``step_ack`` names a stamped topic: after each log-time instant t, wait (at most
    ``step_timeout`` [s]) for a message stamped >= t on it (needs the node spun).
    ``start_offset`` [s] skips the bag's first seconds; ``clock`` publishes /clock at
    ``clock_rate`` [Hz] of bag time. ``wait_for_ready`` lists node names that must have
    announced themselves on /twipr/ready, and ``wait_for_subscribers`` the number of
    subscribers every played topic must have, before playback starts (both bounded by
    ``wait_timeout`` [s]; ``step_ack`` implies one subscriber per topic and a publisher
    on the ack topic).
    """

    def __init__(
        self,
        bag: str | Path,
        *,
        rate: float = 1.0,
        loop: bool = False,
        topics: Sequence[str] | None = None,
        remap: Sequence[str] | Mapping[str, str] | None = None,
        start_offset: float = 0.0,
        clock: bool = False,
        clock_rate: float = 400.0,
        wait_for_ready: Sequence[str] = (),
        wait_for_subscribers: int = 0,
        wait_timeout: float = 30.0,
        ack_timeout: float = 5.0,
        window: int = DEFAULT_WINDOW,
        step_ack: str | None = None,
        step_timeout: float = 5.0,
        context: Any = None,
        node_name: str = NODE_NAME,
        cli_args: list[str] | None = None,
    ) -> None:
        super().__init__(node_name, context=context, cli_args=cli_args)
        if rate < 0:
            raise ValueError(f"rate must be >= 0 (0 = no pacing), got {rate}")
        if clock and clock_rate <= 0:
            raise ValueError(f"clock rate must be > 0 Hz, got {clock_rate}")
        if int(window) < 1:
            raise ValueError(f"window must be >= 1 message, got {window}")
        self.window = int(window)
        self.reader = BagReader(bag)
        self.rate = float(rate)
        self.loop = bool(loop)
        self.start_offset_ns = round(float(start_offset) * 1e9)
        self.clock = bool(clock)
        self.clock_period_ns = round(1e9 / clock_rate) if clock else 0
        self.remap = parse_remap(remap)
        self.ack_timeout = Duration(seconds=ack_timeout)
        self.wait_for_ready = list(wait_for_ready)
        self.wait_for_subscribers = max(int(wait_for_subscribers), 1 if step_ack else 0)
        self.step_timeout = float(step_timeout)
        self.step_ack = step_ack
        # flow control by ack windows only without step acks (those pace everything)
        self._windowed = self.rate == 0 and not step_ack
        self.wait_timeout = float(wait_timeout)
        self._stop = threading.Event()
        self._ready_names: set[str] = set()
        self.live: str | None = None  # a live plant heard while playing (then it stops)
        self.create_subscription(RUN_CONFIG.msg_class, RUN_CONFIG.name, self._on_run_config,
                                 RUN_CONFIG.qos())
        if self.wait_for_ready:
            self.create_subscription(READY.msg_class, READY.name,
                                     lambda m: self._ready_names.add(split_run(m.data)[0]),
                                     READY.qos())
        selected = list(topics) if topics else list(self.reader.topics)
        missing = [t for t in selected if t not in self.reader.topics]
        if missing:
            raise BagError(f"topics not in the bag: {', '.join(missing)}")
        if self.clock:
            selected = [t for t in selected if t != CLOCK.name]
        self.topics = selected
        self._pubs: dict[str, Any] = {}
        self._windows: dict[str, int] = {}  # outstanding samples that trigger an ack wait
        for name in selected:
            info = self.reader.topics[name]
            try:
                cls = message_class(info.type)
            except (MessageTypeError, ValueError):
                self.get_logger().warning(f"skipping {name}: message type {info.type} unknown")
                continue
            qos = self._qos_for(name)
            self._pubs[name] = self.create_publisher(cls, self.remap.get(name, name), qos)
            self._windows[name] = self._window_of(qos)
        clock_qos = CLOCK.qos()
        self._clock_pub = (self.create_publisher(CLOCK.msg_class, CLOCK.name, clock_qos)
                           if self.clock else None)
        self._clock_window = self._window_of(clock_qos)
        self._ack_cond = threading.Condition()
        self._acked_ns = -1
        self._ack_sub: Any = None
        if step_ack:
            self._ack_sub = self._make_ack_sub(step_ack)

    def _on_run_config(self, msg: Any) -> None:
        """A plant's run config from another node than this player (which may replay a
        recorded one): a live graph on the domain, so the replay stops (its goal would
        command the robot)."""
        others = [i.node_name for i in self.get_publishers_info_by_topic(RUN_CONFIG.name)
                  if i.node_name != self.get_name()]
        if others and self.live is None:
            try:
                config = json.loads(msg.data)
            except ValueError:
                config = {}
            self.live = describe_run(config)
            self.stop()

    def _window_of(self, qos: QoSProfile) -> int:
        # a KEEP_LAST writer drops its oldest sample when full: never have more outstanding
        if qos.history == HistoryPolicy.KEEP_LAST:
            return max(1, min(self.window, qos.depth))
        return self.window

    def _make_ack_sub(self, name: str) -> Any:
        if name in self.reader.topics:
            type_name = self.reader.topics[name].type
        elif name in _SPECS:
            type_name = _SPECS[name].type
        else:
            raise ValueError(f"step-ack topic {name} is neither in the bag nor a graph topic")
        cls = message_class(type_name)
        if not hasattr(cls, "header"):
            raise ValueError(f"step-ack topic {name} ({type_name}) has no header stamp")
        qos = _SPECS[name].qos() if name in _SPECS else QoSProfile(depth=RELIABLE_DEPTH)
        return self.create_subscription(cls, name, self._on_step_ack, qos, raw=True)

    def _on_step_ack(self, data: bytes) -> None:
        t = leading_stamp_ns(data)
        with self._ack_cond:
            if t > self._acked_ns:
                self._acked_ns = t
                self._ack_cond.notify_all()

    def _wait_step(self, t_ns: int, stats: PlayStats) -> None:
        deadline = time.monotonic() + self.step_timeout
        with self._ack_cond:
            while self._acked_ns < t_ns and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    stats.step_timeouts += 1
                    if stats.step_timeouts == 1:
                        self.get_logger().warning(
                            f"no {self.step_ack} stamped {t_ns} ns within "
                            f"{self.step_timeout} s; going on (counted in step_timeouts)")
                    return
                self._ack_cond.wait(min(left, 0.1))
        stats.steps += 1

    def _qos_for(self, name: str) -> QoSProfile:
        offered = self.reader.topics[name].offered_qos_profiles
        if offered:
            qos = qos_from_dict(offered[0])
        elif name in _SPECS:
            qos = _SPECS[name].qos()
        else:
            qos = QoSProfile(depth=RELIABLE_DEPTH)
        if self.rate == 0 and name != CLOCK.name and not self._windowed:
            qos.depth = max(qos.depth, RELIABLE_DEPTH)  # step acks: room for repairs
        elif self._windowed and name != CLOCK.name:
            # the writer history is the flow-control window (see the module docstring)
            qos.history = HistoryPolicy.KEEP_LAST
            qos.depth = self.window if qos.durability != DurabilityPolicy.TRANSIENT_LOCAL \
                else max(qos.depth, 1)
        return qos

    def stop(self) -> None:
        """Ask a running `play` to return after the current message."""
        self._stop.set()

    def _wait_start(self) -> None:
        deadline = time.monotonic() + self.wait_timeout
        while not self._stop.is_set():
            ready = set(self.wait_for_ready) <= self._ready_names
            subs = all(p.get_subscription_count() >= self.wait_for_subscribers
                       for p in self._pubs.values())
            acker = self._ack_sub is None or self._ack_sub.get_publisher_count() > 0
            if ready and subs and acker:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(
                    "player: still waiting for "
                    + (f"ready from {sorted(set(self.wait_for_ready) - self._ready_names)} "
                       if not ready else "")
                    + (f"{self.wait_for_subscribers} subscriber(s) per topic " if not subs
                       else "")
                    + (f"a publisher of {self.step_ack}" if not acker else "")
                )
            time.sleep(0.02)

    def _publish_clock(self, t_ns: int) -> None:
        sec, nsec = divmod(t_ns, 1_000_000_000)
        msg = CLOCK.msg_class()
        msg.clock.sec, msg.clock.nanosec = sec, nsec
        self._clock_pub.publish(msg)

    def play(self) -> PlayStats:
        """Publish the bag (once, or until `stop` with loop); returns what went out.

        Needs no executor for publishing; spin the node elsewhere only if you use
        ``wait_for_ready`` or ``step_ack``.
        """
        self._wait_start()
        stats = PlayStats(published={self.remap.get(n, n): 0 for n in self._pubs})
        wall0 = time.monotonic()
        first_played: int | None = None
        last_played = 0
        windowed = self._windowed
        outstanding = dict.fromkeys(self._pubs, 0)  # samples since the last ack wait
        clock_outstanding = 0

        def flow(pub: Any, n: int, window: int) -> int:
            """Count one publish; wait for acks when the window is full (history full)."""
            n += 1
            if n < window:
                return n
            stats.ack_waits += 1
            if not pub.wait_for_all_acked(self.ack_timeout):
                stats.unacked += 1
            return 0

        while not self._stop.is_set():
            start = self.reader.start_ns + self.start_offset_ns
            t0_bag: int | None = None
            t0_wall = 0.0
            last_clock = -1
            step_t: int | None = None  # instant published but not yet step-acked
            with self._ack_cond:
                self._acked_ns = -1
            for m in self.reader.messages(topics=list(self._pubs), decode="raw",
                                          start_ns=start):
                if self._stop.is_set():
                    break
                if step_t is not None and m.log_time_ns > step_t:
                    self._wait_step(step_t, stats)
                    step_t = None
                if t0_bag is None:
                    t0_bag, t0_wall = m.log_time_ns, time.monotonic()
                    if self._clock_pub is not None and last_clock < 0:
                        last_clock = m.log_time_ns - self.clock_period_ns
                if self.rate > 0:
                    if self._clock_pub is not None:  # fixed-rate clock ticks while waiting
                        tick = last_clock + self.clock_period_ns
                        while tick < m.log_time_ns and not self._stop.is_set():
                            self._sleep_until(t0_wall + (tick - t0_bag) * 1e-9 / self.rate)
                            self._publish_clock(tick)
                            stats.clock_messages += 1
                            last_clock = tick
                            tick += self.clock_period_ns
                    self._sleep_until(t0_wall + (m.log_time_ns - t0_bag) * 1e-9 / self.rate)
                pub = self._pubs[m.topic]
                if self._clock_pub is not None and m.log_time_ns > last_clock:
                    self._publish_clock(m.log_time_ns)
                    stats.clock_messages += 1
                    last_clock = m.log_time_ns
                    if windowed:
                        clock_outstanding = flow(self._clock_pub, clock_outstanding,
                                                 self._clock_window)
                pub.publish(m.message)
                if windowed:
                    outstanding[m.topic] = flow(pub, outstanding[m.topic],
                                                self._windows[m.topic])
                if self._ack_sub is not None:
                    step_t = m.log_time_ns
                out = self.remap.get(m.topic, m.topic)
                stats.published[out] += 1
                if first_played is None:
                    first_played = m.log_time_ns
                last_played = m.log_time_ns
            if step_t is not None and not self._stop.is_set():
                self._wait_step(step_t, stats)
            stats.loops += 1
            if not self.loop or t0_bag is None:
                break
        if windowed:
            # drain: the last partial windows (this one may take a HEARTBEAT period)
            for name, n in outstanding.items():
                if n and not self._pubs[name].wait_for_all_acked(self.ack_timeout):
                    stats.unacked += 1
        if first_played is not None:
            stats.bag_time = (last_played - first_played) * 1e-9
        stats.wall_time = time.monotonic() - wall0
        return stats

    def _sleep_until(self, t_wall: float) -> None:
        while not self._stop.is_set():
            dt = t_wall - time.monotonic()
            if dt <= 0:
                return
            time.sleep(min(dt, 0.05))


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(
        prog="twipr-replay",
        description="Replay a rosbag2 MCAP bag (folder or .mcap) like `ros2 bag play`.",
    )
    p.add_argument("bag", help="bag folder or .mcap file")
    p.add_argument("--rate", "-r", type=float, default=1.0,
                   help="time factor (1 = recorded speed); 0 = no pacing: as fast as "
                   "possible, bounded by the --window flow control")
    p.add_argument("--no-pacing", action="store_true", help="same as --rate 0")
    p.add_argument("--loop", "-l", action="store_true", help="play the bag again and again")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    p.add_argument("--remap", "-m", nargs="+", default=[], metavar="FROM:=TO",
                   help="publish topic FROM on TO")
    p.add_argument("--start-offset", type=float, default=0.0, help="skip the first S seconds")
    p.add_argument("--clock", nargs="?", type=float, const=400.0, default=None, metavar="HZ",
                   help="publish /clock from the bag's time (default 400 Hz + every message)")
    p.add_argument("--window", type=int, default=DEFAULT_WINDOW, metavar="N",
                   help="with --rate 0: samples per topic in flight before waiting for "
                   f"acks (= writer depth; default {DEFAULT_WINDOW})")
    p.add_argument("--step-ack", metavar="TOPIC", default=None,
                   help="lockstep: after each log-time instant t wait for a message stamped "
                   "t on TOPIC (e.g. /odom from a fresh twipr-estimator)")
    p.add_argument("--step-timeout", type=float, default=5.0, metavar="S",
                   help="longest wait for one step ack [s] (then go on; default 5)")
    p.add_argument("--wait-for-ready", nargs="+", default=[], metavar="NODE",
                   help="start after these nodes announced themselves on /twipr/ready")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="start when every played topic has N subscribers")
    return p.parse_args(argv)


def live_plant() -> str | None:
    """Why a replay must not go into this ROS_DOMAIN_ID: a plant runs there (None: none
    seen). Into a live graph a bag's goal would re-command the robot; its recorded
    commands carry the recorded run's id and would be ignored (docs/safety.md)."""
    import rclpy

    from twipr_bringup.graph import NODES, RECORDER
    from twipr_msgs_py.node.domain import probe_domain

    # found by its run config (named in the line), else by the plant's name at the end
    graph = probe_domain(rclpy.get_default_context(), found=lambda g: g.named,
                         watch=(*(n.name for n in NODES), RECORDER.name))
    if not graph.plant:
        return None
    return (f"a plant runs on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')} "
            f"({graph.describe()}): a replay would command the live robot; stop that "
            "graph first or replay on another ROS_DOMAIN_ID")


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-replay (exit 2 on a bad bag or arguments)."""
    import warnings

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from twipr_msgs_py.cli import is_project_warning
    from twipr_msgs_py.params.file import split_ros_args

    args_all, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = _parse(args_all)
    rclpy.init(args=["twipr-replay", *ros_args])
    live = live_plant()
    if live:  # a bag's commands and goal would drive the live robot: refuse
        print(f"twipr-replay: error: {live}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    node: PlayerNode | None = None
    executor = SingleThreadedExecutor()
    spinner: threading.Thread | None = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            node = PlayerNode(
                args.bag, rate=0.0 if args.no_pacing else args.rate, loop=args.loop,
                topics=args.topics, remap=args.remap, start_offset=args.start_offset,
                clock=args.clock is not None, clock_rate=args.clock or 400.0,
                wait_for_ready=args.wait_for_ready,
                wait_for_subscribers=args.wait_for_subscribers, window=args.window,
                step_ack=args.step_ack, step_timeout=args.step_timeout,
                cli_args=ros_args or None,
            )
        for w in caught:  # the bag's own warnings (truncated ...), not its dependencies'
            if is_project_warning(w):
                print(f"twipr-replay: warning: {w.message}", file=sys.stderr)
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        stats = node.play()
        if node.live:  # a plant came up (or was found late): stopped, say so
            print(f"twipr-replay: error: a plant runs on ROS_DOMAIN_ID="
                  f"{os.environ.get('ROS_DOMAIN_ID', '0')} ({node.live}): stopped the "
                  "replay, it would command the live robot", file=sys.stderr)
            return 2
        total = sum(stats.published.values())
        print(f"twipr-replay: published {total} messages ({stats.bag_time:.3f} s of bag time "
              f"in {stats.wall_time:.3f} s wall)"
              + (f", {stats.clock_messages} /clock" if node.clock else "")
              + (f", {stats.steps} steps acked on {node.step_ack}" if node.step_ack else ""),
              file=sys.stderr)
        if stats.unacked or stats.step_timeouts:
            print(f"twipr-replay: warning: {stats.unacked} ack wait(s) and "
                  f"{stats.step_timeouts} step ack(s) timed out", file=sys.stderr)
        return 0
    except (BagError, ValueError, TimeoutError) as exc:
        print(f"twipr-replay: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(timeout=2.0)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
