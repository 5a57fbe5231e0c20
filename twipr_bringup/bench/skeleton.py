"""The skeleton limit of the lockstep loop: plant → current PIs → plant, and nothing else.

Design notes: docs/internals.md (twipr_bringup.bench.skeleton).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from twipr_bringup.processes import start_group, stop_group
from twipr_msgs_py.cli import OneLineParser
from twipr_msgs_py.topics import PERIOD_NS

__all__ = ["VARIANTS", "measure", "variant_name"]

NS = "/twipr_bench_skeleton"  # topic namespace: never collides with the graph's topics
CURRENTS = f"{NS}/currents"
VOLTAGE = {"left": f"{NS}/left/voltage", "right": f"{NS}/right/voltage",
           "both": f"{NS}/voltages"}
DEPTH = 1000
STALL_S = 0.5  # re-send the outstanding currents after this long without progress
# (layout, pis, pipelined): the rows and columns of the speed table measured by the bench
VARIANTS: tuple[tuple[str, int, bool], ...] = (
    ("one", 2, False), ("processes", 2, False), ("one", 1, False), ("processes", 1, False),
    ("one", 2, True), ("processes", 2, True), ("one", 1, True), ("processes", 1, True),
)
_STAMP = struct.Struct("<iI")


def variant_name(layout: str, pis: int, pipelined: bool) -> str:
    """e.g. 'processes_2pi' or 'one_process_1pi_pipelined'."""
    base = "one_process" if layout == "one" else "processes"
    return f"{base}_{pis}pi" + ("_pipelined" if pipelined else "")


def _qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=DEPTH, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _template(n_effort: int) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = ["left_wheel_joint", "right_wheel_joint"][:n_effort]
    msg.effort = [0.5] * n_effort
    return bytes(serialize_message(msg))


def _stamp_bytes(k: int) -> bytes:
    sec, nsec = divmod(k * PERIOD_NS, 1_000_000_000)
    return _STAMP.pack(sec, nsec)


def _step_of(data: bytes) -> int:
    sec, nsec = _STAMP.unpack_from(data, 4)
    return (sec * 1_000_000_000 + nsec) // PERIOD_NS


class PiNode:
    """Answers every current message with a voltage message of the same stamp."""

    def __init__(self, channel: str, context: Any) -> None:
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        self.node = Node(f"bench_skeleton_pi_{channel}", context=context,
                         start_parameter_services=False)
        tpl = _template(2 if channel == "both" else 1)
        head, tail = tpl[:4], tpl[12:]
        pub = self.node.create_publisher(JointState, VOLTAGE[channel], _qos())
        publish = pub.publish

        def on_current(data: bytes) -> None:
            publish(head + data[4:12] + tail)

        self.node.create_subscription(JointState, CURRENTS, on_current, _qos(), raw=True)


class PlantNode:
    """Publishes currents step by step; steps when the voltages it needs are in."""

    def __init__(self, channels: Sequence[str], steps: int, pipelined: bool,
                 context: Any) -> None:
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        self.node = Node("bench_skeleton_plant", context=context,
                         start_parameter_services=False)
        self.steps = steps
        self.lag = 1 if pipelined else 0
        self.channels = list(channels)
        tpl = _template(2)
        self._head, self._tail = tpl[:4], tpl[12:]
        self.pub = self.node.create_publisher(JointState, CURRENTS, _qos())
        self.last = [-1] * len(self.channels)  # newest voltage step per channel
        self.subs = []
        for i, ch in enumerate(self.channels):
            self.subs.append(self.node.create_subscription(
                JointState, VOLTAGE[ch], self._on_voltage(i), _qos(), raw=True))
        self.k = -1  # newest current published
        self.started = False
        self.done = False
        self.t_first: tuple[float, int] | None = None  # (wall, step) at the first answer
        self.t_end: tuple[float, int] | None = None
        self._progress = time.monotonic()
        self.stalls = 0  # re-sends after STALL_S without progress

    def matched(self) -> bool:
        return (self.pub.get_subscription_count() >= len(self.channels)
                and all(s.get_publisher_count() >= 1 for s in self.subs))

    def _publish(self, k: int) -> None:
        self.pub.publish(self._head + _stamp_bytes(k) + self._tail)

    def start(self) -> None:
        self.started = True
        self._progress = time.monotonic()
        self.k = 0
        self._publish(0)
        self._advance()

    def _advance(self) -> None:
        # step k -> k+1 needs the voltages computed from the current of step k - lag
        while not self.done and min(self.last) >= self.k - self.lag:
            if self.k >= self.steps:
                self.done = True
                self.t_end = (time.perf_counter(), self.k)
                return
            self.k += 1
            self._publish(self.k)
            self._progress = time.monotonic()

    def _on_voltage(self, i: int) -> Any:
        last = self.last

        def cb(data: bytes) -> None:
            k = _step_of(data)
            if k > last[i]:
                last[i] = k
                if self.t_first is None:
                    self.t_first = (time.perf_counter(), self.k)
                self._advance()
        return cb

    def poll_stall(self) -> None:
        """A message lost while endpoints were still matching: send the outstanding again."""
        if self.started and not self.done and time.monotonic() - self._progress > STALL_S:
            for k in range(max(0, self.k - self.lag), self.k + 1):
                self._publish(k)
            self.stalls += 1
            self._progress = time.monotonic()

    def rtf(self) -> float:
        if self.t_first is None or self.t_end is None or self.t_end[0] <= self.t_first[0]:
            return float("nan")
        return (self.t_end[1] - self.t_first[1]) * PERIOD_NS * 1e-9 / (
            self.t_end[0] - self.t_first[0])


# --- processes ------------------------------------------------------------------------

def _spawn(argv: list[str], env: dict[str, str], **kw: Any) -> subprocess.Popen:
    return start_group(argv, env=env, stdin=subprocess.DEVNULL, **kw)


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def _init(domain: int) -> Any:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    return ctx


def _executor(ctx: Any) -> Any:
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=ctx)


def _stop_flag() -> list[int]:
    flag: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _f: flag.append(s))
    return flag


def _channels(pis: int) -> list[str]:
    return ["both"] if pis == 1 else ["left", "right"]


def _run_pis(channels: Sequence[str], domain: int) -> int:
    """A PI process: spin until SIGINT/SIGTERM."""
    stop = _stop_flag()
    ctx = _init(domain)
    nodes = [PiNode(ch, ctx) for ch in channels]
    ex = _executor(ctx)
    for n in nodes:
        ex.add_node(n.node)
    try:
        while not stop and ctx.ok():
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        for n in nodes:
            n.node.destroy_node()
        ctx.try_shutdown()
    return 0


def _run_plant(pis: int, pipelined: bool, steps: int, domain: int, with_pis: bool,
               timeout: float) -> dict[str, Any]:
    """The plant (and, with `with_pis`, the PI nodes) in this process: one measurement."""
    stop = _stop_flag()
    ctx = _init(domain)
    channels = _channels(pis)
    plant = PlantNode(channels, steps, pipelined, ctx)
    nodes = [plant.node]
    if with_pis:
        nodes += [PiNode(ch, ctx).node for ch in channels]
    ex = _executor(ctx)
    for n in nodes:
        ex.add_node(n)
    end = time.monotonic() + timeout
    matched_at = None
    try:
        while not stop and not plant.done and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            if not plant.started:
                if plant.matched():
                    matched_at = matched_at or time.monotonic()
                    if time.monotonic() - matched_at > 0.5:  # reverse matches settle
                        plant.start()
            else:
                plant.poll_stall()
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
        ctx.try_shutdown()
    return {"rtf": plant.rtf(), "steps": plant.k, "done": plant.done, "stalls": plant.stalls}


def measure(layout: str = "processes", pis: int = 2, pipelined: bool = False,
            sim: float = 2.0, domain: int | None = None, timeout: float | None = None
            ) -> dict[str, Any]:
    """One skeleton run in child processes; {'rtf', 'steps', 'done', 'sim_s', 'wall_s'}.

    `sim` [s] of simulated time (sim/Ts steps); `domain` the ROS_DOMAIN_ID to use
    (default: the environment's, else 0). Children are killed however this ends.
    """
    if layout not in ("one", "processes") or pis not in (1, 2):
        raise ValueError(f"layout one|processes and pis 1|2, got {layout!r}, {pis!r}")
    if domain is None:
        domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    timeout = timeout if timeout is not None else 60.0 + 10.0 * sim
    env = _env(domain)
    me = [sys.executable, "-m", "twipr_bringup.bench.skeleton"]
    procs: list[subprocess.Popen] = []
    t0 = time.monotonic()
    try:
        if layout == "processes":
            for ch in _channels(pis):
                procs.append(_spawn([*me, "--role", "pi", "--channel", ch,
                                     "--domain", str(domain)], env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        plant_argv = [*me, "--role", "plant", "--pis", str(pis), "--sim", str(sim),
                      "--domain", str(domain), "--timeout", str(timeout), "--json"]
        if pipelined:
            plant_argv.append("--pipelined")
        if layout == "one":
            plant_argv.append("--with-pis")
        plant = _spawn(plant_argv, env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                       text=True)
        procs.append(plant)
        out, _ = plant.communicate(timeout=timeout + 30.0)
    finally:
        for p in reversed(procs):
            stop_group(p)
    lines = [ln for ln in (out or "").splitlines() if ln.startswith("{")]
    result = json.loads(lines[-1]) if lines else {"rtf": float("nan"), "steps": 0,
                                                  "done": False}
    result.update(sim_s=sim, wall_s=time.monotonic() - t0, layout=layout, pis=pis,
                  pipelined=pipelined)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", choices=("one", "processes"), default="processes")
    ap.add_argument("--pis", type=int, choices=(1, 2), default=2)
    ap.add_argument("--pipelined", action="store_true")
    ap.add_argument("--sim", type=float, default=2.0, help="sim seconds [s]")
    ap.add_argument("--domain", type=int, default=None)
    ap.add_argument("--timeout", type=float, default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--role", choices=("measure", "plant", "pi"), default="measure",
                    help=argparse.SUPPRESS)
    ap.add_argument("--channel", default="left", help=argparse.SUPPRESS)
    ap.add_argument("--with-pis", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    domain = a.domain if a.domain is not None else int(os.environ.get("ROS_DOMAIN_ID", "0"))
    if a.role == "pi":
        return _run_pis([a.channel], domain)
    if a.role == "plant":
        steps = max(1, round(a.sim * 1e9 / PERIOD_NS))
        r = _run_plant(a.pis, a.pipelined, steps, domain, a.with_pis,
                       a.timeout if a.timeout is not None else 60.0 + 10.0 * a.sim)
        print(json.dumps(r), flush=True)
        return 0 if r["done"] else 1
    r = measure(a.layout, a.pis, a.pipelined, a.sim, domain, a.timeout)
    if a.json:
        print(json.dumps(r))
    else:
        print(f"skeleton {variant_name(a.layout, a.pis, a.pipelined)}: RTF {r['rtf']:.2f} "
              f"({r['steps']} steps, {r['wall_s']:.1f} s wall with start-up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
