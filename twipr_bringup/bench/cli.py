"""`twipr-bench [--quick] [--json] [--out FILE]`: the project's speed figures, in one run.

Design notes: docs/internals.md (twipr_bringup.bench.cli).
"""

from __future__ import annotations

import atexit
import contextlib
import datetime as _dt
import json
import math
import os
import platform
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twipr_bringup.graph import NODES, RECORDER
from twipr_bringup.launch.supervisor import LineCollector
from twipr_bringup.metrics import FALL_PITCH_DEG  # the crash angle [deg]
from twipr_bringup.processes import signal_group, start_group
from twipr_bringup.progress import progress_bar, write_line
from twipr_msgs_py.cli import OneLineParser, quiet_cli

__all__ = [
    "FIGURE_KEYS",
    "FULL",
    "QUICK",
    "TARGETS",
    "Domains",
    "GraphRun",
    "Mode",
    "build_report",
    "format_table",
    "lockstep_run",
    "main",
    "measure_all",
    "published_counts",
    "write_review_bag",
]

FIGURE_KEYS = (
    "rtf_graph_composed", "rtf_graph_processes", "rtf_graph_composed_recording",
    "rtf_runner_single", "rtf_runner_batch", "rtf_baseline_solve_ivp",
    "realtime_achieved_factor", "realtime_max_pitch_deg", "recorder_lost",
    "review_60s_bag_s", "skeleton", "rtf_graph_processes_vs_skeleton",
    "rtf_graph_composed_foxglove",
)
GOAL = (1.0, 0.0, 0.0)  # the paper's 1 m move
DOMAIN_RANGE = (120, 200)  # ROS_DOMAIN_IDs the bench picks from when none is set


@dataclass(frozen=True)
class Mode:
    """How long and how often each figure is measured."""

    quick: bool
    graph_sim: float  # [s] sim time per lockstep graph run
    repeats: int  # graph runs per layout (median reported)
    realtime_window: float  # [s] wall window of the realtime run
    runner_sim: float  # [s] sim time of one runner run
    runner_repeats: int  # best of
    batch_runs: int
    batch_sim: float  # [s] per batch run
    baseline_sim: float  # [s] sim time of the solve_ivp baseline
    review_bag_s: float  # [s] length of the bag reviewed (scaled to 60 s if shorter)
    review_run_sim: float  # [s] of a real ClosedLoop run in that bag (the rest repeats)
    skeleton_sim: float  # [s] per skeleton run
    skeleton_all: bool  # all eight variants (else the 2-PI rows and the graph's layout)
    skeleton_repeats: int
    pipelined_run: bool = False  # also one process per node with a 1-sample PI delay


QUICK = Mode(quick=True, graph_sim=2.0, repeats=1, realtime_window=5.0, runner_sim=2.0,
             runner_repeats=1, batch_runs=20, batch_sim=2.0,
             baseline_sim=0.5, review_bag_s=60.0, review_run_sim=5.0, skeleton_sim=1.0,
             skeleton_all=False, skeleton_repeats=1, pipelined_run=False)
FULL = Mode(quick=False, graph_sim=5.0, repeats=3, realtime_window=15.0, runner_sim=5.0,
            runner_repeats=3, batch_runs=200, batch_sim=5.0,
            baseline_sim=2.0, review_bag_s=60.0, review_run_sim=60.0, skeleton_sim=2.0,
            skeleton_all=True, skeleton_repeats=3, pipelined_run=True)


# ---------------------------------------------------------------------------------------
# Targets and the report (pure functions: tested without running anything)
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Target:
    name: str
    text: str
    check: Callable[[Mapping[str, Any]], bool | None]


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def _ge(key: str, bound: float) -> Callable[[Mapping[str, Any]], bool | None]:
    def check(f: Mapping[str, Any]) -> bool | None:
        v = _num(f.get(key))
        return None if v is None else v >= bound
    return check


def _processes_check(f: Mapping[str, Any]) -> bool | None:
    v, frac = _num(f.get("rtf_graph_processes")), _num(f.get("rtf_graph_processes_vs_skeleton"))
    if v is None:
        return None
    return v >= 1.0 or (frac is not None and frac >= 0.85)


def _baseline_check(f: Mapping[str, Any]) -> bool | None:
    r, b = _num(f.get("rtf_runner_single")), _num(f.get("rtf_baseline_solve_ivp"))
    return None if r is None or b is None or b <= 0 else r >= 20.0 * b


def _recorder_check(f: Mapping[str, Any]) -> bool | None:
    v = _num(f.get("recorder_lost"))
    return None if v is None else v == 0


def _foxglove_check(f: Mapping[str, Any]) -> bool | None:
    v, base = _num(f.get("rtf_graph_composed_foxglove")), _num(f.get("rtf_graph_composed"))
    return None if v is None or not base else v >= 0.9 * base


