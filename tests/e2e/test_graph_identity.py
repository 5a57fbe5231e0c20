"""Integrity on the real graph, one graph for all checks: one graph per domain, one
commander per topic, loopback means loopback.

- a second twipr-bringup on the same ROS_DOMAIN_ID exits non-zero with one line naming
  the first graph's run, while the first, driven meanwhile, reaches its goal;
- twipr-replay into the live graph refuses, in one line;
- a foreign node publishing valid voltages and current setpoints during a move is named
  on /diagnostics at ERROR by the plant and the current PI, and the robot does not fall
  (it reaches its goal);
- with the default discovery every socket of the graph's processes is bound to
  127.0.0.1 (`ss -lnup`), none to 0.0.0.0 or another address.

Short moves (0.3 m); every wait is for an event, none depends on the host's speed.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from twipr_msgs_py import convert
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    GROUND_TRUTH,
    MOTOR_VOLTAGES,
)

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

STEP = 0.3  # [m] each move
INTRUDER = "e2e_intruder"


@pytest.fixture(scope="module")
def graph():
    from test_e2e_graph import GraphRun

    run = GraphRun(["--wait-for-goal", "--composed", "--seed", "3"], [GROUND_TRUTH],
                   keep=(GROUND_TRUTH.name,))
    try:
        assert _wait(lambda: re.search(r"run ([0-9a-f]{12})", run.output), 60.0), \
            run.output[-3000:]
        run.run_id = re.search(r"run ([0-9a-f]{12})", run.output).group(1)
        assert run.probe.wait_matched(120.0), run.output[-3000:]
        yield run
    finally:
        run.close()


def _wait(cond: Any, timeout: float) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    return cond()


def _x(run: Any) -> float:
    """The robot's true X [m] (newest ground truth; 0 before any)."""
    from rclpy.serialization import deserialize_message

    raw = run.probe.raw[GROUND_TRUTH.name]
    return deserialize_message(raw[-1], GROUND_TRUTH.msg_class).pose.pose.position.x \
        if raw else 0.0


def _goal(run: Any, x: float) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "twipr_bringup.tools.goal", f"{x:.3f}",
                             "0.0", "--wait", "--json", "--timeout", "150"], env=run.env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _arrived(proc: subprocess.Popen[str], run: Any) -> None:
    out = proc.communicate(timeout=240)[0]
    assert proc.returncode == 0, out + run.output[-3000:]
    result = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert result["arrived"], out


