"""The operator tools as a new user meets them, without a graph: verdicts matched to the
right goal, waits that say what they wait for, exit codes and quiet pipes."""

from __future__ import annotations

import math
from typing import Any

from twipr_control.goals import goal_fields
from twipr_msgs_py.convert import goal_pose, pose_stamped_fields
from twipr_msgs_py.health import OK, WARN


def test_an_old_rejection_of_the_same_pose_is_not_taken_for_a_new_goal(ctx: Any) -> None:
    """After a fall the LQR rejected (0.5, 0); after twipr-reset the same pose is sent
    again. The LQR keeps publishing its last verdict: the new goal's client must not read
    the old WARN as its own rejection (it names the message by its stamp, too)."""
    from twipr_bringup.tools.goal import GoalClient

    client = GoalClient(context=ctx, name="test_goal_verdicts")
    try:
        old = goal_pose(0.5, 0.0, 0.0, stamp_ns=1_250_000_000, frame_id="odom")
        new = goal_pose(0.5, 0.0, 0.0, stamp_ns=4_000_000_000, frame_id="odom")
        old_fields = goal_fields(*pose_stamped_fields(old), stamp_ns=1_250_000_000)
        client.verdicts.append((WARN, "goal rejected: controller: disarmed", old_fields))
        assert client.rejection(new) is None
        assert client.rejection(old) == "goal rejected: controller: disarmed"
        # the new goal's own verdict, once the LQR published it
        new_fields = goal_fields(*pose_stamped_fields(new), stamp_ns=4_000_000_000)
        client.verdicts.append((OK, "goal accepted", {**new_fields, "goal readers": "x"}))
        assert client.readers(new) == {"x"} and client.readers(old) is None
    finally:
        client.destroy()


def test_goal_fields_name_the_stamp_when_given() -> None:
    f = goal_fields("odom", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), stamp_ns=7)
    assert f["goal stamp [ns]"] == "7"
    assert "goal stamp [ns]" not in goal_fields("odom", (1.0, 0.0, 0.0), (0, 0, 0, 1.0))
    assert math.isfinite(float(f["goal position.x"]))


def test_a_non_finite_goal_fails_at_once(capsys: Any) -> None:
    """`twipr-goal nan 0` fails on the command line, before it looks for a graph (it
    waited for the timeout before)."""
    from twipr_bringup.tools import goal

    for argv, why in ((["nan", "0"], "pose.position.x: not finite"),
                      (["1", "0", "inf", "--wait"], "not finite"),
                      (["1", "0", "--frame", "map"], "header.frame_id")):
        rc = goal.main([*argv, "--timeout", "2"])
        err = capsys.readouterr().err
        assert rc == 2 and why in err and "waiting" not in err, (argv, err)
    assert goal.check_goal(1.0, 2.0, 90.0) is None


def test_the_tools_say_at_once_what_they_wait_for(ctx: Any, capfd: Any) -> None:
    """With no graph on the domain each tool's first line says what it waits for, how
    long and on which domain; then it gives up with its own reason."""
    import os

    from twipr_bringup.tools import goal, push, reset, status

    domain = os.environ["ROS_DOMAIN_ID"]
    for tool, main, argv, code in (("twipr-goal", goal.main, ["1", "0", "--wait"], 3),
                                   ("twipr-status", status.main, [], 2),
                                   ("twipr-push", push.main, ["1"], 3),
                                   ("twipr-reset", reset.main, [], 3)):
        rc = main([*argv, "--timeout", "0.3"])  # (capfd: the EventsExecutor needs a real fd)
        # (Fast DDS may log a line of its own first)
        lines = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith(tool)]
        assert rc == code, (tool, lines)
        assert lines[0].startswith(f"{tool}: waiting up to 0.3 s for "), (tool, lines)
        assert f"(ROS_DOMAIN_ID={domain})" in lines[0] and len(lines) >= 2, (tool, lines)


PIPE_SCRIPT = """
from twipr_msgs_py.cli import quiet_cli

@quiet_cli
def main():
    for i in range(200000):
        print(f"line {i}")
    return 0

raise SystemExit(main())
"""


