"""twipr_player: republish a bag's messages (raw CDR) with their recorded timing.

``twipr-replay BAG [--rate R] [--loop] [--topics ...] [--remap FROM:=TO] [--start-offset S]
[--clock [HZ]]`` works like ``ros2 bag play``: each message goes out on a publisher of its
recorded type (``publish(bytes)``, nothing is deserialized) with the QoS the original
publishers offered (metadata/channel ``offered_qos_profiles``, else the graph's TopicSpec).
Wall delay between messages = log-time delay / R. ``--clock`` publishes /clock from the
bag's log time at a fixed rate (400 Hz by default) and at every message, so use_sim_time
nodes follow replayed time; a recorded /clock is then not replayed.

``--rate 0`` (no pacing) is the lockstep-friendly mode: messages go out as fast as every
subscriber acknowledges them (``wait_for_all_acked`` after each publish), in log-time
order, so an offline consumer (e.g. a fresh twipr_estimator fed /imu/data_raw and
/joint_states) sees exactly the recorded sequence.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile

from twipr_bringup.bag.metadata import qos_from_dict
from twipr_bringup.bag.reader import BagError, BagReader
from twipr_msgs_py.topics import CLOCK, READY, RELIABLE_DEPTH, TOPICS

NODE_NAME = "twipr_player"
_SPECS = {s.name: s for s in TOPICS}


@dataclass
class PlayStats:
    """What a `PlayerNode.play` call published."""

    published: dict[str, int] = field(default_factory=dict)  # per output topic
    clock_messages: int = 0
    loops: int = 0
    wall_time: float = 0.0  # [s]
    bag_time: float = 0.0  # [s] span of log time played
    unacked: int = 0  # publishes whose ack wait timed out (no-pacing mode)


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


def _msg_class(type_name: str) -> Any:
    pkg, _, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


class PlayerNode(Node):
    """Node "twipr_player" that replays one bag; call `play` (blocking) from any thread.

    ``rate`` > 0 scales time (1 = recorded speed); ``rate=0`` disables pacing and waits
    for subscriber acks after each message. ``start_offset`` [s] skips the bag's first
    seconds; ``clock`` publishes /clock at ``clock_rate`` [Hz] of bag time.
    ``wait_for_ready`` lists node names that must have announced themselves on
    /twipr/ready, and ``wait_for_subscribers`` the number of subscribers every played
    topic must have, before playback starts (both bounded by ``wait_timeout`` [s]).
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
        context: Any = None,
        node_name: str = NODE_NAME,
        cli_args: list[str] | None = None,
    ) -> None:
        super().__init__(node_name, context=context, cli_args=cli_args)
        if rate < 0:
            raise ValueError(f"rate must be >= 0 (0 = no pacing), got {rate}")
        if clock and clock_rate <= 0:
            raise ValueError(f"clock rate must be > 0 Hz, got {clock_rate}")
        self.reader = BagReader(bag)
        self.rate = float(rate)
        self.loop = bool(loop)
        self.start_offset_ns = round(float(start_offset) * 1e9)
        self.clock = bool(clock)
        self.clock_period_ns = round(1e9 / clock_rate) if clock else 0
        self.remap = parse_remap(remap)
        self.ack_timeout = Duration(seconds=ack_timeout)
        self.wait_for_ready = list(wait_for_ready)
        self.wait_for_subscribers = int(wait_for_subscribers)
        self.wait_timeout = float(wait_timeout)
        self._stop = threading.Event()
        self._ready_names: set[str] = set()
        if self.wait_for_ready:
            self.create_subscription(READY.msg_class, READY.name,
                                     lambda m: self._ready_names.add(m.data), READY.qos())
        selected = list(topics) if topics else list(self.reader.topics)
        missing = [t for t in selected if t not in self.reader.topics]
        if missing:
            raise BagError(f"topics not in the bag: {', '.join(missing)}")
        if self.clock:
            selected = [t for t in selected if t != CLOCK.name]
        self.topics = selected
        self._pubs: dict[str, Any] = {}
        for name in selected:
            info = self.reader.topics[name]
            try:
                cls = _msg_class(info.type)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f"skipping {name}: message type {info.type} unknown")
                continue
            self._pubs[name] = self.create_publisher(cls, self.remap.get(name, name),
                                                     self._qos_for(name))
        self._clock_pub = (self.create_publisher(CLOCK.msg_class, CLOCK.name, CLOCK.qos())
                           if self.clock else None)

    def _qos_for(self, name: str) -> QoSProfile:
        offered = self.reader.topics[name].offered_qos_profiles
        if offered:
            qos = qos_from_dict(offered[0])
        elif name in _SPECS:
            qos = _SPECS[name].qos()
        else:
            qos = QoSProfile(depth=RELIABLE_DEPTH)
        if self.rate == 0 and qos.depth < RELIABLE_DEPTH and name != CLOCK.name:
            qos.depth = RELIABLE_DEPTH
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
            if ready and subs:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(
                    "player: still waiting for "
                    + (f"ready from {sorted(set(self.wait_for_ready) - self._ready_names)} "
                       if not ready else "")
                    + (f"{self.wait_for_subscribers} subscriber(s) per topic" if not subs
                       else "")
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
        ``wait_for_ready``.
        """
        self._wait_start()
        stats = PlayStats(published={self.remap.get(n, n): 0 for n in self._pubs})
        wall0 = time.monotonic()
        first_played: int | None = None
        last_played = 0
        while not self._stop.is_set():
            start = self.reader.start_ns + self.start_offset_ns
            t0_bag: int | None = None
            t0_wall = 0.0
            last_clock = -1
            for m in self.reader.messages(topics=list(self._pubs), decode="raw",
                                          start_ns=start):
                if self._stop.is_set():
                    break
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
                    if self.rate == 0 and not self._clock_pub.wait_for_all_acked(
                            self.ack_timeout):
                        stats.unacked += 1
                pub.publish(m.message)
                if self.rate == 0 and not pub.wait_for_all_acked(self.ack_timeout):
                    stats.unacked += 1
                out = self.remap.get(m.topic, m.topic)
                stats.published[out] += 1
                if first_played is None:
                    first_played = m.log_time_ns
                last_played = m.log_time_ns
            stats.loops += 1
            if not self.loop or t0_bag is None:
                break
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
    p = argparse.ArgumentParser(
        prog="twipr-replay",
        description="Replay a rosbag2 MCAP bag (folder or .mcap) like `ros2 bag play`.",
    )
    p.add_argument("bag", help="bag folder or .mcap file")
    p.add_argument("--rate", "-r", type=float, default=1.0,
                   help="time factor (1 = recorded speed); 0 = no pacing, as fast as "
                   "subscribers acknowledge (lockstep-friendly)")
    p.add_argument("--no-pacing", action="store_true", help="same as --rate 0")
    p.add_argument("--loop", "-l", action="store_true", help="play the bag again and again")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    p.add_argument("--remap", "-m", nargs="+", default=[], metavar="FROM:=TO",
                   help="publish topic FROM on TO")
    p.add_argument("--start-offset", type=float, default=0.0, help="skip the first S seconds")
    p.add_argument("--clock", nargs="?", type=float, const=400.0, default=None, metavar="HZ",
                   help="publish /clock from the bag's time (default 400 Hz + every message)")
    p.add_argument("--wait-for-ready", nargs="+", default=[], metavar="NODE",
                   help="start after these nodes announced themselves on /twipr/ready")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="start when every played topic has N subscribers")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-replay (exit 2 on a bad bag or arguments)."""
    import warnings

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    args_all = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in args_all:
        i = args_all.index("--ros-args")
        args_all, ros_args = args_all[:i], args_all[i:]
    args = _parse(args_all)
    rclpy.init(args=["twipr-replay", *ros_args])
    node: PlayerNode | None = None
    executor = SingleThreadedExecutor()
    spinner: threading.Thread | None = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = lambda msg, *a, **k: print(f"twipr-replay: warning: {msg}",
                                                             file=sys.stderr)
            node = PlayerNode(
                args.bag, rate=0.0 if args.no_pacing else args.rate, loop=args.loop,
                topics=args.topics, remap=args.remap, start_offset=args.start_offset,
                clock=args.clock is not None, clock_rate=args.clock or 400.0,
                wait_for_ready=args.wait_for_ready,
                wait_for_subscribers=args.wait_for_subscribers, cli_args=ros_args or None,
            )
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        stats = node.play()
        total = sum(stats.published.values())
        print(f"twipr-replay: published {total} messages ({stats.bag_time:.3f} s of bag time "
              f"in {stats.wall_time:.3f} s wall)"
              + (f", {stats.clock_messages} /clock" if node.clock else ""), file=sys.stderr)
        return 0
    except (BagError, ValueError, TimeoutError) as exc:
        print(f"twipr-replay: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
