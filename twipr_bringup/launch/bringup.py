"""`twipr-bringup`: start the whole TWIPR node graph and supervise it (a small `ros2 launch`).

By default one process per node (`python -m MODULE --ros-args --params-file FILE
-r __node:=NAME -p key:=value`), each in its own process group; `--composed` runs all
nodes in one process through `twipr_bringup.launch.composed.run_composed`. Logs are printed
line by line as `[twipr_plant-1] ...`. Ctrl-C, SIGTERM or SIGHUP stops the nodes in order
(plant first, so simulated time freezes, the recorder last) with SIGINT, then SIGTERM,
then SIGKILL after timeouts, and exits 0; a node that dies on its own stops the rest
and makes bringup exit 1, naming the node and its exit code. With `--respawn` a dead
node other than the plant (which owns sim time) is started again instead and rejoins
the running graph; a respawned recorder goes on in the next file of the same bag.

A small watcher node (its own rclpy Context) prints a ready line when every expected
node has announced itself on /twipr/ready and another when /clock starts moving, then
goes away so it costs nothing while the simulation runs.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twipr_bringup.bag.writer import prepare_bag_dir
from twipr_bringup.controller.contract import load_controller
from twipr_bringup.graph import (
    DEFAULT_PARAMS_FILE,
    NODES,
    PLANT,
    RECORDER,
    REPLACEABLE,
    VIZ,
    NodeSpec,
    replaced,
)
from twipr_bringup.launch.domain_check import check_domain, new_run
from twipr_bringup.launch.supervisor import ProcessSpec, StallDetector, Supervisor, SupervisorResult
from twipr_bringup.rosbag.verify import PublishedTally, compare_recording
from twipr_bringup.viz.bridge import DEFAULT_HOST, DEFAULT_PORT, port_free
from twipr_control.current_pi import CurrentPiConfig
from twipr_control.pi_design import DESIGN_NAMES
from twipr_msgs_py.cli import OneLineParser, integer_in, quiet_cli
from twipr_msgs_py.dds import apply_loopback_profile, discovery_label, domain_id_error
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.health import ERROR
from twipr_msgs_py.params.file import (
    format_param,
    node_args,
    read_params_file,
)
from twipr_msgs_py.params.overrides import sets_as_params
from twipr_msgs_py.signals import on_stop_signals
from twipr_msgs_py.topics import CLOCK_MODES, CURRENT_PI

__all__ = [
    "COMPOSED_NAME",
    "NODES",
    "RECORDER",
    "BringupConfig",
    "BringupError",
    "NodeSpec",
    "build_overrides",
    "build_process_specs",
    "expected_nodes",
    "format_param",
    "main",
]

COMPOSED_NAME = "twipr_composed"  # label of the single process in --composed mode


class BringupError(TwiprError, ValueError):
    """Invalid bringup configuration (unknown clock mode / PI design, bad params file)."""


PI_DESIGNS = DESIGN_NAMES  # --pi choices
NETWORKS = ("localhost", "subnet")
# [s of sim time] how far the plant may run ahead of the recorder: 800 samples of a 4 kHz
# topic, inside the writers' keep-last 1000 history, so a recording loses nothing
RECORDER_LAG = 0.2


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip())


def network_env(network: str | None, peers: Sequence[str], env: dict[str, str]) -> None:
    """Set the DDS discovery environment the nodes inherit (REFERENCE §3, §3b).

    localhost (the default): this host only, unless the user set the variables
    themselves. subnet: discovery across the subnet by multicast. Peers: unicast
    discovery of those hosts (ROS_STATIC_PEERS; works with either range). Across hosts
    Fast DDS uses UDPv4 only (FASTDDS_BUILTIN_TRANSPORTS): its shared-memory locators
    carry a host id that can collide between hosts, and then data silently goes nowhere.

    Raises
    ------
    BringupError : a peer that is not an IPv4 address or host name.
    """
    import ipaddress
    import re

    for peer in peers:
        try:
            ipaddress.ip_address(peer)
        except ValueError:
            if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9.-]*", peer):
                raise BringupError(f"--peer {peer!r} is not an IP address or host name"
                                   ) from None
    if network == "subnet":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    elif network == "localhost":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    else:
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if peers:
        env["ROS_STATIC_PEERS"] = ";".join(peers)
    if network == "subnet" or peers:
        env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")


@dataclass(frozen=True)
class BringupConfig:
    """What the command line asks for (None = leave the params file's value)."""

    params_file: Path = DEFAULT_PARAMS_FILE
    clock: str = "lockstep"
    real_time_factor: float | None = None  # realtime/freerun pace (None = params file's)
    composed: bool = False
    pi: str | None = None
    seed: int | None = None
    record: Path | None = None
    max_bag_size: int = 0  # [bytes] split the recorded bag (0 = one file)
    max_bag_duration: float = 0.0  # [s] split the recorded bag by log time (0 = one file)
    wait_for_goal: bool = False
    nodes: tuple[str, ...] | None = None  # graph nodes to start here (None = all)
    expect: tuple[str, ...] = ()  # nodes started elsewhere beyond the graph (a recorder)
    respawn: bool = False  # restart a dead node (not the plant) instead of stopping
    sets: tuple[str, ...] = ()  # --set KEY=VALUE overrides, on every node
    replace: tuple[tuple[str, str], ...] = ()  # (node, MODULE:CLASS): your controller there
    viz: bool = False  # start the viz node (URDF, markers on DDS)
    foxglove: tuple[str, int] | None = None  # (host, port): the viz node's Foxglove server
    python: str = sys.executable
    run: dict[str, str] = field(default_factory=new_run)  # run id, host, start (domain_check)

    def __post_init__(self) -> None:
        if self.clock not in CLOCK_MODES:
            raise BringupError(f"clock must be one of {CLOCK_MODES}, got {self.clock!r}")
        rtf = self.real_time_factor
        if rtf is not None and not (isinstance(rtf, (int, float)) and 1e-3 <= rtf <= 1e3):
            raise BringupError(f"real-time factor must lie in [0.001, 1000], got {rtf!r}")
        if rtf is not None and self.clock == "lockstep":
            raise BringupError("--real-time-factor needs --clock realtime or freerun "
                               "(lockstep runs as fast as the graph allows)")
        if self.pi is not None and self.pi not in PI_DESIGNS:
            raise BringupError(f"pi must be one of {PI_DESIGNS}, got {self.pi!r}")
        graph = [n.name for n in NODES]
        if self.nodes is not None:
            unknown = [n for n in self.nodes if n not in graph]
            if unknown or not self.nodes:
                raise BringupError(f"--nodes: unknown node(s) {', '.join(unknown) or '(none)'}"
                                   f"; the graph's nodes are {', '.join(graph)}")
        for name, target in self.replace:
            if name not in REPLACEABLE:
                raise BringupError(f"--replace {name}={target}: only {', '.join(REPLACEABLE)} "
                                   "can be replaced (docs/controller_contract.md)")
        if self.foxglove is not None and not 1 <= self.foxglove[1] <= 65535:
            raise BringupError(f"--foxglove-port must lie in [1, 65535], got "
                               f"{self.foxglove[1]}")
        extra = [n for n in self.expect if n != RECORDER.name]
        if extra:
            raise BringupError(f"--expect: unknown node(s) {', '.join(extra)}; only "
                               f"{RECORDER.name} may run beside the graph")

    def local_nodes(self) -> list[NodeSpec]:
        """The graph nodes this host starts (with --replace's controllers in place)."""
        swap = dict(self.replace)
        return [replaced(n, swap[n.name]) if n.name in swap else n for n in NODES
                if self.nodes is None or n.name in self.nodes]

    def run_config(self) -> dict[str, Any]:
        """What every node of the graph must agree on, wherever it runs: the host with
        the plant publishes it and a node configured differently refuses to start."""
        cfg = read_params_file(self.params_file)
        design = self.pi or CurrentPiConfig.from_mapping(cfg.get("current_pi")).design
        seed = cfg.get("seed", 0) if self.seed is None else int(self.seed)
        out = {"clock_mode": self.clock, "design": design, "seed": seed}
        if any(n.name == PLANT for n in self.local_nodes()):
            out.update(self.run)  # the host with the plant names the run
        return out


def expected_nodes(cfg: BringupConfig) -> list[str]:
    """Names the plant waits for on /twipr/ready before it starts simulated time: every
    graph node but the plant, wherever it runs, and the recorder if one runs (here with
    --record, elsewhere with --expect)."""
    names = [n.name for n in NODES if n.name != PLANT]
    if cfg.record is not None or RECORDER.name in cfg.expect:
        names.append(RECORDER.name)
    return names


def build_overrides(cfg: BringupConfig) -> dict[str, dict[str, Any]]:
    """Per-node parameter overrides: node name -> {parameter: value} (on top of the file)."""
    out: dict[str, dict[str, Any]] = {}
    run_config = json.dumps(cfg.run_config(), sort_keys=True)
    for node in cfg.local_nodes():
        p: dict[str, Any] = {**sets_as_params(cfg.sets), **node.params}
        p["run_config"] = run_config
        if cfg.seed is not None:
            p["seed"] = int(cfg.seed)
        p["clock_mode"] = cfg.clock  # the plant and the current PI both honour it
        if node.name == PLANT:
            p["wait_for_goal"] = bool(cfg.wait_for_goal)
            p["expected_nodes"] = expected_nodes(cfg)
            if RECORDER.name in p["expected_nodes"]:
                p["recorder_lag"] = RECORDER_LAG
            if cfg.real_time_factor is not None:
                p["real_time_factor"] = float(cfg.real_time_factor)
        if node.name == CURRENT_PI and cfg.pi is not None:
            p["design"] = cfg.pi
        out[node.name] = p
    return out


def respawnable(cfg: BringupConfig, specs: Sequence[ProcessSpec]) -> list[str]:
    """Processes `--respawn` restarts: every one but the plant's (it owns sim time: if it
    dies the graph stops) and the composed process (it holds the plant)."""
    if not cfg.respawn:
        return []
    return [s.name for s in specs if s.name not in (PLANT, COMPOSED_NAME)]


def respawn_argv(spec: ProcessSpec) -> list[str]:
    """The command line of a restart: the same, and for the recorder `--resume` (the next
    file of the same bag)."""
    argv = list(spec.argv)
    if spec.name == RECORDER.name:
        argv.append("--resume")
    return argv


def build_process_specs(cfg: BringupConfig) -> list[ProcessSpec]:
    """The processes bringup starts: the recorder first (it must see everything), then
    the nodes (or one composed process)."""
    specs: list[ProcessSpec] = []
    params_file = Path(cfg.params_file).resolve()
    if cfg.record is not None:
        from twipr_bringup.bag.run_info import bringup_run_info  # the bag names its run

        specs.append(ProcessSpec(
            RECORDER.name,
            [cfg.python, "-m", RECORDER.module, str(Path(cfg.record).resolve()),
             "--run-info", json.dumps(bringup_run_info(cfg, build_overrides(cfg))),
             "--max-bag-size", str(cfg.max_bag_size),
             "--max-bag-duration", str(cfg.max_bag_duration)],
            stop_group=RECORDER.stop_group,
        ))
    overrides = build_overrides(cfg)
    if cfg.viz or cfg.foxglove is not None:  # the viewer's node, beside the graph
        host, port = cfg.foxglove or ("", 0)
        viz = {**sets_as_params(cfg.sets), "foxglove": cfg.foxglove is not None,
               **({"foxglove_host": host, "foxglove_port": port} if cfg.foxglove else {})}
        specs.append(ProcessSpec(VIZ.name, [cfg.python, "-m", VIZ.module,
                                            *node_args(params_file, VIZ.name, viz)],
                                 stop_group=VIZ.stop_group))
    if cfg.composed:
        specs.append(ProcessSpec(
            COMPOSED_NAME,
            [cfg.python, "-m", "twipr_bringup.launch.bringup", "--composed-child",
             json.dumps({"params_file": str(params_file), "overrides": overrides,
                         "nodes": [n.name for n in cfg.local_nodes()],
                         "replace": dict(cfg.replace)})],
            stop_group=0,
        ))
        return specs
    for node in cfg.local_nodes():
        specs.append(ProcessSpec(
            node.name,
            [cfg.python, "-m", node.module, *node_args(params_file, node.name,
                                                      overrides[node.name])],
            stop_group=node.stop_group,
        ))
    return specs


class GraphWatcher:
    """Prints when all expected nodes are ready (/twipr/ready) and when /clock moves, then
    watches /diagnostics: a node of the graph (here or elsewhere) silent for more than
    `stall_timeout` [s] of wall time is hung, stopped or gone; it is logged and reported
    as STALE on /diagnostics (`twipr_bringup: <node>`), and OK again once it answers.

    Runs its own rclpy Context (no signal handlers) in a daemon thread until `stop()`.
    """

    def __init__(self, expected: Sequence[str], log: Any, wait_for_goal: bool,
                 graph: Sequence[str] = (), stall_timeout: float = 3.0,
                 on_recorder_error: Any = None, run_id: str = "") -> None:
        self.on_recorder_error = on_recorder_error  # called once with the recorder's ERROR
        self.recorder_error: str | None = None
        self.stalls = StallDetector(graph, stall_timeout)
        self.run_id = run_id  # announcements of another run are not this graph's
        self.expected = set(expected)
        self.log = log
        self.wait_for_goal = wait_for_goal
        self.seen: set[str] = set()
        self.all_ready = threading.Event()
        self.clock_started = threading.Event()
        self._stop = threading.Event()
        self._stopping = threading.Event()  # the graph is being stopped: no stall reports
        self._thread = threading.Thread(target=self._run, name="ready-watcher", daemon=True)
        self._t0 = time.monotonic()
        self._died: list[tuple[str, int]] = []  # (node, exit code) to report (any thread)
        self._lock = threading.Lock()

    def died(self, name: str, code: int) -> None:
        """Node `name` died with exit `code` and is being respawned (thread-safe): report
        it ERROR on /diagnostics, and OK again once it answers."""
        with self._lock:
            self._died.append((name, code))

    def start(self) -> None:
        self._thread.start()

    def stopping(self) -> None:
        """The graph is being stopped on purpose: nodes going quiet now are not stalls."""
        self._stopping.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    @staticmethod
    def _report(pub: Any, name: str, level: int, message: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

        pub.publish(DiagnosticArray(status=[DiagnosticStatus(
            level=bytes([level]), name=f"twipr_bringup: {name}", message=message,
            hardware_id="twipr_bringup")]))

    def _run(self) -> None:
        try:
            import rclpy
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions

            from twipr_msgs_py.convert import stamp_to_sec
            from twipr_msgs_py.topics import CLOCK, DIAGNOSTICS, READY, split_run
        except ImportError as exc:  # pragma: no cover - rclpy is a dependency
            self.log(f"ready watcher disabled: {exc}")
            return
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("twipr_bringup_watcher", context=ctx,
                                     start_parameter_services=False)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)

            def on_ready(msg: Any) -> None:
                name, run = split_run(msg.data)
                if name in self.seen or (run and self.run_id and run != self.run_id):
                    return
                self.seen.add(name)
                if self.expected <= self.seen and not self.all_ready.is_set():
                    self.all_ready.set()
                    self.stalls.expect_all(time.monotonic())
                    dt = time.monotonic() - self._t0
                    self.log(f"all {len(self.expected)} nodes ready after {dt:.1f} s: "
                             f"{', '.join(sorted(self.expected))}")
                    if self.wait_for_goal:
                        self.log("waiting for a goal on /goal_pose "
                                 "(e.g. twipr-goal 1.0 0.0); sim time starts with it")

            def on_clock(msg: Any) -> None:
                if self.clock_started.is_set() or stamp_to_sec(msg.clock) <= 0.0:
                    return
                self.clock_started.set()
                self.log(f"ready: sim time started (/clock at {stamp_to_sec(msg.clock):.4f} s)")

            node.create_subscription(READY.msg_class, READY.name, on_ready, READY.qos())
            clock_sub = node.create_subscription(CLOCK.msg_class, CLOCK.name, on_clock,
                                                 CLOCK.qos())
            diag_pub = node.create_publisher(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                             DIAGNOSTICS.qos())

            def on_diagnostics(msg: Any) -> None:
                now = time.monotonic()
                for st in msg.status:  # a recorder that cannot write: the run is not kept
                    if (self.recorder_error is None and st.hardware_id == RECORDER.name
                            and st.name == f"{RECORDER.name}: recording"
                            and st.level[0] == ERROR):
                        self.recorder_error = st.message
                        if self.on_recorder_error is not None:
                            self.on_recorder_error(st.message)
                for name in {st.hardware_id for st in msg.status}:
                    if self.stalls.heard(name, now) == "back":
                        self.log(f"node {name} answers again")
                        self._report(diag_pub, name, 0, "answering again")

            node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name, on_diagnostics,
                                     DIAGNOSTICS.qos())
            next_check = time.monotonic() + 1.0
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.1)
                with self._lock:
                    died, self._died = self._died, []
                for name, code in died:
                    self.stalls.gone(name)
                    self._report(diag_pub, name, 2, f"process died (exit code {code}); "
                                 "respawning it")
                if self.clock_started.is_set() and clock_sub is not None:
                    node.destroy_subscription(clock_sub)  # 400 Hz: not needed any more
                    clock_sub = None
                if time.monotonic() >= next_check and not self._stopping.is_set():
                    next_check += 1.0
                    for name, silent in self.stalls.check(time.monotonic()):
                        self.log(f"node {name} has not answered for {silent:.1f} s of wall "
                                 "time: hung, stopped or gone")
                        self._report(diag_pub, name, 3,
                                     f"no /diagnostics for {silent:.1f} s: hung or gone")
            executor.shutdown()
            node.destroy_node()
        except Exception as exc:  # the watcher must never take bringup down
            self.log(f"graph watcher stopped: {exc!r}")
        finally:
            try:
                rclpy.shutdown(context=ctx)
            except Exception:
                pass


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="twipr-bringup",
        description="Start the TWIPR node graph (plant, estimator, LQR, the dual current PI) "
                    "and supervise it until Ctrl-C.",
    )
    p.add_argument("--clock", choices=CLOCK_MODES, default="lockstep",
                   help="lockstep: deterministic, as fast as the graph allows; realtime: "
                        "the same steps, never ahead of the wall clock (slows down when "
                        "the host is slow); freerun: steps on the wall-clock schedule, "
                        "late voltages held and counted (can fall on a slow host) "
                        "(default lockstep)")
    p.add_argument("--real-time-factor", type=float, default=None, metavar="F",
                   help="realtime/freerun: sim seconds per wall second (default: the "
                        "params file's real_time_factor, 1.0)")
    p.add_argument("--composed", action="store_true",
                   help="run all nodes in one process (faster in lockstep)")
    p.add_argument("--pi", choices=PI_DESIGNS, default=None,
                   help="current-loop design (default: the params file's, i.e. robust)")
    p.add_argument("--params", type=Path, default=DEFAULT_PARAMS_FILE,
                   help="ROS params file (default: %(default)s)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: params file)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="override one parameter of the params file on every node, dotted "
                        "key, YAML value (repeatable), e.g. --set robot.payload_mass=0.25")
    p.add_argument("--record", type=Path, default=None, metavar="DIR",
                   help="record every topic to an MCAP bag in DIR (twipr_recorder)")
    p.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES",
                   help="with --record: split the bag into files of about this size")
    p.add_argument("--max-bag-duration", type=float, default=0.0, metavar="S",
                   help="with --record: split the bag into files of S seconds of sim time")
    p.add_argument("--wait-for-goal", action="store_true",
                   help="hold sim time at 0 until the first goal arrives (reproducible runs)")
    p.add_argument("--sigint-timeout", type=float, default=10.0, metavar="S",
                   help="grace [s] after SIGINT before SIGTERM, per stop group")
    p.add_argument("--sigterm-timeout", type=float, default=5.0, metavar="S",
                   help="grace [s] after SIGTERM before SIGKILL, per stop group")
    p.add_argument("--nodes", default=None, metavar="NAME[,NAME...]",
                   help="start only these nodes of the graph (see --list-nodes); the "
                        "others are expected on other hosts of the same ROS_DOMAIN_ID")
    p.add_argument("--expect", default="", metavar="NAME[,NAME...]",
                   help=f"nodes beside the graph that run elsewhere and must be ready "
                        f"before sim time starts ({RECORDER.name})")
    p.add_argument("--list-nodes", action="store_true",
                   help="print the graph's node names, one a line, and exit")
    p.add_argument("--network", choices=NETWORKS, default=None,
                   help="DDS discovery: localhost (default, this host only) or subnet "
                        "(other hosts too; UDP transport). Sets ROS_AUTOMATIC_DISCOVERY_"
                        "RANGE and FASTDDS_BUILTIN_TRANSPORTS for the nodes")
    p.add_argument("--peer", action="append", default=[], metavar="IP",
                   help="a host to discover by unicast (ROS_STATIC_PEERS), repeatable; "
                        "works without multicast")
    p.add_argument("--stall-timeout", type=float, default=3.0, metavar="S",
                   help="a node silent on /diagnostics this long [s, wall time] is reported "
                        "as hung or gone (default 3)")
    p.add_argument("--respawn", action="store_true",
                   help="restart a node that dies (not the plant, which owns sim time: "
                        "then the graph stops) instead of stopping the graph; it rejoins "
                        "the running graph, a recorder goes on in the next bag file")
    p.add_argument("--replace", action="append", default=[], metavar="NODE=MODULE:CLASS",
                   help="run your own outer-loop controller (the per-tick contract, "
                        "docs/controller_contract.md) in that node's place, e.g. "
                        "twipr_lqr=examples.pole_placement:PolePlacement")
    p.add_argument("--viz", action="store_true",
                   help="also start twipr_viz: /robot_description and /twipr/markers for "
                        "RViz (fixed frame odom)")
    p.add_argument("--foxglove", action="store_true",
                   help="also start twipr_viz with a Foxglove WebSocket server (open "
                        "ws://HOST:PORT in the Foxglove app; docs/visualization.md)")
    p.add_argument("--foxglove-port", type=integer_in(1, 65535), default=DEFAULT_PORT,
                   metavar="P",
                   help="with --foxglove: TCP port (default %(default)s)")
    p.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="HOST",
                   help="with --foxglove: address to listen on (default %(default)s, this "
                        "host only)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the commands that would be started and exit")
    p.add_argument("--composed-child", default=None, help=argparse.SUPPRESS)
    return p


