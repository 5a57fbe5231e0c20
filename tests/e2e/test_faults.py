"""Faults on the real graph, one graph for all of them: a fall, a reset, a hung
node, bad goals, killed nodes respawned, the plant killed (see the test's docstring).

Faults at the door of each node are tests/nodes/test_door.py's.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from twipr_msgs_py import convert
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    MOTOR_VOLTAGES,
)

pytestmark = pytest.mark.ros

NAN, INF = math.nan, math.inf
WHEELS = convert.WHEEL_JOINTS
GARBAGE = [b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 13,
           b"\x00\x01\x00\x00" + b"\x10\x00\x00\x00" * 40]  # CDR header + nonsense


# --- the real graph: bad goals, a hung node, killed nodes ------------------------------

def _wait(cond: Any, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def _heard_twice(domain: int, node: str, timeout: float) -> bool:
    """Two /diagnostics arrays from `node` on `domain` within `timeout` [s]."""
    import rclpy

    from twipr_bringup.tools.status import StatusCollector

    c = rclpy.Context()
    rclpy.init(context=c, domain_id=domain)
    col = StatusCollector(context=c, graph=[node])
    try:
        end = time.monotonic() + timeout
        first = None
        while time.monotonic() < end:
            col.spin_once(0.05)
            t = col.node_last.get(node)
            if first is None:
                first = t
            elif t is not None and t > first:
                return True
        return False
    finally:
        col.destroy()
        c.try_shutdown()


def _goal(run: Any, *argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "twipr_bringup.tools.goal", *argv,
                             "--timeout", "60"], env=run.env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


HUNG = "twipr_estimator"  # the node stopped with SIGSTOP


def _pid(run: Any, node: str) -> int:
    """Pid of `node`'s process (bringup labels them `<node>-<n>`)."""
    pids = run.child_pids()
    label = next((lb for lb in pids if lb == node or lb.startswith(node + "-")), None)
    assert label is not None, (node, pids, run.output[-3000:])
    return pids[label]
# [s] of wall time at least (Fast DDS's lease is 20 s: the node stays matched); longer
# when twipr-status (STATUS_TIMEOUT) or bringup's stall report (3 s) takes longer
HUNG_FOR = 6.0
STATUS_TIMEOUT = 5.0  # [s] twipr-status listens this long for the hung node


# --- the real graph: a fall, a reset, and respawned nodes -------------------------------

def _bag_motors(bag: Path) -> tuple[list[tuple[int, tuple[float, ...]]],
                                    list[tuple[int, tuple[float, ...]]], list[int]]:
    """(setpoints, voltages) as (stamp [ns], effort) and the reset stamps [ns] of a bag."""
    import warnings

    from twipr_bringup.bag.reader import BagTruncatedWarning, read_messages
    from twipr_msgs_py.topics import RESET_EVENT

    sps: list[tuple[int, tuple[float, ...]]] = []
    volts: list[tuple[int, tuple[float, ...]]] = []
    resets: list[int] = []
    names = [CURRENT_SETPOINTS.name, MOTOR_VOLTAGES.name, RESET_EVENT.name]
    with warnings.catch_warnings():  # the killed recorder's file is read up to its end
        warnings.simplefilter("ignore", BagTruncatedWarning)
        for topic, _t, m in read_messages(bag, topics=names):
            if topic == RESET_EVENT.name:
                resets.append(convert.stamp_to_ns(m.stamp))
            else:
                out = sps if topic == CURRENT_SETPOINTS.name else volts
                out.append((convert.stamp_to_ns(m.header.stamp), tuple(m.effort)))
    return sps, volts, resets


def _last_voltage_ns(bag: Path) -> int:
    """Newest /motors/voltages stamp [ns] in the finished chunks of a live bag's newest
    file (-1: none readable yet); read raw, stamps from the CDR bytes."""
    import warnings

    from twipr_bringup.bag.reader import BagReader, BagTruncatedWarning, resolve_bag
    from twipr_msgs_py.cdr import leading_stamp_ns

    try:
        newest = resolve_bag(bag)[0][-1]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            return max((leading_stamp_ns(m.message) for m in BagReader(newest).messages(
                topics=[MOTOR_VOLTAGES.name], decode="raw")), default=-1)
    except Exception:  # a file or chunk being written
        return -1