def test_a_reader_that_goes_away_ends_a_tool_quietly() -> None:
    """`twipr-goal ... | head`: no BrokenPipeError traceback, exit 141 as a shell tool."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", PIPE_SCRIPT], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline() == b"line 0\n"
    proc.stdout.close()  # as head does after its lines
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 141 and b"Traceback" not in err and b"Broken" not in err, err


NODES = {"twipr-plant", "twipr-estimator", "twipr-lqr", "twipr-current-pi", "twipr-viz"}


def test_every_command_line_tool_goes_through_quiet_cli() -> None:
    import importlib
    import re

    from conftest import REPO

    text = (REPO / "pyproject.toml").read_text()
    block = re.search(r"^\[project\.scripts\]\n(.*?)^\[", text, re.M | re.S).group(1)
    scripts = dict(re.findall(r'^(twipr-[a-z-]+) = "([^"]+)"', block, re.M))
    assert len(scripts) > 15
    bare = []
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        if name not in NODES and not getattr(getattr(importlib.import_module(module), func),
                                             "quiet_cli", False):
            bare.append(name)
    assert not bare, f"without quiet_cli (warnings, broken pipes): {bare}"


def test_twipr_goal_says_when_the_first_samples_after_the_goal_are_missing() -> None:
    from twipr_bringup.tools.goal import Trajectory, missed_start, topics_matched

    traj = Trajectory()
    for k in range(10):
        traj.append(1.43 + 0.0025 * k, 0.0, 0.0, 0.2, 0.0)
    assert abs(missed_start(traj, 1.0) - 0.43) < 1e-9
    assert missed_start(traj, 1.43) == 0.0 and missed_start(traj, 1.428) == 0.0
    assert missed_start(Trajectory(), 1.0) == 0.0
    # the goal is sent only once our readers matched every writer the graph shows
    assert topics_matched(1, 1) and topics_matched(0, 0) and not topics_matched(0, 1)


def test_twipr_goal_finds_the_samples_lost_on_the_way() -> None:
    """A stretch without samples after the goal is a gap (lockstep never skips a stamp);
    before the goal, repeats and the normal spacing are not."""
    from twipr_bringup.tools.goal import Trajectory, sample_gaps

    traj = Trajectory()
    stamps = [0.0025 * k for k in range(80)]
    stamps = stamps[:5] + stamps[8:] + [stamps[-1]]  # 2 lost before the goal, one repeat
    lost = stamps.index(0.0025 * 20)
    stamps = stamps[:lost] + stamps[lost + 24:]  # 24 lost after it
    for t in stamps:
        traj.append(t, 0.0, 0.0, 0.0, 0.0)
    gaps = sample_gaps(traj, t_from=0.04)
    assert len(gaps) == 1
    (a, b), = gaps
    assert abs(a - 0.0025 * 19) < 1e-12 and abs(b - 0.0025 * 44) < 1e-12
    assert len(sample_gaps(traj, t_from=0.0)) == 2
    assert sample_gaps(Trajectory(), 0.0) == []


def test_the_goal_client_waits_for_its_own_readers_too(ctx: Any) -> None:
    """With a writer of /ground_truth/odom in the graph, the client's inputs count as
    matched only once its own reader has matched it."""
    import rclpy

    from twipr_bringup.tools.goal import GoalClient
    from twipr_msgs_py.topics import GROUND_TRUTH

    client = GoalClient(context=ctx, name="test_goal_inputs")
    other = rclpy.create_node("test_truth_writer", context=ctx)
    try:
        assert client.inputs_matched()  # no writers: nothing to wait for
        other.create_publisher(GROUND_TRUTH.msg_class, GROUND_TRUTH.name, GROUND_TRUTH.qos())
        for _ in range(200):
            client.executor.spin_once(timeout_sec=0.05)
            if client.inputs_matched():
                break
        assert client.inputs_matched() and client.sub_truth.get_publisher_count() == 1
    finally:
        other.destroy_node()
        client.destroy()


def test_twipr_goal_measures_how_far_the_estimate_is_off_the_truth() -> None:
    """After a fall and a reset /odom was 16.9 cm and 20.5 deg off the truth while the
    tools said "arrived": twipr-goal --wait now measures the offset (and warns)."""
    from twipr_bringup.tools.goal import Trajectory, estimate_offset

    odom, truth = Trajectory(), Trajectory()
    for k in range(5):
        t = 0.0025 * k
        truth.append(t, 1.0, 0.0, 0.0, 0.0)
        odom.append(t, 1.0 + 0.169, 0.0, math.radians(20.5), 0.0)
    pos, yaw = estimate_offset(odom, truth)
    assert abs(pos - 0.169) < 1e-9 and abs(yaw - 20.5) < 1e-9
    truth.append(1.0, 5.0, 5.0, 0.0, 0.0)  # newer than the newest estimate: not compared
    assert estimate_offset(odom, truth)[0] == pos
    assert estimate_offset(Trajectory(), truth) is None


def test_every_parser_is_the_one_line_parser() -> None:
    """Every command-line tool builds its parser as `twipr_msgs_py.cli.OneLineParser`, so a
    bad argument is one line `PROG: error: ...` and exit 2 everywhere (a static scan: a
    plain argparse.ArgumentParser anywhere in the packages fails it)."""
    import ast

    from conftest import REPO

    plain = []
    files = [f for pkg in ("twipr_msgs_py", "twipr_sim", "twipr_estimation", "twipr_control",
                           "twipr_bringup", "examples") for f in (REPO / pkg).rglob("*.py")]
    assert len(files) > 50
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "ArgumentParser"):
                plain.append(f"{f.relative_to(REPO)}:{node.lineno}")
    assert not plain, f"plain argparse parsers: {plain}"
    from twipr_bringup.tools import goal

    code = run_cli_main(goal.main, "--no-such-option")
    assert code[0] == 2 and len(code[1].strip().splitlines()) == 1
    assert code[1].startswith("twipr-goal: error: "), code[1]


def run_cli_main(main: Any, *args: str) -> tuple[int, str]:
    from cli import run_main

    r = run_main(main, *args)
    return r.returncode, r.stderr
