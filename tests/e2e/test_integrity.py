"""No silent loss, end to end: the real graph, the recorder process, the tools as users run them.

The soak graph (the full disk, write errors and SIGHUP on single nodes are in
test_recording_failures.py, so the two files run on two workers):

- a recorded composed graph driven by 12 goals in a row, each from a fresh participant
  (as 20 `twipr-goal` runs would be): every goal that reached the LQR is in the bag.
  While it records, `twipr-bag-info` says RECORDING and `twipr-bag-reindex` refuses the
  live bag (which ends complete and verified); a rejected goal is counted on the LQR's
  /diagnostics; the recorder reports on /diagnostics; SIGHUP stops it all in order.

No assertion depends on the host's speed: waits are for events.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from domains import fresh_domain

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

import rclpy  # noqa: E402

from twipr_bringup.processes import LineCollector  # noqa: E402
from twipr_msgs_py import topics as tp  # noqa: E402
from twipr_msgs_py.health import ERROR, OK  # noqa: E402

SOAK_GOALS = 12  # three rounds of SENDERS fresh participants at a time
_SENDER_IDS = itertools.count()
SENDERS = 4  # goal senders at a time (a goal the LQR replaced in the same tick is re-sent)
WALL = 240.0  # [s] the longest any single wait may take on a loaded 2-core host


def _wait(cond: Callable[[], bool], timeout: float = WALL) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


class Watch:
    """/diagnostics (every status, newest per name) and /clock of a domain, in a thread."""

    def __init__(self, domain: int) -> None:
        from rclpy.signals import SignalHandlerOptions
        from rclpy.task import Future

        from twipr_msgs_py.node import make_executor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("integrity_watch", context=self.ctx,
                                      start_parameter_services=False)
        self.latest: dict[str, tuple[int, str, dict[str, str]]] = {}
        self.errors: list[tuple[str, str]] = []
        self.sim_ns = 0
        self.node.create_subscription(tp.DIAGNOSTICS.msg_class, tp.DIAGNOSTICS.name,
                                      self._on_diag, tp.DIAGNOSTICS.qos())
        self.node.create_subscription(tp.CLOCK.msg_class, tp.CLOCK.name, self._on_clock,
                                      tp.CLOCK.qos())
        self.ex = make_executor("events", context=self.ctx)
        self.ex.add_node(self.node)
        self._done = Future()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._done.done():
                self.ex.spin_until_future_complete(self._done, timeout_sec=0.1)
        except Exception:
            pass

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            level = st.level[0]
            self.latest[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values})
            if level == ERROR:
                self.errors.append((st.name, st.message))

    def _on_clock(self, msg: Any) -> None:
        self.sim_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    def close(self) -> None:
        self._done.set_result(True)
        self._thread.join(timeout=5.0)
        self.ex.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _send_goal(domain: int, x: float, y: float, yaw: float) -> Any:
    """One goal from a participant of its own (as a twipr-goal process sends it)."""
    from twipr_bringup.tools.goal import GoalClient

    c = rclpy.Context()
    rclpy.init(context=c, domain_id=domain)
    client = GoalClient(context=c, name=f"integrity_goal_{next(_SENDER_IDS)}")
    try:
        return client.send(x, y, yaw, timeout=WALL)
    finally:
        client.destroy()
        c.try_shutdown()


def _tool(module: str, *argv: str, env: dict[str, str] | None = None
          ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *argv], capture_output=True,
                          text=True, timeout=120, env=env)


def _pids(lines: list[str]) -> dict[str, int]:
    out = {}
    for ln in list(lines):
        m = re.search(r"process started with pid \[(\d+)\]: (\S+)", ln)
        if m:
            out[m.group(2)] = int(m.group(1))
    return out


# --- a recorded graph: 12 goals, a live bag, SIGHUP -------------------------------------

@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    from twipr_bringup.tools.goal import GoalRejectedByGraphError

    domain = fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    bag = tmp_path_factory.mktemp("soak") / "bag"
    watch = Watch(domain)
    proc = subprocess.Popen(
        [sys.executable, "-m", "twipr_bringup.launch.bringup", "--composed",
         "--wait-for-goal", "--record", str(bag)], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    out = LineCollector(proc)
    res: dict[str, Any] = {"bag": bag, "out": out, "watch": watch}
    try:
        first = (0.3, 0.0, math.radians(1))
        ack = _send_goal(domain, *first)  # sim time starts; the bag is being written
        assert _wait(lambda: any(bag.glob("*.mcap")), 60.0), out.output[-3000:]
        res["info_live"] = _tool("twipr_bringup.rosbag.info", str(bag))
        res["reindex_live"] = _tool("twipr_bringup.bag.reindex", str(bag))
        try:
            _send_goal(domain, 1e9, 0.0, 0.0)
            res["rejected"] = None
        except GoalRejectedByGraphError as exc:
            res["rejected"] = str(exc)
        # the others, from SENDERS participants at a time (each goal from a fresh one):
        # short moves and turns, each goal its own (its yaw)
        goals = [first] + [(0.3 if i % 2 else 0.0, 0.0, math.radians(i))
                           for i in range(2, SOAK_GOALS + 1)]
        with ThreadPoolExecutor(SENDERS) as pool:
            acks = list(pool.map(lambda g: _send_goal(domain, *g), goals[1:]))
        for g, a in zip(goals, [ack, *acks], strict=True):
            print(f"goal {g}: sent {a.sends}x, subscribers {a.subscribers}", flush=True)
        res["goals"] = goals
        lqr_inputs = f"{tp.LQR}: inputs"
        _wait(lambda: int(watch.latest.get(lqr_inputs, (0, "", {}))[2].get(
            f"{tp.GOAL_POSE.name} rejected", 0)) >= 1, 30.0)
        res["lqr_inputs"] = watch.latest.get(lqr_inputs)
        res["recording"] = watch.latest.get("twipr_recorder: recording")
        proc.send_signal(signal.SIGHUP)
        res["rc"] = proc.wait(timeout=WALL)
        out.join()
        yield res
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in _pids(out.lines).values():
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        watch.close()


def test_every_goal_that_reached_the_lqr_is_in_the_bag(soak: dict[str, Any]) -> None:
    from twipr_bringup.bag.reader import read_messages
    from twipr_msgs_py.convert import goal_values

    recorded = [goal_values(m) for _t, _l, m in read_messages(soak["bag"],
                                                               topics=[tp.GOAL_POSE.name])]
    missing = [g for g in soak["goals"] if not any(
        math.isclose(g[0], r[0], abs_tol=1e-9) and math.isclose(g[1], r[1], abs_tol=1e-9)
        and math.isclose(g[2], r[2], abs_tol=1e-9) for r in recorded)]
    assert len(soak["goals"]) == SOAK_GOALS
    assert not missing, f"{len(missing)} of {SOAK_GOALS} goals not in the bag: {missing}"


def test_a_live_bag_is_recording_and_reindex_refuses_it(soak: dict[str, Any]) -> None:
    info, reindex = soak["info_live"], soak["reindex_live"]
    assert info.returncode == 0 and "RECORDING" in info.stdout, info.stdout + info.stderr
    assert "truncated" not in (info.stdout + info.stderr).lower()
    assert reindex.returncode == 2, reindex.stdout + reindex.stderr
    assert "being recorded" in reindex.stderr and "Traceback" not in reindex.stderr
    assert len(reindex.stderr.strip().splitlines()) == 1
    # the bag stayed whole: complete, every message on disk, metadata.yaml agrees
    after = _tool("twipr_bringup.rosbag.info", str(soak["bag"]))
    assert after.returncode == 0 and not after.stderr, after.stdout + after.stderr
    assert "RECORDING" not in after.stdout and "TRUNCATED" not in after.stdout
    assert not list(soak["bag"].glob(".twipr-recording.lock"))
    assert not list(soak["bag"].glob("*tmp"))


def test_sighup_stops_the_graph_in_order_and_nothing_is_lost(soak: dict[str, Any]) -> None:
    from twipr_bringup.graph import NODES

    text = soak["out"].output
    assert soak["rc"] == 0, text[-3000:]
    assert "SIGHUP received: shutting down" in text
    assert "all processes stopped cleanly" in text
    for node in [n.name for n in NODES] + ["twipr_recorder"]:
        assert re.search(rf"\[{node}\]: published: ", text), node
    assert "recording complete" in text and "nothing lost" in text, text[-3000:]


def test_rejected_goals_are_counted_and_the_recorder_reports(soak: dict[str, Any]) -> None:
    assert soak["rejected"] is not None and "rejected" in soak["rejected"]
    level, _message, values = soak["lqr_inputs"]
    assert int(values[f"{tp.GOAL_POSE.name} rejected"]) >= 1, values
    level, message, values = soak["recording"]
    assert level == OK and int(values["messages written"]) > 0, (message, values)
    assert int(values["messages dropped"]) == 0 and "lag [s, sim time]" in values
    goals = soak["watch"].latest.get("twipr_recorder: goals")
    assert goals is not None and int(goals[2]["goals recorded"]) >= SOAK_GOALS


# --- a full disk ----------------------------------------------------------------------
