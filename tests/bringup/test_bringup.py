"""twipr-bringup's supervision and command lines, twipr-goal's arrival rule, the demo's bar.

Real child processes (small `python -c` scripts) stand in for nodes here, so signals,
process groups and exit codes are the real thing; the ROS graph itself is exercised in
test_e2e_graph.py. Everything here takes a few seconds.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from cli import run_main

from twipr_bringup.launch import bringup
from twipr_bringup.launch.supervisor import (
    ProcessSpec,
    Supervisor,
    SupervisorError,
    pid_alive,
)
from twipr_bringup.metrics import PAPER_BAR, check_bar
from twipr_bringup.tools.goal import ArrivalTracker, Trajectory
from twipr_msgs_py.geometry import wrap_angle


def py(code: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(code)]


SLEEPER = py("""
    import sys, time
    print("hello from", sys.argv[0], flush=True)
    time.sleep(60)
""")


def wait_for(pred, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def run_supervisor(sup: Supervisor, stop_when=None, timeout: float = 20.0):
    """Start `sup`, request a stop once `stop_when()` holds (if given), return the result."""
    sup.start()
    if stop_when is not None:
        def stopper() -> None:
            wait_for(stop_when, timeout)
            sup.request_stop()
        threading.Thread(target=stopper, daemon=True).start()
    return sup.run()


# --- supervisor ---------------------------------------------------------------------------

def test_logs_are_prefixed_line_by_line_and_stop_on_request_is_clean():
    out = io.StringIO()
    lines: list[tuple[str, str]] = []
    script = py("""
        import sys, time
        print("line one", flush=True)
        print("line two", file=sys.stderr, flush=True)
        time.sleep(60)
    """)
    sup = Supervisor([ProcessSpec("alpha", script), ProcessSpec("beta", SLEEPER)], out=out,
                     on_line=lambda label, line: lines.append((label, line)))
    result = run_supervisor(sup, stop_when=lambda: len(lines) >= 3)
    text = out.getvalue()
    assert "[alpha-1] line one\n" in text
    assert "[alpha-1] line two\n" in text  # stderr too
    assert "[beta-2] hello from -c\n" in text
    assert result.clean and result.exit_code == 0
    assert result.died is None and result.killed == []
    assert set(result.exit_codes) == {"alpha-1", "beta-2"}
    assert not any(pid_alive(p) for p in sup.pids.values())


def _gated(tmp_path) -> list[str]:
    """A child that marks reaching its start gate (file `at_gate`) and passing it
    (`joined`): what a node does around rclpy.init."""
    return py(f"""
        import pathlib, time
        from twipr_msgs_py.start_gate import wait_for_start
        d = pathlib.Path({str(tmp_path)!r})
        (d / "at_gate").write_text("")
        wait_for_start()
        (d / "joined").write_text("")
        print("joined", flush=True)
        time.sleep(60)
    """)


def test_children_held_at_the_start_gate_go_on_at_start(tmp_path):
    out = io.StringIO()
    sup = Supervisor([ProcessSpec("node", _gated(tmp_path))], out=out)
    sup.prestart()
    try:
        assert wait_for(lambda: (tmp_path / "at_gate").exists())
        assert not (tmp_path / "joined").exists()  # it waits for bringup's word
        assert out.getvalue() == ""  # nothing said before the start
    except BaseException:
        sup.abort()
        raise
    lines: list[str] = []
    sup.on_line = lambda label, line: lines.append(line)
    result = run_supervisor(sup, stop_when=lambda: "joined" in lines)
    assert (tmp_path / "joined").exists() and result.clean, out.getvalue()
    assert "process started with pid" in out.getvalue()


def test_children_held_at_the_start_gate_never_go_on_after_an_abort(tmp_path):
    out = io.StringIO()
    sup = Supervisor([ProcessSpec("node", _gated(tmp_path))], out=out)
    sup.prestart()
    pid = sup.pids["node-1"]
    assert wait_for(lambda: (tmp_path / "at_gate").exists())
    sup.abort()
    assert not pid_alive(pid) and sup.pids == {}
    assert not (tmp_path / "joined").exists() and out.getvalue() == ""


def test_a_child_started_without_the_gate_does_not_wait(tmp_path, monkeypatch):
    monkeypatch.setenv("TWIPR_START_GATE", "stdin")  # inherited from a gated parent
    out = io.StringIO()
    lines: list[str] = []
    sup = Supervisor([ProcessSpec("node", _gated(tmp_path))], out=out,
                     on_line=lambda label, line: lines.append(line))
    result = run_supervisor(sup, stop_when=lambda: "joined" in lines)  # start(): no gate
    assert result.clean and (tmp_path / "joined").exists(), out.getvalue()


def test_a_dying_child_stops_the_others_and_is_named_with_its_exit_code():
    out = io.StringIO()
    dies = py("import time; time.sleep(0.5); raise SystemExit(7)")
    sup = Supervisor([ProcessSpec("plant", SLEEPER), ProcessSpec("lqr", dies)], out=out)
    result = run_supervisor(sup)
    assert result.died == "lqr-2" and result.died_code == 7
    assert not result.requested and result.exit_code == 1
    assert "exit code 7]: lqr-2" in out.getvalue()
    assert not pid_alive(sup.pids["plant-1"])


def test_escalation_sigint_then_sigterm_then_sigkill():
    out = io.StringIO()
    ignores_int = py("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("up", flush=True)
        time.sleep(60)
    """)
    ignores_both = py("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("up", flush=True)
        time.sleep(60)
    """)
    seen: list[str] = []
    sup = Supervisor([ProcessSpec("stubborn", ignores_int), ProcessSpec("deaf", ignores_both)],
                     out=out, sigint_timeout=0.3, sigterm_timeout=0.3,
                     on_line=lambda label, line: seen.append(label))
    result = run_supervisor(sup, stop_when=lambda: len(seen) >= 2)
    assert result.exit_codes["stubborn-1"] == -15  # SIGTERM did it
    assert result.exit_codes["deaf-2"] == -9  # only SIGKILL did
    assert result.killed == ["deaf-2"]
    assert result.requested and not result.clean and result.exit_code == 1


def test_stop_groups_in_order_and_whole_process_groups_are_signalled():
    out = io.StringIO()
    # group 0 takes 0.3 s to exit after SIGINT; group 1 says when its SIGINT came.
    slow = py("""
        import signal, subprocess, sys, time
        def bye(*_):
            time.sleep(0.3)
            print("group0 exits", flush=True)
            sys.exit(0)
        signal.signal(signal.SIGINT, bye)  # before announcing: the stop may follow at once
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        print("grandchild", child.pid, flush=True)
        time.sleep(60)
    """)
    late = py("""
        import signal, sys, time
        def bye(*_):
            print("group1 got SIGINT", flush=True)
            sys.exit(0)
        signal.signal(signal.SIGINT, bye)
        print("up", flush=True)
        time.sleep(60)
    """)
    lines: list[str] = []
    sup = Supervisor([ProcessSpec("recorder", late, stop_group=1),
                      ProcessSpec("plant", slow, stop_group=0)], out=out,
                     on_line=lambda label, line: lines.append(line))
    result = run_supervisor(sup, stop_when=lambda: len(lines) >= 2)
    assert result.clean, out.getvalue()
    assert lines.index("group0 exits") < lines.index("group1 got SIGINT")
    grandchild = int(next(ln.split()[1] for ln in lines if ln.startswith("grandchild")))
    assert wait_for(lambda: not pid_alive(grandchild), 30.0), "grandchild left behind"


def test_children_get_their_own_process_group():
    sup = Supervisor([ProcessSpec("a", SLEEPER)], out=io.StringIO())
    result = run_supervisor(sup, stop_when=lambda: True)
    assert result.clean
    pid = sup.pids["a-1"]
    assert pid != os.getpgrp()


def test_supervisor_rejects_bad_specs():
    with pytest.raises(SupervisorError, match="unique"):
        Supervisor([ProcessSpec("a", SLEEPER), ProcessSpec("a", SLEEPER)])
    with pytest.raises(SupervisorError, match="empty"):
        Supervisor([ProcessSpec("a", [])])
    with pytest.raises(SupervisorError, match="nothing"):
        Supervisor([])


def test_pid_alive():
    assert pid_alive(os.getpid())
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert not pid_alive(p.pid)


# --- bringup command lines ----------------------------------------------------------------

def run_bringup(*args: str) -> tuple[int, str, str]:
    """twipr-bringup's main() in this process: (exit code, stdout, stderr). Only for runs
    that start nothing (--dry-run, bad arguments)."""
    r = run_main(bringup.main, *args)
    return r.returncode, r.stdout, r.stderr

def dry_run(*args: str) -> list[str]:
    rc, out, err = run_bringup("--dry-run", *args)
    assert rc == 0, err
    return out.strip().splitlines()


def test_dry_run_one_process_per_node_with_params_file_and_overrides(tmp_path):
    lines = dry_run("--clock", "realtime", "--pi", "ga", "--seed", "5",
                    "--record", str(tmp_path / "bag"), "--wait-for-goal")
    assert len(lines) == 5  # recorder + 4 nodes
    assert f"-m twipr_bringup.rosbag.recorder_node {tmp_path / 'bag'}" in lines[0]
    names = [re.search(r"__node:=(\S+)", ln).group(1) for ln in lines[1:]]
    assert names == ["twipr_plant", "twipr_current_pi", "twipr_estimator", "twipr_lqr"]
    default = str(bringup.DEFAULT_PARAMS_FILE.resolve())
    for ln in lines[1:]:
        assert f"--ros-args --params-file {default} " in ln
        assert "-p seed:=5" in ln
    plant = lines[1]
    assert "-p clock_mode:=realtime" in plant and "-p wait_for_goal:=true" in plant
    assert ("-p expected_nodes:=[twipr_current_pi,twipr_estimator,twipr_lqr,"
            "twipr_recorder]") in plant
    assert "-p seed:=5 -p clock_mode:=realtime -p design:=ga" in lines[2]
    assert "-p design:=" not in lines[3] and "-p design:=" not in lines[4]
    # every node carries the run config the host with the plant publishes
    configs = [json.loads(re.search(r"-p run_config:='(\{.*?\})'", ln).group(1))
               for ln in lines[1:]]
    assert all(c == configs[0] for c in configs)
    assert {k: configs[0][k] for k in ("clock_mode", "design", "seed")} == {
        "clock_mode": "realtime", "design": "ga", "seed": 5}
    assert re.fullmatch(r"[0-9a-f]{12}", configs[0]["run_id"])  # the run, named


def test_dry_run_composed_is_one_process():
    lines = dry_run("--composed")
    assert len(lines) == 1 and "--composed-child" in lines[0]
    cfg = bringup.BringupConfig(composed=True)
    ov = bringup.build_overrides(cfg)
    assert ov["twipr_plant"]["clock_mode"] == "lockstep"
    assert ov["twipr_plant"]["wait_for_goal"] is False
    assert ov["twipr_plant"]["expected_nodes"] == [
        "twipr_current_pi", "twipr_estimator", "twipr_lqr"]
    assert "design" not in ov["twipr_current_pi"]  # params file decides


def test_format_param_is_what_rcl_parses():
    assert bringup.format_param('{"a": 1}') == """'{"a": 1}'"""  # quoted: not a mapping
    assert bringup.format_param("it's") == "'it''s'" and bringup.format_param("true") == "'true'"
    assert bringup.format_param("lockstep") == "lockstep"
    assert bringup.format_param(True) == "true"
    assert bringup.format_param(["a", "b"]) == "[a,b]"
    assert bringup.format_param(0.1) == "0.1"
    assert bringup.format_param(3) == "3"


def test_set_overrides_reach_every_node_and_are_checked_first():
    lines = dry_run("--set", "robot.payload_mass=0.25", "--set", "model.payload_mass=0.1")
    for ln in lines:
        assert "-p robot.payload_mass:=0.25 -p model.payload_mass:=0.1 " in ln
    for bad, why in (("robot.payload_mass=-1", "robot.payload_mass = -1.0 kg is out of"),
                     ("robot.nope=1", "unknown parameter(s) robot.nope"),
                     ("seed", "expected KEY=VALUE")):
        rc, _out, err = run_bringup("--dry-run", "--set", bad)
        assert rc == 2 and why in err and len(err.strip().splitlines()) == 1, err


def test_bad_arguments_fail_clearly(tmp_path):
    rc, _out, err = run_bringup("--dry-run", "--params", str(tmp_path / "missing.yaml"))
    assert rc == 2 and "parameter file not found" in err
    with pytest.raises(bringup.BringupError, match="clock"):
        bringup.BringupConfig(clock="fast")
    with pytest.raises(bringup.BringupError, match="pi"):
        bringup.BringupConfig(pi="pid")
    with pytest.raises(bringup.BringupError, match="real-time factor"):
        bringup.BringupConfig(clock="realtime", real_time_factor=0.0)
    with pytest.raises(bringup.BringupError, match="needs --clock realtime or freerun"):
        bringup.BringupConfig(real_time_factor=2.0)
    rc, _out, err = run_bringup("--dry-run", "--real-time-factor", "2")
    assert rc == 2 and "needs --clock realtime or freerun" in err


@pytest.mark.parametrize("clock", ["realtime", "freerun"])
def test_dry_run_paced_clock_modes_pass_the_pace_to_the_plant(clock):
    lines = dry_run("--clock", clock, "--real-time-factor", "0.5")
    plant = next(ln for ln in lines if "__node:=twipr_plant" in ln)
    assert f"-p clock_mode:={clock}" in plant and "-p real_time_factor:=0.5" in plant
    pis = [ln for ln in lines if "current_pi_node" in ln]
    assert len(pis) == 1 and f"-p clock_mode:={clock}" in pis[0]


# --- twipr-goal's arrival rule and the demo's bar ------------------------------------------

def test_arrival_needs_the_hold_inside_the_tolerance():
    tr = ArrivalTracker((1.0, 0.0, 0.0), t_goal=0.5, hold=0.5)

    def x_of(t: float) -> float:  # ramps in, at 1 m from 3.0 s, 2.1 cm off in [3.25, 3.3)
        if t < 3.0:
            return t / 3.0
        return 1.021 if 3.25 - 1e-9 <= t < 3.3 - 1e-9 else 1.0

    got = None
    for k in range(2001):
        t = k * 0.0025
        got = tr.update(t, x_of(t), 0.0, 0.0)
        if got is not None:
            assert t >= 3.8 - 1e-9  # 3.3 s + 0.5 s hold
            break
    assert got is not None
    assert math.isclose(got.t_enter, 3.3, abs_tol=1e-9)
    assert math.isclose(got.reach_time, 2.8, abs_tol=1e-9)


def test_arrival_checks_yaw_with_wrapping_and_ignores_samples_before_the_goal():
    tr = ArrivalTracker((0.0, 0.0, math.pi), t_goal=1.0, hold=0.1)
    assert tr.update(0.5, 0.0, 0.0, math.pi) is None  # before the goal: ignored
    assert tr.update(1.0, 0.0, 0.0, -math.pi + 0.01) is None  # 0.6 deg off: inside
    assert tr.update(1.1, 0.0, 0.0, -math.pi + 0.01) is not None
    tr2 = ArrivalTracker((0.0, 0.0, 0.0), t_goal=0.0, hold=0.1)
    for k in range(100):  # 2.5 deg off: never arrives
        assert tr2.update(k * 0.01, 0.0, 0.0, math.radians(2.5)) is None
    assert math.isclose(wrap_angle(3 * math.pi), math.pi)  # (−π, π]


def test_trajectory_metrics_use_samples_from_the_goal_on():
    tr = Trajectory()
    for k in range(601):  # at rest until the goal at 1 s, then 0.3 m/s up to 1 m
        t = k * 0.01
        tr.append(t, 0.0 if t < 1.0 else min(1.0, 0.3 * (t - 1.0)), 0.0, 0.0,
                  math.radians(10.0) if t < 1.0 else 0.0)
    m = tr.metrics((1.0, 0.0, 0.0), t_goal=1.0)
    # 2 cm short of 1 m after 0.98/0.3 = 3.267 s: first sample inside at 4.27 s
    assert math.isclose(m["reach_time_s"], 3.27, abs_tol=1e-9)
    assert m["pitch_max_deg"] == 0.0  # the 10° before the goal do not count
    assert tr.metrics((1.0, 0.0, 0.0), t_goal=9.0) is None


def test_paper_bar():
    good = {"reach_time_s": 3.55, "final_position_error_m": 0.004, "final_yaw_error_deg": 0.0,
            "pitch_min_deg": -2.9, "pitch_max_deg": 2.95, "yaw_min_deg": -0.1,
            "yaw_max_deg": 0.29, "fallen": False}
    assert check_bar(good) == []
    assert PAPER_BAR.reach_time_s == 3.6 and PAPER_BAR.pitch_abs_deg == 3.0
    assert len(check_bar(dict(good, reach_time_s=3.7))) == 1  # a regression to 3.7 s fails
    bad = dict(good, reach_time_s=None, pitch_min_deg=-3.2, yaw_max_deg=0.31)
    fails = check_bar(bad)
    assert len(fails) == 3
    assert any("pitch" in f for f in fails) and any("yaw" in f for f in fails)
    assert check_bar(dict(good, fallen=True))[0] == "the robot fell"