def _stays_up_check(f: Mapping[str, Any]) -> bool | None:
    v = _num(f.get("realtime_max_pitch_deg"))
    return None if v is None else v < FALL_PITCH_DEG


TARGETS: tuple[Target, ...] = (
    Target("composed_lockstep", "rtf_graph_composed >= 3", _ge("rtf_graph_composed", 3.0)),
    Target("composed_recording", "rtf_graph_composed_recording >= 2",
           _ge("rtf_graph_composed_recording", 2.0)),
    Target("processes_lockstep", "rtf_graph_processes >= 1, or >= 0.85 of the skeleton "
           "limit", _processes_check),
    Target("runner_single", "rtf_runner_single >= 200", _ge("rtf_runner_single", 200.0)),
    Target("runner_vs_baseline", "rtf_runner_single >= 20 x rtf_baseline_solve_ivp",
           _baseline_check),
    Target("runner_batch", "rtf_runner_batch >= 400", _ge("rtf_runner_batch", 400.0)),
    Target("recorder", "recorder_lost == 0", _recorder_check),
    Target("foxglove_cost", "rtf_graph_composed_foxglove >= 0.9 x rtf_graph_composed",
           _foxglove_check),
    Target("realtime", "realtime_achieved_factor >= 0.95",
           _ge("realtime_achieved_factor", 0.95)),
    Target("realtime_stays_up", f"realtime_max_pitch_deg < {FALL_PITCH_DEG:g} (not fallen)",
           _stays_up_check),
)


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, tuples -> lists, recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def build_report(figures: Mapping[str, Any], *, quick: bool, machine: Mapping[str, Any],
                 date: str, details: Mapping[str, Any] | None = None,
                 notes: Sequence[str] = (), errors: Mapping[str, str] | None = None,
                 wall_s: float | None = None, measured_as: Mapping[str, str] | None = None
                 ) -> dict[str, Any]:
    """The JSON object of `twipr-bench --json` from measured figures (missing ones: null)."""
    figs = {k: figures.get(k) for k in FIGURE_KEYS}
    figs.update({k: v for k, v in figures.items() if k not in figs})
    report: dict[str, Any] = {**figs, "machine": dict(machine), "date": date, "quick": quick}
    report["targets"] = {t.name: t.text for t in TARGETS}
    report["met"] = {t.name: t.check(figs) for t in TARGETS}
    report["measured_as"] = dict(measured_as or {})
    report["details"] = dict(details or {})
    report["notes"] = list(notes)
    report["errors"] = dict(errors or {})
    if wall_s is not None:
        report["bench_wall_s"] = wall_s
    return _clean(report)


_ROWS = (  # (key, label, unit, target text)
    ("rtf_graph_composed", "graph lockstep, composed", "x", ">= 3x", "composed_lockstep"),
    ("rtf_graph_processes", "graph lockstep, one process per node", "x",
     ">= 1x or >= 85 % of skeleton", "processes_lockstep"),
    ("rtf_graph_processes_vs_skeleton", "  ... as a fraction of the skeleton limit", "",
     "", None),
    ("rtf_graph_processes_pipelined", "  ... with a 1-sample PI delay (pipelined)", "x", "",
     None),
    ("rtf_graph_processes_pipelined_vs_skeleton", "  ... as a fraction of its skeleton", "",
     "", None),
    ("rtf_graph_composed_recording", "graph lockstep, composed + recorder", "x", ">= 2x",
     "composed_recording"),
    ("rtf_graph_composed_foxglove", "graph lockstep, composed + --foxglove", "x",
     ">= 90 % of composed", "foxglove_cost"),
    ("rtf_graph_two_hosts", "graph lockstep over two hosts (network namespaces)", "x", "",
     None),
    ("recorder_lost", "recorder: messages lost", "", "0", "recorder"),
    ("realtime_achieved_factor", "--clock realtime, composed: sim s / wall s", "x",
     ">= 0.95x", "realtime"),
    ("realtime_max_pitch_deg", "  ... max |pitch| (robot stays up)", " deg",
     f"< {FALL_PITCH_DEG:g} deg", "realtime_stays_up"),
    ("rtf_runner_single", "ROS-free runner, one run", "x", ">= 200x", "runner_single"),
    ("rtf_baseline_solve_ivp", "plain solve_ivp baseline", "x", "runner >= 20x this",
     "runner_vs_baseline"),
    ("rtf_runner_batch", "Monte Carlo batch, aggregate", "x", ">= 400x", "runner_batch"),
    ("review_60s_bag_s", "twipr-review of a 60 s bag", " s wall", "", None),
    ("sweep_local_runs_per_s", "sweep (twipr-scenario --runs), local processes", " runs/s",
     "", None),
    ("sweep_cluster_runs_per_s", "  ... on a two-worker Dask cluster (127.0.0.1)", " runs/s",
     "", None),
)


