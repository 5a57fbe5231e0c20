"""Faults at the door: bad input never kills a node, bad params never start a graph.

- Node tests on a private rclpy Context: malformed messages on every subscribed topic of
  the current PI, the estimator and the LQR are rejected at the door, counted in the
  node's /diagnostics "inputs" status (WARN, with the reason), and the node answers the
  next good message exactly as a fresh core would; 250 random and malformed goals from
  hypothesis at a running LqrNode are judged exactly as `validate_goal` judges them, no
  exception escapes, the LQR keeps answering /odom and the next good goal is served.
- Bad params files given to twipr-bringup: one line naming the file, the key and the
  reason, exit 2, before any node starts.
- ROS-free: bringup's supervisor respawns a dead child and gives up after max_respawns.

The process-level faults on the real graph are tests/e2e/test_faults.py's.
"""

from __future__ import annotations

import math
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
    # every one counted on /diagnostics, rejected at the door or by the LQR's verdict
    n_goal = inputs[GOAL_POSE.name].rejected
    assert n_goal == len(GARBAGE) and node.goals_rejected < len(GARBAGE)
    st = _inputs_warning(h, diags, node.get_name(), [ODOM.name, GOAL_POSE.name])
    assert "RMWError" in st.message and "failed to deserialize" in st.message
    _check_counted(node, st, {ODOM.name: n, GOAL_POSE.name: n_goal})
    assert sps == []
    odom.publish(convert.odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert h.spin_until(lambda: len(sps) == 1)
    assert all(math.isfinite(v) for v in sps[0].effort)
    node.destroy_node()


# --- 250 random and malformed goals ----------------------------------------------------
# Five floods of 50 goals, each followed by an /odom tick: every goal costs a DDS round
# trip and, when rejected, a /diagnostics status, so the count is CPU. 250 keeps each
# common verdict dozens of times (of 1000: 21 % accepted, 30 % bad frame, 20 % position
# too far, the rest spread over single fields and the orientation), far above the
# thresholds asserted below; a rarer kind is no other code path at the door (one
# validate_goal, one reason string)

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


def test_250_random_and_malformed_goals_are_judged_at_the_door(ctx: Context) -> None:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    from twipr_control.goals import GoalRejectedError, goal_fields, validate_goal
    from twipr_control.lqr_node import LqrNode

    # the estimate stays at the origin while plans move away: balance first would stop them
    node = LqrNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "balance.enabled:=false"])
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

    @settings(max_examples=5, deadline=None, database=None, phases=[Phase.generate],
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
    assert sent[0] == 250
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
                    values.pop("goal stamp [ns]")  # names the message; the pose is the key
                    heard[tuple(sorted(values.items()))] = status.message
        seen[0] = len(diags)
        return set(rejected) <= set(heard)

    assert h.spin_until(all_heard, timeout=20.0), len(set(rejected) - set(heard))
    assert all(heard[k] == rejected[k] for k in rejected)
    assert not accepted & set(heard)
    # nothing escaped the door (no exception on either subscription), and every verdict
    # is counted on /diagnostics
    assert inputs[GOAL_POSE.name].rejected == node.goals_rejected
    assert inputs[ODOM.name].rejected == 0
    # and the next good goal is served: a /plan from the next tick that ends at it
    n_plans, n_accepted = len(plans), node.goals_accepted
    goal.publish(_pose("odom", (1.0, 0.5, 0.0), (0.0, 0.0, math.sin(0.15), math.cos(0.15))))
    assert h.spin_until(lambda: node.core.goal_waiting)
    tick()
    # (a /plan of the batch's last tick may still be on its way: wait for this one)
    def ends_at_goal(path: Any) -> bool:
        end = path.poses[-1].pose
        return abs(end.position.x - 1.0) < 1e-6 and abs(end.position.y - 0.5) < 1e-6

    assert h.spin_until(lambda: any(ends_at_goal(p) for p in plans[n_plans:]))
    assert node.goals_accepted == n_accepted + 1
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


def _wait(cond: Any, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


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