RESPAWNED = ("twipr_lqr", "twipr_estimator", "twipr_current_pi", "twipr_recorder")


@pytest.mark.e2e
def test_faults_on_the_real_graph(tmp_path: Path) -> None:
    """One graph (--respawn --record) for every process-level fault, in turn:

    - a push far too large during the 1 m move tips the robot over; the LQR disarms
      (twipr-goal --wait exits 4 at once, /diagnostics says fallen), the motors get exactly
      0 V; twipr-reset stands it up;
    - a node hung with SIGSTOP (HUNG_FOR, at least 6 s): bringup and twipr-status name it, lockstep
      waits, bad goals sent meanwhile are rejected; it answers again and the run goes on;
    - the next good goal is reached (after the reset and the bad goals);
    - one process of each kind but the plant SIGKILLed at once: each is respawned, answers
      again, lockstep goes on; the recorder goes on in the next file of the same bag;
    - the plant killed stops the graph, naming it (it owns sim time).

    A dead node without --respawn stopping the graph is the supervisor's test
    (tests/bringup/test_bringup.py, real child processes)."""
    from test_e2e_graph import GraphRun

    from twipr_bringup.launch.supervisor import pid_alive
    from twipr_msgs_py.topics import DISTURBANCE, GROUND_TRUTH

    t_start = time.monotonic()

    def phase(what: str) -> None:  # shown with the output of a failing run
        print(f"[{time.monotonic() - t_start:6.1f} s] {what}", flush=True)

    bag = tmp_path / "bag"
    run = GraphRun(["--respawn", "--wait-for-goal", "--record", str(bag)], [GROUND_TRUTH],
                   keep=(GROUND_TRUTH.name,))
    try:
        # --- a fall and a reset
        push = run.probe.node.create_publisher(DISTURBANCE.msg_class, DISTURBANCE.name,
                                               DISTURBANCE.qos())
        goal = _goal(run, "1.0", "0", "--wait")
        assert _wait(lambda: run.probe.sim_time() > 0.5, 120.0), run.output[-3000:]
        assert _wait(lambda: push.get_subscription_count() > 0, 30.0)
        time.sleep(1.0)  # the plant's reader matches us too (REFERENCE §10)
        t0 = round((run.probe.sim_time() + 0.1) / 2.5e-3) * 2.5e-3  # [s] sim time
        for stamp, force in ((t0, 5.0), (t0 + 0.2, 0.0)):  # 5 N for 0.2 s: it falls
            msg = DISTURBANCE.msg_class()
            msg.header.stamp = convert.ns_to_stamp(round(stamp * 1e9))
            msg.wrench.force.x = force
            push.publish(msg)
        out = goal.communicate(timeout=120)[0]
        phase(f"twipr-goal --wait: exit {goal.returncode}")
        assert goal.returncode == 4, out
        assert "the robot fell on the way" in out and "fallen" in out, out
        reset = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.reset"],
                               env=run.env, capture_output=True, text=True, timeout=60)
        assert reset.returncode == 0 and "twipr-reset: reset at t=" in reset.stdout, reset
        phase("reset")
        t_reset = float(re.search(r"reset at t=([0-9.]+)", reset.stdout).group(1))
        assert run.until_sim(t_reset + 0.05, timeout=60.0), run.output[-3000:]

        # --- a hung node; bad goals meanwhile
        # bringup watches a node once it has heard it: wait until the node has reported
        # twice here (bringup's watcher has listened since before the node started)
        assert _heard_twice(run.domain, HUNG, 60.0), run.output[-3000:]
        hung = _pid(run, HUNG)
        os.kill(hung, signal.SIGSTOP)
        t_stop = time.monotonic()
        phase(f"{HUNG} stopped")
        try:
            status = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.status",
                                     "--json", "--timeout", str(STATUS_TIMEOUT)], env=run.env,
                                    capture_output=True, text=True, timeout=60)
            phase(f"twipr-status: exit {status.returncode}")
            bad = [_goal(run, "1e9", "0"), _goal(run, "nan", "0")]
            stalled = f"node {HUNG} has not answered for"
            assert _wait(lambda: stalled in run.output, t_stop + 18.0 - time.monotonic()), \
                run.output[-3000:]
            phase("bringup reported it")
            frozen = run.probe.sim_time()
            time.sleep(max(0.0, t_stop + HUNG_FOR - time.monotonic()))  # hung HUNG_FOR
            assert run.probe.sim_time() - frozen <= 0.0025 + 1e-9  # lockstep waits for it
        finally:
            os.kill(hung, signal.SIGCONT)
        t_cont = run.probe.sim_time()
        phase(f"{HUNG} continued")
        data = json.loads(status.stdout.strip().splitlines()[-1])
        assert status.returncode == 1 and HUNG in data["missing"], status.stdout
        assert {"twipr_plant", "twipr_lqr", "twipr_current_pi"} <= set(data["nodes_heard"])
        outputs = [p.communicate(timeout=90)[0] for p in bad]
        assert [p.returncode for p in bad] == [2, 2], outputs
        assert "pose.position: 1e+09 m from the robot" in outputs[0]
        assert "reference.max_goal_distance" in outputs[0]
        assert "pose.position.x: not finite (nan)" in outputs[1]
        assert _wait(lambda: f"node {HUNG} answers again" in run.output, 60.0), \
            run.output[-3000:]
        assert run.until_sim(t_cont + 0.1, timeout=120.0), run.output[-3000:]
        phase("answers again; sim time moved on")

        # --- the next good goal
        X, Y, *_ = convert.odometry_values(_ground_truth(run))
        run.goal(f"{X + 0.1:.4f}", f"{Y:.4f}", "--wait", "--hold", "0.2")
        assert run.goal_rc == 0 and run.goal_result["arrived"], run.goal_output
        phase(f"the next goal reached ({run.goal_result['reach_time_s']:.2f} s sim time)")

        # --- one process of each kind but the plant, SIGKILLed at once: all respawned
        before = run.output.count("respawning it")
        again = {n: run.output.count(f"node {n} answers again") for n in RESPAWNED[:3]}
        t_kill = run.probe.sim_time()
        for node in RESPAWNED:
            os.kill(_pid(run, node), signal.SIGKILL)
        assert _wait(lambda: run.output.count("respawning it") == before + len(RESPAWNED),
                     30.0), run.output[-3000:]
        assert run.until_sim(t_kill + 0.3, timeout=90.0), run.output[-3000:]
        phase("respawned; sim time moved on")
        for node in RESPAWNED[:3]:  # the graph nodes report on /diagnostics again
            assert _wait(lambda n=node: run.output.count(f"node {n} answers again")
                         > again[n], 30.0), run.output[-3000:]
        # ... and the respawned recorder has written what came after the kill (it may
        # match the graph well after sim time went on, on a busy host)
        end = time.monotonic() + 90.0
        while _last_voltage_ns(bag) <= t_kill * 1e9:  # a read of the bag: once a second
            assert time.monotonic() < end, run.output[-3000:]
            time.sleep(1.0)

        # --- the plant killed: the graph stops, naming it
        os.kill(_pid(run, "twipr_plant"), signal.SIGKILL)
        rc = run.proc.wait(timeout=60)
        run.stop()
        phase(f"plant killed: bringup exit {rc}")
        assert rc != 0
        assert re.search(r"node twipr_plant(-\d+)? died with exit code -9", run.output), \
            run.output[-3000:]
        assert not any(pid_alive(p) for p in run.child_pids().values())
    finally:
        run.close()
    # the bag: two files read as one; exactly 0 V from the disarm until the reset
    assert len(sorted(bag.glob("*.mcap"))) >= 2
    sps, volts, resets = _bag_motors(bag)
    disarm = next(s for s, sp in sps if math.isnan(sp[0]))
    assert resets and resets[0] > disarm
    between = [v for s, v in volts if disarm < s < resets[0]]
    assert len(between) > 100 and all(v == (0.0, 0.0) for v in between)
    assert any(v != (0.0, 0.0) for s, v in volts if s > resets[0])  # armed again
    assert max(s for s, _ in volts) > t_kill * 1e9  # the respawned recorder's file


def _ground_truth(run: Any) -> Any:
    """The newest /ground_truth/odom the probe kept, as a message."""
    from rclpy.serialization import deserialize_message

    from twipr_msgs_py.topics import GROUND_TRUTH

    return deserialize_message(run.probe.raw[GROUND_TRUTH.name][-1], GROUND_TRUTH.msg_class)

