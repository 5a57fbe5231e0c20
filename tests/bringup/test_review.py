"""twipr-review on synthetic but realistic bags whose right answers are known in closed form.

The bags are written the way the recorder writes them: real ROS messages serialized
exactly (twipr_msgs_py.cdr), stored by twipr_bringup.bag.writer.BagWriter in the rosbag2
MCAP layout, with a ``twipr_run`` run context record naming the PI design and seed. The run
is a 1 m move X(t) = 1 − exp(−(t − t_goal)/τ) after a goal that arrives at t_goal, so the
2 cm reach time is τ·ln 50 after the goal; pitch and yaw are sine bumps with known peaks.
Current loops: setpoint steps answered by a discrete first-order (no overshoot) and a
discrete oscillating (30 % overshoot) response, whose errors, overshoot, T2% and
saturation fractions are exact.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli import run_main
from nav_msgs.msg import Path as Path_

from twipr_bringup import review
from twipr_bringup.bag.reader import RUN_RECORD
from twipr_bringup.bag.run_info import to_record
from twipr_bringup.bag.writer import BagWriter
from twipr_bringup.metrics import METRIC_KEYS, PAPER_BAR
from twipr_bringup.review import cli as review_cli
from twipr_msgs_py import convert
from twipr_msgs_py import topics as tp
from twipr_msgs_py.cdr import serialize as serialize_message

TS_NS = 250_000  # current-loop period [ns]
N_LQR = 10
T_GOAL = 0.2  # [s] goal arrival (log time)
TAU = 0.4  # [s] position time constant
DURATION = 3.5  # [s]
PITCH_AMP = math.radians(2.5)  # [rad]
YAW_AMP = math.radians(0.2)  # [rad]
SUPPLY = 11.1  # [V]
LIMIT = 1.5  # [A]
WHEELS = [tp.LEFT_JOINT, tp.RIGHT_JOINT]
# setpoint steps per wheel: (time of the setpoint stamp [s], new value [A])
STEPS = {"left": [(1.0, 1.5), (1.1, 0.4), (1.3, 0.0)], "right": [(1.0, -0.8), (1.5, 0.0)]}
POLE = {"left": math.exp(-1.0), "right": -0.3}  # discrete response pole per wheel
V_SAT = {"left": (2.0, 140, SUPPLY), "right": (2.5, 70, -SUPPLY)}  # start [s], samples, V
SEEDS = {"robust": 4, "mo": 5}  # seeds named in the run context of the bags
VOLTAGES = "/motors/voltages"  # both motors' voltage commands (effort by wheel joint)
LEGACY_VOLTAGES = {"left": "/motors/left/voltage", "right": "/motors/right/voltage"}


def _x(t: np.ndarray, tau: float) -> np.ndarray:
    return np.where(t >= T_GOAL, 1.0 - np.exp(-(t - T_GOAL) / tau), 0.0)


def _bump(t: np.ndarray, amp: float, t0: float, length: float) -> np.ndarray:
    inside = (t >= t0) & (t <= t0 + length)
    return np.where(inside, amp * np.sin(2 * math.pi * (t - t0) / length), 0.0)


def _setpoint(side: str, t: float) -> float:
    value = 0.0
    for ts, v in STEPS[side]:
        if t >= ts - 1e-12:
            value = v
    return value


def write_bag(folder: Path, tau: float = TAU, pitch_amp: float = PITCH_AMP,
              currents: bool = True, design: str | None = "robust",
              duration: float = DURATION, plan: bool = True,
              legacy_voltages: bool = False) -> Path:
    """A bag of a synthetic 1 m run (see module docstring).

    With `plan`, the LQR's /plan acknowledges the goal one LQR tick after it was logged
    (stamp T_GOAL + 2.5 ms), and a 2.8° pitch wobble before the goal must not count.
    Voltages go on /motors/voltages (both wheels), or with `legacy_voltages` on one topic
    per motor, as bags recorded before that have them.
    """
    n_steps = round(duration / (TS_NS * 1e-9))
    k_lqr = np.arange(0, n_steps, N_LQR)
    t_lqr = k_lqr * TS_NS * 1e-9
    X = _x(t_lqr, tau)
    pitch = _bump(t_lqr, pitch_amp, T_GOAL, 2.0)
    if plan:
        pitch += _bump(t_lqr, math.radians(2.8), 0.0, 0.1)
    yaw = _bump(t_lqr, YAW_AMP, T_GOAL + 0.5, 1.0)
    with BagWriter(folder) as w:
        for spec in (tp.GROUND_TRUTH, tp.ODOM, tp.CURRENT_SETPOINTS, tp.GOAL_POSE, tp.CLOCK,
                     tp.MOTOR_CURRENTS, tp.PLAN):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        for name in LEGACY_VOLTAGES.values() if legacy_voltages else [VOLTAGES]:
            w.add_topic(name, tp.MOTOR_CURRENTS.type, [tp.MOTOR_CURRENTS.qos()])
        goal = convert.goal_pose(1.0, 0.0, 0.0, stamp_ns=0)  # header unstamped, like a user
        goal_written = False
        from rosgraph_msgs.msg import Clock

        i_meas = {"left": 0.0, "right": 0.0}
        sp_eff = {"left": 0.0, "right": 0.0}  # setpoint the PI uses at the current step
        sp_new = {"left": 0.0, "right": 0.0}
        v_count = {"left": 0, "right": 0}
        for k in range(n_steps):
            ns = k * TS_NS
            t = ns * 1e-9
            if not goal_written and t >= T_GOAL:
                w.write(tp.GOAL_POSE.name, serialize_message(goal), ns)
                goal_written = True
            if plan and k == round(T_GOAL / (TS_NS * 1e-9)) + N_LQR:
                path = Path_()
                path.header.stamp = convert.ns_to_stamp(ns)
                path.header.frame_id = "odom"
                path.poses = [convert.goal_pose(0.0, 0.0, 0.0, ns),
                              convert.goal_pose(1.0, 0.0, 0.0, ns)]
                w.write(tp.PLAN.name, serialize_message(path), ns)
            if currents:
                # the PI at step k uses the newest setpoint stamped before t_k
                sp_prev = dict(sp_eff)
                sp_eff = dict(sp_new)
                for side in ("left", "right"):
                    if k > 0:  # response to the setpoint used at the previous step
                        i_meas[side] = sp_prev[side] + (i_meas[side] - sp_prev[side]) * POLE[side]
                w.write(tp.MOTOR_CURRENTS.name, serialize_message(convert.joint_state(
                    ns, WHEELS, effort=[i_meas["left"], i_meas["right"]])), ns)
                v = {}
                for side in ("left", "right"):
                    t0, count, vsat = V_SAT[side]
                    at_limit = t >= t0 - 1e-12 and v_count[side] < count
                    v[side] = vsat if at_limit else 0.5 * vsat / SUPPLY
                    v_count[side] += at_limit
                if legacy_voltages:
                    for side, name in LEGACY_VOLTAGES.items():
                        w.write(name, serialize_message(convert.joint_state(
                            ns, [f"{side}_wheel_joint"], effort=[v[side]])), ns)
                else:
                    w.write(VOLTAGES, serialize_message(convert.joint_state(
                        ns, WHEELS, effort=[v["left"], v["right"]])), ns)
            if k % N_LQR == 0:
                j = k // N_LQR
                gt = convert.odometry(ns, X[j], 0.0, yaw[j], pitch[j], 0.0, 0.0, 0.0)
                est = convert.odometry(ns, X[j], 0.0, yaw[j], pitch[j] + math.radians(0.1),
                                       0.0, 0.0, 0.0)
                w.write(tp.GROUND_TRUTH.name, serialize_message(gt), ns)
                w.write(tp.ODOM.name, serialize_message(est), ns)
                c = Clock()
                c.clock = convert.ns_to_stamp(ns)
                w.write(tp.CLOCK.name, serialize_message(c), ns)
                sp_new = {s: _setpoint(s, t) for s in ("left", "right")}
                w.write(tp.CURRENT_SETPOINTS.name, serialize_message(convert.joint_state(
                    ns, WHEELS, effort=[sp_new["left"], sp_new["right"]])), ns)
        if design:
            w.records[RUN_RECORD] = to_record({"pi_design": design, "seed": SEEDS[design],
                                               "clock_mode": "lockstep"})
        w.close()
    return folder


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    a = write_bag(root / "run_robust")
    b = write_bag(root / "run_mo", tau=0.5, pitch_amp=math.radians(2.0), currents=False,
                  design="mo", duration=3.0, plan=False)
    return {"a": a, "b": b}


@pytest.fixture(scope="module")
def review_a(bags: dict[str, Path]) -> review.Review:
    return review.review_bag(bags["a"], SUPPLY, LIMIT)


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """twipr-review as a user runs it: a real process (its stderr, its exit code)."""
    return subprocess.run([sys.executable, "-m", "twipr_bringup.review.cli", *args],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


def review_main(*args: str) -> subprocess.CompletedProcess[str]:
    """twipr-review's main() in this process (tests/cli.py): the same parsing, output and
    exit code, without a second interpreter that imports everything again."""
    return run_main(review_cli.main, *args)


# -- Sec. 5 metrics ----------------------------------------------------------------------


def test_sec5_metrics_match_closed_form(review_a: review.Review) -> None:
    m = review_a.metrics
    assert set(METRIC_KEYS) <= set(m)
    # 2 cm reached τ·ln 50 = 1.5648 s after the motion start, i.e. at the first 2.5 ms
    # sample after it (626 ticks); counted from the plan's stamp one tick after the goal
    assert m["reach_time_s"] == pytest.approx(626 * 2.5e-3 - 2.5e-3, abs=1e-9)
    t_end = DURATION - 2.5e-3
    assert m["final_position_error_m"] == pytest.approx(math.exp(-(t_end - T_GOAL) / TAU),
                                                        rel=1e-6)
    assert m["pitch_max_deg"] == pytest.approx(2.5, abs=1e-9)  # the 2.8° before: not counted
    assert m["pitch_min_deg"] == pytest.approx(-2.5, abs=1e-9)
    assert m["yaw_max_deg"] == pytest.approx(0.2, abs=1e-9)
    assert m["yaw_min_deg"] == pytest.approx(-0.2, abs=1e-9)
    assert m["final_yaw_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["fallen"] is False
    # goal arrival from the /goal_pose log time (its header stamp is 0)
    assert review_a.run.goals[0].t_ns == round(T_GOAL * 1e9)
    assert review_a.run.goals[0].accepted_ns == round(T_GOAL * 1e9) + 2_500_000
    est = review_a.estimation
    assert est is not None
    assert est["pitch_rms_error_deg"] == pytest.approx(0.1, abs=1e-6)
    assert est["position_rms_error_m"] == pytest.approx(0.0, abs=1e-12)


def test_counts_and_bag_info(review_a: review.Review) -> None:
    info = review_a.run.info
    n = round(DURATION / 0.25e-3)
    assert info.counts[tp.MOTOR_CURRENTS.name] == n
    assert info.counts[VOLTAGES] == n
    assert info.counts[tp.GROUND_TRUTH.name] == n // N_LQR
    assert info.counts[tp.GOAL_POSE.name] == 1
    assert info.total_messages == 2 * n + 4 * (n // N_LQR) + 2  # incl. /clock, /plan
    assert info.design == "robust" and info.seed == 4  # from the twipr_run record
    assert info.label == "run_robust (robust, seed 4)"
    assert info.warnings == []


# -- current loops -----------------------------------------------------------------------


def test_current_tracking_error_closed_form(review_a: review.Review) -> None:
    n_valid = round(DURATION / 0.25e-3) - 1  # sample 0 has no setpoint yet
    for side in ("left", "right"):
        c = review_a.current_loop[side]
        p = POLE[side]
        prev, sq = 0.0, 0.0
        for _, v in STEPS[side]:  # each step leaves errors Δ·p^k, k = 0, 1, ...
            sq += (v - prev) ** 2 / (1.0 - p * p)
            prev = v
        assert c["tracking_rms_a"] == pytest.approx(math.sqrt(sq / n_valid), rel=1e-6)
        assert c["tracking_max_a"] == pytest.approx(max(abs(v) for _, v in STEPS[side][:1]),
                                                    rel=1e-9)
        assert c["steps"] == len(STEPS[side])


def test_current_step_overshoot_and_t2(review_a: review.Review) -> None:
    left = review_a.current_loop["left"]["largest_step"]
    assert left["from_a"] == 0.0 and left["to_a"] == 1.5
    assert left["t_s"] == pytest.approx(1.0 + 0.25e-3, abs=1e-12)  # acts one sample later
    assert left["overshoot_pct"] == pytest.approx(0.0, abs=1e-9)  # first order
    # 1 − e^{−k} enters the 2 % band at k = 4 samples = 1.0 ms (e^{−3} = 5 % is outside)
    assert left["t2_ms"] == pytest.approx(1.0, abs=1e-9)
    right = review_a.current_loop["right"]["largest_step"]
    assert right["to_a"] == -0.8
    assert right["overshoot_pct"] == pytest.approx(30.0, rel=1e-9)  # 1 − (−0.3)^k
    assert right["t2_ms"] == pytest.approx(1.0, abs=1e-9)  # 0.3^3 = 2.7 % > 2 % > 0.3^4
    assert review_a.current_loop["right"]["max_overshoot_pct"] == pytest.approx(30.0)
    assert review_a.current_loop["left"]["median_t2_ms"] == pytest.approx(1.0, abs=1e-9)


def test_step_response_closed_forms() -> None:
    t = np.arange(20) * 0.25e-3
    ov, t2 = review.step_response(t, 2.0 - 2.0 * np.exp(-t / 0.5e-3), 2.0)
    assert ov == 0.0
    # |e^{−t/τ}| ≤ 0.02 first at t ≥ τ·ln 50 = 1.956 ms -> the 2.0 ms sample
    assert t2 == pytest.approx(2.0e-3)
    ov, t2 = review.step_response(t[:3], np.array([0.0, 0.5, 0.8]), 1.0)
    assert ov == 0.0 and t2 is None  # never inside the band: not settled


def test_saturation_fractions(review_a: review.Review) -> None:
    n = round(DURATION / 0.25e-3)
    assert review_a.current_loop["left"]["voltage_saturation"] == pytest.approx(140 / n)
    assert review_a.current_loop["right"]["voltage_saturation"] == pytest.approx(70 / n)
    # left setpoint at the 1.5 A limit from 1.0 s to 1.1 s: 40 of 1400 LQR ticks
    assert review_a.current_loop["left"]["setpoint_saturation"] == pytest.approx(40 / (n // 10))
    assert review_a.current_loop["right"]["setpoint_saturation"] == 0.0


def test_progress_bar_only_on_a_terminal_and_never_under_json(monkeypatch) -> None:
    import io

    from twipr_bringup.progress import CountProgress, progress_enabled

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.delenv("TWIPR_PROGRESS", raising=False)
    assert progress_enabled(stream=Tty()) and not progress_enabled(stream=io.StringIO())
    assert not progress_enabled(quiet=True, stream=Tty())
    for stream, shown in ((Tty(), True), (io.StringIO(), False)):
        p = CountProgress("bag", stream=stream)
        for n in (100, 300, 500):
            p(n, 500)
        p.done()
        out = stream.getvalue()
        assert ("bag" in out) if shown else out == ""  # the bar clears itself when done
    monkeypatch.setenv("TWIPR_PROGRESS", "1")  # forced on, even into a pipe
    assert progress_enabled(stream=io.StringIO())

def test_cli_json_and_self_contained_html(bags: dict[str, Path], review_a: review.Review,
                                          tmp_path: Path) -> None:
    out = tmp_path / "rep"
    res = run_cli(str(bags["a"]), str(bags["b"]), "--out", str(out), "--json", "--quiet")
    assert res.returncode == 0, res.stderr
    assert "Deprecation" not in res.stderr and "sre_parse" not in res.stderr
    data = json.loads(res.stdout)
    assert list(data) == [str(bags["a"]), str(bags["b"])]
    for v in data.values():
        assert set(METRIC_KEYS) <= set(v)
    a = data[str(bags["a"])]
    for k in METRIC_KEYS:  # the CLI reports what the library computed
        assert a[k] == review_a.metrics[k]
    assert a["current_loop"]["left"]["largest_step"]["t2_ms"] == pytest.approx(1.0)
    b = data[str(bags["b"])]
    # no /plan: counted from the goal's log time; 0.5·ln 50 = 1.956 s -> tick 783
    assert b["reach_time_s"] == pytest.approx(783 * 2.5e-3, abs=1e-9)
    assert b["pitch_max_deg"] == pytest.approx(2.0, abs=1e-9)
    assert b["bag"]["design"] == "mo" and b["bag"]["seed"] == 5
    assert b["bag"]["run"]["clock_mode"] == "lockstep"
    assert any("current tracking" in w for w in b["bag"]["warnings"])
    # per-bag figures in subfolders, the overlay (Fig. 18-20) and one HTML report
    for name in ("tilt", "heading", "position", "current_left", "current_right", "voltages",
                 "current_steps", "robot_strip"):
        assert (out / "run_robust" / f"{name}.png").stat().st_size > 1000
    assert (out / "run_mo" / "tilt.png").is_file()
    assert not (out / "run_mo" / "voltages.png").exists()  # run_mo has no 4 kHz topics
    for name in ("compare_position", "compare_pitch", "compare_yaw"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "report.html").read_text()
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:)""", text, re.I)
    assert text.count('src="data:image/png;base64,') == len(list(out.rglob("*.png")))
    assert "run_robust (robust, seed 4)" in text and "run_mo (mo, seed 5)" in text  # overlay labels
    assert "/motors/currents" in text


