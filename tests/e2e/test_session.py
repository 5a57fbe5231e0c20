"""GraphSession, the one way a process drives the live graph (the demo, `twipr-scenario
--graph`): bringup started in its own process group, goals, pushes and /twipr/reset
through its clients, a clean stop. Two composed graph runs."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest
from domains import fresh_domain

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

PUSHED = """\
name: pushed
description: a short move with a push on the way, through the graph
pi: robust
seeds: [0]
duration: 2.0
goals:
  - {t: 0.0, x: 0.3, y: 0.0, yaw: 0.0}
pushes:
  - {t: 1.0, force: 1.0, duration: 0.1}
expect:
  fallen: false
"""


def test_scenario_graph_run_goes_through_a_session(tmp_path, monkeypatch):
    from twipr_bringup.metrics import PAPER_BAR, lean_abs_max_deg
    from twipr_bringup.session import scenario_cli

    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    scenario = tmp_path / "pushed.yaml"
    scenario.write_text(textwrap.dedent(PUSHED), encoding="utf-8")
    out = tmp_path / "out"
    rc = scenario_cli.main([str(scenario), "--graph", "--composed", "--out", str(out)])
    report = json.loads((out / "results.json").read_text())
    logs = "".join(p.read_text(errors="replace")[-2000:] for p in out.glob("*.log"))
    assert rc == 0, (report["runs"], logs)
    (run,) = report["runs"]
    assert report["mode"] == "graph" and run["met"] and run["failures"] == []
    assert Path(run["bag"]).is_dir() and any(Path(run["bag"]).glob("*.mcap"))
    # the push reached the plant: a 0.3 m move alone leans less than the paper's 3 deg
    assert lean_abs_max_deg(run["metrics"]) > PAPER_BAR.pitch_abs_deg + 1.0


def test_session_goal_reset_and_clean_stop(tmp_path, monkeypatch):
    from twipr_bringup.session.graph_session import GraphSession

    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    log = tmp_path / "bringup.log"
    session = GraphSession(["--composed", "--clock", "lockstep", "--wait-for-goal"],
                           name="test_session", log=log)
    with session:
        ack = session.client.send(0.2, 0.0, 0.0, timeout=120.0)
        session.client.spin_until_sim_time(ack.t_goal + 0.5, timeout=120.0)
        code, message = session.reset(timeout=60.0)
        assert code == 0, (message, log.read_text(errors="replace")[-3000:])
        pid = session.proc.pid
    assert session.returncode == 0, log.read_text(errors="replace")[-3000:]
    assert session.proc.poll() == 0 and session.goal is None and session.context is None
    with pytest.raises(ProcessLookupError):  # nothing left in bringup's process group
        os.killpg(pid, 0)
    assert session.stop() == 0  # a second stop is harmless