def _fmt(v: Any, unit: str) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        digits = 3 if abs(v) < 10 else 1
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def figures_line(figs: Mapping[str, Any], unit: str) -> str:
    """`name value, ...` with each value rounded as in the table (not 52.94984233541164)."""
    return ", ".join(f"{k} {_fmt(v, unit)}" for k, v in figs.items())


def format_table(report: Mapping[str, Any]) -> str:
    """The readable table printed without --json."""
    m = report.get("machine", {})
    lines = [f"twipr-bench{' --quick' if report.get('quick') else ''}  {report.get('date')}",
             f"machine: {m.get('cpu')}, {m.get('cores')} cores, Python {m.get('python')}, "
             f"load average at start {m.get('load_average')}", ""]
    head = ("figure", "value", "target", "met", "measured as")
    rows = []
    met = report.get("met", {})
    how = report.get("measured_as", {})
    for key, label, unit, target, tname in _ROWS:
        ok = met.get(tname) if tname else None
        flag = "" if tname is None else ("met" if ok else ("NOT met" if ok is False else "n/a"))
        rows.append((label, _fmt(report.get(key), unit), target, flag, how.get(key, "")))
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    for r in (head, *rows):
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    sk = report.get("skeleton") or {}
    if sk:
        lines += ["", "skeleton limit (plant -> PIs -> plant, raw CDR, EventsExecutor, "
                  "no compute), real-time factor:"]
        lines += [f"  {name:32s} {_fmt(v, 'x')}" for name, v in sk.items()]
    if report.get("notes"):
        lines += ["", "notes:"] + [f"  - {n}" for n in report["notes"]]
    if report.get("errors"):
        lines += ["", "errors:"] + [f"  - {k}: {v}" for k, v in report["errors"].items()]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Environment, machine, process groups
# ---------------------------------------------------------------------------------------

def _log(text: str) -> None:
    write_line(f"[twipr-bench] {text}")  # above the progress bar, if one shows


def _ros_env_defaults() -> None:
    """Discovery on the loopback and the venv's ament index, unless the user set them."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info: dict[str, Any] = {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "platform": platform.platform(terse=True),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        here = Path(__file__).resolve().parent.parent
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "-uno"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        if rev:
            info["commit"] = rev + ("+dirty" if dirty else "")
    return info


class Domains:
    """ROS_DOMAIN_IDs for the runs: the user's if set, else a fresh one per run."""

    def __init__(self) -> None:
        env = os.environ.get("ROS_DOMAIN_ID", "").strip()
        self.fixed = int(env) if env.isdigit() else None
        lo, hi = DOMAIN_RANGE
        self._next = lo + os.getpid() % (hi - lo)

    def next(self) -> int:
        if self.fixed is not None:
            return self.fixed
        lo, hi = DOMAIN_RANGE
        d = self._next
        self._next = lo + (d + 1 - lo) % (hi - lo)
        return d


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
_PID = re.compile(r"process started with pid \[(\d+)\]: (\S+)")


