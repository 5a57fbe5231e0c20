"""End to end, as a user runs it: twipr-bringup, twipr-goal, real processes, real Fast DDS.

Three graph runs, shared by the assertions through module-scoped fixtures (each run has
its own ROS_DOMAIN_ID, derived from the pid and a counter):

- separate processes plus the recorder, 1 m goal (seed 7, --wait-for-goal): Sec. 5
  figures, every periodic topic's rate (from the bag), clean shutdown on SIGINT;
- the same in one composed process, then a second goal with a turn, stopped with SIGTERM;
- composed in paced realtime, same seed and goal: the same trajectory as lockstep, never
  ahead of the wall clock, balanced at whatever pace the host allows.

Killed and hung nodes are tests/e2e/test_faults.py's (one graph for all of them).

The first run's bag is also checked as a file (mcap reader with CRC validation, summary,
chunk indexes, statistics; every message decoded by mcap-ros2-support), against what the
nodes say they published (their ``published: /topic=N ...`` shutdown line), against the
live /odom and /ground_truth/odom values, and reviewed offline (twipr-review) with the
live run's figures. No assertion depends on the host's speed: every wait is for an
event, and the realtime bound holds however slow the host is.

The probe is an rclpy node in this process on its own Context; it subscribes raw (CDR)
to the 400 Hz odometry topics and reads header stamps from the bytes.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from domains import fresh_domain

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

import rclpy  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rclpy.task import Future  # noqa: E402

from twipr_bringup import graph  # noqa: E402
from twipr_bringup.graph import NODES  # noqa: E402
from twipr_bringup.launch.supervisor import pid_alive  # noqa: E402
from twipr_bringup.metrics import (  # noqa: E402
    METRIC_KEYS,
    PAPER_BAR,
    check_bar,
    run_metrics,
)
from twipr_bringup.processes import LineCollector  # noqa: E402
from twipr_msgs_py import topics as tp  # noqa: E402
from twipr_msgs_py.cdr import leading_stamp_ns  # noqa: E402
from twipr_msgs_py.convert import (  # noqa: E402
    odometry_values,
    quaternion_to_yaw_pitch,
    stamp_to_sec,
)
from twipr_msgs_py.node import make_executor  # noqa: E402

SEED = 7
RUN_END = 4.6  # [s] sim time each 1 m run goes to (reach ≤ PAPER_BAR.reach_time_s + margin)
WALL_TIMEOUT = 240.0  # [s] per run; generous for a loaded 2-core machine
PERIODIC = [s for s in tp.TOPICS if s.rate_hz is not None]




cdr_stamp_ns = leading_stamp_ns

class Probe:
    """Raw subscriptions on the graph's topics, spun in a thread.

    EventsExecutor, spun in C++ between 0.1 s slices, so it keeps up with a fast graph.
    """

    def __init__(self, domain: int, topics: list[tp.TopicSpec], keep: tuple[str, ...]):
        from rclpy.signals import SignalHandlerOptions

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("e2e_probe", context=self.ctx,
                                      start_parameter_services=False)
        self.stamps: dict[str, list[int]] = {s.name: [] for s in topics}
        self.arrivals: dict[str, list[float]] = {s.name: [] for s in topics}  # monotonic [s]
        self.raw: dict[str, list[bytes]] = {name: [] for name in keep}
        self.plans: list[Any] = []
        self.subs = []
        for spec in topics:
            qos = QoSProfile(depth=tp.RELIABLE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
            self.subs.append(self.node.create_subscription(
                spec.msg_class, spec.name, self._callback(spec.name), qos, raw=True))
        self.node.create_subscription(tp.PLAN.msg_class, tp.PLAN.name, self.plans.append,
                                      tp.PLAN.qos())
        # EventsExecutor: the SingleThreadedExecutor rebuilds its wait set in Python for
        # every callback (~0.4 ms), too slow for two 400 Hz topics of a graph at 4x
        self.executor = make_executor("events", context=self.ctx)
        self.executor.add_node(self.node)
        self._done = Future()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _callback(self, name: str):
        stamps = self.stamps[name]
        arrivals = self.arrivals[name]
        raw = self.raw.get(name)

        def cb(data: bytes) -> None:
            arrivals.append(time.monotonic())
            stamps.append(cdr_stamp_ns(data))
            if raw is not None:
                raw.append(bytes(data))
        return cb

    def _spin(self) -> None:
        try:
            while not self._done.done():
                self.executor.spin_until_future_complete(self._done, timeout_sec=0.1)
        except Exception:
            pass

    def wait_matched(self, timeout: float) -> bool:
        """Until every probed topic has a matched publisher (so nothing is missed)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(sub.get_publisher_count() > 0 for sub in self.subs):
                return True
            time.sleep(0.05)
        return False

    def sim_time(self) -> float:
        s = self.stamps.get(tp.GROUND_TRUTH.name) or [0]
        return s[-1] * 1e-9 if s else 0.0

    def close(self) -> None:
        if not self._done.done():
            self._done.set_result(True)
        self.thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)

    def odometry(self, name: str) -> tuple[list[float], ...]:
        """(t, X, Y, yaw, pitch) lists of an Odometry topic, deserialized now."""
        cls = tp.GROUND_TRUTH.msg_class
        out: tuple[list[float], ...] = ([], [], [], [], [])
        for data in self.raw[name]:
            msg = deserialize_message(data, cls)
            X, Y, yaw, pitch, *_ = odometry_values(msg)
            for lst, v in zip(out, (stamp_to_sec(msg.header.stamp), X, Y, yaw, pitch),
                              strict=True):
                lst.append(v)
        return out