def _replacement(text: str) -> tuple[str, str]:
    """--replace NODE=MODULE:CLASS as (node, target)."""
    name, sep, target = text.partition("=")
    if not sep or not name.strip() or not target.strip():
        raise BringupError(f"--replace {text!r}: expected NODE=MODULE:CLASS")
    return name.strip(), target.strip()


def _composed_child(payload: str) -> int:
    """Inside the single --composed process: hand over to run_composed."""
    from twipr_bringup.launch.composed import run_composed

    data = json.loads(payload)
    return int(run_composed(data["params_file"], data["overrides"],
                            nodes=data.get("nodes"), replace=data.get("replace")) or 0)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of `twipr-bringup`; returns the process exit code."""
    args = _parser().parse_args(argv)
    if args.composed_child is not None:
        return _composed_child(args.composed_child)
    if args.list_nodes:
        for name in [*(n.name for n in NODES), RECORDER.name]:
            print(name)
        return 0
    try:
        cfg = BringupConfig(params_file=args.params, clock=args.clock,
                            real_time_factor=args.real_time_factor, composed=args.composed,
                            pi=args.pi, seed=args.seed, record=args.record,
                            max_bag_size=args.max_bag_size,
                            max_bag_duration=args.max_bag_duration,
                            wait_for_goal=args.wait_for_goal,
                            nodes=_names(args.nodes) if args.nodes is not None else None,
                            expect=_names(args.expect), respawn=args.respawn,
                            sets=tuple(args.sets), viz=args.viz,
                            foxglove=(args.foxglove_host, args.foxglove_port)
                            if args.foxglove else None,
                            replace=tuple(_replacement(r) for r in args.replace))
        for _, target in cfg.replace:  # imports here: a typo is one line, before any start
            load_controller(target)
        # every section against its schema, before any node starts: one line naming the
        # file, the key and the reason (twipr_bringup.params_check)
        from twipr_bringup.params_check import check_decided, check_params_file

        check_params_file(cfg.params_file, cfg.sets)
        check_decided(cfg.params_file, {n: list(p) for n, p in build_overrides(cfg).items()})
        network_env(args.network, args.peer, os.environ)
        bad_domain = domain_id_error(os.environ)
        if bad_domain:
            raise BringupError(bad_domain)
        if cfg.record is not None:  # a file, an old bag, a live one: refused before any start
            prepare_bag_dir(cfg.record, create=False)
        if cfg.foxglove is not None and not args.dry_run:  # before any node starts
            busy = port_free(*cfg.foxglove)
            if busy:
                raise BringupError(f"--foxglove: {busy}")
        apply_loopback_profile(os.environ)  # loopback only, unless the user asked otherwise
    except ValueError as exc:
        print(f"twipr-bringup: error: {exc}", file=sys.stderr)
        return 2
    specs = build_process_specs(cfg)
    if args.dry_run:
        for spec in specs:
            print(" ".join(spec.argv))
        return 0

    watched = [n.name for n in NODES]  # a recorder reports on /diagnostics too
    watched += [RECORDER.name] if RECORDER.name in expected_nodes(cfg) else []
    watcher = GraphWatcher(expected_nodes(cfg), None, cfg.wait_for_goal,
                           graph=watched, stall_timeout=args.stall_timeout,
                           run_id=cfg.run_config().get("run_id", ""))
    tally = PublishedTally()
    sup = Supervisor(specs, sigint_timeout=args.sigint_timeout,
                     sigterm_timeout=args.sigterm_timeout, respawn=respawnable(cfg, specs),
                     respawn_argv=respawn_argv, on_respawn=watcher.died, on_line=tally.feed)
    watcher.log = sup.log
    # the children import meanwhile, held at their start gate (twipr_msgs_py.start_gate):
    # none joins the domain before this look at it
    try:
        sup.prestart()
        try:  # one graph per domain: refuse if another one runs there
            check_domain([n.name for n in cfg.local_nodes()]
                         + ([RECORDER.name] if cfg.record is not None else []))
            if cfg.record is not None:
                prepare_bag_dir(cfg.record)
        except BaseException:
            sup.abort()
            raise
    except ValueError as exc:  # SupervisorError, DomainTakenError, a bag folder
        print(f"twipr-bringup: error: {exc}", file=sys.stderr)
        return 2

    def on_recorder_error(message: str) -> None:  # from the watcher's thread
        if cfg.respawn:
            sup.log(f"the recorder cannot write ({message}); --respawn: the graph goes on, "
                    "NOT recorded from here on")
            return
        sup.log(f"the recorder cannot write ({message}): stopping the graph "
                "(--respawn keeps it running unrecorded)")
        watcher.stopping()
        sup.request_stop()

    watcher.on_recorder_error = on_recorder_error
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    here = "" if cfg.nodes is None else f" ({', '.join(cfg.nodes)}; the rest elsewhere)"
    peers = os.environ.get("ROS_STATIC_PEERS")
    sup.log(f"starting {len(specs)} process(es){here}: clock={cfg.clock}, "
            f"{'composed' if cfg.composed else 'one process per node'}, "
            f"ROS_DOMAIN_ID={domain}, discovery {discovery_label(os.environ)}"
            f"{', peers ' + peers if peers else ''}, params {cfg.params_file}"
            + (f", run {watcher.run_id}" if watcher.run_id else ""))

    def on_signal(signum: int, _frame: Any) -> None:
        name = signal.Signals(signum).name
        sup.log(f"{name} received: shutting down" if not sup._stop_requested
                else f"{name} received again: skipping grace periods")
        watcher.stopping()
        sup.request_stop()

    on_stop_signals(on_signal)
    if cfg.respawn and cfg.composed:
        sup.log("--respawn: the composed process holds the plant; it is not respawned")
    sup.start()
    watcher.start()
    result: SupervisorResult = sup.run()
    watcher.stop()
    if result.respawned:
        sup.log("respawned: " + ", ".join(f"{lb} {n}x" for lb, n in result.respawned.items()))
    if result.died is not None:
        why = " (refused to start, see its line above)" if result.died_code == 2 else ""
        sup.log(f"node {result.died} died with exit code {result.died_code}{why}; "
                "the graph was stopped")
    elif result.killed:
        sup.log(f"shutdown needed SIGKILL for: {', '.join(result.killed)}")
    else:
        sup.log("all processes stopped cleanly")
    code = result.exit_code
    if watcher.recorder_error is not None:
        sup.log(f"the recording failed: {watcher.recorder_error}")
        code = 1
    if cfg.record is not None and cfg.nodes is None:
        check = compare_recording(cfg.record, tally, [*(n.name for n in NODES),
                                                      RECORDER.name])
        sup.log(check.summary)
        if not check.complete:
            code = 1
    return code


if __name__ == "__main__":
    raise SystemExit(main())
