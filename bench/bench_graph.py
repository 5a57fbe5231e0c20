"""Real-time factor of the lockstep node graph: composed (one process) vs one process per node.

    ./run python bench/bench_graph.py [--sim 2.0] [--skip-processes]

Prints sim seconds per wall second for: composed + EventsExecutor, composed +
SingleThreadedExecutor, five processes (EventsExecutor and SingleThreadedExecutor in
every node). Timing runs from the first to the last /clock tick the bench hears, so
start-up and discovery are excluded. Figures only, no assertions (noisy shared machine).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.node import Node

from twipr_msgs_py import convert
from twipr_msgs_py.node_common import GRAPH_NODES, PLANT, make_executor
from twipr_msgs_py.params_file import DEFAULT_PARAMS_FILE
from twipr_msgs_py.topics import CLOCK, GOAL_POSE, PI_PERIOD


class Watch:
    """Sends the goal once the graph listens and times the /clock ticks."""

    def __init__(self, ctx: Context) -> None:
        self.node = Node("twipr_bench", context=ctx)
        self.goal = self.node.create_publisher(GOAL_POSE.msg_class, GOAL_POSE.name,
                                               GOAL_POSE.qos())
        self.first: tuple[float, int] | None = None
        self.last: tuple[float, int] | None = None
        self.node.create_subscription(CLOCK.msg_class, CLOCK.name, self._on_clock, CLOCK.qos())
        self.sent = False
        self.sent_at = 0.0  # [s] monotonic time of the last goal sent

    def _on_clock(self, msg: Any) -> None:
        ns = convert.stamp_to_ns(msg.clock)
        if ns > 0:
            now = time.perf_counter()
            if self.first is None:
                self.first = (now, ns)
            self.last = (now, ns)

    def poll(self) -> None:
        # (re-)send the goal until sim time moves: a goal sent while the LQR's reader
        # has not matched this writer yet is skipped by that volatile reader
        if self.first is None and self.goal.get_subscription_count() > 0 and (
                not self.sent or time.monotonic() - self.sent_at > 2.0):
            time.sleep(0.2)
            self.goal.publish(convert.goal_pose(1.0, 0.0, 0.0))
            self.sent, self.sent_at = True, time.monotonic()

    def rtf(self) -> float:
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return float("nan")
        return (self.last[1] - self.first[1]) * 1e-9 / (self.last[0] - self.first[0])


def composed(sim: float, executor: str, domain: int) -> float:
    from twipr_bringup.composed import build_nodes

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes = build_nodes(None, {PLANT: {"duration": sim, "wait_for_goal": True}}, context=ctx)
    w = Watch(ctx)
    ex = make_executor(executor, context=ctx)
    for n in [*nodes, w.node]:
        ex.add_node(n)
    end = time.monotonic() + 60 + 20 * sim
    try:
        while ctx.ok() and time.monotonic() < end:
            w.poll()
            ex.spin_once(timeout_sec=0.05)
    except Exception:  # the plant shuts the context down at `duration`
        pass
    for n in nodes:
        n.destroy_node()
    ctx.try_shutdown()
    return w.rtf()


def processes(sim: float, executor: str, domain: int) -> float:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), TWIPR_EXECUTOR=executor)
    mods = {"twipr_plant": "twipr_sim.plant_node",
            "twipr_current_pi_left": "twipr_control.current_pi_node",
            "twipr_current_pi_right": "twipr_control.current_pi_node",
            "twipr_estimator": "twipr_estimation.estimator_node",
            "twipr_lqr": "twipr_control.lqr_node"}
    procs = []
    for name in GRAPH_NODES:
        args = [sys.executable, "-m", mods[name], "--ros-args", "--params-file",
                str(DEFAULT_PARAMS_FILE), "-r", f"__node:={name}"]
        if name == PLANT:
            args += ["-p", f"duration:={sim}", "-p", "wait_for_goal:=true"]
        elif "current_pi" in name:
            args += ["-p", f"side:={name.rsplit('_', 1)[1]}"]
        procs.append(subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    w = Watch(ctx)
    ex = make_executor("single", context=ctx)
    ex.add_node(w.node)
    end = time.monotonic() + 60 + 20 * sim
    while time.monotonic() < end and procs[0].poll() is None:
        w.poll()
        ex.spin_once(timeout_sec=0.05)
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
    w.node.destroy_node()
    ctx.try_shutdown()
    return w.rtf()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=float, default=2.0, help="sim seconds per run [s]")
    ap.add_argument("--skip-processes", action="store_true")
    a = ap.parse_args()
    domain = int(os.environ.get("ROS_DOMAIN_ID", "45"))
    print(f"lockstep, {a.sim:g} s of sim time ({round(a.sim / PI_PERIOD)} steps), "
          f"goal 1 m; real-time factor = sim s / wall s")
    for ex in ("events", "single"):
        print(f"  composed, {ex:6s} executor: RTF {composed(a.sim, ex, domain):6.2f}",
              flush=True)
    if not a.skip_processes:
        for ex in ("events", "single"):
            print(f"  5 processes, {ex:6s} executors: RTF {processes(a.sim, ex, domain):6.2f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