@dataclass
class GraphRun:
    """One twipr-bringup process plus the probe, with helpers to drive it."""

    args: list[str]
    topics: list[tp.TopicSpec]
    keep: tuple[str, ...] = (tp.GROUND_TRUTH.name, tp.ODOM.name)
    domain: int = field(default_factory=fresh_domain)
    lines: list[str] = field(default_factory=list)
    bag: Any = None
    goal_result: dict[str, Any] | None = None
    goal_rc: int | None = None
    goal_output: str = ""
    goal_sent_wall: float = 0.0  # monotonic [s] just before the last twipr-goal started
    rc: int | None = None

    def __post_init__(self) -> None:
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain))
        self.probe = Probe(self.domain, self.topics, self.keep)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "twipr_bringup.launch.bringup", *self.args], env=self.env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.collected = LineCollector(self.proc)
        self.lines = self.collected.lines

    @property
    def output(self) -> str:
        return self.collected.output

    def goal(self, *argv: str, timeout: float = WALL_TIMEOUT) -> None:
        """Run twipr-goal in its own process (--json) and keep its result.

        Waits first until the probe is matched with the graph's publishers: with
        --wait-for-goal nothing is published before the goal, so the probe sees all.
        """
        assert self.probe.wait_matched(timeout), self.output[-3000:]
        self.goal_sent_wall = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.goal", *argv, "--json",
                            "--timeout", str(timeout)], env=self.env, capture_output=True,
                           text=True, timeout=timeout + 60)
        self.goal_rc, self.goal_output = r.returncode, r.stdout + r.stderr
        js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
        self.goal_result = json.loads(js[-1]) if js else None

    def until_sim(self, t: float, timeout: float = WALL_TIMEOUT) -> bool:
        end = time.monotonic() + timeout
        while self.probe.sim_time() < t and time.monotonic() < end:
            if self.proc.poll() is not None:
                return False
            time.sleep(0.05)
        return self.probe.sim_time() >= t

    def child_pids(self) -> dict[str, int]:
        pids = {}
        for ln in self.lines:
            m = re.search(r"process started with pid \[(\d+)\]: (\S+)", ln)
            if m:
                pids[m.group(2)] = int(m.group(1))
        return pids

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.rc = self.proc.wait()
        self.collected.join()
        return self.rc

    def close(self) -> None:
        if self.proc.poll() is None:
            self.stop(signal.SIGKILL, timeout=10.0)
        for pid in self.child_pids().values():  # never leave a node running
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.probe.close()


