"""Faults and safety (issue 8): bad input never kills a node, bad params never start a graph,
a hung or killed node is named.

- Node tests on a private rclpy Context: malformed messages on every subscribed topic of
  the current PI, the estimator and the LQR are rejected at the door, counted in the
  node's /diagnostics "inputs" status (WARN, with the reason), and the node answers the
  next good message exactly as a fresh core would (the bad one left no trace in its
  state); 1000 random and malformed goals from hypothesis at a running LqrNode are judged
  exactly as `validate_goal` judges them, no exception escapes, the LQR keeps answering
  /odom and the next good goal is served.
- Bad params files given to twipr-bringup: one line naming the file, the key and the
  reason, exit 2, before any node starts.
- One real graph (separate processes): twipr-goal with a huge and a non-finite goal exits
  2 naming the field, a good goal after them is reached; twipr-status names the rejected
  goal and a stopped node; a node stopped with SIGSTOP for 10 s is reported as not
  answering and again as answering after SIGCONT, and sim time moves on; a SIGKILLed
  current PI stops the graph with a non-zero exit naming it.
- ROS-free: bringup's supervisor respawns a dead child and gives up after max_respawns.
- A second real graph with --respawn --record: a push far too large during the 1 m move
  makes it fall (twipr-goal --wait exits 4, the motors get exactly 0 V), twipr-reset
  stands it up and the next goal is reached; the LQR, the estimator, the current PI and
  the recorder SIGKILLed are respawned and lockstep goes on (the bag reads as one across
  the recorder's two files); the plant SIGKILLed stops the graph naming it.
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
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from harness import FILE_ARGS, Harness
from rclpy.context import Context

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_msgs_py import convert
from twipr_msgs_py.health import WARN
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.params.file import read_params_file
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    GOAL_POSE,
    IMU_RAW,
    JOINT_STATES,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    ODOM,
    PLAN,
)

pytestmark = pytest.mark.ros

NAN, INF = math.nan, math.inf
WHEELS = convert.WHEEL_JOINTS
GARBAGE = [b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 13,
           b"\x00\x01\x00\x00" + b"\x10\x00\x00\x00" * 40]  # CDR header + nonsense


# --- malformed messages at the door of each node ---------------------------------------

def _inputs_warning(h: Harness, diags: list[Any], node: str, topics: list[str]) -> Any:
    """Wait for `node`'s "inputs" status that reports rejections on every one of
    `topics` (WARN); returns it."""
    def found() -> Any:
        for arr in reversed(diags):
            for st in arr.status:
                if (st.name == f"{node}: inputs" and st.level[0] == WARN
                        and all(f"rejected on {t}" in st.message for t in topics)):
                    return st
        return None
    assert h.spin_until(lambda: found() is not None, timeout=10.0), \
        [st.message for arr in diags[-3:] for st in arr.status]
    return found()


def _check_counted(node: Any, status: Any, expected: dict[str, int]) -> None:
    values = {kv.key: kv.value for kv in status.values}
    for topic, n in expected.items():
        assert node.health.inputs[topic].rejected == n, (topic, node.health.inputs[topic])
        assert values[f"{topic} rejected"] == str(n)


def test_pi_node_rejects_malformed_currents_and_setpoints_and_goes_on(ctx: Context) -> None:
    from twipr_control.current_pi import CurrentPiConfig, current_pi_for_robot
    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_sim.params import load_params

    node = CurrentPiNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    cur, sp = h.pub(MOTOR_CURRENTS), h.pub(CURRENT_SETPOINTS)
    volts, diags = h.listen(MOTOR_VOLTAGES), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready)
    bad = [convert.joint_state(0, ["left", "right"], effort=[0.1, 0.1]),  # no wheel joints
           convert.joint_state(0, [WHEELS[0]], effort=[0.1]),  # one wheel missing
           convert.joint_state(0, WHEELS, effort=[0.1]),  # one value for two joints
           convert.joint_state(0, WHEELS, effort=[NAN, 0.0]),
           convert.joint_state(0, WHEELS, effort=[0.0, INF]),
           *GARBAGE]
    for msg in bad:
        cur.publish(msg)
        sp.publish(msg)
    n = len(bad)
    assert h.spin_until(lambda: all(node.health.inputs[t].rejected == n
                                    for t in (MOTOR_CURRENTS.name, CURRENT_SETPOINTS.name)))
    assert volts == []  # nothing computed from a bad message
    st = _inputs_warning(h, diags, node.get_name(), [MOTOR_CURRENTS.name,
                                                     CURRENT_SETPOINTS.name])
    assert "non-finite current setpoint" in st.message or "RMWError" in st.message
    _check_counted(node, st, {MOTOR_CURRENTS.name: n, CURRENT_SETPOINTS.name: n})
    # the next good messages: exactly what fresh cores compute (no NaN in the PI state)
    cfg = CurrentPiConfig.from_mapping(read_params_file(DEFAULT_PARAMS_FILE)["current_pi"])
    cores = [current_pi_for_robot(load_params().robot, cfg, 0.25e-3) for _ in "lr"]
    cur.publish(convert.joint_state(0, WHEELS, effort=[0.01, -0.02]))
    assert h.spin_until(lambda: len(volts) == 1)
    sp.publish(convert.joint_state(0, WHEELS, effort=[0.2, -0.1]))
    cur.publish(convert.joint_state(PERIOD_NS, WHEELS, effort=[0.03, -0.01]))
    assert h.spin_until(lambda: len(volts) == 2)
    expect = [(cores[0].step(0.0, 0.01), cores[1].step(0.0, -0.02)),
              (cores[0].step(0.2, 0.03), cores[1].step(-0.1, -0.01))]
    assert [tuple(v.effort) for v in volts] == expect
    node.destroy_node()


def test_estimator_node_rejects_malformed_imu_and_encoders_and_goes_on(ctx: Context) -> None:
    from twipr_estimation.estimator_node import EstimatorNode
    from twipr_estimation.odometry import make_state_estimator
    from twipr_sim.params import params_from_mapping

    node = EstimatorNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    imu, enc = h.pub(IMU_RAW), h.pub(JOINT_STATES)
    odom, diags = h.listen(ODOM), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready)
    bad_imu = [convert.imu(0, (NAN, 0.0, 0.0), (0.0, 0.0, 9.81)),
               convert.imu(0, (0.0, 0.0, 0.0), (0.0, -INF, 9.81))]
    bad_enc = [convert.joint_state(0, ["a", "b"], position=[0.0, 0.0], velocity=[0.0, 0.0]),
               convert.joint_state(0, WHEELS, position=[0.0], velocity=[0.0, 0.0]),
               convert.joint_state(0, WHEELS, position=[NAN, 0.0], velocity=[0.0, 0.0]),
               convert.joint_state(0, WHEELS, position=[0.0, -INF], velocity=[0.0, 0.0]),
               *GARBAGE]
    for msg in bad_imu:
        imu.publish(msg)
    for msg in bad_enc:
        enc.publish(msg)
    for data in GARBAGE:  # typed subscription: deserialized at the door, counted too
        imu.publish(data)
    n_imu = len(bad_imu) + len(GARBAGE)
    assert h.spin_until(lambda: node.health.inputs[IMU_RAW.name].rejected == n_imu
                        and node.health.inputs[JOINT_STATES.name].rejected == len(bad_enc))
    assert odom == []
    st = _inputs_warning(h, diags, node.get_name(), [IMU_RAW.name, JOINT_STATES.name])
    _check_counted(node, st, {IMU_RAW.name: n_imu, JOINT_STATES.name: len(bad_enc)})
    # the next good pair: the estimate of a fresh core (the filters never saw a NaN)
    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    core = make_state_estimator(params_from_mapping(cfg), cfg["estimation"], 2.5e-3)
    rpc = 2 * math.pi / 1768
    for k, (gyro, accel, cl, cr) in enumerate([((0.0, 0.01, 0.0), (-0.2, 0.0, 9.8), 0, 0),
                                               ((0.0, -0.05, 0.02), (-0.3, 0.0, 9.79), 3, 5)]):
        stamp = k * 10 * PERIOD_NS
        enc.publish(convert.joint_state(stamp, WHEELS, position=[cl * rpc, cr * rpc],
                                        velocity=[0.0, 0.0]))
        imu.publish(convert.imu(stamp, gyro, accel))
        assert h.spin_until(lambda k=k: len(odom) == k + 1)
        e = core.update(gyro, accel, cl, cr)
        X, Y, _yaw, _pitch, xd, pr, yr = convert.odometry_values(odom[-1])
        assert (X, Y, xd, pr, yr) == (e.X, e.Y, e.x_dot, e.pitch_rate, e.yaw_rate)
    node.destroy_node()


def test_lqr_node_rejects_malformed_odometry_and_goes_on(ctx: Context) -> None:
    from twipr_control.lqr_node import LqrNode

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, goal = h.pub(ODOM), h.pub(GOAL_POSE)
    sps, diags = h.listen(CURRENT_SETPOINTS), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready and goal.get_subscription_count() > 0)
    bad = [convert.odometry(0, NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
           convert.odometry(0, 0.0, 0.0, 0.0, 0.0, INF, 0.0, 0.0),
           convert.odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -INF),
           # stamped far in the future: taken, it would make every later estimate look old
           convert.odometry(10**15, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    for msg in bad:
        odom.publish(msg)
    assert h.spin_until(lambda: node.health.inputs[ODOM.name].rejected == len(bad))
    st = _inputs_warning(h, diags, node.get_name(), [ODOM.name])
    assert "rejected on /odom" in st.message  # with the last reason (the stamp)
    assert "ahead of sim time" in st.message
    for data in GARBAGE:  # typed subscriptions: deserialized at the door, counted too
        odom.publish(data)
        goal.publish(data)
    n = len(bad) + len(GARBAGE)
    inputs = node.health.inputs
    # a garbage PoseStamped that happens to deserialize is judged as a goal (a verdict)
    assert h.spin_until(lambda: inputs[ODOM.name].rejected == n
                        and inputs[GOAL_POSE.name].received == len(GARBAGE))
    n_goal = inputs[GOAL_POSE.name].rejected
    assert n_goal >= 1 and n_goal + node.goals_rejected == len(GARBAGE)
    st = _inputs_warning(h, diags, node.get_name(), [ODOM.name, GOAL_POSE.name])
    assert "RMWError" in st.message and "failed to deserialize" in st.message
    _check_counted(node, st, {ODOM.name: n, GOAL_POSE.name: n_goal})
    assert sps == []
    odom.publish(convert.odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert h.spin_until(lambda: len(sps) == 1)
    assert all(math.isfinite(v) for v in sps[0].effort)
    node.destroy_node()


# --- 1000 random and malformed goals ---------------------------------------------------

def _goal_strategy() -> Any:
    from hypothesis import strategies as st

    coord = st.one_of(
        st.floats(-60.0, 60.0),  # around the 50 m bound
        st.floats(),  # anything: NaN, ±inf, huge, subnormal
        st.sampled_from([0.0, -0.0, 49.999, 50.000001, 1e9, -1e9, 1e308, 5e-324, NAN, INF,
                         -INF]))
    yaw = st.floats(-math.pi, math.pi)
    special = st.sampled_from([0.0, -0.0, 1e-200, 1e200, 1.0, NAN, INF, -INF])
    quat = st.one_of(
        yaw.map(lambda a: (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))),  # normalised
        st.tuples(yaw, st.floats(1e-6, 1e6)).map(  # any length: normalised at the door
            lambda t: (0.0, 0.0, t[1] * math.sin(t[0] / 2), t[1] * math.cos(t[0] / 2))),
        st.just((0.0, 0.0, 0.0, 0.0)),
        st.tuples(st.floats(), st.floats(), st.floats(), st.floats()),
        st.tuples(special, special, special, special))
    text = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"),
                   max_size=16)  # DDS strings end at NUL; surrogates are not UTF-8
    # mostly good frames, so that the later checks see goals too
    frame = st.one_of(st.just("odom"), st.just("odom"), st.just(""),
                      st.sampled_from(["map", "base_link", "Odom", "/odom", "odom "]), text)
    return st.tuples(frame, st.tuples(coord, coord, coord), quat)


def _pose(frame: str, pos: tuple[float, ...], quat: tuple[float, ...]) -> Any:
    msg = GOAL_POSE.msg_class()
    msg.header.frame_id = frame
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = pos
    q.x, q.y, q.z, q.w = quat
    return msg


def test_1000_random_and_malformed_goals_are_judged_at_the_door(ctx: Context) -> None:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    from twipr_control.goals import GoalRejectedError, goal_fields, validate_goal
    from twipr_control.lqr_node import LqrNode

    node = LqrNode(context=ctx, cli_args=FILE_ARGS)
    h = Harness(ctx, [node])
    odom, goal = h.pub(ODOM), h.pub(GOAL_POSE)
    sps, plans, diags = h.listen(CURRENT_SETPOINTS), h.listen(PLAN), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: node.ready_gate.ready and goal.get_subscription_count() > 0)
    max_d = node.reference_params.max_goal_distance
    inputs = node.health.inputs
    ticks = [0]

    def tick() -> None:
        """One /odom at rest at the origin; the LQR must answer it (and plan the newest
        accepted goal at it)."""
        odom.publish(convert.odometry(ticks[0] * 10 * PERIOD_NS, 0, 0, 0, 0, 0, 0, 0))
        ticks[0] += 1
        assert h.spin_until(lambda: len(sps) == ticks[0]), "the LQR stopped answering /odom"

    tick()  # sim time has started: an accepted goal waits for the next tick
    rejected: dict[tuple[Any, ...], str] = {}  # goal as echoed -> the reason expected
    accepted: set[tuple[Any, ...]] = set()
    verdicts: Counter[str] = Counter()
    sent = [0]

    @settings(max_examples=20, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(st.lists(_goal_strategy(), min_size=50, max_size=50))
    def batch(goals: list[tuple[str, tuple[float, ...], tuple[float, ...]]]) -> None:
        received, n_rejected = inputs[GOAL_POSE.name].received, node.goals_rejected
        n_bad = 0
        for frame, pos, quat in goals:
            goal.publish(_pose(frame, pos, quat))
            key = tuple(sorted(goal_fields(frame, pos, quat).items()))
            plainly_bad = (frame not in ("odom", "")
                           or not all(math.isfinite(v) for v in (*pos, *quat))
                           or math.hypot(*quat) <= 1e-9 or math.hypot(pos[0], pos[1]) > max_d)
            try:
                validate_goal(frame, pos, quat, (0.0, 0.0), max_d)
            except GoalRejectedError as exc:
                rejected[key] = f"goal rejected: {exc}"
                n_bad += 1
                verdicts[exc.field] += 1
            else:
                assert not plainly_bad, (frame, pos, quat)
                accepted.add(key)
                verdicts["accepted"] += 1
        sent[0] += len(goals)
        assert h.spin_until(lambda: inputs[GOAL_POSE.name].received == received + len(goals))
        assert node.goals_rejected == n_rejected + n_bad
        tick()  # the LQR plans the newest good goal of the batch and keeps answering

    batch()
    print("verdicts:", dict(verdicts))
    assert sent[0] == 1000
    assert node.goals_rejected == sum(n for f, n in verdicts.items() if f != "accepted")
    assert verdicts["accepted"] >= 20 and len(verdicts) >= 5  # every kind was exercised
    # every rejection was reported on /diagnostics at once, with the exact goal and reason
    heard: dict[tuple[Any, ...], str] = {}
    seen = [0]

    def all_heard() -> bool:
        for arr in diags[seen[0]:]:
            for status in arr.status:
                if status.name == f"{node.get_name()}: goal" and status.level[0] == WARN:
                    values = {kv.key: kv.value for kv in status.values}
                    heard[tuple(sorted(values.items()))] = status.message
        seen[0] = len(diags)
        return set(rejected) <= set(heard)

    assert h.spin_until(all_heard, timeout=20.0), len(set(rejected) - set(heard))
    assert all(heard[k] == rejected[k] for k in rejected)
    assert not accepted & set(heard)
    # nothing escaped the door: no exception on either subscription
    assert inputs[GOAL_POSE.name].rejected == 0 and inputs[ODOM.name].rejected == 0
    # and the next good goal is served: a /plan from the next tick that ends at it
    n_plans, n_accepted = len(plans), node.goals_accepted
    goal.publish(_pose("odom", (1.0, 0.5, 0.0), (0.0, 0.0, math.sin(0.15), math.cos(0.15))))
    assert h.spin_until(lambda: node._goal is not None)
    tick()
    assert h.spin_until(lambda: len(plans) > n_plans)
    assert node.goals_accepted == n_accepted + 1
    end = plans[-1].poses[-1].pose
    assert (end.position.x, end.position.y) == pytest.approx((1.0, 0.5), abs=1e-6)
    assert convert.goal_values(plans[-1].poses[-1])[2] == pytest.approx(0.3, abs=1e-6)
    node.destroy_node()


# --- bad params files: one line before any node starts --------------------------------

_NODE_SECTION = "\ntwipr_lqr:\n  ros__parameters:\n    plan_max_poses: 1\n"


@pytest.mark.parametrize(("old", "new", "key", "reason"), [
    ("body_mass: 0.5 ", "body_mass: -0.5 ", "robot.body_mass", "must be positive"),
    ("body_mass: 0.5 ", "body_mas: 0.5 ", "robot.body_mas", "unknown parameter"),
    ("current_limit: 1.5", "current_limit: fast", "lqr.current_limit", "must be a number"),
    ("seed: 0 ", "seed: 0.5 ", "seed", "must be an integer"),
    ("q: [4.0, 3.0, 20.0, 3.5, 0.001, 0.9]", "q: [4.0, 3.0]", "lqr.q", "must have 6 entries"),
    ("    reference:\n", "    referense:\n", "referense", "unknown parameter"),
    ("settling_time: 0.001", "settling_time: -1", "current_pi.settling_time", "positive"),
    ("q_angle: 1.0e-9", "q_angle: [1]", "estimation.q_angle", "must be a number"),
    (None, _NODE_SECTION, "section twipr_lqr: plan_max_poses", "out of its valid range"),
])
def test_a_bad_params_file_stops_bringup_with_one_line(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str],
                                                        old: str | None, new: str, key: str,
                                                        reason: str) -> None:
    from twipr_bringup.launch import bringup

    text = DEFAULT_PARAMS_FILE.read_text()
    if old is None:
        text += new
    else:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    rc = bringup.main(["--dry-run", "--params", str(bad)])
    out = capsys.readouterr()
    assert rc == 2 and out.out == ""  # nothing would start (a dry run prints the commands)
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith(f"twipr-bringup: error: {bad}: ")
    assert key in lines[0] and reason in lines[0], lines[0]


# --- --respawn: the supervisor restarts a dead child (ROS-free) -----------------------

def test_the_supervisor_respawns_a_dead_child_and_gives_up_after_max_respawns(
        tmp_path: Path) -> None:
    import io
    import threading

    from twipr_bringup.launch.supervisor import ProcessSpec, Supervisor

    once = tmp_path / "died-once"
    # dies (exit 3) the first time, then runs until stopped; the restart gets "--again"
    dies_once = [sys.executable, "-c",
                 "import pathlib, sys, time; p = pathlib.Path(sys.argv[1]); print(sys.argv[2:]);"
                 " sys.exit(3) if not p.exists() and not p.touch() else time.sleep(60)",
                 str(once)]
    always = [sys.executable, "-c", "import sys; sys.exit(5)"]
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    out = io.StringIO()
    calls: list[tuple[str, int]] = []
    sup = Supervisor([ProcessSpec("plant", sleeper), ProcessSpec("node", dies_once)], out=out,
                     respawn=["node"], respawn_delay=0.05, sigint_timeout=5.0,
                     respawn_argv=lambda spec: [*spec.argv, "--again"],
                     on_respawn=lambda name, rc: calls.append((name, rc)))
    sup.start()
    results: list[Any] = []
    t = threading.Thread(target=lambda: results.append(sup.run()))
    t.start()
    assert _wait(lambda: "['--again']" in out.getvalue(), 30.0), out.getvalue()
    sup.request_stop()
    t.join(timeout=30.0)
    res = results[0]
    assert calls == [("node", 3)] and res.respawned == {"node-2": 1}
    assert res.died is None and res.exit_code == 0, out.getvalue()
    text = out.getvalue()
    assert "exit code 3]: node-2; respawning it (1 of at most 10)" in text
    assert text.count("process started with pid") == 3  # the same label, started again
    # a child that keeps dying: respawned max_respawns times, then the graph stops
    sup = Supervisor([ProcessSpec("plant", sleeper), ProcessSpec("node", always)],
                     out=io.StringIO(), respawn=["node"], respawn_delay=0.01, max_respawns=2)
    sup.start()
    res = sup.run()
    assert res.respawned == {"node-2": 2} and res.died == "node-2" and res.died_code == 5
    assert res.exit_code == 1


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
HUNG_FOR = 10.0  # [s] of wall time (Fast DDS's lease is 20 s: the node stays matched)


@pytest.mark.e2e
def test_bad_goals_a_hung_node_and_killed_nodes_on_the_real_graph() -> None:
    from test_e2e_graph import GraphRun

    from twipr_bringup.launch.supervisor import pid_alive
    from twipr_msgs_py.topics import GROUND_TRUTH

    t_start = time.monotonic()

    def phase(what: str) -> None:  # shown with the output of a failing run
        print(f"[{time.monotonic() - t_start:6.1f} s] {what}", flush=True)

    run = GraphRun([], [GROUND_TRUTH], keep=())  # sim time starts once all are ready
    try:
        assert _wait(lambda: run.probe.sim_time() > 0.05, 120.0), run.output[-3000:]
        phase("sim time runs")
        # bringup watches a node once it has heard it: wait until the node has reported
        # twice here (bringup's watcher has listened since before the node started)
        assert _heard_twice(run.domain, HUNG, 60.0), run.output[-3000:]
        phase(f"{HUNG} heard on /diagnostics")
        pids = run.child_pids()
        hung = _pid(run, HUNG)
        os.kill(hung, signal.SIGSTOP)
        t0 = time.monotonic()
        phase(f"{HUNG} stopped")
        try:
            # while it is stopped: twipr-status names it, the LQR still judges goals
            status = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.status", "--json",
                                     "--timeout", "8"], env=run.env, capture_output=True,
                                    text=True, timeout=60)
            phase(f"twipr-status: exit {status.returncode}")
            bad = [_goal(run, "1e9", "0"), _goal(run, "nan", "0")]
            stalled = f"node {HUNG} has not answered for"
            assert _wait(lambda: stalled in run.output, t0 + 18.0 - time.monotonic()), \
                run.output[-3000:]
            phase("bringup reported it")
            frozen = run.probe.sim_time()
            time.sleep(max(0.0, t0 + HUNG_FOR - time.monotonic()))  # hung for 10 s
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
        # it answers again and the run goes on
        assert _wait(lambda: f"node {HUNG} answers again" in run.output, 60.0), \
            run.output[-3000:]
        phase("answers again")
        assert run.until_sim(t_cont + 0.1, timeout=120.0), run.output[-3000:]
        phase("sim time moved on")
        # a good goal after the bad ones is reached
        run.goal("0.1", "0", "--wait", "--hold", "0.2")
        assert run.goal_rc == 0 and run.goal_result["arrived"], run.goal_output
        phase("good goal reached")
        # the current PI killed: the graph stops with a non-zero exit naming it
        os.kill(_pid(run, "twipr_current_pi"), signal.SIGKILL)
        assert run.proc.wait(timeout=60) != 0
        run.stop()
        assert re.search(r"node twipr_current_pi(-\d+)? died with exit code -9", run.output), \
            run.output[-3000:]
        assert not any(pid_alive(p) for p in pids.values())
        phase("graph stopped")
    finally:
        run.close()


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


RESPAWNED = ("twipr_lqr", "twipr_estimator", "twipr_current_pi", "twipr_recorder")


@pytest.mark.e2e
def test_a_fall_a_reset_and_killed_nodes_respawned_on_the_real_graph(tmp_path: Path) -> None:
    """With --respawn --record: a push far too large during the 1 m move tips the robot
    over; the LQR disarms (twipr-goal --wait exits 4 at once, /diagnostics says fallen),
    the motors get exactly 0 V; twipr-reset stands it up and the next goal is reached.
    Then one process of each kind but the plant is SIGKILLed: each is respawned, answers
    again, and lockstep goes on; the recorder goes on in the next file of the same bag.
    The plant killed stops the graph (it owns sim time)."""
    from test_e2e_graph import GraphRun

    from twipr_bringup.launch.supervisor import pid_alive
    from twipr_msgs_py.topics import DISTURBANCE, GROUND_TRUTH

    t_start = time.monotonic()

    def phase(what: str) -> None:
        print(f"[{time.monotonic() - t_start:6.1f} s] {what}", flush=True)

    bag = tmp_path / "bag"
    run = GraphRun(["--respawn", "--wait-for-goal", "--record", str(bag)], [GROUND_TRUTH],
                   keep=(GROUND_TRUTH.name,))
    try:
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
        X, Y, *_ = convert.odometry_values(_ground_truth(run))
        run.goal(f"{X + 0.1:.4f}", f"{Y:.4f}", "--wait", "--hold", "0.2")
        assert run.goal_rc == 0 and run.goal_result["arrived"], run.goal_output
        phase(f"the next goal reached ({run.goal_result['reach_time_s']:.2f} s sim time)")
        # one process of each kind but the plant, SIGKILLed at once: all respawned
        before = run.output.count("respawning it")
        t_kill = run.probe.sim_time()
        for node in RESPAWNED:
            os.kill(_pid(run, node), signal.SIGKILL)
        assert _wait(lambda: run.output.count("respawning it") == before + len(RESPAWNED),
                     30.0), run.output[-3000:]
        assert run.until_sim(t_kill + 0.3, timeout=90.0), run.output[-3000:]
        phase("respawned; sim time moved on")
        for node in RESPAWNED[:3]:  # the graph nodes report on /diagnostics again
            assert _wait(lambda n=node: f"node {n} answers again" in run.output, 30.0), \
                run.output[-3000:]
        # the plant killed: the graph stops, naming it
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