def test_cli_text_default_out_dir(bags: dict[str, Path], tmp_path: Path,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    bag = tmp_path / "copy"
    shutil.copytree(bags["b"], bag)
    res = review_main(str(bag), "--quiet", "--no-figures")  # the figures: the lone run below
    assert res.returncode == 0, res.stderr
    assert "time to reach the goal [s]" in res.stdout and "pitch range [deg]" in res.stdout
    assert review_cli.default_out_dir([str(bag)]) == bag / "review"
    # a lone .mcap file (no folder context) -> ./review-<name>
    lone = tmp_path / "lone.mcap"
    shutil.copy(next(bag.glob("*.mcap")), lone)
    monkeypatch.chdir(tmp_path)
    res = review_main(str(lone), "--quiet")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "review-lone" / "report.html").is_file()


def test_truncated_bag_reviews_prefix(bags: dict[str, Path], tmp_path: Path) -> None:
    bag = tmp_path / "trunc"
    shutil.copytree(bags["a"], bag)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 6 // 10])
    res = review_main(str(bag), "--json", "--quiet", "--no-figures")
    assert res.returncode == 0, res.stderr
    assert "truncated" in res.stderr and "Traceback" not in res.stderr
    v = json.loads(res.stdout)[str(bag)]
    n = v["bag"]["counts"][tp.GROUND_TRUTH.name]
    assert 0 < n < round(DURATION / 2.5e-3)
    assert v["pitch_max_deg"] == pytest.approx(2.5, abs=1e-9)  # peak at 0.7 s is in the prefix