def one_meter_run(args: list[str], topics: list[tp.TopicSpec], stop_sig: int) -> GraphRun:
    run = GraphRun(["--wait-for-goal", "--seed", str(SEED), *args], topics)
    try:
        run.goal("1.0", "0.0", "--wait")
        run.until_sim(RUN_END)
        run.stop(stop_sig)
    except BaseException:
        run.close()
        raise
    return run


@pytest.fixture(scope="module")
def separate(tmp_path_factory):
    bag = tmp_path_factory.mktemp("separate") / "bag"
    run = one_meter_run(["--record", str(bag)], [tp.GROUND_TRUTH, tp.ODOM], signal.SIGINT)
    run.bag = bag
    yield run
    run.close()


@pytest.fixture(scope="module")
def bag_stamps(separate) -> dict[str, list[int]]:
    """Header stamps per topic, in file order, from the separate run's MCAP bag.

    The 4 kHz topics come from the recorder (twipr_recorder, part of the graph), not from
    a probe in this process: a Python subscriber here cannot keep up with three 4 kHz
    topics when lockstep runs faster than real time, and would lose samples itself.
    """
    from mcap.reader import make_reader

    files = sorted(separate.bag.glob("*.mcap"))
    assert files, f"no .mcap in {separate.bag}: {separate.output[-2000:]}"
    out: dict[str, list[int]] = {s.name: [] for s in PERIODIC}
    with open(files[0], "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic in out:
                out[channel.topic].append(cdr_stamp_ns(message.data))
    return out


# [m, m, rad]: the second goal of the composed run, 2 m behind the robot at (1, 0, 0) and a
# quarter turn: the plan rolls back within the motors' envelope, then turns
TURN_GOAL = (-1.0, 0.0, math.pi / 2)


@dataclass
class GoalOutcome:
    rc: int | None
    output: str
    result: dict[str, Any] | None
    metrics: dict[str, Any] | None = None


@pytest.fixture(scope="module")
def composed():
    """Composed lockstep: the 1 m goal (as `separate`), then a goal with a turn."""
    run = GraphRun(["--wait-for-goal", "--seed", str(SEED), "--composed"],
                   [tp.GROUND_TRUTH, tp.ODOM])
    try:
        run.goal("1.0", "0.0", "--wait")
        first = GoalOutcome(run.goal_rc, run.goal_output, run.goal_result)
        first.metrics = ground_truth_metrics(run, (1.0, 0.0, 0.0)) if run.goal_rc == 0 \
            else None
        run.until_sim(RUN_END)
        run.goal(*(str(v) for v in (TURN_GOAL[0], TURN_GOAL[1], math.degrees(TURN_GOAL[2]))),
                 "--wait", "--tolerance", "0.03")
        run.turn = GoalOutcome(run.goal_rc, run.goal_output, run.goal_result)
        run.until_sim(run.probe.sim_time() + 0.3)
        if run.turn.rc == 0:
            run.turn.metrics = ground_truth_metrics(run, TURN_GOAL)
        run.drive = teleop_drive(run)
        run.stop(signal.SIGTERM)
        run.goal_rc, run.goal_output, run.goal_result = first.rc, first.output, first.result
        run.first_metrics = first.metrics
    except BaseException:
        run.close()
        raise
    yield run
    run.close()


def teleop_drive(run: GraphRun, speed: float = 0.3, sim_s: float = 1.5) -> dict[str, Any]:
    """Velocity commands from outside the project's nodes, as teleop_twist_keyboard sends
    them: geometry_msgs/Twist on /cmd_vel at 50 Hz of wall time while `sim_s` of sim time
    pass, then silence; returns where the robot was before, at the last command and at
    rest, and its largest |pitch| meanwhile."""
    from geometry_msgs.msg import Twist

    pub = run.probe.node.create_publisher(Twist, "/cmd_vel", 10)
    end = time.monotonic() + WALL_TIMEOUT
    while pub.get_subscription_count() < 1 and time.monotonic() < end:
        time.sleep(0.05)
    n0 = len(run.probe.raw[tp.GROUND_TRUTH.name])
    t0 = run.probe.sim_time()
    msg = Twist()
    msg.linear.x = speed
    while run.probe.sim_time() < t0 + sim_s and time.monotonic() < end:
        pub.publish(msg)
        time.sleep(0.02)  # the sender's rate, as a teleop's; nothing waits on it
    n1 = len(run.probe.raw[tp.GROUND_TRUTH.name])
    run.until_sim(run.probe.sim_time() + 3.0)  # the timeout, a planned stop, holding
    t, X, Y, _, pitch = run.probe.odometry(tp.GROUND_TRUTH.name)
    i_rest = next(i for i, tk in enumerate(t) if tk >= t[-1] - 0.5)
    return {"start": (X[n0], Y[n0]), "last_command": (X[n1 - 1], Y[n1 - 1]),
            "end": (X[-1], Y[-1]), "rest_from": (X[i_rest], Y[i_rest]),
            "pitch_max_deg": max(abs(math.degrees(p)) for p in pitch[n0:])}


def ground_truth_metrics(run: GraphRun, goal: tuple[float, float, float]) -> dict[str, Any]:
    assert run.goal_result is not None, run.goal_output + "\n" + run.output[-3000:]
    t_goal = run.goal_result["t_goal"]
    t, X, Y, yaw, pitch = run.probe.odometry(tp.GROUND_TRUTH.name)
    i = next(k for k, tk in enumerate(t) if tk >= t_goal - 1e-9)
    return run_metrics(t[i:], X[i:], Y[i:], yaw[i:], pitch[i:], goal, t_goal)


def assert_paper_bar(run: GraphRun, m: dict[str, Any] | None = None) -> None:
    """The paper's bar (metrics.PAPER_BAR) on the ground truth (`m`: its metrics, default:
    computed from the run's probe after its last goal) and on what twipr-goal saw."""
    assert run.goal_rc == 0, run.goal_output + "\n" + run.output[-3000:]
    m = ground_truth_metrics(run, (1.0, 0.0, 0.0)) if m is None else m
    print("ground truth:", m)
    assert check_bar(m) == [], m
    odom = run.goal_result["odom"]  # what twipr-goal saw on /odom
    print("odom:", odom, "reach (held):", run.goal_result["reach_time_s"])
    assert run.goal_result["arrived"]
    gaps = run.goal_result["odom_gaps"]
    if gaps:
        # a reader starved by a loaded host loses samples of a lockstep graph several
        # times faster than real time (a KEEP_LAST history): twipr-goal must say so, and
        # its reach time across the gap is then not the robot's (the ground truth's is)
        print("twipr-goal lost /odom samples:", gaps)
        assert "lost about" in run.goal_output, run.goal_output
        return
    assert check_bar(odom) == [], odom
    assert run.goal_result["reach_time_s"] <= PAPER_BAR.reach_time_s


def assert_clean_shutdown(run: GraphRun, n_children: int) -> None:
    assert run.rc == 0, run.output[-3000:]
    pids = run.child_pids()
    assert len(pids) == n_children, pids
    assert "ready: sim time started" in run.output
    assert "all processes stopped cleanly" in run.output
    for label, pid in pids.items():
        assert f"process has finished cleanly [pid {pid}]: {label}" in run.output
        assert not pid_alive(pid), f"{label} (pid {pid}) still running"


# --- separate processes ----------------------------------------------------------------

def test_separate_processes_reach_1m_as_in_the_paper(separate):
    assert_paper_bar(separate)


def test_separate_processes_shut_down_cleanly_on_sigint(separate):
    assert_clean_shutdown(separate, n_children=len(NODES) + 1)  # nodes + recorder
    # the watcher counts what the plant waits for: the other nodes and the recorder
    assert f"all {len(NODES) - 1 + 1} nodes ready" in separate.output


@pytest.mark.parametrize("spec", PERIODIC, ids=[s.name for s in PERIODIC])
def test_topic_rates_in_sim_time_have_no_gaps(bag_stamps, spec):
    stamps = bag_stamps[spec.name]
    period_ns = round(1e9 / spec.rate_hz)
    # The plant announces /clock = 0 once before time starts (so sim-time clients have a
    # clock), and a lockstep stall re-sends a step's messages (every node answers a
    # repeated stamp with its previous answer): a repeated stamp is not a gap.
    stamps = [t for i, t in enumerate(stamps) if i == 0 or t != stamps[i - 1]]
    assert len(stamps) >= 0.9 * RUN_END * spec.rate_hz, (spec.name, len(stamps))
    odd = [(i, a, b) for i, (a, b) in enumerate(itertools.pairwise(stamps))
           if b - a != period_ns]
    assert not odd, f"{spec.name}: {len(odd)} of {len(stamps)} steps off the period, " \
                    f"first (index, stamp, next stamp) [ns]: {odd[:5]}"
    measured = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
    assert math.isclose(measured, spec.rate_hz, rel_tol=1e-9)


# --- the recorded bag: file, completeness, values, offline review ------------------------

_PUBLISHED = re.compile(r"\[(\w+)\]: published: (.*)$")
RECORDER = graph.RECORDER.name


def published_counts(output: str) -> dict[str, dict[str, int]]:
    """node -> {topic: messages} from the nodes' ``published: /t=N ...`` shutdown lines."""
    out: dict[str, dict[str, int]] = {}
    for line in output.splitlines():
        m = _PUBLISHED.search(line)
        if m:
            out[m.group(1)] = {t: int(n) for t, n in
                               (tok.rsplit("=", 1) for tok in m.group(2).split())}
    return out


def odometry_fields(msg: Any) -> tuple:
    """Every value of a nav_msgs/Odometry (rclpy message or mcap-ros2 decoded object)."""
    h, p, t = msg.header, msg.pose, msg.twist
    return (h.stamp.sec, h.stamp.nanosec, h.frame_id, msg.child_frame_id,
            p.pose.position.x, p.pose.position.y, p.pose.position.z,
            p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
            p.pose.orientation.w, *(float(c) for c in p.covariance),
            t.twist.linear.x, t.twist.linear.y, t.twist.linear.z,
            t.twist.angular.x, t.twist.angular.y, t.twist.angular.z,
            *(float(c) for c in t.covariance))


@dataclass
class DecodedBag:
    file: Path
    counts: Counter  # topic -> messages (decoded)
    odometry: dict[str, dict[int, tuple]]  # topic -> stamp [ns] -> odometry_fields
    ready: list[str]  # /twipr/ready payloads
    channels: dict[int, str]  # channel id -> topic


@pytest.fixture(scope="module")
def bag_decoded(separate) -> DecodedBag:
    """One pass over the bag with CRC validation, every message decoded (mcap-ros2)."""
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(separate.bag.glob("*.mcap"))
    assert len(files) == 1, f"{files}: {separate.output[-2000:]}"
    odo = {tp.GROUND_TRUTH.name: {}, tp.ODOM.name: {}}
    counts: Counter = Counter()
    ready: list[str] = []
    channels: dict[int, str] = {}
    with open(files[0], "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            assert msg is not None
            channels[channel.id] = channel.topic
            counts[channel.topic] += 1
            if channel.topic in odo:
                fields_ = odometry_fields(msg)
                odo[channel.topic][fields_[0] * 1_000_000_000 + fields_[1]] = fields_
            elif channel.topic == tp.READY.name:
                ready.append(msg.data)
    return DecodedBag(files[0], counts, odo, ready, channels)


def test_bag_is_a_valid_indexed_mcap_and_every_message_decodes(bag_decoded):
    import zlib

    from mcap.reader import make_reader

    data = bag_decoded.file.read_bytes()
    with open(bag_decoded.file, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        # reading through the chunk indexes (seeking reader) finds the same messages
        indexed = Counter(ch.topic for _s, ch, _m in reader.iter_messages())
    assert summary.chunk_indexes and len(summary.chunk_indexes) == stats.chunk_count
    assert all(ci.message_index_offsets and ci.compressed_size > 0
               for ci in summary.chunk_indexes)
    assert stats.message_count == sum(bag_decoded.counts.values()) == sum(indexed.values())
    assert indexed == bag_decoded.counts
    assert {bag_decoded.channels[c]: n for c, n in stats.channel_message_counts.items()} \
        == dict(bag_decoded.counts)
    assert stats.channel_count == len(summary.channels)
    # every channel with messages decoded (a recorded topic without messages has a
    # channel too, as rosbag2 lists it)
    assert set(bag_decoded.channels.values()) == {
        summary.channels[c].topic for c, n in stats.channel_message_counts.items() if n > 0}
    assert stats.schema_count == len(summary.schemas)
    # summary CRC (the readers do not check it): Footer = opcode, length, summary_start,
    # summary_offset_start, summary_crc, then the closing magic
    assert data[-8:] == b"\x89MCAP0\r\n"
    opcode, _len, summary_start, _off, crc = struct.unpack("<BQQQI", data[-37:-8])
    assert opcode == 0x02 and summary_start > 0 and crc != 0
    assert zlib.crc32(data[summary_start:-12]) == crc
    print("bag:", stats.message_count, "messages,", stats.chunk_count, "chunks,",
          dict(sorted(bag_decoded.counts.items())))


def test_bag_has_every_message_the_nodes_published(separate, bag_decoded, bag_stamps):
    per_node = published_counts(separate.output)
    # the recorder says what it published of the recorded topics (its ready message)
    assert set(per_node) == {n.name for n in NODES} | {RECORDER}, separate.output[-3000:]
    published: Counter = Counter()
    for counts in per_node.values():
        published.update(counts)
    # not published by the nodes: the goal
    expected = dict(published)
    resends = separate.goal_output.count("sending it again")
    expected[tp.GOAL_POSE.name] = 1 + resends
    # "<node> <run id>" (the recorder's own: its name only), all of one run
    ready = [tp.split_run(r) for r in bag_decoded.ready]
    assert sorted(n for n, _ in ready) == sorted([*(n.name for n in NODES), RECORDER])
    assert len({run for _, run in ready if run}) == 1, ready
    clock_zero = sum(1 for s in bag_stamps[tp.CLOCK.name] if s == 0)
    if bag_decoded.counts[tp.CLOCK.name] == expected[tp.CLOCK.name] - 1 and clock_zero == 1:
        # the plant's /clock = 0 announce (sent when its publisher is created, before any
        # subscription can have matched) did not reach the recorder: volatile QoS
        print("/clock: the pre-start announce was sent before the recorder matched")
        expected[tp.CLOCK.name] -= 1
    print("published:", dict(sorted(expected.items())))
    # /diagnostics runs on the wall clock from each node's start, some of it before the
    # recorder has matched it (volatile); the rest must be there
    diagnostics = expected.pop(tp.DIAGNOSTICS.name)
    counts = dict(bag_decoded.counts)
    assert counts.pop(tp.DIAGNOSTICS.name) > 0 and diagnostics > 0  # + bringup's own
    for spec in tp.VIZ_TOPICS:  # derived by the recorder itself (/tf, the URDF, markers)
        assert counts.pop(spec.name, 0) > 0, spec.name
    if counts.get(tp.GOAL_POSE.name, 0) == expected[tp.GOAL_POSE.name] - 1:
        # /goal_pose is volatile (RViz's is): a goal sent while the recorder's reader had
        # not yet matched twipr-goal's writer is not delivered to it (REFERENCE §10); the
        # goal is still in the bag as the end of the latched /plan
        print("/goal_pose: sent before the recorder's reader matched")
        expected[tp.GOAL_POSE.name] -= 1
        assert any(ready == "twipr_recorder" for ready in bag_decoded.ready)
        assert counts[tp.PLAN.name] >= 1
    assert {t: n for t, n in counts.items() if n} == {t: n for t, n in expected.items() if n}
    assert published[tp.MOTOR_CURRENTS.name] >= RUN_END * tp.MOTOR_CURRENTS.rate_hz
    assert "nothing lost" in separate.output


@pytest.mark.parametrize("topic", [tp.GROUND_TRUTH.name, tp.ODOM.name])
def test_bag_values_equal_the_live_ones(separate, bag_decoded, topic):
    cls = tp.GROUND_TRUTH.msg_class
    live: dict[int, tuple] = {}
    for data in separate.probe.raw[topic]:
        f_ = odometry_fields(deserialize_message(data, cls))
        stamp = f_[0] * 1_000_000_000 + f_[1]
        # a stamp twice only as a lockstep re-send: the same answer again, value for value
        assert live.setdefault(stamp, f_) == f_, f"stamp {stamp} twice with other values"
    bag = bag_decoded.odometry[topic]
    assert set(live) <= set(bag)
    # the probe may miss what the plant sent in its last instant before it stopped (the
    # writer goes away before every reader has acknowledged); nothing before that
    missing = sorted(k for k in set(bag) - set(live) if k < max(live))
    assert not missing, f"{len(missing)} not seen live, first at {missing[:3]} ns"
    differ = [k for k in live if live[k] != bag[k]]  # exact float equality
    assert not differ, f"{len(differ)} of {len(live)} differ, first at {differ[:3]} ns"
    print(f"{topic}: {len(live)} samples identical live and in the bag")


def bag_ground_truth_metrics(run: GraphRun, bag: DecodedBag,
                             goal: tuple[float, float, float]) -> dict[str, Any]:
    """run_metrics of the bag's /ground_truth/odom after the run's goal."""
    t_goal = run.goal_result["t_goal"]
    rows = [(k * 1e-9, f[4], f[5], *quaternion_to_yaw_pitch(*f[7:11]))
            for k, f in sorted(bag.odometry[tp.GROUND_TRUTH.name].items())
            if k * 1e-9 >= t_goal - 1e-9]
    t, X, Y, yaw, pitch = (list(c) for c in zip(*rows, strict=True))
    return run_metrics(t, X, Y, yaw, pitch, goal, t_goal)


def test_review_of_the_bag_reports_the_live_figures(separate, bag_decoded):
    r = subprocess.run([sys.executable, "-m", "twipr_bringup.review.cli", str(separate.bag),
                        "--json", "--no-figures", "--quiet"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (review,) = json.loads(r.stdout).values()
    # the figures of the bag's ground truth, which equals the live one sample for sample
    # (test above; the bag may hold the plant's very last sample on top)
    live = bag_ground_truth_metrics(separate, bag_decoded, (1.0, 0.0, 0.0))
    print("review:", {k: review[k] for k in METRIC_KEYS}, "\nlive:  ", live)
    for key in METRIC_KEYS:
        if isinstance(live[key], bool) or live[key] is None:
            assert review[key] == live[key], key
        else:
            assert review[key] == pytest.approx(live[key], abs=1e-9), key
    # what twipr-goal printed: its ground truth ends once it saw the arrival (held 0.5 s),
    # earlier than the bag, so the final errors are of another instant; the reach time
    # and the pitch extrema (during the move) are the same, its yaw range lies inside
    goal = separate.goal_result["ground_truth"]
    for key in ("reach_time_s", "pitch_min_deg", "pitch_max_deg"):
        assert review[key] == pytest.approx(goal[key], abs=1e-9), key
    assert review["fallen"] == goal["fallen"] is False
    assert review["yaw_min_deg"] <= goal["yaw_min_deg"] + 1e-9
    assert review["yaw_max_deg"] >= goal["yaw_max_deg"] - 1e-9
    counts = review["bag"]["counts"]
    assert counts[tp.GROUND_TRUTH.name] == len(separate.probe.raw[tp.GROUND_TRUTH.name])


# --- composed --------------------------------------------------------------------------

def test_composed_reaches_1m_as_in_the_paper(composed):
    assert_paper_bar(composed, composed.first_metrics)


def test_composed_shuts_down_cleanly_on_sigterm(composed):
    assert_clean_shutdown(composed, n_children=1)


def test_composed_and_separate_runs_are_identical(separate, composed):
    a = separate.probe.raw[tp.GROUND_TRUTH.name]
    b = composed.probe.raw[tp.GROUND_TRUTH.name]
    sa = {cdr_stamp_ns(d): d for d in a}
    sb = {cdr_stamp_ns(d): d for d in b}
    # up to RUN_END: the composed run gets its second goal later
    common = sorted(k for k in set(sa) & set(sb) if k <= RUN_END * 1e9)
    # the probe here may miss samples on a starved host (it is not part of lockstep):
    # every sample both runs delivered is compared, spread over the whole move
    assert len(common) >= 0.5 * RUN_END * tp.GROUND_TRUTH.rate_hz
    assert common[-1] >= (RUN_END - 0.5) * 1e9
    assert all(sa[k] == sb[k] for k in common)


# --- a goal with a turn ----------------------------------------------------------------

def test_goal_with_a_turn(composed):
    turn = composed.turn
    assert turn.rc == 0, turn.output + "\n" + composed.output[-3000:]
    m = turn.metrics
    print("turn, ground truth:", m, "reach (odom, held):", turn.result["reach_time_s"])
    assert not m["fallen"]
    assert m["final_position_error_m"] <= 0.02
    assert m["final_yaw_error_deg"] <= 2.0
    assert m["reach_time_s"] is not None
    assert max(-m["pitch_gravity_min_deg"], m["pitch_gravity_max_deg"]) <= 3.0
    # reversed, never turned around: the heading stays between the start's and the goal's
    assert -2.0 <= m["yaw_min_deg"] and m["yaw_max_deg"] <= 92.0


def test_velocity_commands_from_a_teleop_drive_and_stop_it(composed):
    """/cmd_vel from a plain rclpy publisher: the robot drives along its heading (+Y after
    the turn goal), stops after the command timeout and holds, upright."""
    d = composed.drive
    print("teleop drive:", d)
    moved = math.dist(d["start"], d["end"])
    assert moved > 0.1, d
    assert d["end"][1] - d["start"][1] > 0.1  # along the heading after the quarter turn
    assert math.dist(d["rest_from"], d["end"]) < 0.005  # at rest, holding where it stopped
    assert d["pitch_max_deg"] <= 3.0
    assert "velocity mode at" in composed.output and "velocity mode ended" in composed.output


# --- paced realtime ------------------------------------------------------------------

@pytest.fixture(scope="module")
def realtime():
    run = GraphRun(["--composed", "--clock", "realtime", "--wait-for-goal",
                    "--seed", str(SEED)], [tp.GROUND_TRUTH], keep=(tp.GROUND_TRUTH.name,))
    try:
        run.goal("1.0", "0.0", "--wait")
        run.stop()
    except BaseException:
        run.close()
        raise
    yield run
    run.close()


def test_realtime_is_lockstep_paced_the_same_trajectory(realtime, composed):
    """Same seed, same goal: paced realtime steps exactly as lockstep does."""
    assert realtime.goal_rc == 0, realtime.goal_output + "\n" + realtime.output[-3000:]
    a = {cdr_stamp_ns(d): d for d in realtime.probe.raw[tp.GROUND_TRUTH.name]}
    b = {cdr_stamp_ns(d): d for d in composed.probe.raw[tp.GROUND_TRUTH.name]}
    common = sorted(k for k in set(a) & set(b) if k <= RUN_END * 1e9)
    arrival = realtime.goal_result["ground_truth"]["reach_time_s"]
    assert len(common) >= 0.5 * arrival * tp.GROUND_TRUTH.rate_hz  # see the test above
    assert common[-1] >= (arrival - 0.5) * 1e9
    assert all(a[k] == b[k] for k in common), "realtime and lockstep trajectories differ"
    assert_paper_bar(realtime)


def test_realtime_is_never_ahead_of_the_wall_clock(realtime):
    """Sim time t arrives at the probe no earlier than t / real_time_factor (1) after the
    goal was sent: sim time cannot start before its goal, and each step waits for its
    wall time. A slow host only makes sim time later, never earlier."""
    w0 = realtime.goal_sent_wall
    stamps = realtime.probe.stamps[tp.GROUND_TRUTH.name]
    arrivals = realtime.probe.arrivals[tp.GROUND_TRUTH.name]
    assert len(stamps) > 100
    ahead = [(s * 1e-9, w - w0) for s, w in zip(stamps, arrivals, strict=True)
             if s * 1e-9 > w - w0]
    assert not ahead, f"{len(ahead)} samples ahead of the wall clock: {ahead[:3]}"
    pace = [ln for ln in realtime.lines if "final: real-time factor" in ln]
    assert pace, realtime.output[-3000:]
    print(pace[-1], f"; first sample at {arrivals[0] - w0:.2f} s after the goal was sent")
