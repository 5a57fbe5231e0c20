"""`twipr-status [--follow] [--timeout S] [--json]`: the graph's health from /diagnostics.

The `ros2` CLI is not part of this project's environment, so this is its `ros2 topic echo
/diagnostics` (and a little of `rqt_robot_monitor`): it listens on /diagnostics
(diagnostic_msgs/DiagnosticArray, every node once a second of wall time, statuses named
`<node>: <aspect>`) and prints the newest status of each name as a table: level, name,
message.

Once (default): it collects until every node of the graph (`twipr_bringup.graph.NODES`)
has reported, or, once something was heard, until nothing new (no new node, no newly
discovered publisher) has happened for `--window` (2 s), and never longer than
`--timeout` (10 s). A node of the graph that has not reported by then is listed as
`twipr_status: <node>` with level STALE ("not heard"): it is hung, stopped or not
running. With `--follow` it prints the table again every second until Ctrl-C (or
`--timeout`, if given), and a node silent for more than `--stale-after` (3 s) of wall time
is listed as STALE as well.

Exit code (of the last table): 0 if every status is OK, 1 if any is WARN, ERROR or STALE,
2 if nothing was heard on /diagnostics at all (no graph on this ROS_DOMAIN_ID?).
`--json` prints each table as one JSON line instead.

Two graphs on one domain are told apart, not merged: every graph node reports its run
(`<node>: run`, value `run id`), so statuses are kept per run, and when more than one run
is heard each row names its run (`twipr_plant: inputs [run 3f2a…]`) and an ERROR row
`twipr_status: graphs` lists the runs (one graph per domain, docs/safety.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from twipr_bringup.graph import NODES
from twipr_msgs_py.cli import OneLineParser, quiet_cli, say_waiting
from twipr_msgs_py.health import ERROR, LEVEL_NAMES, OK, STALE, WARN

__all__ = ["EXIT_NOTHING_HEARD", "HeardStatus", "StatusCollector", "StatusReport", "main"]

SELF = "twipr_status"  # prefix of the rows twipr-status adds itself (nodes not heard)
EXIT_OK, EXIT_UNHEALTHY, EXIT_NOTHING_HEARD = 0, 1, 2


@dataclass(frozen=True)
class HeardStatus:
    """One DiagnosticStatus as heard (plain values)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: dict[str, str] = field(default_factory=dict)
    wall: float = 0.0  # when it was heard [s, monotonic]

    @property
    def level_name(self) -> str:
        return LEVEL_NAMES.get(self.level, str(self.level))

    def as_dict(self) -> dict[str, Any]:
        return {"level": self.level_name, "name": self.name, "message": self.message,
                "hardware_id": self.hardware_id, "values": dict(self.values)}


@dataclass(frozen=True)
class StatusReport:
    """The newest status of every name, plus rows for graph nodes not heard."""

    statuses: tuple[HeardStatus, ...]
    nodes_heard: tuple[str, ...]
    missing: tuple[str, ...]

    @property
    def worst(self) -> int | None:
        """Highest level of all rows (None: nothing heard)."""
        return max((s.level for s in self.statuses), default=None)

    @property
    def exit_code(self) -> int:
        if not self.statuses:
            return EXIT_NOTHING_HEARD
        return EXIT_OK if self.worst == OK else EXIT_UNHEALTHY

    def table(self) -> str:
        """Fixed-width table: LEVEL, NAME, MESSAGE (one status a line)."""
        if not self.statuses:
            return "twipr-status: nothing heard on /diagnostics"
        width = max(len("NAME"), *(len(s.name) for s in self.statuses))
        lines = [f"{'LEVEL':<6} {'NAME':<{width}} MESSAGE"]
        lines += [f"{s.level_name:<6} {s.name:<{width}} {s.message}" for s in self.statuses]
        counts = {lvl: sum(1 for s in self.statuses if s.level == lvl)
                  for lvl in (OK, WARN, ERROR, STALE)}
        summary = ", ".join(f"{n} {LEVEL_NAMES[lvl]}" for lvl, n in counts.items() if n)
        lines.append(f"{len(self.nodes_heard)} node(s) heard ({', '.join(self.nodes_heard)})"
                     f"; {summary}")
        return "\n".join(lines)

    def as_json(self) -> str:
        worst = self.worst
        return json.dumps({
            "level": None if worst is None else LEVEL_NAMES.get(worst, str(worst)),
            "exit_code": self.exit_code, "nodes_heard": list(self.nodes_heard),
            "missing": list(self.missing), "statuses": [s.as_dict() for s in self.statuses]})


