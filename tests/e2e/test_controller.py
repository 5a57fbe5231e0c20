"""Your own controller in the graph: the example pole-placement controller, started with
the documented command (`twipr-bringup --replace twipr_lqr=MODULE:CLASS`), drives the
1 m move (`twipr-goal 1.0 0.0 --wait`), and the graph's ground truth times it as the
ROS-free runner does with the same controller object (the per-tick contract is the same
on both sides). One composed graph run."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from domains import fresh_domain

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

REPO = Path(__file__).resolve().parents[2]
TARGET = "examples.pole_placement:PolePlacement"


def test_example_controller_reaches_1m_through_the_graph():
    from examples.pole_placement import PolePlacement
    from twipr_bringup.offline.runner import ClosedLoop

    bindir = Path(sys.executable).parent
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    bringup = subprocess.Popen(
        [str(bindir / "twipr-bringup"), "--composed", "--wait-for-goal", "--replace",
         f"twipr_lqr={TARGET}"], cwd=REPO, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, process_group=0)
    try:
        goal = subprocess.run([str(bindir / "twipr-goal"), "1.0", "0.0", "--wait",
                               "--timeout", "240"], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=300)
    finally:
        os.killpg(bringup.pid, signal.SIGINT)
        log, _ = bringup.communicate(timeout=60)
    assert goal.returncode == 0, goal.stdout + goal.stderr + log
    assert bringup.returncode == 0, log
    truth = goal.stdout.split("from /ground_truth/odom")[1]
    reach = float(re.search(r"reach time\s+([0-9.]+) s", truth).group(1))
    alone = ClosedLoop(controller=PolePlacement).run(goal=(1.0, 0.0, 0.0), duration=6.0)
    assert round(alone.metrics()["reach_time_s"], 3) == reach
