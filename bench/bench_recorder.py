"""Recorder throughput: how many graph-like messages per wall second it records losslessly.

Run: ``ROS_DOMAIN_ID=47 ./run python bench/bench_recorder.py [--seconds 2] [--unthreaded]``.
A source node (own process, like the plant) publishes plant-rate traffic (4 kHz currents and
voltages, 400 Hz clock/IMU/encoders/odom/ground truth: ~14 k messages per sim second) as
fast as it can; the recorder runs in this process. Prints messages/s written, the writer
cost per message and whether anything was lost. Figures, no assertions.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import threading
import time
from pathlib import Path

PERIOD_NS = 250_000


def source(steps: int, start: mp.Event) -> None:
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node

    from twipr_msgs_py import convert, topics

    rclpy.init()
    node = Node("bench_source")
    specs = (topics.CLOCK, topics.MOTOR_CURRENTS, topics.VOLTAGE_LEFT, topics.VOLTAGE_RIGHT,
             topics.JOINT_STATES, topics.IMU_RAW, topics.ODOM, topics.GROUND_TRUTH,
             topics.CURRENT_SETPOINTS, topics.IMU_FILTERED)
    pubs = {s.name: node.create_publisher(s.msg_class, s.name, s.qos()) for s in specs}
    start.wait()
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        time.sleep(0.01)
    time.sleep(0.3)
    for k in range(steps):
        t = k * PERIOD_NS
        js = convert.joint_state(t, convert.WHEEL_JOINTS, effort=[0.1, 0.2])
        pubs["/motors/currents"].publish(js)
        pubs["/motors/left/voltage"].publish(js)
        pubs["/motors/right/voltage"].publish(js)
        if k % 10 == 0:
            clk = topics.CLOCK.msg_class()
            clk.clock = convert.ns_to_stamp(t)
            pubs["/clock"].publish(clk)
            pubs["/joint_states"].publish(js)
            pubs["/motors/current_setpoints"].publish(js)
            imu = convert.imu(t, (0, 0, 0), (0, 0, 9.81))
            pubs["/imu/data_raw"].publish(imu)
            pubs["/imu/data"].publish(imu)
            od = convert.odometry(t, 0, 0, 0, 0, 0, 0, 0)
            pubs["/odom"].publish(od)
            pubs["/ground_truth/odom"].publish(od)
        if k % 100 == 99:
            for name, p in pubs.items():
                if not p.wait_for_all_acked(Duration(seconds=2.0)):
                    print(f"source: {name} not acked at step {k}", flush=True)
    for p in pubs.values():
        p.wait_for_all_acked()
    time.sleep(0.5)
    node.destroy_node()
    rclpy.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0, help="sim seconds of traffic")
    ap.add_argument("--unthreaded", action="store_true", help="write in the callback")
    ap.add_argument("--depth", type=int, default=20000, help="recorder queue depth")
    args = ap.parse_args()
    steps = int(args.seconds / (PERIOD_NS * 1e-9))
    expected = steps * 3 + (steps // 10) * 7

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from twipr_bringup.recorder_node import RecorderNode

    ctx = mp.get_context("spawn")
    start = ctx.Event()
    proc = ctx.Process(target=source, args=(steps, start))
    proc.start()
    rclpy.init()
    out = Path(tempfile.mkdtemp()) / "bench"
    rec = RecorderNode(out, threaded=not args.unthreaded, expected_topics=[],
                       queue_depth=args.depth)
    ex = SingleThreadedExecutor()
    ex.add_node(rec)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    start.set()
    t0 = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        time.sleep(0.002)
        n = sum(rec.received.values())
        if n and t0 is None:
            t0 = time.monotonic()
        if n >= expected + 1 or (not proc.is_alive() and time.monotonic() - (t0 or 0) > 2):
            break
    t1 = time.monotonic()
    ex.shutdown(timeout_sec=2.0)
    info = rec.close()
    wall = t1 - (t0 or t1)
    proc.join(10)
    got = info["message_count"] - rec.written.get("/twipr/ready", 0)
    size = next(out.glob("*.mcap")).stat().st_size
    print(f"threaded writer: {not args.unthreaded}; per topic: {rec.written}")
    print(f"messages published: {expected} ({args.seconds} s sim, ~{expected / args.seconds:.0f}"
          f" msg per sim s)")
    print(f"messages recorded:  {got}  lost: {expected - got}")
    print(f"wall time: {wall:.2f} s -> {got / max(wall, 1e-9):.0f} msg/s "
          f"({got / max(wall, 1e-9) / (expected / args.seconds):.2f}x the graph's sim rate)")
    print(f"bag size: {size / 1024:.0f} KiB ({size / max(got, 1):.1f} B/msg, zstd)")
    rec.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