def _level(raw: Any) -> int:
    """DiagnosticStatus.level as an int (rclpy gives a one-byte `bytes`)."""
    if isinstance(raw, (bytes, bytearray)):
        return raw[0] if raw else OK
    return int(raw)


class StatusCollector:
    """Listens on /diagnostics and keeps the newest status of each name.

    Parameters
    ----------
    context : an rclpy Context (None: rclpy's default context, already initialised).
    graph : the nodes that must report (default: the graph's `NODES`).
    clock : wall clock [s] (monotonic; tests may pass their own).
    """

    def __init__(self, context: Any = None, graph: Sequence[str] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from twipr_msgs_py.topics import DIAGNOSTICS

        self.graph = tuple(n.name for n in NODES) if graph is None else tuple(graph)
        self.clock = clock
        self.latest: dict[tuple[str, str], HeardStatus] = {}  # (run id, name) -> newest
        self.runs: dict[str, set[str]] = {}  # run id -> nodes that reported it
        self.node_last: dict[str, float] = {}  # node (hardware_id) -> last array [s]
        self.periodic: set[str] = set()  # nodes that report "inputs" (every second)
        self.first_heard: float | None = None
        self.node = rclpy.create_node("twipr_status", context=context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                      self._on_diagnostics, DIAGNOSTICS.qos())

    def _on_diagnostics(self, msg: Any) -> None:
        now = self.clock()
        if self.first_heard is None:
            self.first_heard = now
        # one array is one node's: its `run` status names the run all its rows belong to
        run = next((kv.value for st in msg.status if str(st.name).endswith(": run")
                    for kv in st.values if kv.key == "run id"), "")
        for st in msg.status:
            hid = str(st.hardware_id) or str(st.name).split(":")[0]
            heard = HeardStatus(_level(st.level), str(st.name), str(st.message), hid,
                                {kv.key: kv.value for kv in st.values}, now)
            self.latest[(run, heard.name)] = heard
            if run:
                self.runs.setdefault(run, set()).add(hid)
            self.node_last[hid] = now
            if heard.name == f"{hid}: inputs":
                self.periodic.add(hid)

    def spin_once(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def all_graph_heard(self) -> bool:
        return all(n in self.node_last for n in self.graph)

    def collect(self, window: float = 2.0, timeout: float = 10.0) -> StatusReport:
        """Listen until every graph node has reported, never beyond `timeout` [s].

        Before that it stops once something was heard and nothing new has happened for
        `window` [s]: no new node heard, no new publisher of /diagnostics discovered, and
        every discovered publisher either heard or discovered more than `window` ago (a
        hung node stays discovered but never reports). Discovery on a busy host can take
        seconds, so the window counts from the last news, not from the start."""
        from twipr_msgs_py.topics import DIAGNOSTICS

        start = last_news = self.clock()
        discovered: dict[str, float] = {}  # publisher node -> when first seen [s]
        heard = 0
        next_poll = start
        while True:
            now = self.clock()
            if self.all_graph_heard() or now - start >= timeout:
                break
            if now >= next_poll:  # the graph API walks the discovery cache: not too often
                next_poll = now + 0.1
                for info in self.node.get_publishers_info_by_topic(DIAGNOSTICS.name):
                    if info.node_name not in discovered:
                        discovered[info.node_name] = last_news = now
            if len(self.node_last) != heard:
                heard, last_news = len(self.node_last), now
            pending = [n for n, t in discovered.items()
                       if n not in self.node_last and now - t < window]
            if self.first_heard is not None and not pending and now - last_news >= window:
                break
            self.spin_once(0.05)
        return self.report(missing_after=None)

    def report(self, missing_after: float | None = None) -> StatusReport:
        """The table now. Graph nodes never heard are STALE rows; with `missing_after`
        [s], so is a node that reports every second but has been silent that long."""
        now = self.clock()
        several = len(self.runs) > 1
        rows = [replace(st, name=f"{st.name} [run {run}]") if several and run else st
                for (run, _n), st in sorted(self.latest.items(), key=lambda kv: kv[0][::-1])]
        if several:
            graphs = "; ".join(f"run {r} ({', '.join(sorted(n))})"
                               for r, n in sorted(self.runs.items()))
            rows.insert(0, HeardStatus(ERROR, f"{SELF}: graphs",
                                       f"{len(self.runs)} graphs on this ROS_DOMAIN_ID: "
                                       f"{graphs}; one graph per domain", SELF,
                                       {"runs": " ".join(sorted(self.runs))}, now))
        missing = []
        for name in self.graph:
            if name not in self.node_last:
                missing.append(name)
                rows.append(HeardStatus(STALE, f"{SELF}: {name}",
                                        "not heard on /diagnostics: hung, stopped or not "
                                        "running", SELF, {}, now))
        if missing_after is not None:
            for name in sorted(self.periodic):
                silent = now - self.node_last[name]
                if silent > missing_after:
                    missing.append(name)
                    rows.append(HeardStatus(STALE, f"{SELF}: {name}",
                                            f"silent on /diagnostics for {silent:.1f} s: "
                                            "hung, stopped or gone", SELF, {}, now))
        heard = tuple(sorted(n for n in self.node_last if n != SELF))
        if not self.latest:  # nothing at all: no rows, exit code 2
            rows = []
        return StatusReport(tuple(rows), heard, tuple(missing))

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="twipr-status",
        description="Print the TWIPR graph's health from /diagnostics (level, status, "
                    "message). Exit 0 if all OK, 1 if any WARN/ERROR/STALE, 2 if nothing "
                    "was heard.")
    p.add_argument("--follow", action="store_true",
                   help="print the table every second until Ctrl-C (or --timeout)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after S wall-clock seconds (default: 10 once, none with "
                        "--follow)")
    p.add_argument("--window", type=float, default=2.0, metavar="S",
                   help="once: if not every node of the graph has reported, stop after S "
                        "seconds without news (default 2)")
    p.add_argument("--stale-after", type=float, default=3.0, metavar="S",
                   help="--follow: a node silent this long [s, wall time] is STALE "
                        "(default 3, as bringup's --stall-timeout)")
    p.add_argument("--json", action="store_true", help="print each table as one JSON line")
    return p


def _print(report: StatusReport, as_json: bool) -> None:
    print(report.as_json() if as_json else report.table(), flush=True)


def _follow(collector: StatusCollector, args: argparse.Namespace) -> int:
    from rclpy.executors import ExternalShutdownException

    start = time.monotonic()
    report = collector.report()
    next_print = start + 1.0
    try:
        while args.timeout is None or time.monotonic() - start < args.timeout:
            collector.spin_once(0.05)
            if time.monotonic() >= next_print:
                next_print += 1.0
                report = collector.report(missing_after=args.stale_after)
                if not args.json:
                    print(time.strftime("--- %H:%M:%S"), flush=True)
                _print(report, args.json)
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C ends the follow
        pass
    return report.exit_code


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of `twipr-status`; returns the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    ros_argv = list(sys.argv if argv is None else ["twipr-status", *argv])
    args = _parser().parse_args(remove_ros_args(ros_argv)[1:])
    rclpy.init(args=ros_argv)
    collector: StatusCollector | None = None
    try:
        collector = StatusCollector()
        if args.follow:
            return _follow(collector, args)
        timeout = 10.0 if args.timeout is None else args.timeout
        say_waiting("twipr-status", "every graph node's report on /diagnostics", timeout)
        report = collector.collect(window=args.window, timeout=timeout)
        _print(report, args.json)
        if report.exit_code == EXIT_NOTHING_HEARD:
            print("twipr-status: no /diagnostics heard (is twipr-bringup running on this "
                  "ROS_DOMAIN_ID?)", file=sys.stderr)
        return report.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if collector is not None:
            collector.destroy()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
