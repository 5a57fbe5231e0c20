"""twipr-status: the graph's health from /diagnostics, against real nodes.

In-process, a real CurrentPiNode on a private Context reports OK, then WARN with the
reason once a malformed message was rejected; graph nodes that never report are STALE
rows. With nothing on the domain it exits 2, once and with --follow. (The command against
a whole running graph, with a stopped node, is in tests/e2e/test_faults.py.)
"""

from __future__ import annotations

import json
import time

import pytest
from domains import fresh_domain
from harness import FILE_ARGS
from rclpy.context import Context

from twipr_bringup.graph import NODES
from twipr_bringup.tools.status import SELF, StatusCollector, main
from twipr_msgs_py import convert
from twipr_msgs_py.health import OK, STALE, WARN
from twipr_msgs_py.topics import CURRENT_PI, MOTOR_CURRENTS

pytestmark = pytest.mark.ros


def test_a_real_node_is_reported_ok_then_warn_with_the_reason(ctx: Context) -> None:
    from twipr_control.current_pi_node import CurrentPiNode

    node = CurrentPiNode(context=ctx, cli_args=FILE_ARGS)
    col = StatusCollector(context=ctx, graph=[CURRENT_PI])
    col.executor.add_node(node)
    try:
        report = col.collect(window=2.0, timeout=10.0)
        assert report.nodes_heard == (CURRENT_PI,) and report.missing == ()
        row = next(s for s in report.statuses if s.name == f"{CURRENT_PI}: inputs")
        assert row.level == OK and row.hardware_id == CURRENT_PI
        assert report.exit_code == 0
        assert f"OK     {CURRENT_PI}: inputs" in report.table()
        # a malformed message: the node's next report is WARN, naming it
        pub = col.node.create_publisher(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name,
                                        MOTOR_CURRENTS.qos())
        pub.publish(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[float("nan"), 0.0]))
        end = time.monotonic() + 10.0
        while time.monotonic() < end and col.report().exit_code == 0:
            col.spin_once(0.05)
        report = col.report()
        row = next(s for s in report.statuses if s.name == f"{CURRENT_PI}: inputs")
        assert row.level == WARN and report.exit_code == 1
        assert f"1 rejected on {MOTOR_CURRENTS.name}" in row.message
        assert "non-finite current sample" in row.message
        table = report.table().splitlines()
        assert table[0].split() == ["LEVEL", "NAME", "MESSAGE"]
        assert any(ln.startswith(f"WARN   {CURRENT_PI}: inputs ") for ln in table)
        data = json.loads(report.as_json())
        assert data["level"] == "WARN" and data["exit_code"] == 1
        assert data["statuses"][0]["values"][f"{MOTOR_CURRENTS.name} rejected"] == "1"
        # the whole graph expected: the nodes never heard are STALE rows
        col.graph = tuple(n.name for n in NODES)
        report = col.report()
        stale = [s for s in report.statuses if s.level == STALE]
        assert {s.name for s in stale} == {f"{SELF}: {n.name}" for n in NODES
                                           if n.name != CURRENT_PI}
        assert set(report.missing) == {n.name for n in NODES} - {CURRENT_PI}
        # a node that reported every second and fell silent is STALE when following
        assert col.report(missing_after=0.0).missing[-1] == CURRENT_PI
    finally:
        col.destroy()
        node.destroy_node()


def test_nothing_heard_exits_2_once_and_following(capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))  # a domain nobody uses
    assert main(["--timeout", "1"]) == 2
    out = capsys.readouterr()
    assert "nothing heard on /diagnostics" in out.out and "ROS_DOMAIN_ID" in out.err
    assert main(["--follow", "--timeout", "1.2", "--json"]) == 2
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines and all(json.loads(ln)["exit_code"] == 2 for ln in lines)


def test_two_graphs_on_one_domain_are_told_apart_not_merged(ctx: Context) -> None:
    """Two current PIs of two runs (same name, as two graphs on one domain have): each
    row names its run, and an ERROR row lists both graphs."""
    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_msgs_py.health import ERROR

    runs = ("aaaaaaaaaaaa", "bbbbbbbbbbbb")
    nodes = [CurrentPiNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "run_config:='" + json.dumps(
        {"clock_mode": "lockstep", "design": "robust", "seed": 0, "run_id": run,
         "started_ns": i + 1}) + "'"]) for i, run in enumerate(runs)]
    col = StatusCollector(context=ctx, graph=[CURRENT_PI])
    for n in nodes:
        col.executor.add_node(n)
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(col.runs) < 2:
            col.spin_once(0.05)
        report = col.report()
        names = {s.name for s in report.statuses}
        for run in runs:
            assert f"{CURRENT_PI}: inputs [run {run}]" in names, names
        graphs = next(s for s in report.statuses if s.name == f"{SELF}: graphs")
        assert graphs.level == ERROR and report.exit_code == 1
        assert graphs.message.startswith("2 graphs on this ROS_DOMAIN_ID: run aaaaaaaaaaaa")
    finally:
        col.destroy()
        for n in nodes:
            n.destroy_node()
