"""Real-time factor of the lockstep node graph: composed (one process) vs one process per node.

    ./run python bench/bench_graph.py [--sim 2.0] [--skip-processes] [--skip-single]

A thin wrapper over `twipr_bringup.bench.graph_bench` (what `twipr-bench` measures of the
graph): each row starts the graph as a user does (`twipr-bringup --wait-for-goal
[--composed]`, own process group, own ROS_DOMAIN_ID unless set), sends the 1 m goal and
times the /clock ticks from the first to the last one it sees (the plant's source
timestamps), so start-up and discovery are excluded. Rows: composed + EventsExecutor, five
processes with the EventsExecutor, and, for comparison, the SingleThreadedExecutor: five
processes with TWIPR_EXECUTOR=single, and composed in this process (bringup's composed
mode always uses the EventsExecutor). Figures only, no assertions (noisy shared machine).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from twipr_bringup.bench.graph_bench import lockstep_run
from twipr_bringup.bench.modes import Domains
from twipr_msgs_py.topics import PI_PERIOD


def composed_single(sim: float, domain: int) -> float:
    """Composed with the SingleThreadedExecutor, in this process (build_nodes)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from twipr_bringup.launch.composed import build_nodes
    from twipr_msgs_py import convert
    from twipr_msgs_py.node import make_executor
    from twipr_msgs_py.topics import CLOCK, GOAL_POSE, PLANT

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes = build_nodes(None, {PLANT: {"duration": sim, "wait_for_goal": True}}, context=ctx)
    watch = Node("twipr_bench", context=ctx)
    goal = watch.create_publisher(GOAL_POSE.msg_class, GOAL_POSE.name, GOAL_POSE.qos())
    ticks: list[tuple[float, int]] = []

    def on_clock(msg: Any) -> None:
        ns = convert.stamp_to_ns(msg.clock)
        if ns > 0:
            ticks.append((time.perf_counter(), ns))

    watch.create_subscription(CLOCK.msg_class, CLOCK.name, on_clock, CLOCK.qos())
    ex = make_executor("single", context=ctx)
    for n in [*nodes, watch]:
        ex.add_node(n)
    sent_at = -1e9
    end = time.monotonic() + 60 + 20 * sim
    try:
        while ctx.ok() and time.monotonic() < end:
            if not ticks and goal.get_subscription_count() > 0 and \
                    time.monotonic() - sent_at > 5.0:
                goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
                sent_at = time.monotonic()
            ex.spin_once(timeout_sec=0.05)
    except Exception:  # the plant shuts the context down at `duration`
        pass
    for n in [*nodes, watch]:
        n.destroy_node()
    ctx.try_shutdown()
    if len(ticks) < 2 or ticks[-1][0] <= ticks[0][0]:
        return float("nan")
    return (ticks[-1][1] - ticks[0][1]) * 1e-9 / (ticks[-1][0] - ticks[0][0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=float, default=2.0, help="sim seconds per run [s]")
    ap.add_argument("--skip-processes", action="store_true")
    ap.add_argument("--skip-single", action="store_true",
                    help="only the EventsExecutor rows (what twipr-bench reports)")
    a = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domains = Domains()
    print(f"lockstep, {a.sim:g} s of sim time ({round(a.sim / PI_PERIOD)} steps), "
          f"goal 1 m; real-time factor = sim s / wall s")
    rtf, _run, _d = lockstep_run(["--composed"], a.sim, domains.next())
    print(f"  composed, events executor: RTF {rtf:6.2f}", flush=True)
    if not a.skip_single:
        print(f"  composed, single executor: RTF {composed_single(a.sim, domains.next()):6.2f}",
              flush=True)
    if not a.skip_processes:
        for ex in ("events",) if a.skip_single else ("events", "single"):
            rtf, _run, _d = lockstep_run([], a.sim, domains.next(),
                                         env={"TWIPR_EXECUTOR": ex})
            print(f"  5 processes, {ex:6s} executors: RTF {rtf:6.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