def _harmless_bag(tmp_path: Path) -> Path:
    """A bag of one topic nobody in the graph takes (played in a loop until stopped)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from twipr_bringup.bag.writer import BagWriter

    bag = tmp_path / "harmless"
    with BagWriter(bag) as w:
        w.add_topic("/e2e_chatter", "std_msgs/msg/String")
        for i in range(10):
            w.write("/e2e_chatter", serialize_message(String(data=str(i))), i * 10_000_000)
    return bag


def test_a_second_graph_on_the_domain_is_refused_and_the_first_reaches_its_goal(
        graph, tmp_path):
    goal = _goal(graph, _x(graph) + STEP)
    try:
        assert graph.until_sim(graph.probe.sim_time() + 0.05, timeout=120.0), \
            graph.output[-3000:]  # the first graph moves
        second = subprocess.run([sys.executable, "-m", "twipr_bringup.launch.bringup",
                                 "--composed", "--wait-for-goal"], env=graph.env,
                                capture_output=True, text=True, timeout=120)
        out = second.stdout + second.stderr
        assert second.returncode != 0, out
        # one line names the first graph: bringup's own look at the domain (then it is
        # its only line), or, if that look came too early on a loaded host to see it,
        # the first of its nodes that heard the first graph's run before it was ready
        naming = [ln for ln in out.splitlines() if "another graph runs on" in ln]
        assert naming, out
        if naming[0].startswith("twipr-bringup: error: "):
            assert out.strip() == naming[0], out  # refused before it started anything
            # named by its run, or (its run config not heard yet) by its nodes
            assert f"another graph runs on ROS_DOMAIN_ID={graph.domain}: " in naming[0]
            assert f"run {graph.run_id}" in naming[0] or "twipr_plant" in naming[0], out
            print(f"second bringup: {naming[0]}")
        else:  # its node that heard the first graph's run refused (one line per process)
            assert all("refusing to start: another graph runs on this ROS_DOMAIN_ID: run "
                       f"{graph.run_id}" in ln for ln in naming), out
            assert "refused to start" in out, out
        # a replay into the live graph refuses too, in one line: before it plays, or
        # (its look too early on a loaded host) once it hears the plant while it plays
        replay = subprocess.run([sys.executable, "-m", "twipr_bringup.rosbag.player_node",
                                 str(_harmless_bag(tmp_path)), "--loop"], env=graph.env,
                                capture_output=True, text=True, timeout=120)
        err = replay.stderr.strip().splitlines()
        assert replay.returncode == 2 and len(err) == 1, replay.stderr
        assert "a plant runs on" in err[0], err
        assert graph.run_id in err[0] or "twipr_plant" in err[0], err
    finally:
        _arrived(goal, graph)  # the first graph, driven meanwhile, reaches its goal


class Intruder:
    """A foreign node: valid voltages and setpoints stamped just ahead of sim time, and
    a listener on /diagnostics; its own Context, spun in a thread."""

    def __init__(self, domain: int, run: Any) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.run = run
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(INTRUDER, context=self.ctx,
                                      start_parameter_services=False)
        self.volts = self.node.create_publisher(MOTOR_VOLTAGES.msg_class, MOTOR_VOLTAGES.name,
                                                MOTOR_VOLTAGES.qos())
        self.sps = self.node.create_publisher(CURRENT_SETPOINTS.msg_class,
                                              CURRENT_SETPOINTS.name, CURRENT_SETPOINTS.qos())
        self.statuses: list[tuple[int, str, str]] = []  # (level, name, message)
        self.node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name, self._on_diag,
                                      DIAGNOSTICS.qos())
        self.sent = 0
        self.armed = False
        self.node.create_timer(0.002, self._send)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            self.statuses.append((st.level[0], str(st.name), str(st.message)))

    def _send(self) -> None:
        if not self.armed:
            return
        stamp = round((self.run.probe.sim_time() + 2.5e-3) / 2.5e-4) * 250_000
        self.volts.publish(convert.joint_state(stamp, convert.WHEEL_JOINTS,
                                               effort=[11.1, 11.1]))  # full supply: a fall
        self.sps.publish(convert.joint_state(stamp, convert.WHEEL_JOINTS,
                                             effort=[1.5, 1.5]))
        self.sent += 1

    def named(self, name: str) -> bool:
        return any(lvl == 2 and n == name and INTRUDER in m for lvl, n, m in self.statuses)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


def test_a_foreign_commander_is_named_and_the_robot_does_not_fall(graph):
    intruder = Intruder(graph.domain, graph)
    goal = None
    try:
        assert _wait(lambda: intruder.volts.get_subscription_count() > 0
                     and intruder.sps.get_subscription_count() > 0, 60.0)
        goal = _goal(graph, _x(graph) + STEP)
        assert graph.until_sim(graph.probe.sim_time() + 0.05, timeout=120.0)
        intruder.armed = True  # during the move
        for who in ("twipr_plant: commanders", "twipr_current_pi: commanders"):
            if not _wait(lambda w=who: intruder.named(w), 60.0):
                seen = "\n".join(map(str, [st for st in intruder.statuses
                                            if st[1].startswith(who[:10])][-8:]))
                pytest.fail(f"{who} never named {INTRUDER} at ERROR ({intruder.sent} sent):"
                            f"\n{seen}\n{graph.output[-3000:]}")
        _arrived(goal, graph)  # it did not fall: it got where it was sent
        goal = None
        assert intruder.sent > 0
        falls = [s for s in intruder.statuses if s[1] == "twipr_plant: fall" and s[0] == 2]
        assert not falls, falls
    finally:
        intruder.close()
        if goal is not None:
            goal.kill()


def _tree(pid: int) -> set[int]:
    """`pid` and its descendants (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        out.add(p)
        todo.extend(children.get(p, []))
    return out


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_with_the_default_discovery_every_socket_is_on_the_loopback(graph):
    out = subprocess.run(["ss", "-lnupH"], capture_output=True, text=True,
                         check=True).stdout
    pids = _tree(graph.proc.pid)
    bound = []
    for line in out.splitlines():
        owners = {int(p) for p in re.findall(r"pid=(\d+)", line)}
        if owners & pids:
            bound.append(line.split()[3])  # Local Address:Port
    assert len(bound) >= 4, out  # discovery and data sockets of the graph's processes
    beyond = [a for a in bound if not a.startswith("127.0.0.1:")]
    assert not beyond, f"bound beyond the loopback: {beyond}\n{out}"