class GraphRun:
    """One `twipr-bringup` process (own process group) and its Observer."""

    def __init__(self, args: Sequence[str], domain: int, ground_truth: bool = False,
                 env: Mapping[str, str] | None = None) -> None:
        self.args = list(args)
        self.domain = domain
        env = dict(os.environ, **(env or {}), ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
        _ros_env_defaults()
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.t_start = time.monotonic()
        self.proc = start_group(
            [sys.executable, "-m", "twipr_bringup.launch.bringup", *self.args], env=env,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, errors="replace")
        _LIVE.add(self)
        self.collected = LineCollector(self.proc)
        self.lines = self.collected.lines
        self.obs: Observer | None = None
        try:
            self.obs = Observer(domain, ground_truth)
        except BaseException:
            self.kill()
            raise
        self.rc: int | None = None

    @property
    def output(self) -> str:
        return self.collected.output

    def child_pids(self) -> list[int]:
        return [int(m.group(1)) for ln in list(self.lines) if (m := _PID.search(ln))]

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
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                _log(f"twipr-bringup {' '.join(self.args)} did not stop: killing it")
        self.kill()
        self.rc = self.proc.returncode
        return self.rc

    def kill(self) -> None:
        """SIGKILL whatever is left of this graph (bringup's and every node's group)."""
        if self.obs is not None:
            self.obs.close()
        for pid in [self.proc.pid, *self.child_pids()]:
            signal_group(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5.0)
        _LIVE.discard(self)
        if self.proc.stdout is not None and self.collected.join():
            self.proc.stdout.close()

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
        r = subprocess.run([sys.executable, "-m", "twipr_bringup.launch.bringup", "--help"],
                           capture_output=True, text=True, timeout=60)
        _HELP.append(r.stdout)
    return _HELP[0]


# ---------------------------------------------------------------------------------------
# Runner figures: twipr_bringup.offline.speed
# ---------------------------------------------------------------------------------------

def runner_figures(mode: Mode, errors: dict[str, str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ROS-free runner's RTFs (one run, a batch, the solve_ivp baseline); a figure
    that fails is None, with its error in `errors`."""
    from twipr_bringup.offline import speed

    figs: dict[str, Any] = {}
    det: dict[str, Any] = {}

    def attempt(key: str, fn: Callable[..., float], kw: dict[str, Any]) -> None:
        det[key] = {**kw, "source": f"twipr_bringup.offline.speed.{fn.__name__}"}
        try:
            figs[key] = float(fn(**kw))
        except Exception as exc:  # one failed figure must not lose the others
            figs[key] = None
            errors[key] = f"twipr_bringup.offline.speed.{fn.__name__}: {exc!r}"

    attempt("rtf_runner_single", speed.runner_rtf,
            {"duration": mode.runner_sim, "seed": 0, "repeat": mode.runner_repeats})
    attempt("rtf_runner_batch", speed.batch_rtf,
            {"n_runs": mode.batch_runs, "duration": mode.batch_sim})
    attempt("rtf_baseline_solve_ivp", speed.solve_ivp_baseline_rtf,
            {"duration": mode.baseline_sim})
    return figs, det


# ---------------------------------------------------------------------------------------
# Review of a 60 s bag
# ---------------------------------------------------------------------------------------

def write_review_bag(folder: Path, duration: float = 60.0, run_sim: float | None = None,
                     seed: int = 0) -> dict[str, Any]:
    """A bag like the recorder writes of a 1 m run, `duration` s long, from ClosedLoop.

    Every graph topic at its rate, the graph's types and QoS. With `run_sim` <
    `duration`, a `run_sim` s run is extended by repeating its last second (the robot at
    rest at the goal, balancing) up to `duration`. Returns what it wrote.
    """
    from rclpy.serialization import serialize_message

    from twipr_bringup.bag.writer import BagWriter
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_msgs_py import convert
    from twipr_msgs_py import topics as tp

    run_sim = duration if run_sim is None else min(run_sim, duration)
    log = ClosedLoop(pi="robust", seed=seed).run(goal=GOAL, duration=run_sim)
    n_src = log.t.size
    dec = tp.LQR_DECIMATION
    period = max(1, min(n_src, round(1.0 / tp.LQR_PERIOD)))  # samples repeated: 1 s
    n_out = round(duration / tp.LQR_PERIOD)
    lqr_ns = round(tp.LQR_PERIOD * 1e9)
    fast_ns = round(tp.PI_PERIOD * 1e9)

    def src(j: int) -> int:
        return j if j < n_src else n_src - period + (j - n_src) % period

    try:
        from twipr_msgs_py.cdr import CdrTemplate
    except ImportError:  # pragma: no cover - the graph's own serializer
        CdrTemplate = None

    class _Tpl:
        """CdrTemplate when available, else serialize_message per message."""

        def __init__(self, build: Callable[..., Any], fields: Sequence[str], n: int,
                     stamp: str = "header.stamp") -> None:
            self.build = build
            self.t = None
            if CdrTemplate is not None:
                with contextlib.suppress(Exception):
                    self.t = CdrTemplate(build(0, *([0.0] * n)), fields, stamp=stamp)

        def __call__(self, ns: int, *v: float) -> bytes:
            if self.t is not None:
                return self.t.pack(ns, *v)
            return serialize_message(self.build(ns, *v))

    wheels = convert.WHEEL_JOINTS
    odom_fields = ("pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.x",
                   "pose.pose.orientation.y", "pose.pose.orientation.z",
                   "pose.pose.orientation.w", "twist.twist.linear.x", "twist.twist.angular.y",
                   "twist.twist.angular.z")

    odom_t = _Tpl(lambda ns, *_v: convert.odometry(ns, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1),
                  odom_fields, 0)

    def odom_bytes(ns: int, *v: float) -> bytes:  # v = X, Y, yaw, pitch, x_dot, rates
        if odom_t.t is None:
            return serialize_message(convert.odometry(ns, *v))
        qx, qy, qz, qw = convert.yaw_pitch_to_quaternion(v[2], v[3])
        return odom_t(ns, v[0], v[1], qx, qy, qz, qw, v[4], v[5], v[6])

    js2 = _Tpl(lambda ns, *v: convert.joint_state(ns, wheels, effort=v or (0.0, 0.0)),
               ["effort[0]", "effort[1]"], 2)
    enc = _Tpl(lambda ns, *v: convert.joint_state(ns, wheels, position=v[:2] or (0.0, 0.0),
                                                  velocity=v[2:] or (0.0, 0.0)),
               ["position[0]", "position[1]", "velocity[0]", "velocity[1]"], 4)
    volt = {side: _Tpl(lambda ns, *v, j=j: convert.joint_state(ns, [j], effort=v or (0.0,)),
                       ["effort[0]"], 1) for side, j in (("left", tp.LEFT_JOINT),
                                                         ("right", tp.RIGHT_JOINT))}
    imu_fields = ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
                  "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z")
    imu_t = _Tpl(lambda ns, *v: convert.imu(ns, v[:3] or (0, 0, 0), v[3:] or (0, 0, 0)),
                 imu_fields, 6)
    clock_t = _Tpl(lambda ns, *_v: _clock_msg(ns), (), 0, stamp="clock")

    specs = {s.name: s for s in tp.TOPICS}
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    with BagWriter(folder) as w:
        for s in tp.TOPICS:
            w.add_topic(s.name, s.type, [s.qos()])

        def put(name: str, data: bytes, ns: int) -> None:
            if name in specs:
                w.write(name, data, ns)
                counts[name] = counts.get(name, 0) + 1

        from std_msgs.msg import String

        for node in [n.name for n in (*NODES, RECORDER)]:
            put(tp.READY.name, serialize_message(String(data=node)), 0)
        put(tp.GOAL_POSE.name, serialize_message(convert.goal_pose(*GOAL)), 0)
        from nav_msgs.msg import Path as PathMsg

        path = PathMsg()
        path.header.frame_id = "odom"
        path.poses = [convert.goal_pose(0.0, 0.0, 0.0), convert.goal_pose(*GOAL)]
        put(tp.PLAN.name, serialize_message(path), 0)
        # the voltage topics the graph has: one per motor, or both wheels in one message
        volt_names = [(side, name, col) for name in specs for side, col in
                      (("left", 0), ("right", 1))
                      if name.endswith("/voltage") and f"/{side}/" in name]
        both_name = next((n for n in specs if n.endswith("/voltages")), None)
        m_fast = log.t_fast.size
        for j in range(n_out):
            js = src(j)
            ns = j * lqr_ns
            s, e = log.state[js], log.estimate[js]
            put(tp.CLOCK.name, clock_t(ns), ns)
            put(tp.IMU_RAW.name, imu_t(ns, 0.0, float(s[4]), float(s[5]), 0.0, 0.0, 9.81), ns)
            put(tp.JOINT_STATES.name, enc(ns, float(s[0]), float(s[0]), float(s[3]),
                                          float(s[3])), ns)
            put(tp.GROUND_TRUTH.name, odom_bytes(ns, float(s[8]), float(s[9]), float(s[2]),
                                                 float(s[1]), float(s[3]), float(s[4]),
                                                 float(s[5])), ns)
            put(tp.IMU_FILTERED.name, imu_t(ns, 0.0, float(e[5]), float(e[6]), 0.0, 0.0,
                                            9.81), ns)
            put(tp.ODOM.name, odom_bytes(ns, *(float(x) for x in e)), ns)
            sp = log.setpoints[js]
            put(tp.CURRENT_SETPOINTS.name, js2(ns, float(sp[0]), float(sp[1])), ns)
            for i in range(dec):
                k_src = min(js * dec + i, m_fast - 1)
                kns = ns + i * fast_ns
                cm = log.current_meas[k_src]
                put(tp.MOTOR_CURRENTS.name, js2(kns, float(cm[0]), float(cm[1])), kns)
                for side, name, col in volt_names:
                    put(name, volt[side](kns, float(log.voltage[k_src, col])), kns)
                if both_name is not None:
                    vv = log.voltage[k_src]
                    put(both_name, js2(kns, float(vv[0]), float(vv[1])), kns)
        w.close({"pi_design": "robust"})
    return {"duration_s": duration, "run_sim_s": run_sim, "messages": sum(counts.values()),
            "write_s": time.perf_counter() - t0,
            "size_mb": round(sum(f.stat().st_size for f in folder.iterdir()) / 1e6, 2)}


def _clock_msg(ns: int) -> Any:
    from rosgraph_msgs.msg import Clock

    from twipr_msgs_py import convert

    c = Clock()
    c.clock = convert.ns_to_stamp(ns)
    return c


def review_figure(mode: Mode, tmp: Path) -> tuple[float, dict[str, Any]]:
    """Wall seconds of `twipr-review BAG --json --out DIR` on a 60 s bag (a shorter bag
    scaled linearly to 60 s in --quick)."""
    bag = tmp / "review_bag"
    length = mode.review_bag_s
    info = write_review_bag(bag, length, run_sim=mode.review_run_sim)
    out = tmp / "review_out"
    cmd = [sys.executable, "-m", "twipr_bringup.review.cli", str(bag), "--json", "--out", str(out),
           "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    det = {**info, "command": "twipr-review BAG --json --out DIR --quiet (figures and HTML "
           "included; interpreter start included)", "exit_code": r.returncode}
    if mode.review_run_sim < length:
        det["bag"] = (f"{length:g} s: a {mode.review_run_sim:g} s ClosedLoop 1 m run, its "
                      f"last second (at rest at the goal) repeated to {length:g} s")
    else:
        det["bag"] = (f"{length:g} s: a ClosedLoop 1 m run (robot balancing at the goal "
                      "after ~4 s)")
    det["measured_wall_s"] = wall
    if length < 60.0:
        det["scaled"] = f"measured on a {length:g} s bag, scaled linearly x{60.0 / length:g}"
    if r.returncode != 0:
        det["stderr"] = r.stderr[-1500:]
        return math.nan, det
    return wall * 60.0 / length, det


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

    from twipr_msgs_py.params.overrides import apply_sets

    shared = _shared_params()
    if _file_delay(shared) is None:
        return None
    out = folder / "params_delay_1.yaml"
    doc = yaml.safe_load(_params_file().read_text())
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


def _median(xs: Sequence[float]) -> float:
    good = [x for x in xs if isinstance(x, float) and math.isfinite(x)]
    return statistics.median(good) if good else math.nan


# ---------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------

def measure_all(mode: Mode, quiet: bool = False) -> dict[str, Any]:
    """Every figure of the bench; quiet: no progress bar (--json)."""
    _ros_env_defaults()
    t_bench = time.monotonic()
    machine = machine_info()
    date = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    domains = Domains()
    figs: dict[str, Any] = {}
    det: dict[str, Any] = {}
    how: dict[str, str] = {}
    errors: dict[str, str] = {}
    notes: list[str] = []
    if mode.quick:
        notes.append(f"--quick: graph runs {mode.graph_sim:g} s sim, once each; realtime "
                     f"window {mode.realtime_window:g} s; runner {mode.runner_sim:g} s; batch "
                     f"{mode.batch_runs} x {mode.batch_sim:g} s; review bag: a "
                     f"{mode.review_run_sim:g} s run, its last second repeated to "
                     f"{mode.review_bag_s:g} s; skeleton {mode.skeleton_sim:g} s, 2-PI rows "
                     "and the graph's layout only")
    else:
        notes.append(f"full: graph runs {mode.graph_sim:g} s sim, median of {mode.repeats}; "
                     f"realtime window {mode.realtime_window:g} s; skeleton {mode.skeleton_sim:g}"
                     f" s, median of {mode.skeleton_repeats} for the 2-PI rows and the graph's "
                     "layout")
    tmp = Path(tempfile.mkdtemp(prefix="twipr-bench-"))
    # one step per section below (the pipelined one is skipped on a pipelined graph)
    n_sections = 9 + int(mode.pipelined_run) + int(not mode.quick)
    bar = progress_bar(n_sections, "twipr-bench", unit="section", quiet=quiet)
    _log(f"{'quick' if mode.quick else 'full'} run; ROS_DOMAIN_ID "
         f"{domains.fixed if domains.fixed is not None else 'chosen per run'}; "
         f"scratch {tmp}")

    def section(name: str, fn: Callable[[], None]) -> None:
        bar.set_postfix_str(name)
        t0 = time.monotonic()
        try:
            fn()
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            errors[name] = repr(exc)
            _log(f"{name} failed: {exc!r}")
        det.setdefault("section_wall_s", {})[name] = round(time.monotonic() - t0, 1)
        bar.update()

    try:
        layout = graph_layout()
        det["graph_layout"] = layout

        def skeleton() -> None:
            sk, d = skeleton_figures(mode, domains, layout)
            figs["skeleton"] = sk
            det["skeleton"] = d

        def lockstep(key: str, args: list[str], listeners: int = 1,
                     bag: bool = False) -> None:
            rtfs, runs = [], []
            losses = []
            for i in range(mode.repeats):
                extra = list(args)
                bag_dir = tmp / f"{key}_{i}" / "bag"
                if bag:
                    extra += ["--record", str(bag_dir)]
                rtf, run, d = lockstep_run(extra, mode.graph_sim, domains.next(), listeners)
                if bag:
                    loss = recorder_loss(run, bag_dir) if bag_dir.exists() else {
                        "lost": None, "error": "no bag written"}
                    if loss.get("lost") is None and not d["stopped_cleanly"]:
                        loss["error"] = (f"{loss.get('error')}: the graph did not stop "
                                         "cleanly on SIGINT (" + "; ".join(
                                             d["shutdown"]) + ")")
                    if loss.get("lost") is None:
                        errors["recorder_lost"] = str(loss.get("error"))
                    d["recorder"] = loss
                    losses.append(loss.get("lost"))
                    shutil.rmtree(bag_dir.parent, ignore_errors=True)
                rtfs.append(rtf)
                runs.append(d)
                if not d["stopped_cleanly"]:
                    errors[f"{key}_shutdown"] = (
                        f"run {i + 1}: twipr-bringup exit code {d['exit_code']}: "
                        + ("; ".join(d["shutdown"]) or "see details"))
                _log(f"{key} run {i + 1}/{mode.repeats}: {rtf:.3f}x"
                     + (f", recorder lost {losses[-1]}" if bag else ""))
            figs[key] = _median(rtfs)
            how[key] = (f"{mode.graph_sim:g} s sim, 1 m goal"
                        + (f", median of {mode.repeats} (runs " + ", ".join(
                            f"{x:.2f}" for x in rtfs) + ")" if mode.repeats > 1 else ""))
            det[key] = {"args": ["--wait-for-goal", *args], "sim_s": mode.graph_sim,
                        "runs": runs, "rtfs": rtfs}
            if bag:
                known = [x for x in losses if x is not None]
                figs["recorder_lost"] = max(known) if known else None
                how["recorder_lost"] = ("worst of the recording runs" if mode.repeats > 1
                                        else "the recording run")
                det["recorder_lost"] = {"per_run": losses, "reported": "worst run"}

        def processes_fraction() -> None:
            sk = figs.get("skeleton") or {}
            from twipr_bringup.bench.skeleton import variant_name

            ref = variant_name("processes", layout["pis"], layout["pipelined"])
            p = _num(figs.get("rtf_graph_processes"))
            s = _num(sk.get(ref))
            figs["rtf_graph_processes_vs_skeleton"] = p / s if p is not None and s else None
            det["rtf_graph_processes_vs_skeleton"] = {"skeleton_row": ref}
            how["rtf_graph_processes_vs_skeleton"] = f"vs skeleton {ref}"

        def pipelined() -> None:
            from twipr_bringup.bench.skeleton import variant_name

            params = pipelined_params(tmp)
            if params is None:
                notes.append("no current_loop_delay_samples in the params file: no "
                             "pipelined run")
                return
            key = "rtf_graph_processes_pipelined"
            lockstep(key, ["--params", str(params)])
            how[key] += ", current_loop_delay_samples = 1"
            ref = variant_name("processes", layout["pis"], True)
            p, sk = _num(figs.get(key)), _num((figs.get("skeleton") or {}).get(ref))
            figs[f"{key}_vs_skeleton"] = p / sk if p is not None and sk else None
            how[f"{key}_vs_skeleton"] = f"vs skeleton {ref}"

        def realtime() -> None:
            r = realtime_run(mode.realtime_window, domains.next())
            figs["realtime_achieved_factor"] = r["realtime_achieved_factor"]
            figs["realtime_max_pitch_deg"] = r["realtime_max_pitch_deg"]
            det["realtime"] = r["details"]
            how["realtime_achieved_factor"] = (f"{mode.realtime_window:g} s wall window, "
                                               "1 m goal")
            how["realtime_max_pitch_deg"] = "/ground_truth/odom, every sample"
            _log(f"realtime: {r['realtime_achieved_factor']:.3f}x, max |pitch| "
                 f"{r['realtime_max_pitch_deg']:.2f} deg")

        def runner() -> None:
            f, d = runner_figures(mode, errors)
            figs.update(f)
            for k, info in d.items():
                if "n_runs" in info:
                    how[k] = f"{info['n_runs']} runs x {info['duration']:g} s"
                elif "duration" in info:
                    how[k] = f"{info['duration']:g} s sim"
                if "fallback" in info.get("source", ""):
                    how[k] = how.get(k, "") + " (bench fallback)"
            det.update({f"{k}_info": v for k, v in d.items()})
            _log("runner: " + figures_line(f, "x"))

        def review() -> None:
            wall, d = review_figure(mode, tmp)
            figs["review_60s_bag_s"] = wall
            det["review_60s_bag_s"] = d
            how["review_60s_bag_s"] = (f"{mode.review_bag_s:g} s bag, scaled x"
                                       f"{60.0 / mode.review_bag_s:g}"
                                       if mode.review_bag_s < 60.0 else "60 s bag")
            _log(f"review of a 60 s bag: {wall:.1f} s")

        section("skeleton", skeleton)
        section("rtf_graph_composed", lambda: lockstep("rtf_graph_composed", ["--composed"]))
        section("rtf_graph_processes", lambda: lockstep("rtf_graph_processes", []))
        section("rtf_graph_processes_vs_skeleton", processes_fraction)
        if mode.pipelined_run and not layout["pipelined"]:
            section("rtf_graph_processes_pipelined", pipelined)
        section("rtf_graph_composed_recording",
                lambda: lockstep("rtf_graph_composed_recording", ["--composed"], 2, True))
        from twipr_bringup.viz.bridge import free_port  # its server's port: any free one

        section("rtf_graph_composed_foxglove", lambda: lockstep(
            "rtf_graph_composed_foxglove",
            ["--composed", "--foxglove", "--foxglove-port", str(free_port())], 2))
        section("realtime", realtime)
        if not mode.quick:
            section("rtf_graph_two_hosts", lambda: two_hosts_figure(figs, det, how, notes,
                                                                    domains.next()))
        def sweep() -> None:
            from twipr_bringup.offline.cluster import ProcessCluster
            from twipr_bringup.offline.sweep import sweep_rate

            n, d = mode.batch_runs, mode.batch_sim
            figs["sweep_local_runs_per_s"] = sweep_rate(n, d)
            how["sweep_local_runs_per_s"] = f"{n} runs x {d:g} s, one process per core"
            with ProcessCluster(n_workers=2, logs=tmp) as cluster:
                figs["sweep_cluster_runs_per_s"] = sweep_rate(n, d, cluster=cluster.address)
            how["sweep_cluster_runs_per_s"] = (f"{n} runs x {d:g} s, scheduler + 2 workers "
                                               "(1 thread each), one task per run")
            _log(f"sweep: local {figs['sweep_local_runs_per_s']:.1f} runs/s, cluster "
                 f"{figs['sweep_cluster_runs_per_s']:.1f} runs/s")

        section("runner", runner)
        section("sweep", sweep)
        section("review_60s_bag_s", review)
    finally:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        _kill_leftovers()
    return build_report(figs, quick=mode.quick, machine=machine, date=date, details=det,
                        notes=notes, errors=errors, measured_as=how,
                        wall_s=round(time.monotonic() - t_bench, 1))


_FINAL_RTF = re.compile(r"\[twipr_plant\]: final: ([0-9.]+) s of sim time in ([0-9.]+) s "
                        r"of wall time")


def two_hosts_figure(figs: dict[str, Any], det: dict[str, Any], how: dict[str, str],
                     notes: list[str], domain: int) -> None:
    """Lockstep over two emulated hosts: plant and current PI in one network namespace,
    estimator and LQR in the other (UDP over a veth pair), the 1 m goal; the plant's own
    closing line gives sim s per wall s. Needs root; otherwise a note says why not."""
    from twipr_bringup.launch.netns import Bringup, cannot_build, two_hosts

    reason = cannot_build()
    if reason:
        notes.append(f"no two-host row: {reason}")
        return
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    with two_hosts() as (a, b):
        host_a = Bringup(a, env, "--nodes", "twipr_plant,twipr_current_pi", "--wait-for-goal")
        host_b = Bringup(b, env, "--nodes", "twipr_estimator,twipr_lqr", "--wait-for-goal")
        try:
            r = subprocess.run(b.argv(sys.executable, "-m", "twipr_bringup.tools.goal",
                                      "1.0", "0.0",
                                      "--wait", "--timeout", "150"), env=b.env(env),
                               capture_output=True, text=True, timeout=240)
            host_a.stop()
            host_b.stop()
        finally:
            host_a.kill()
            host_b.kill()
    m = _FINAL_RTF.search(host_a.output)
    if r.returncode != 0 or m is None:
        raise RuntimeError(f"two-host run failed (twipr-goal exit {r.returncode}): "
                           f"{(r.stderr + host_a.output)[-800:]}")
    figs["rtf_graph_two_hosts"] = float(m.group(1)) / float(m.group(2))
    how["rtf_graph_two_hosts"] = ("plant + PI | estimator + LQR over a veth pair, 1 m goal, "
                                  "from the goal to the stop")
    det["rtf_graph_two_hosts"] = {"sim_s": float(m.group(1)), "wall_s": float(m.group(2))}
    _log(f"two hosts: {figs['rtf_graph_two_hosts']:.3f}x")


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="twipr-bench",
        description="Measure the speed figures of the TWIPR graph and runner on this "
                    "machine and compare them with the targets (figures only, no asserts).")
    p.add_argument("--quick", action="store_true",
                   help="short runs (about 2 minutes): shorter sim durations, one run per "
                        "layout, fewer batch runs")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the JSON object to FILE")
    return p


_MAIN_PID: list[int] = []


def _on_term(signum: int, _frame: Any) -> None:
    """SIGTERM/SIGHUP in the bench: unwind like Ctrl-C, so every graph gets stopped. In a
    forked child (a multiprocessing worker of the batch figure) the default action: its
    pool stops workers with SIGTERM and deadlocks if one of them raises instead."""
    if not _MAIN_PID or os.getpid() != _MAIN_PID[0]:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    raise KeyboardInterrupt(f"signal {signum}")


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _MAIN_PID[:] = [os.getpid()]
    old = {s: signal.signal(s, _on_term) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        report = measure_all(QUICK if args.quick else FULL, quiet=args.json)
    except KeyboardInterrupt:
        _kill_leftovers()
        _log("interrupted: every graph the bench started was stopped")
        return 130
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text if args.json else format_table(report), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