@pytest.mark.parametrize("kind", ["missing", "garbage", "empty_dir", "cut_header"])
def test_bad_input_exit_2_one_line(kind: str, bags: dict[str, Path], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    if kind == "missing":
        arg = tmp_path / "nope"
    elif kind == "garbage":
        arg = tmp_path / "x.mcap"
        arg.write_bytes(b"this is not an mcap file at all" * 10)
    elif kind == "empty_dir":
        arg = tmp_path / "empty"
        arg.mkdir()
    else:
        arg = tmp_path / "cut.mcap"
        arg.write_bytes(next(bags["a"].glob("*.mcap")).read_bytes()[:20])
    if kind == "garbage":  # as a user runs it: a real process
        res = run_cli(str(arg), "--quiet")
        code, err = res.returncode, res.stderr
    else:
        code = review_cli.main([str(arg), "--quiet"])
        err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twipr-review: error:"), err
    assert "Traceback" not in err


# -- a real closed-loop run (ROS-free runner) recorded as the graph would publish it ------


def test_review_of_runner_run_matches_live_metrics(tmp_path: Path) -> None:
    """The runner's run written as the graph publishes it (ground truth at 400 Hz, 4 kHz
    currents and voltages, setpoints stamped at their LQR tick, goal + /plan at t=0):
    review reports the metrics `twipr-simulate` computes, and its latency-model tracking
    error equals the one from the setpoints the PIs actually used."""
    from twipr_bringup.metrics import tracking_rms
    from twipr_bringup.offline.runner import ClosedLoop

    log = ClosedLoop(seed=3).run(goal=(1.0, 0.0, 0.0), duration=4.5)
    bag = tmp_path / "runner_bag"
    with BagWriter(bag) as w:
        for spec in (tp.GROUND_TRUTH, tp.ODOM, tp.CURRENT_SETPOINTS, tp.GOAL_POSE, tp.PLAN,
                     tp.MOTOR_CURRENTS):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        w.add_topic(VOLTAGES, tp.MOTOR_CURRENTS.type, [tp.MOTOR_CURRENTS.qos()])
        w.write(tp.GOAL_POSE.name, serialize_message(convert.goal_pose(*log.goal)), 0)
        path = Path_()
        path.poses = [convert.goal_pose(*log.goal, stamp_ns=0)]
        w.write(tp.PLAN.name, serialize_message(path), 0)
        fast_ns = [round(t * 1e9) for t in log.t_fast]
        for j, t in enumerate(log.t):
            ns = round(t * 1e9)
            s, e = log.state[j], log.estimate[j]
            w.write(tp.GROUND_TRUTH.name, serialize_message(convert.odometry(
                ns, s[8], s[9], s[2], s[1], s[3], s[4], s[5])), ns)
            w.write(tp.ODOM.name, serialize_message(convert.odometry(ns, *e)), ns)
            w.write(tp.CURRENT_SETPOINTS.name, serialize_message(convert.joint_state(
                ns, WHEELS, effort=log.setpoints[j])), ns)
            for k in range(j * N_LQR, min((j + 1) * N_LQR, len(fast_ns))):
                w.write(tp.MOTOR_CURRENTS.name, serialize_message(convert.joint_state(
                    fast_ns[k], WHEELS, effort=log.current_meas[k])), fast_ns[k])
                w.write(VOLTAGES, serialize_message(convert.joint_state(
                    fast_ns[k], WHEELS, effort=[log.voltage[k, 0], log.voltage[k, 1]])),
                    fast_ns[k])
        w.records[RUN_RECORD] = to_record({"pi_design": "robust", "seed": 3})
        w.close()
    r = review.review_bag(bag)
    live = log.metrics()
    print("\nrunner run reviewed:", {k: r.metrics[k] for k in METRIC_KEYS})
    for k in METRIC_KEYS:
        if isinstance(live[k], float):
            assert r.metrics[k] == pytest.approx(live[k], rel=1e-9, abs=1e-12), k
        else:
            assert r.metrics[k] == live[k], k
    assert (r.metrics["reach_time_s"] is not None
            and r.metrics["reach_time_s"] <= PAPER_BAR.reach_time_s)
    # setpoints the PIs used (runner) vs the latency model applied to the stamps (review);
    # the runner's first sample has a setpoint (0) before any LQR tick: skip it
    for side, col in (("left", 0), ("right", 1)):
        expect = tracking_rms(log.current_ref[1:, col], log.current_meas[1:, col])
        assert r.current_loop[side]["tracking_rms_a"] == pytest.approx(expect, rel=1e-12)
    print("current loop:", {s: {k: r.current_loop[s].get(k) for k in (
        "tracking_rms_a", "tracking_max_a", "steps", "voltage_saturation",
        "setpoint_saturation")} for s in ("left", "right")})
    assert r.estimation is not None and r.estimation["pitch_rms_error_deg"] < 0.5


def test_bags_with_one_voltage_topic_per_motor_review_alike(tmp_path: Path) -> None:
    """Bags recorded before /motors/voltages (one topic per motor) give the same figures."""
    new = review.review_bag(write_bag(tmp_path / "new", duration=1.2), SUPPLY, LIMIT)
    old = review.review_bag(write_bag(tmp_path / "old", duration=1.2, legacy_voltages=True),
                            SUPPLY, LIMIT)
    assert old.current_loop == new.current_loop and old.metrics == new.metrics
    for side in ("left", "right"):
        assert len(new.run.voltages[side]) == round(1.2 / 0.25e-3)
        assert np.array_equal(old.run.voltages[side].y, new.run.voltages[side].y)
        assert np.array_equal(old.run.voltages[side].t_ns, new.run.voltages[side].t_ns)
