"""The graph split over hosts: node subsets, run config, network options, two namespaces.

The end-to-end test emulates two hosts with network namespaces joined by a veth pair
(REFERENCE §3b): the plant and the current PI on host A, the estimator, the LQR and the
recorder on host B, each started by its own `twipr-bringup --nodes ...`. It needs root for
`ip netns`; elsewhere it skips and says so. It builds and deletes its own namespaces and
uses only the two addresses of its own veth pair.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from cli import run_main
from domains import fresh_domain
from harness import FILE_ARGS, Harness
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException

from twipr_bringup.graph import NODES, RECORDER
from twipr_bringup.launch import bringup
from twipr_bringup.launch.netns import Host, cannot_build
from twipr_bringup.launch.netns import two_hosts as netns_hosts
from twipr_bringup.session.graph_session import GraphSession
from twipr_msgs_py import topics as tp
from twipr_msgs_py.cdr import leading_stamp_ns

pytestmark = pytest.mark.ros
SEED = 7
PERIODIC = {s.name: s.rate_hz for s in tp.TOPICS if s.rate_hz is not None}


# --- command line ---------------------------------------------------------------------

def run_bringup(*args: str) -> subprocess.CompletedProcess:
    """twipr-bringup's main() in this process, for runs that start nothing (--dry-run,
    --list-nodes, bad arguments)."""
    return run_main(bringup.main, *args)

def test_list_nodes_prints_the_graph_one_a_line():
    r = run_bringup("--list-nodes")
    assert r.returncode == 0
    assert r.stdout.split() == [*(n.name for n in NODES), RECORDER.name]


def test_nodes_subset_starts_only_those_and_expects_the_rest():
    r = run_bringup("--dry-run", "--nodes", "twipr_plant,twipr_current_pi",
                    "--expect", "twipr_recorder")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert [re.search(r"__node:=(\S+)", ln).group(1) for ln in lines] == [
        "twipr_plant", "twipr_current_pi"]
    # the plant waits for every node of the graph, wherever it runs, and the recorder
    assert ("-p expected_nodes:=[twipr_current_pi,twipr_estimator,twipr_lqr,"
            "twipr_recorder]") in lines[0]
    r = run_bringup("--dry-run", "--composed", "--nodes", "twipr_estimator,twipr_lqr")
    (line,) = r.stdout.strip().splitlines()
    assert '"nodes": ["twipr_estimator", "twipr_lqr"]' in line


@pytest.mark.parametrize(("args", "message"), [
    (["--nodes", "twipr_plant,twipr_pid"], "unknown node(s) twipr_pid"),
    (["--nodes", ""], "unknown node(s) (none)"),
    (["--expect", "twipr_lqr2"], "--expect: unknown node(s) twipr_lqr2"),
    (["--peer", "10.0.0.1;rm"], "is not an IP address or host name"),
])
def test_bad_host_options_fail_with_one_line(args, message):
    r = run_bringup("--dry-run", *args)
    assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_network_options_set_the_discovery_environment():
    env: dict[str, str] = {}
    bringup.network_env(None, [], env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}  # the user's own choice stays
    bringup.network_env(None, [], env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    env = {}
    bringup.network_env("subnet", ["10.1.2.3", "robot.local"], env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                   "ROS_STATIC_PEERS": "10.1.2.3;robot.local",
                   "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    env = {}
    bringup.network_env("localhost", ["10.1.2.3"], env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"


# --- run config: the host with the plant decides ----------------------------------------

def _node_pair(ctx: Context, mine: dict, theirs: dict):
    from twipr_control.current_pi_node import CurrentPiNode
    from twipr_sim.plant_node import PlantNode

    plant = PlantNode(context=ctx, cli_args=[*FILE_ARGS, "-p",
                                             f"run_config:='{json.dumps(theirs)}'"])
    pi = CurrentPiNode(context=ctx, cli_args=[*FILE_ARGS, "-p",
                                              f"run_config:='{json.dumps(mine)}'"])
    return plant, pi, Harness(ctx, [plant, pi])


def test_a_node_configured_like_the_plants_host_gets_ready(ctx: Context):
    cfg = {"clock_mode": "lockstep", "design": "robust", "seed": 3}
    plant, pi, h = _node_pair(ctx, cfg, cfg)
    h.pub(tp.CURRENT_SETPOINTS)  # standing in for the LQR
    assert h.spin_until(lambda: pi.ready_gate.ready, timeout=20.0)
    assert pi.run_config_ok and pi.refused is None
    pi.destroy_node()
    plant.destroy_node()


def test_a_node_configured_differently_refuses_to_start(ctx: Context):
    _plant, pi, h = _node_pair(ctx, {"clock_mode": "realtime", "design": "mo", "seed": 3},
                              {"clock_mode": "lockstep", "design": "mo", "seed": 3})
    h.pub(tp.CURRENT_SETPOINTS)
    try:
        h.spin_until(lambda: pi.refused is not None, timeout=20.0)
    except ExternalShutdownException:
        pass  # what a refusing node does: it shuts its context down
    assert pi.refused == ("configured differently from the plant's host: "
                          "clock_mode=realtime here, lockstep on the plant's host")
    assert not pi.ready_gate.ready and not ctx.ok()


# --- two hosts: network namespaces ------------------------------------------------------

@pytest.fixture
def two_hosts():
    reason = cannot_build()
    if reason:
        pytest.skip(f"{reason} (CI runs as root)")
    with netns_hosts() as hosts:
        yield hosts


def published(output: str) -> Counter:
    out: Counter = Counter()
    for m in re.finditer(r"\]: published: (.*)$", output, re.M):
        out.update({t: int(n) for t, n in (tok.rsplit("=", 1) for tok in m.group(1).split())})
    return out


GOAL_X = 0.4  # [m]


def _bringup(host: Host, env: dict[str, str], *args: str) -> GraphSession:
    """`twipr-bringup --network subnet --peer OTHER ARGS` on `host`, output collected."""
    return GraphSession(["--network", "subnet", "--peer", host.peer, *args],
                        prefix=host.argv(), env=env, capture=True, clients=False,
                        stop_timeout=60.0).start()


@pytest.mark.e2e
def test_the_graph_split_over_two_hosts_moves_as_on_one(two_hosts, tmp_path):
    # a 0.4 m move (half the sim time of the 1 m one): the point is the equality
    # with the runner and the complete bag, which any move shows
    from twipr_bringup.bag import BagReader
    from twipr_bringup.launch.bringup import RECORDER_LAG
    from twipr_bringup.offline.runner import ClosedLoop

    a, b = two_hosts
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()))
    bag = tmp_path / "bag"
    common = ["--wait-for-goal", "--seed", str(SEED)]
    # each host's nodes composed in one process (fewer processes to start on 2 cores)
    host_a = _bringup(a, env, "--composed", "--nodes", "twipr_plant,twipr_current_pi",
                      "--expect", RECORDER.name, *common)
    host_b = _bringup(b, env, "--composed", "--nodes", "twipr_estimator,twipr_lqr",
                      "--record", str(bag), *common)
    try:
        goal_env = b.env(env)
        r = subprocess.run(b.argv(sys.executable, "-m", "twipr_bringup.tools.goal",
                                  str(GOAL_X), "0.0",
                                  "--wait", "--json", "--timeout", "150"),
                           env=goal_env, capture_output=True, text=True, timeout=240)
        outputs = f"{r.stdout}{r.stderr}\n--- A ---\n{host_a.output}\n--- B ---\n" \
                  f"{host_b.output}"
        assert r.returncode == 0, outputs[-6000:]
        result = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1])
        assert result["arrived"]
        # the recorder's host first: sim time freezes as soon as its estimator and LQR stop
        # (lockstep), and its recorder, stopped last, takes everything still in flight
        rc_b, rc_a = host_b.stop(), host_a.stop()
    finally:
        host_a.kill()
        host_b.kill()
    assert rc_a == 0 and rc_b == 0, (host_a.output + host_b.output)[-6000:]
    for out in (host_a.output, host_b.output):
        assert "all 4 nodes ready" in out  # each host waited for the whole graph
    # the same trajectory as on one host: the graph in lockstep is the runner, bit for bit
    gt = [(m.log_time_ns, m.message) for m in
          BagReader(bag).messages([tp.GROUND_TRUTH.name], decode="mcap")]
    assert len(gt) > 400
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in gt])
    got = np.array([(m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x,
                     m.twist.twist.angular.y, m.twist.twist.angular.z) for _, m in gt])
    log = ClosedLoop(seed=SEED).run((GOAL_X, 0.0, 0.0), len(gt) * tp.LQR_PERIOD)
    assert np.array_equal(stamps, np.round(log.t * 1e9).astype(np.int64)[: len(gt)])
    np.testing.assert_array_equal(got, log.state[: len(gt)][:, [8, 9, 3, 4, 5]])
    # the bag on host B is complete: everything both hosts' nodes published
    stamps: dict[str, list[int]] = {}
    counts: Counter = Counter()
    for m in BagReader(bag).messages(decode="raw"):
        counts[m.topic] += 1
        if m.topic in PERIODIC:
            stamps.setdefault(m.topic, []).append(leading_stamp_ns(m.message))
    # every periodic topic is in the bag without a gap (a repeated stamp is a re-send)
    for topic, got in stamps.items():
        got = sorted(set(got))
        period = round(1e9 / PERIODIC[topic])
        assert all(b - a == period for a, b in itertools.pairwise(got)), topic
    sent = published(host_a.output) + published(host_b.output)  # the recorder's too
    sent[tp.GOAL_POSE.name] += (r.stdout + r.stderr).count("sending it again") + 1
    if counts[tp.CLOCK.name] == sent[tp.CLOCK.name] - 1:
        sent[tp.CLOCK.name] -= 1  # the plant's /clock = 0 announce before anyone matched
    # /diagnostics runs on the wall clock from each node's start, before the recorder on
    # the other host has matched it: those early arrays are volatile and not in the bag
    if counts[tp.GOAL_POSE.name] == sent[tp.GOAL_POSE.name] - 1:
        # volatile /goal_pose (as RViz's): sent before the recorder's reader had matched
        # twipr-goal's writer across the hosts (REFERENCE §10); /plan holds the goal
        sent[tp.GOAL_POSE.name] -= 1
        assert counts[tp.PLAN.name] >= 1
    diagnostics = sent.pop(tp.DIAGNOSTICS.name)
    assert counts[tp.DIAGNOSTICS.name] > 0 and diagnostics > 0  # bringup's own come on top
    # the periodic topics: complete (no gap, checked above) up to the plant's last step;
    # what the robot's host sent after the recorder's host stopped (the last LQR period,
    # lockstep re-sends of the last step while it waited for its own stop) may be missing
    m = re.search(r"final: ([0-9.]+) s of sim time", host_a.output)
    assert m, host_a.output[-3000:]
    last = round(float(m.group(1)) * 1e9)
    for topic, got in stamps.items():
        # by design at most the recorder lag (the plant never runs further ahead of what
        # the recorder has) plus one LQR period can be in flight when host B stops
        tail = round((RECORDER_LAG + tp.LQR_PERIOD) * 1e9)
        assert max(got) >= last - tail, (topic, max(got), last)
    short = {t: sent[t] - counts[t] for t in sent if sent[t] and t not in PERIODIC}
    off = {t: (n, 0) for t, n in short.items() if n != 0}
    assert not off, f"missing (count, allowed) per topic: {off}"
