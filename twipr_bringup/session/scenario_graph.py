"""`twipr-scenario --graph`: every run of a scenario through the real node graph.

One `GraphSession` per run (`twipr-bringup --clock lockstep --wait-for-goal --record`,
one bag per run); the goals go on /goal_pose when the graph's sim time reaches them, the
pushes are queued at the plant before sim time starts. The scenario itself and its
judgement are the ROS-free `twipr_bringup.offline.scenario`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from twipr_bringup.offline.scenario import (
    Goal,
    Push,
    Scenario,
    _lookup,
    _one_line,
)
from twipr_bringup.offline.scenario_run import RunResult
from twipr_bringup.session.graph_session import GraphSession
from twipr_bringup.tools.goal import GoalDeliveryError
from twipr_bringup.tools.push import PushError, PushRejectedError
from twipr_msgs_py.convert import goal_pose
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.health import OK, WARN

__all__ = ["run_graph"]


def _send_pushes(client: Any, pushes: Sequence[Push], timeout: float) -> None:
    """Queue every push at the plant as two /disturbance messages stamped with its sim
    times (force at t, zero at t + duration), before sim time starts, and wait until the
    plant has acknowledged each one on /diagnostics (as twipr-push does)."""
    deadline = time.monotonic() + timeout
    client.wait_for_plant(deadline)
    pending = []
    for p in pushes:
        pending += [(round(p.t * 1e9), p.force), (round((p.t + p.duration) * 1e9), 0.0)]
    acked: set[int] = set()
    while time.monotonic() < deadline:
        for n, (stamp, f) in enumerate(pending):
            if n not in acked:
                client.pub.publish(client._message(stamp, f))
        resend_at = min(deadline, time.monotonic() + 2.0)
        while time.monotonic() < resend_at and len(acked) < len(pending):
            client.executor.spin_once(timeout_sec=0.05)
            for n, (stamp, f) in enumerate(pending):
                v = client._verdict(stamp, f)
                if v is not None and v[0] >= WARN:
                    raise PushRejectedError(v[1])
                if v is not None and v[0] == OK:
                    acked.add(n)
        if len(acked) == len(pending):
            return
    raise PushError(f"the plant did not acknowledge the pushes within {timeout:g} s")


def _publish_goal(client: Any, g: Goal, timeout: float) -> float:
    """Publish goal `g` on /goal_pose at once (the subscribers matched for the first goal)
    and wait for the LQR's /plan ending there; returns the plan's stamp [s, sim time]."""
    n_before = len(client.plans)
    msg = goal_pose(*g.pose, stamp_ns=round(client.latest_sim_time() * 1e9), frame_id="odom")
    client.pub.publish(msg)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        client.executor.spin_once(timeout_sec=0.05)
        for t, n, x, y, _yaw in client.plans[n_before:]:
            if n and math.hypot(x - g.x, y - g.y) <= 0.01:
                return t
    raise GoalDeliveryError(f"goal at t = {g.t:g} s not acknowledged on /plan within "
                            f"{timeout:g} s")


def run_graph(sc: Scenario, out: Path, *, timeout: float = 600.0, composed: bool = False,
              say: Callable[[str], None] | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[RunResult]:
    """Every run of the scenario through the real node graph (`twipr-bringup --record`,
    one process per node or all in one with `composed`, lockstep), one bag per run under
    `out`. timeout: wall seconds to wait for each goal's sim time and the end;
    progress(done, total): after each run.

    Sim time starts with the first goal (--wait-for-goal; a first goal after t = 0 is
    preceded by a goal at the start pose). Later goals are sent on /goal_pose when the
    graph's sim time reaches their t, so each lands at the first LQR tick after its t
    that the client sees, not exactly at it (the runner takes it at its t). Pushes are
    queued at the plant before sim time starts, stamped with their sim times, so they act
    from exactly the steps they act from in the runner.
    """
    say = say or (lambda text: None)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out.mkdir(parents=True, exist_ok=True)
    params = out / "params.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": sc.config}},
                                     sort_keys=False), encoding="utf-8")
    yaw0 = float(_lookup(sc.config, "sim.initial_yaw") or 0.0)
    results = []
    last = sc.goals[-1]
    for i, (design, seed, _draw) in enumerate(sc.plan()):
        bag = out / f"run-{i:02d}-{design}-seed{seed}"
        args = ["--clock", "lockstep", "--wait-for-goal", "--params", str(params), "--pi",
                design, "--seed", str(seed), "--record", str(bag),
                *(["--composed"] if composed else [])]
        session = GraphSession(args, name="twipr_scenario", log=out / f"{bag.name}.log")
        say(" ".join(session.argv[2:]))
        client = session.start().client
        m = None
        fails: list[str] = []
        try:
            if sc.pushes:
                try:
                    _send_pushes(session.pusher(), sc.pushes, timeout=120.0)
                finally:
                    session.close_pusher()
            if sc.goals[0].t > 0.0:
                client.send(0.0, 0.0, yaw0, timeout=120.0)  # starts sim time, holds
            t_first = None
            for g in sc.goals:
                if t_first is None:  # waits until every graph node has matched /goal_pose
                    if g.t > 0.0:
                        client.spin_until_sim_time(g.t, timeout=timeout)
                    t_first = client.send(*g.pose, timeout=120.0).t_goal
                else:  # the graph runs on: publish the moment sim time reaches g.t
                    client.spin_until_sim_time(g.t, timeout=timeout)
                    _publish_goal(client, g, timeout=60.0)
            client.spin_until_sim_time(sc.duration, timeout=timeout)
            m = client.ground_truth.metrics(last.pose, t_first or 0.0)
        except (TwiprError, RuntimeError, ValueError) as exc:
            fails.append(f"graph run failed: {_one_line(exc)}")
        finally:
            rc = session.stop()
        if m is None and not fails:
            fails.append("no ground truth received")
        if m is not None:
            fails += sc.expect.failures(m)
        if rc != 0:
            fails.append(f"twipr-bringup exited with code {rc} (log {bag.name}.log)")
        results.append(RunResult(design, seed, {}, dict(m or _NO_METRICS), fails, str(bag)))
        if progress is not None:
            progress(len(results), len(sc.designs) * len(sc.seeds))
    return results


_NO_METRICS = {"reach_time_s": None, "final_position_error_m": math.nan,
               "final_yaw_error_deg": math.nan, "pitch_min_deg": math.nan,
               "pitch_max_deg": math.nan, "yaw_min_deg": math.nan, "yaw_max_deg": math.nan,
               "fallen": False}
