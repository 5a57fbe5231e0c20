"""twipr-review of a bag with several goals, a fall and a reset, and a rejected goal:
each goal is judged on its own, the fall counts, the current tracking has no NaN, the
yaw range reads as the robot stands, and the rejected goal is listed as rejected."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Path as Path_

from twipr_bringup.bag.writer import BagWriter
from twipr_bringup.review import report
from twipr_bringup.review.data import final_goal, load_run
from twipr_control.goals import goal_fields
from twipr_msgs_py import convert
from twipr_msgs_py import topics as tp
from twipr_msgs_py.cdr import serialize as serialize_message
from twipr_msgs_py.topics import LQR_PERIOD_NS

DT_NS = 10_000_000  # [ns] a sample every 10 ms (the review does not need 400 Hz)
WHEELS = [tp.LEFT_JOINT, tp.RIGHT_JOINT]
# goals: (log time [s], X [m], Y [m], yaw [deg], answered by a /plan)
GOALS = [(0.2, 0.5, 0.0, 0.0, True), (1.8, 0.5, 0.0, 20.0, True),
         (3.5, 1.0, 0.0, 20.0, False), (4.0, 0.8, 0.0, 20.0, True)]
T_FALL, T_RESET = 3.2, 3.8  # [s]
REJECTED = "goal rejected: controller: disarmed: the robot has fallen; reset it first"


def _ramp(t: float, t0: float, t1: float, a: float, b: float) -> float:
    return a + (b - a) * min(1.0, max(0.0, (t - t0) / (t1 - t0)))


def _state(t: float) -> tuple[float, float, float]:
    """X [m], yaw [rad] (unwrapped: a full turn and 20 deg more), pitch [rad] at t [s]."""
    X = _ramp(t, 0.2, 1.5, 0.0, 0.5) + _ramp(t, 4.0, 5.0, 0.0, 0.3)
    yaw = math.radians(_ramp(t, 1.8, 3.0, 0.0, 380.0))
    pitch = math.radians(_ramp(t, T_FALL, T_FALL + 0.2, 0.0, 40.0)) if T_FALL <= t < T_RESET \
        else 0.0
    return X, yaw, pitch


def _write(folder: Path) -> Path:
    with BagWriter(folder) as w:
        for spec in (tp.GROUND_TRUTH, tp.CURRENT_SETPOINTS, tp.MOTOR_CURRENTS, tp.GOAL_POSE,
                     tp.PLAN, tp.DIAGNOSTICS):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        pending = list(GOALS)
        for k in range(round(6.0e9 / DT_NS)):
            ns = k * DT_NS
            t = ns * 1e-9
            if pending and t >= pending[0][0] - 1e-12:
                _t, gx, gy, gyaw, answered = pending.pop(0)
                goal = convert.goal_pose(gx, gy, math.radians(gyaw), stamp_ns=ns)
                w.write(tp.GOAL_POSE.name, serialize_message(goal), ns)
                if answered:
                    path = Path_()
                    path.header.stamp = convert.ns_to_stamp(ns + DT_NS)
                    path.header.frame_id = "odom"
                    path.poses = [convert.goal_pose(gx, gy, math.radians(gyaw), ns)]
                    w.write(tp.PLAN.name, serialize_message(path), ns + DT_NS)
                else:  # the LQR's verdict, as it publishes it on /diagnostics
                    fields = goal_fields(*convert.pose_stamped_fields(goal), stamp_ns=ns)
                    st = DiagnosticStatus(name=f"{tp.LQR}: goal", level=DiagnosticStatus.WARN,
                                          message=REJECTED)
                    st.values = [KeyValue(key=a, value=b) for a, b in fields.items()]
                    arr = DiagnosticArray(status=[st])
                    arr.header.stamp = convert.ns_to_stamp(ns)
                    w.write(tp.DIAGNOSTICS.name, serialize_message(arr), ns + DT_NS)
            X, yaw, pitch = _state(t)
            wrapped = math.atan2(math.sin(yaw), math.cos(yaw))  # as /ground_truth/odom has it
            w.write(tp.GROUND_TRUTH.name, serialize_message(convert.odometry(
                ns, X, 0.0, wrapped, pitch, 0.0, 0.0, 0.0)), ns)
            disarmed = T_FALL + 0.05 <= t < T_RESET
            sp = math.nan if disarmed else 0.1 * math.sin(t)  # NaN: "no command"
            w.write(tp.CURRENT_SETPOINTS.name, serialize_message(convert.joint_state(
                ns, WHEELS, effort=[sp, sp])), ns)
            cur = 0.0 if disarmed else 0.1 * math.sin(t - 1e-3)
            w.write(tp.MOTOR_CURRENTS.name, serialize_message(convert.joint_state(
                ns + DT_NS // 2, WHEELS, effort=[cur, cur])), ns + DT_NS // 2)
    return folder


@pytest.fixture(scope="module")
def reviewed(tmp_path_factory: pytest.TempPathFactory) -> report.Review:
    return report.review_bag(_write(tmp_path_factory.mktemp("bag") / "goals"))


def test_a_bag_of_several_goals_a_fall_and_a_rejected_goal(reviewed: report.Review) -> None:
    r = reviewed
    # each goal judged; the rejected one listed as rejected, with the LQR's reason
    assert [g["status"] for g in r.goals] == [
        "accepted", "accepted", "rejected: " + REJECTED.removeprefix("goal rejected: "),
        "accepted"]
    # goal 2 was reached, then the robot fell before the next goal: judged as it ended
    assert [g.get("reached") for g in r.goals] == [True, False, None, True]
    assert [g.get("fallen") for g in r.goals] == [False, True, None, False]
    # the fall before the last goal counts for the bag
    assert r.metrics["fallen"] is True
    # the yaw range of the last goal reads 20 deg, not 380
    assert abs(r.metrics["yaw_min_deg"] - 20.0) < 0.1 and abs(r.metrics["yaw_max_deg"] - 20.0) < 0.1
    # no NaN from the disarmed LQR's "no command" setpoints
    for side in ("left", "right"):
        rms = r.current_loop[side]["tracking_rms_a"]
        assert rms is not None and math.isfinite(rms) and rms < 1e-3
    text = report.text_report(r)
    assert "goal 3 (1.000 m, 0.000 m, 20.0 deg) at 3.500 s: rejected: controller" in text
    assert "nan" not in text.lower()
    assert "fallen" in text and np.isfinite(r.goals[1]["final_yaw_error_deg"])


def test_the_report_puts_results_before_the_bag_table(reviewed: report.Review) -> None:
    page = report.html_report([reviewed])
    assert page.index("<h3>Goals</h3>") < page.index("<h3>Sec. 5 figures</h3>") \
        < page.index("<h3>Current loops</h3>") < page.index("<h3>Bag</h3>")
    assert "rejected: controller: disarmed" in page


def test_the_setpoint_is_drawn_over_the_measured_current() -> None:
    import matplotlib.figure

    from twipr_bringup.review.data import BagInfo, RunData, Signal
    from twipr_bringup.review.figures import current_axes

    t = np.arange(0, 40_000_000, 250_000, dtype=np.int64)
    sig = Signal(t, np.sin(t * 1e-9))
    info = BagInfo("b", "b", [], {}, {}, None, None, None, {})
    run = RunData(info, 0, None, None, {"left": sig}, {"left": sig}, {}, [])
    ax = matplotlib.figure.Figure().subplots()
    lines = current_axes(ax, run, "left")
    assert lines["setpoint"].get_zorder() > lines["measured"].get_zorder()
    assert lines["setpoint"].get_linewidth() > lines["measured"].get_linewidth()


def test_a_saturated_step_is_not_labelled_with_an_overshoot() -> None:
    from twipr_bringup.review.current_loop import StepResponse, step_saturated
    from twipr_bringup.review.data import Signal
    from twipr_bringup.review.figures import step_title

    step = StepResponse("left", 1.0, 0.0, 1.5, 0.0, None, 0.01)
    t = np.arange(990, 1020, dtype=np.int64) * 1_000_000  # [ns] 0.99 .. 1.019 s
    at_supply = Signal(t, np.where((t >= 1_000_000_000) & (t < 1_005_000_000), 11.1, 3.0))
    assert step_saturated(at_supply, step, 0, 11.1)
    assert not step_saturated(Signal(t, np.full(t.size, 3.0)), step, 0, 11.1)
    st = {"from_a": 0.0, "to_a": 1.5, "overshoot_pct": 0.0, "t2_ms": None, "saturated": True}
    assert "overshoot 0.0 %" not in step_title("left", st) and "saturated" in step_title(
        "left", st)
    assert "overshoot 4.2 %" in step_title("left", {**st, "overshoot_pct": 4.2,
                                                    "saturated": False})


# --- a recorded re-send: the recorder missed the goal's first copy ----------------------
# twipr-goal re-sends a goal until it sees the LQR's /plan; the LQR answers the first copy
# and ignores the re-sends. When the recorder had not yet matched the sender, only a
# re-send is in the bag, logged after the /plan that answered the first copy: the review
# still times the move from that /plan, as twipr-goal did live.

RESEND_NS = 151 * LQR_PERIOD_NS  # [ns] the re-send the recorder got (0.3775 s)
PLAN_NS = LQR_PERIOD_NS  # [ns] the LQR's answer to the first copy


def _bag(folder: Path, goals_ns: list[tuple[int, float]]) -> Path:
    """0.5 s of ground truth at rest; a /plan to (1, 0) at PLAN_NS; goal copies (log time
    [ns], X [m]) as listed (all the same message when X is equal: a re-send)."""
    with BagWriter(folder) as w:
        for spec in (tp.GROUND_TRUTH, tp.GOAL_POSE, tp.PLAN):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        events = [(ns, "goal", x) for ns, x in goals_ns] + [(PLAN_NS, "plan", 1.0)]
        for k in range(200):
            ns = k * LQR_PERIOD_NS
            for _ns, what, x in sorted(e for e in events if e[0] == ns):
                if what == "goal":
                    goal = convert.goal_pose(x, 0.0, 0.0)
                    w.write(tp.GOAL_POSE.name, serialize_message(goal), ns)
                else:
                    path = Path_()
                    path.header.stamp = convert.ns_to_stamp(ns)
                    path.header.frame_id = "odom"
                    path.poses = [convert.goal_pose(0.0, 0.0, 0.0, ns),
                                  convert.goal_pose(x, 0.0, 0.0, ns)]
                    w.write(tp.PLAN.name, serialize_message(path), ns)
            w.write(tp.GROUND_TRUTH.name,
                    serialize_message(convert.odometry(ns, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), ns)
    return folder


def test_a_recorded_resend_is_timed_from_the_plan_that_answered_the_first_copy(tmp_path):
    run = load_run(_bag(tmp_path / "resend", [(RESEND_NS, 1.0)]))
    g = final_goal(run)
    assert g is not None and (g.X, g.t_ns) == (1.0, RESEND_NS)
    assert g.status == "accepted" and g.arrival_ns == PLAN_NS


def test_a_plan_for_an_earlier_other_goal_is_not_taken(tmp_path):
    # a goal to (2, 0) after the plan to (1, 0): nothing answered it
    run = load_run(_bag(tmp_path / "other", [(0, 1.0), (RESEND_NS, 2.0)]))
    first, second = run.goals
    assert first.arrival_ns == PLAN_NS
    assert second.X == 2.0 and second.status == "not answered"
    assert second.arrival_ns == RESEND_NS
