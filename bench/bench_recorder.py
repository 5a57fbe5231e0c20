"""Recorder throughput, in-process and cross-process: graph-like traffic recorded losslessly?

Run: ``ROS_DOMAIN_ID=47 ./run python bench/bench_recorder.py [--seconds 2] [--speed 0]
[--mode both|in|cross] [--unthreaded] [--burst 1000] [--settle S]``.

A source node publishes the graph's traffic: every periodic topic of
``twipr_msgs_py.topics.TOPICS`` at its rate (the 4 kHz current-loop topics every 0.25 ms
step, the 400 Hz ones every 10th step), with the graph's QoS (reliable, keep-last 1000).
The graph-level figure (the real graph recorded, published minus recorded) is
``twipr-bench``'s ``recorder_lost``.
``--speed S`` paces it at S x real time (0: as fast as it can). It runs

- in-process: a node in this process (its own thread), like ``twipr-bringup --composed``;
- cross-process: its own process, like the plant under ``twipr-bringup --record``.

The recorder is ``twipr-record``'s: ``RecorderNode`` (its receive thread takes every
ready message of every recorded topic per wake-up, its writer thread writes) with its
executor spun by the same ``Spinner``. Prints, per layout, the messages/s published and
recorded (wall time from the first to the last message), whether anything was lost, and
the CPU time this process used while receiving (cross-process: the recorder alone;
in-process: recorder and source). Figures, no assertions.

The source does not call ``wait_for_all_acked`` as a flow control: across processes an
ACK only follows the writer's periodic HEARTBEAT (Fast DDS default period 3 s), so waiting
for acks every 100 steps caps any subscriber at ~100 msg/s whatever it does.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

PERIOD_NS = 250_000


def _traffic() -> list[tuple[Any, int, Any]]:
    """(topic spec, every how many 0.25 ms steps, message builder) for every periodic topic
    of the graph (twipr_msgs_py.topics.TOPICS), at its rate."""
    from twipr_msgs_py import convert, topics

    def build(spec: Any) -> Any:
        t = spec.type.rsplit("/", 1)[-1]
        if t == "JointState":
            return lambda ns, k: convert.joint_state(ns, convert.WHEEL_JOINTS,
                                                     effort=[1e-4 * k, 0.2])
        if t == "Imu":
            return lambda ns, k: convert.imu(ns, (0, 0, 0), (0, 0, 9.81))
        if t == "Odometry":
            return lambda ns, k: convert.odometry(ns, 0, 0, 0, 0, 0, 0, 0)
        if t == "Clock":
            def clock(ns: int, k: int) -> Any:
                msg = spec.msg_class()
                msg.clock = convert.ns_to_stamp(ns)
                return msg
            return clock

        def other(ns: int, k: int) -> Any:
            msg = spec.msg_class()
            if hasattr(msg, "header"):
                msg.header.stamp = convert.ns_to_stamp(ns)
            return msg
        return other

    return [(s, max(1, round(1e9 / s.rate_hz / PERIOD_NS)), build(s))
            for s in topics.TOPICS if s.rate_hz]


def expected_messages(steps: int) -> int:
    return sum((steps + every - 1) // every for _s, every, _b in _traffic())


def _publish(node: Any, steps: int, speed: float) -> float:
    """Publish the traffic once every spec has a subscriber; returns the wall time used."""
    traffic = _traffic()
    pubs = [(node.create_publisher(s.msg_class, s.name, s.qos()), every, b)
            for s, every, b in traffic]
    while any(p.get_subscription_count() == 0 for p, _e, _b in pubs):
        time.sleep(0.01)
    time.sleep(0.3)
    t0 = time.monotonic()
    for k in range(steps):
        t = k * PERIOD_NS
        if speed > 0 and k % 40 == 0:  # pace every 10 ms of sim time
            ahead = t * 1e-9 / speed - (time.monotonic() - t0)
            if ahead > 0:
                time.sleep(ahead)
        for pub, every, b in pubs:
            if k % every == 0:
                pub.publish(b(t, k))
    return time.monotonic() - t0


def source_process(steps: int, speed: float, start: Any, result: Any) -> None:
    import rclpy
    from rclpy.node import Node

    rclpy.init()
    node = Node("bench_source")
    start.wait()
    result.value = _publish(node, steps, speed)
    time.sleep(3.0)  # keep the writers alive for repairs while the recorder drains
    node.destroy_node()
    rclpy.shutdown()


def _cpu() -> float:
    """CPU seconds (user + system) this process used so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(layout: str, steps: int, speed: float, threaded: bool, depth: int, burst: int,
        settle: float) -> dict:
    import rclpy
    from rclpy.node import Node

    from twipr_bringup.rosbag.recorder_node import RecorderNode, Spinner

    expected = expected_messages(steps)
    names = [s.name for s, _e, _b in _traffic()]
    rclpy.init()
    out = Path(tempfile.mkdtemp()) / "bench"
    rec = RecorderNode(out, threaded=threaded, expected_topics=[], queue_depth=depth,
                       burst=burst, settle=settle)
    spinner = Spinner(rec)
    pub_wall: list[float] = []
    if layout == "cross":
        ctx = mp.get_context("spawn")
        start, result = ctx.Event(), ctx.Value("d", 0.0)
        proc = ctx.Process(target=source_process, args=(steps, speed, start, result))
        proc.start()
        start.set()
        src = None
    else:
        src = Node("bench_source")
        th = threading.Thread(target=lambda: pub_wall.append(_publish(src, steps, speed)),
                              daemon=True)
        th.start()
    t0 = t_last = None
    cpu0 = cpu_last = 0.0
    last_n = 0
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        time.sleep(0.002)
        received = rec.received
        n = sum(received.get(name, 0) for name in names)
        now = time.monotonic()
        if n and t0 is None:
            t0, cpu0 = now, _cpu()
        if n != last_n:
            last_n, t_last, cpu_last = n, now, _cpu()
        if n >= expected or (t_last is not None and now - t_last > 3.0):
            break
    spinner.stop()
    rec.close()
    if layout == "cross":
        proc.join(10)
        pub_wall.append(result.value)
    got = sum((rec.disk_counts or {}).get(name, 0) for name in names)
    wall = (t_last or 0) - (t0 or 0)
    rx = rec.receiver
    rec.destroy_node()
    if src is not None:
        src.destroy_node()
    rclpy.shutdown()
    return {"layout": layout, "expected": expected, "got": got, "wall": wall,
            "pub_wall": pub_wall[0] if pub_wall else float("nan"),
            "cpu": cpu_last - cpu0, "wakeups": rx.wakeups, "taken": rx.taken,
            "written": rec.written}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0, help="sim seconds of traffic")
    ap.add_argument("--speed", type=float, default=0.0,
                    help="pace the source at this multiple of real time (0: unpaced)")
    ap.add_argument("--mode", choices=["both", "in", "cross"], default="both")
    ap.add_argument("--unthreaded", action="store_true", help="write in the callback")
    ap.add_argument("--depth", type=int, default=20000, help="recorder queue depth")
    ap.add_argument("--burst", type=int, default=1000,
                    help="messages the recorder takes per topic and wake-up, at most")
    ap.add_argument("--settle", type=float, default=None, metavar="S",
                    help="the receive thread's pause after a wake-up that took few messages "
                    "(default: the recorder's)")
    args = ap.parse_args()
    steps = int(args.seconds / (PERIOD_NS * 1e-9))
    layouts = ["in", "cross"] if args.mode == "both" else [args.mode]
    from twipr_bringup.rosbag.receiver import SETTLE

    settle = SETTLE if args.settle is None else args.settle
    results = [run(lay, steps, args.speed, not args.unthreaded, args.depth, args.burst,
                   settle) for lay in layouts]
    rate = results[0]["expected"] / args.seconds
    print(f"traffic: {results[0]['expected']} messages ({args.seconds} s sim, ~{rate:.0f} msg "
          f"per sim s), source speed {'unpaced' if args.speed <= 0 else f'{args.speed}x'}, "
          f"writer {'inline' if args.unthreaded else 'thread'}, burst {args.burst}, "
          f"settle {settle * 1e3:g} ms")
    for r in results:
        name = "in-process   " if r["layout"] == "in" else "cross-process"
        w = max(r["wall"], 1e-9)
        print(f"{name}: recorded {r['got']}/{r['expected']} (lost {r['expected'] - r['got']}) "
              f"in {r['wall']:.2f} s -> {r['got'] / w:.0f} msg/s "
              f"({r['got'] / w / rate:.2f}x the graph's real-time rate); "
              f"source published at {r['expected'] / max(r['pub_wall'], 1e-9):.0f} msg/s; "
              f"CPU {r['cpu']:.2f} s = {r['cpu'] / max(r['got'], 1) * 1e6:.0f} us/msg; "
              f"{r['taken'] / max(r['wakeups'], 1):.0f} msg per wake-up")


if __name__ == "__main__":
    main()
