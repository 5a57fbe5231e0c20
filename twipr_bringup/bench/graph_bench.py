"""twipr-bench's node-graph figures: spawning `twipr-bringup`, observing it without an
executor, lockstep (composed, one process per node, with the recorder, with --foxglove),
--clock realtime, two hosts, and the skeleton limit the graph is compared with.

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.bench.modes import GOAL, Domains, Mode, _log, _median, _ros_env_defaults
from twipr_bringup.graph import NODES
from twipr_bringup.session.graph_session import BRINGUP, GraphSession

__all__ = [
    "GraphRun",
    "Observer",
    "final_lines",
    "graph",
    "graph_layout",
    "lockstep_run",
    "pipelined_params",
    "published_counts",
    "realtime_run",
    "recorder_loss",
    "skeleton_figures",
    "two_hosts_figure",
]


_LIVE: set[GraphRun] = set()


@atexit.register
def _kill_leftovers() -> None:
    for run in list(_LIVE):
        run.kill()


# ---------------------------------------------------------------------------------------
# Observing a graph without an executor
# ---------------------------------------------------------------------------------------

class Observer:
    """An rclpy node on its own Context that sends the goal and samples /clock by polling.

    /clock: best-effort, depth 1, taken every poll (only the newest tick is kept), timed
    by the plant's source timestamp. /ground_truth/odom (optional): reliable, depth 1000,
    everything taken every poll (for the largest |pitch|). No executor, no callbacks.
    """

    def __init__(self, domain: int, ground_truth: bool = False) -> None:
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        from twipr_msgs_py.topics import CLOCK, GOAL_POSE, GROUND_TRUTH

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("twipr_bench", context=self.ctx,
                                      start_parameter_services=False)
        qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        self.clock = self.node.create_subscription(CLOCK.msg_class, CLOCK.name,
                                                   lambda _m: None, qos, raw=True)
        self.gt = None
        if ground_truth:
            self.gt = self.node.create_subscription(GROUND_TRUTH.msg_class, GROUND_TRUTH.name,
                                                    lambda _m: None, GROUND_TRUTH.qos(),
                                                    raw=True)
        self.goal_pub = self.node.create_publisher(GOAL_POSE.msg_class, GOAL_POSE.name,
                                                   GOAL_POSE.qos())
        self.goals_sent = 0
        self._sent_at = -math.inf
        self._listeners_since: float | None = None
        # ticks with stamp > 0: (perf_counter at the poll, source timestamp [ns], stamp [ns])
        self.first: tuple[float, int, int] | None = None
        self.last: tuple[float, int, int] | None = None
        self.max_abs_pitch = 0.0  # [rad]
        self.gt_samples = 0

    @staticmethod
    def _take(sub: Any) -> tuple[bytes, dict[str, Any]] | None:
        with sub.handle:
            return sub.handle.take_message(sub.msg_type, True)

    def poll(self) -> None:
        from twipr_msgs_py.cdr import leading_stamp_ns

        got = self._take(self.clock)
        if got is not None:
            data, info = got
            stamp = leading_stamp_ns(data)
            if stamp > 0:
                tick = (time.perf_counter(), int(info["source_timestamp"]), stamp)
                if self.first is None:
                    self.first = tick
                self.last = tick
        if self.gt is not None:
            from rclpy.serialization import deserialize_message

            from twipr_msgs_py.convert import odometry_values

            while (got := self._take(self.gt)) is not None:
                pitch = odometry_values(deserialize_message(got[0], self.gt.msg_type))[3]
                self.gt_samples += 1
                if not math.isfinite(pitch):
                    self.max_abs_pitch = math.inf
                else:
                    self.max_abs_pitch = max(self.max_abs_pitch, abs(pitch))

    def maybe_send_goal(self, listeners: int) -> None:
        """(Re-)send the goal until sim time moves, once `listeners` readers are matched
        (or at least one has been for 10 s): a goal sent before a volatile reader matched
        never reaches it."""
        if self.first is not None:
            return
        n = self.goal_pub.get_subscription_count()
        now = time.monotonic()
        if n == 0:
            self._listeners_since = None
            return
        if self._listeners_since is None:
            self._listeners_since = now
        if n < listeners and now - self._listeners_since < 10.0:
            return
        if now - self._sent_at > 5.0:
            if self.goals_sent == 0:
                time.sleep(0.3)  # let the reverse matches settle
            from twipr_msgs_py import convert

            self.goal_pub.publish(convert.goal_pose(*GOAL))
            self.goals_sent += 1
            self._sent_at = now

    def sim_s(self) -> float:
        return 0.0 if self.last is None else self.last[2] * 1e-9

    def rtf(self) -> float:
        """Sim s per wall s between the first and the last tick seen (plant's clock)."""
        if self.first is None or self.last is None or self.last[1] <= self.first[1]:
            return math.nan
        return (self.last[2] - self.first[2]) / (self.last[1] - self.first[1])

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self.ctx.try_shutdown()


_PUBLISHED = re.compile(r"\[(\w+)\]: published: (.*)$")
_FINAL = re.compile(r"\[(\w+)\]: final: (\d+) of (\d+) (.*)$")


class GraphRun:
    """One `twipr-bringup` (a `GraphSession`: its own process group, its output read as it
    comes, no clients) and the Observer on a Context of the bench's own."""

    def __init__(self, args: Sequence[str], domain: int, ground_truth: bool = False,
                 env: Mapping[str, str] | None = None) -> None:
        self.args = list(args)
        self.domain = domain
        _ros_env_defaults()
        self.session = GraphSession(self.args, domain=domain, capture=True, clients=False,
                                    env={**(env or {}), "PYTHONUNBUFFERED": "1"})
        self.session.start()
        assert self.session.proc is not None
        self.proc = self.session.proc
        self.t_start = self.session.t_start
        _LIVE.add(self)
        self.lines = self.session.lines
        self.obs: Observer | None = None
        try:
            self.obs = Observer(domain, ground_truth)
        except BaseException:
            self.kill()
            raise
        self.rc: int | None = None

    @property
    def output(self) -> str:
        return self.session.output

    def drive(self, until: Callable[[Observer], bool], listeners: int, timeout: float,
              poll: float = 0.02) -> bool:
        """Poll and send the goal until `until(observer)` or timeout; False if the graph
        died or the time ran out."""
        assert self.obs is not None
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                self.obs.poll()
                return until(self.obs)
            self.obs.poll()
            self.obs.maybe_send_goal(listeners)
            if until(self.obs):
                return True
            time.sleep(poll)
        return False

    def stop(self, timeout: float = 90.0) -> int | None:
        """SIGINT to bringup (it stops its nodes in order), SIGKILL if it hangs."""
        if self.obs is not None:
            self.obs.close()
        self.session.stop_timeout = timeout
        self.rc = self.session.stop()
        if self.rc in (None, -signal.SIGKILL):
            _log(f"twipr-bringup {' '.join(self.args)} did not stop: killed it")
        _LIVE.discard(self)
        return self.rc

    def kill(self) -> None:
        """SIGKILL whatever is left of this graph (bringup's and every node's group)."""
        if self.obs is not None:
            self.obs.close()
        self.session.kill()
        _LIVE.discard(self)

    def published(self) -> dict[str, int]:
        return published_counts(self.lines)

    def finals(self) -> dict[str, str]:
        return final_lines(self.lines)


def published_counts(lines: Sequence[str]) -> dict[str, int]:
    """Messages per topic the graph's nodes say they published (their shutdown lines
    ``[node]: published: /topic=N ...``), summed over nodes."""
    total: dict[str, int] = {}
    for line in lines:
        m = _PUBLISHED.search(line)
        if m:
            for tok in m.group(2).split():
                topic, _, n = tok.rpartition("=")
                if topic and n.isdigit():
                    total[topic] = total.get(topic, 0) + int(n)
    return total


def final_lines(lines: Sequence[str]) -> dict[str, str]:
    """node -> its ``final: N of M ...`` line (realtime/freerun late counts), if any."""
    return {m.group(1): f"{m.group(2)} of {m.group(3)} {m.group(4)}"
            for ln in lines if (m := _FINAL.search(ln))}


@contextlib.contextmanager
def graph(args: Sequence[str], domain: int, ground_truth: bool = False,
          env: Mapping[str, str] | None = None) -> Iterator[GraphRun]:
    """A running `twipr-bringup ARGS`, stopped (SIGINT, then SIGKILL) when the block ends."""
    run = GraphRun(args, domain, ground_truth, env)
    try:
        yield run
    finally:
        run.stop()


# ---------------------------------------------------------------------------------------
# Graph measurements
# ---------------------------------------------------------------------------------------

def _startup_timeout(sim: float) -> float:
    return 180.0 + 30.0 * sim  # generous: a loaded 2-core machine starts slowly


def lockstep_run(args: Sequence[str], sim: float, domain: int, listeners: int = 1,
                 env: Mapping[str, str] | None = None) -> tuple[float, GraphRun, dict[str, Any]]:
    """`twipr-bringup --wait-for-goal ARGS`, 1 m goal, until `sim` s of sim time:
    (real-time factor, the stopped run, details). `listeners`: readers of /goal_pose to
    wait for before the goal is sent (2 with the recorder)."""
    with graph(["--wait-for-goal", *args], domain, env=env) as run:
        ok = run.drive(lambda o: o.sim_s() >= sim, listeners, _startup_timeout(sim))
        obs = run.obs
        assert obs is not None
        rtf = obs.rtf()
        first = obs.first
        startup = (first[0] - run.t_start) if first else None
        sim_seen = ((obs.last[2] - first[2]) * 1e-9) if first and obs.last else 0.0
        goals = obs.goals_sent
    shutdown = [ln.split("] ", 1)[-1] for ln in run.lines if ln.startswith("[twipr-bringup]")
                and ("SIGTERM" in ln or "SIGKILL" in ln or "died" in ln)]
    det = {"sim_s": round(sim_seen, 4), "startup_s": startup, "goals_sent": goals,
           "reached": ok, "exit_code": run.rc, "stopped_cleanly": run.rc == 0,
           "shutdown": shutdown}
    if not ok:
        det["tail"] = run.output[-1500:]
    return rtf, run, det


def recorder_loss(run: GraphRun, bag: Path) -> dict[str, Any]:
    """Published (nodes' shutdown lines) minus recorded (bag), per topic."""
    from twipr_bringup.bag import BagReader
    from twipr_msgs_py.topics import CLOCK

    published = run.published()
    if not published:
        return {"lost": None, "error": "no 'published:' lines in the graph's output"}
    reader = BagReader(bag)
    in_bag = {name: t.message_count for name, t in reader.topics.items()}
    expected = dict(published)  # the recorder's own ready message: its published line
    notes = []
    clock_lost = expected.get(CLOCK.name, 0) - in_bag.get(CLOCK.name, 0)
    if clock_lost == 1:
        # the plant's /clock = 0 announce goes out when its publisher is created, before
        # any reader can have matched (volatile QoS): nobody receives it, not a loss
        zeros = sum(1 for m in reader.messages([CLOCK.name], decode="raw")
                    if bytes(m.message[4:12]) == b"\x00" * 8)
        if zeros == 1:
            expected[CLOCK.name] -= 1
            notes.append("/clock: the pre-start announce went out before the recorder "
                         "matched (volatile), not counted")
    diff = {t: expected[t] - in_bag.get(t, 0) for t in expected
            if expected[t] != in_bag.get(t, 0)}
    lost = sum(max(0, d) for d in diff.values())
    if diff:  # where the missing ones are: a topic that ends early lost its tail
        ends = [t.last_ns for t in reader.topics.values() if t.last_ns is not None]
        end = max(ends) if ends else 0
        short = {t: round((end - reader.topics[t].last_ns) * 1e-9, 4) for t in diff
                 if t in reader.topics and reader.topics[t].last_ns is not None
                 and end - reader.topics[t].last_ns > 10_000_000}
        if short:
            notes.append("topics ending before the bag does (sim s short: the missing "
                         f"messages are their tail, lost at shutdown): {short}")
    says = [ln.split("]: ", 1)[-1] for ln in run.lines
            if "[twipr_recorder]" in ln and " closed: " in ln]
    if says:
        notes.append("the recorder says: " + says[-1])
    return {"lost": lost, "published": sum(expected.values()),
            "recorded": sum(in_bag.get(t, 0) for t in expected), "differences": diff,
            "notes": notes}


def realtime_run(window: float, domain: int) -> dict[str, Any]:
    """`--clock realtime`, composed, 1 m goal: sim s per wall s over `window` wall s."""
    args = ["--composed", "--clock", "realtime", "--wait-for-goal"]
    help_text = _bringup_help()
    if "--real-time-factor" in help_text:
        args += ["--real-time-factor", "1"]
    started: list[float] = []

    def until(o: Observer) -> bool:
        if o.first is None:
            return False
        if not started:
            started.append(o.first[0])
        return time.perf_counter() - started[0] >= window

    with graph(args, domain, ground_truth=True) as run:
        ok = run.drive(until, 1, _startup_timeout(window) + window)
        obs = run.obs
        assert obs is not None
        rtf = obs.rtf()
        pitch = math.degrees(obs.max_abs_pitch) if obs.gt_samples else math.nan
        sim_seen = ((obs.last[2] - obs.first[2]) * 1e-9) if obs.first and obs.last else 0.0
        samples = obs.gt_samples
    return {"realtime_achieved_factor": rtf, "realtime_max_pitch_deg": pitch,
            "details": {"wall_window_s": window, "sim_s": round(sim_seen, 4),
                        "ground_truth_samples": samples, "args": args, "completed": ok,
                        "late_counts": run.finals(), "exit_code": run.rc}}


_HELP: list[str] = []


def _bringup_help() -> str:
    if not _HELP:
        r = subprocess.run([*BRINGUP, "--help"], capture_output=True, text=True, timeout=60)
        _HELP.append(r.stdout)
    return _HELP[0]


# ---------------------------------------------------------------------------------------
# The skeleton limit
# ---------------------------------------------------------------------------------------

_DELAY = ("robot", "current_loop_delay_samples")  # the key in the params file


def _params_file() -> Path:
    from twipr_bringup.graph import DEFAULT_PARAMS_FILE

    return Path(DEFAULT_PARAMS_FILE)


def graph_layout() -> dict[str, Any]:
    """How the graph's current loops are laid out today (for the matching skeleton row):
    PI nodes, and whether the default current-loop delay (robot.current_loop_delay_samples
    in the params file) is one sample or more, which lets the graph pipeline."""
    n_pi = sum(1 for n in NODES if "current_pi" in n.module) or 2
    delay = _file_delay(_shared_params())
    return {"pis": 1 if n_pi == 1 else 2, "pipelined": bool(delay is not None and delay >= 1),
            "current_loop_delay_samples": delay,
            "current_pi_nodes": [n.name for n in NODES if "current_pi" in n.module]}


def pipelined_params(folder: Path) -> Path | None:
    """A copy of the default params file with current_loop_delay_samples = 1 (None if
    the file has no such parameter)."""
    import yaml

    from twipr_msgs_py.params.file import read_params_file
    from twipr_msgs_py.params.overrides import apply_sets

    shared = _shared_params()
    if _file_delay(shared) is None:
        return None
    out = folder / "params_delay_1.yaml"
    doc = read_params_file(_params_file(), raw=True)  # typed as the nodes read it
    doc["/**"]["ros__parameters"] = apply_sets(shared, [".".join(_DELAY) + "=1.0"])
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def _shared_params() -> dict[str, Any]:
    """The default params file's shared (`/**`) parameters, nested."""
    from twipr_msgs_py.params.file import read_params_file

    return read_params_file(_params_file())


def _file_delay(shared: Mapping[str, Any]) -> float | None:
    """robot.current_loop_delay_samples as the params file sets it (None: not set)."""
    value = (shared.get(_DELAY[0]) or {}).get(_DELAY[1])
    return None if value is None else float(value)


def skeleton_figures(mode: Mode, domains: Domains, layout: Mapping[str, Any]
                     ) -> tuple[dict[str, float], dict[str, Any]]:
    from twipr_bringup.bench import skeleton as sk

    variants = list(sk.VARIANTS)
    if not mode.skeleton_all:
        want = {("one", 2, False), ("processes", 2, False),
                ("one", layout["pis"], layout["pipelined"]),
                ("processes", layout["pis"], layout["pipelined"])}
        variants = [v for v in variants if v in want]
    figs: dict[str, float] = {}
    det: dict[str, Any] = {"sim_s": mode.skeleton_sim}
    for lay, pis, pipe in variants:
        name = sk.variant_name(lay, pis, pipe)
        key_row = (pis == 2 and not pipe) or (pis == layout["pis"] and (
            pipe == layout["pipelined"] or mode.pipelined_run))
        n = mode.skeleton_repeats if key_row else 1
        runs = []
        for _ in range(n):
            r = sk.measure(lay, pis, pipe, mode.skeleton_sim, domains.next())
            runs.append(r["rtf"])
            if r.get("stalls"):
                det.setdefault("stalls", {})[name] = det.get("stalls", {}).get(name, 0) \
                    + r["stalls"]
        figs[name] = _median(runs)
        if n > 1:
            det.setdefault("runs", {})[name] = runs
        _log(f"skeleton {name}: {figs[name]:.2f}x")
    return figs, det


_FINAL_RTF = re.compile(r"\[twipr_plant\]: final: ([0-9.]+) s of sim time in ([0-9.]+) s "
                        r"of wall time")


def two_hosts_figure(figs: dict[str, Any], det: dict[str, Any], how: dict[str, str],
                     notes: list[str], domain: int) -> None:
    """Lockstep over two emulated hosts: plant and current PI in one network namespace,
    estimator and LQR in the other (UDP over a veth pair), the 1 m goal; the plant's own
    closing line gives sim s per wall s. Needs root; otherwise a note says why not."""
    from twipr_bringup.launch.netns import cannot_build, two_hosts

    reason = cannot_build()
    if reason:
        notes.append(f"no two-host row: {reason}")
        return
    env = {"ROS_DOMAIN_ID": str(domain)}
    with two_hosts() as (a, b):
        hosts = [GraphSession(["--network", "subnet", "--peer", h.peer, "--nodes", nodes,
                               "--wait-for-goal"], prefix=h.argv(), env=env, capture=True,
                              clients=False, stop_timeout=60.0)
                 for h, nodes in ((a, "twipr_plant,twipr_current_pi"),
                                  (b, "twipr_estimator,twipr_lqr"))]
        try:
            for host in hosts:
                host.start()
            r = subprocess.run(b.argv(sys.executable, "-m", "twipr_bringup.tools.goal",
                                      "1.0", "0.0",
                                      "--wait", "--timeout", "150"),
                               env=b.env(dict(os.environ, **env)),
                               capture_output=True, text=True, timeout=240)
            for host in hosts:
                host.stop()
        finally:
            for host in hosts:
                host.kill()
    host_a = hosts[0]
    m = _FINAL_RTF.search(host_a.output)
    if r.returncode != 0 or m is None:
        raise RuntimeError(f"two-host run failed (twipr-goal exit {r.returncode}): "
                           f"{r.stderr[-400:]}\n--- host A ---\n{host_a.output[-800:]}"
                           f"\n--- host B ---\n{hosts[1].output[-800:]}")
    figs["rtf_graph_two_hosts"] = float(m.group(1)) / float(m.group(2))
    how["rtf_graph_two_hosts"] = ("plant + PI | estimator + LQR over a veth pair, 1 m goal, "
                                  "from the goal to the stop")
    det["rtf_graph_two_hosts"] = {"sim_s": float(m.group(1)), "wall_s": float(m.group(2))}
    _log(f"two hosts: {figs['rtf_graph_two_hosts']:.3f}x")
