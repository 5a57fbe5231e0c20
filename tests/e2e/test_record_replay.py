"""Recorder and player on real rclpy pub/sub (private Context, Fast DDS on loopback).

Record synthetic graph traffic raw, check counts/bytes/times against what was published
(bytes with rclpy's tail are written as the exact CDR encoding; rosbags reads every
record); replay -> record again gives the same messages and times; replaying the plant's sensor
topics into a fresh twipr_estimator reproduces the recorded /odom.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import rclpy
from domains import fresh_domain
from mcap.reader import make_reader
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from strict_bag import rosbags_read

from twipr_bringup.bag.metadata import read_metadata
from twipr_bringup.bag.reader import BagReader
from twipr_bringup.rosbag.player_node import PlayerNode
from twipr_bringup.rosbag.recorder_node import RecorderNode, select_topics
from twipr_msgs_py import convert, topics
from twipr_msgs_py.cdr import CdrLayout
from twipr_msgs_py.cdr import serialize as exact_bytes

pytestmark = pytest.mark.ros
PERIOD_NS = 250_000  # Ts [ns]
STEPS = 2000  # 0.5 s of sim time


class Spinner:
    """An executor spinning the given nodes in a background thread."""

    def __init__(self, ctx: Context, *nodes: Node) -> None:
        self.ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            self.ex.add_node(n)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def add(self, node: Node) -> None:
        self.ex.add_node(node)

    def stop(self) -> None:
        self.ex.shutdown(timeout_sec=2.0)


def wait_until(cond: Callable[[], bool], timeout: float = 20.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def ready_listener(ctx: Context) -> tuple[Node, set[str]]:
    node = Node("test_ready_listener", context=ctx)
    names: set[str] = set()
    node.create_subscription(topics.READY.msg_class, topics.READY.name,
                             lambda m: names.add(m.data), topics.READY.qos())
    return node, names


SPECS = {s.name: s for s in topics.TOPICS}
SOURCE_TOPICS = (topics.CLOCK, topics.MOTOR_CURRENTS, topics.JOINT_STATES, topics.IMU_RAW,
                 topics.ODOM, topics.GOAL_POSE)


def make_pubs(node: Node) -> dict[str, Any]:
    return {s.name: node.create_publisher(s.msg_class, s.name, s.qos()) for s in SOURCE_TOPICS}


def publish_traffic(pubs: dict[str, Any]) -> dict[str, list[tuple[int, bytes]]]:
    """Plant-like traffic for STEPS steps; returns (stamp, serialized bytes) per topic."""
    sent: dict[str, list[tuple[int, bytes]]] = {s.name: [] for s in SOURCE_TOPICS}

    def put(name: str, t: int, msg: Any) -> None:
        if name == topics.MOTOR_CURRENTS.name:
            # bytes with rclpy's tail (108 bytes for 100), as the templates once sent them
            data = serialize_message(msg)
            assert len(data) > len(exact_bytes(msg))
            pubs[name].publish(data)
        else:
            pubs[name].publish(msg)
        sent[name].append((t, exact_bytes(msg)))

    for k in range(STEPS):
        t = k * PERIOD_NS
        if k % 10 == 0:
            clk = topics.CLOCK.msg_class()
            clk.clock = convert.ns_to_stamp(t)
            put(topics.CLOCK.name, t, clk)
            put(topics.JOINT_STATES.name, t, convert.joint_state(
                t, convert.WHEEL_JOINTS, [k * 2 * math.pi / 1768, -k * 2 * math.pi / 1768]))
            put(topics.IMU_RAW.name, t, convert.imu(t, (0.0, 0.01 * math.sin(k), 0.0),
                                                    (0.1, 0.0, 9.81)))
            put(topics.ODOM.name, t, convert.odometry(t, 1e-4 * k, 0.0, 0.0, 0.001 * k, 0.2,
                                                      0.0, 0.0))
        if k == 1000:
            put(topics.GOAL_POSE.name, -1, convert.goal_pose(1.0, 0.0, 0.0))  # stamp 0
        put(topics.MOTOR_CURRENTS.name, t, convert.joint_state(
            t, convert.WHEEL_JOINTS, effort=[1e-4 * k, -1e-4 * k]))
        if k % 50 == 49:  # keep the writers' histories from overrunning (lockstep-like)
            for p in pubs.values():
                p.wait_for_all_acked()
    for p in pubs.values():
        p.wait_for_all_acked()
    return sent


def bag_by_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for m in BagReader(path).messages(decode="raw"):
        out.setdefault(m.topic, []).append((m.log_time_ns, bytes(m.message)))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """Record the synthetic traffic once; return (bag dir, sent, recorder counts)."""
    c = Context()
    rclpy.init(context=c, domain_id=fresh_domain())  # nobody else's latched messages
    try:
        bag = tmp_path_factory.mktemp("rec") / "live"
        expected = [s.name for s in SOURCE_TOPICS if s is not topics.GOAL_POSE]
        rec = RecorderNode(bag, topics=[s.name for s in SOURCE_TOPICS] + [topics.READY.name],
                           context=c, expected_topics=expected)
        listener, names = ready_listener(c)
        source = Node("test_source", context=c)
        pubs = make_pubs(source)
        spin = Spinner(c, rec, listener)
        try:
            # the recorder announces itself only once every source publisher matched
            wait_until(lambda: "twipr_recorder" in names, what="recorder ready")
            sent = publish_traffic(pubs)
            try:
                wait_until(lambda: sum(rec.received.values()) > sum(map(len, sent.values())),
                           what="all messages received")
            except AssertionError:
                raise AssertionError(f"{rec.received} vs {({k: len(v) for k, v in sent.items()})}"
                                     ) from None
        finally:
            spin.stop()
        rec.close()
        counts = {"received": rec.received, "written": rec.written}
        rec.destroy_node()
        source.destroy_node()
        listener.destroy_node()
    finally:
        c.try_shutdown()
    return bag, sent, counts


def test_select_topics() -> None:
    names = [s.name for s in topics.TOPICS]
    assert select_topics(names) == names
    motors = select_topics(names, regex="^/motors/")
    assert motors == [n for n in names if n.startswith("/motors/")]
    assert "/motors/currents" in motors and "/motors/current_setpoints" in motors
    assert "/clock" not in select_topics(names, exclude="clock|ready")
    assert select_topics(names, topics=["/odom", "/x"]) == ["/odom", "/x"]


def test_recorder_loses_nothing_and_keeps_bytes_and_times(recorded: tuple) -> None:
    bag, sent, counts = recorded
    assert counts["received"][topics.READY.name] == 1  # its own latched ready message
    for name, items in sent.items():
        assert counts["received"][name] == counts["written"][name] == len(items), name
    got = bag_by_topic(bag)
    for name, items in sent.items():
        if name == topics.GOAL_POSE.name:
            continue
        # log time = header stamp, in order; the payload is exactly the CDR encoding of
        # the published message (the tail of /motors/currents trimmed; padding bytes are
        # whatever the publisher left there, so they are compared zeroed)
        assert [t for t, _ in got[name]] == [t for t, _ in items], name
        cls = SPECS[name].msg_class
        lay = CdrLayout(cls)
        assert [lay.canonical(d) for _, d in got[name]] == [d for _, d in items], name
        assert [len(d) for _, d in got[name]] == [len(d) for _, d in items], name
        assert [deserialize_message(d, cls) for _, d in got[name]] == [
            deserialize_message(d, cls) for _, d in items], name
    assert len(got[topics.MOTOR_CURRENTS.name]) == STEPS
    # unstamped goal (stamp 0): logged at the newest sim time the recorder knew (a clock
    # tick; topics from different writers arrive in no guaranteed order, so not
    # necessarily the tick before it was sent)
    (t_goal, data), = got[topics.GOAL_POSE.name]
    assert t_goal % (10 * PERIOD_NS) == 0 and 0 <= t_goal < STEPS * PERIOD_NS
    assert deserialize_message(data, topics.GOAL_POSE.msg_class) == deserialize_message(
        sent[topics.GOAL_POSE.name][0][1], topics.GOAL_POSE.msg_class)
    assert deserialize_message(got[topics.READY.name][0][1], topics.READY.msg_class).data == (
        "twipr_recorder")
    info = read_metadata(bag)
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"]
                   for t in info["topics_with_message_count"]}
    assert meta_counts == {n: len(v) for n, v in got.items()}
    assert "/motors/currents" in info["custom_data"]["twipr_trimmed_counts"]
    assert {n: len(v) for n, v in rosbags_read(bag).items()} == meta_counts  # strict
    assert info["message_count"] == sum(meta_counts.values())
    odom_qos = next(t for t in info["topics_with_message_count"]
                    if t["topic_metadata"]["name"] == "/odom")["topic_metadata"]
    assert odom_qos["offered_qos_profiles"][0]["reliability"] == "reliable"  # from discovery
    with open(next(bag.glob("*.mcap")), "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert summary.statistics.message_count == info["message_count"]
        assert summary.chunk_indexes and all(c.compression == "zstd"
                                             for c in summary.chunk_indexes)
        assert sum(1 for _ in r.iter_messages()) == info["message_count"]


def test_replay_then_record_again_is_identical(recorded: tuple, ctx: Context,
                                               tmp_path: Path) -> None:
    bag, _, _ = recorded
    original = bag_by_topic(bag)
    played = [n for n in original if n != topics.READY.name]
    bag2 = tmp_path / "again"
    rec = RecorderNode(bag2, topics=played, context=ctx,
                       expected_topics=[n for n in played if n != topics.GOAL_POSE.name])
    listener, names = ready_listener(ctx)
    player = PlayerNode(bag, rate=1.0, topics=played, context=ctx, wait_for_subscribers=1)
    spin = Spinner(ctx, rec, listener, player)
    try:
        wait_until(lambda: "twipr_recorder" in names, what="recorder ready")
        stats = player.play()
        assert stats.published == {n: len(original[n]) for n in played}
        assert stats.bag_time == pytest.approx((STEPS - 1) * PERIOD_NS * 1e-9)
        assert stats.wall_time >= 0.9 * stats.bag_time  # paced at rate 1
        wait_until(lambda: sum(rec.received.values()) >= sum(stats.published.values()),
                   what="replayed messages recorded")
    finally:
        spin.stop()
    rec.close()
    again = bag_by_topic(bag2)
    for name in played:
        if name == topics.GOAL_POSE.name:  # unstamped: logged at the replayed /clock
            assert [d for _, d in again[name]] == [d for _, d in original[name]]
            assert again[name][0][0] % (10 * PERIOD_NS) == 0
        else:
            assert again[name] == original[name], name
    # global order: the log-time order of both bags is the same sequence
    seq1 = sorted((t, n) for n in played if n != topics.GOAL_POSE.name for t, _ in original[n])
    seq2 = [(m.log_time_ns, m.topic) for m in BagReader(bag2).messages(decode="raw")
            if m.topic != topics.GOAL_POSE.name]
    assert sorted(seq2) == seq1 and [t for t, _ in seq2] == [t for t, _ in seq1]
    for n in (rec, listener, player):
        n.destroy_node()


def test_offline_reestimation_reproduces_odom(ctx: Context, tmp_path: Path) -> None:
    estimator_node = pytest.importorskip("twipr_estimation.estimator_node")
    # 1. live: lockstep source -> estimator, recorded
    bag = tmp_path / "est"
    live_topics = [topics.IMU_RAW.name, topics.JOINT_STATES.name, topics.ODOM.name,
                   topics.CLOCK.name]
    rec = RecorderNode(bag, topics=live_topics, context=ctx, expected_topics=live_topics)
    est = estimator_node.EstimatorNode(context=ctx)
    listener, names = ready_listener(ctx)
    live: list[tuple[int, tuple]] = []
    listener.create_subscription(topics.ODOM.msg_class, topics.ODOM.name, lambda m: live.append(
        (convert.stamp_to_ns(m.header.stamp), convert.odometry_values(m))), topics.ODOM.qos())
    src = Node("test_plant_like", context=ctx)
    pubs = {s.name: src.create_publisher(s.msg_class, s.name, s.qos())
            for s in (topics.IMU_RAW, topics.JOINT_STATES, topics.CLOCK)}
    spin = Spinner(ctx, rec, est, listener)
    n_steps = 200
    try:
        wait_until(lambda: {"twipr_recorder", "twipr_estimator"} <= names, what="ready")
        for k in range(n_steps):
            t = k * 10 * PERIOD_NS
            clk = topics.CLOCK.msg_class()
            clk.clock = convert.ns_to_stamp(t)
            pubs[topics.CLOCK.name].publish(clk)
            counts = (3 * k, 2 * k + (k % 7))
            pubs[topics.JOINT_STATES.name].publish(convert.joint_state(
                t, convert.WHEEL_JOINTS, [c * 2 * math.pi / 1768 for c in counts],
                [0.0, 0.0]))
            theta = 0.02 * math.sin(0.05 * k)
            pubs[topics.IMU_RAW.name].publish(convert.imu(
                t, (0.0, 0.3 * math.cos(0.05 * k), 0.001 * k),
                (9.81 * math.sin(theta), 0.0, 9.81 * math.cos(theta))))
            wait_until(lambda k=k: len(live) > k, timeout=10, what=f"/odom of step {k}")
        wait_until(lambda: rec.received.get(topics.ODOM.name, 0) >= n_steps, what="recorded")
    finally:
        spin.stop()
    rec.close()
    for n in (rec, est, src):
        n.destroy_node()
    recorded_odom = [(m.log_time_ns, convert.odometry_values(m.message)) for m in
                     BagReader(bag).messages([topics.ODOM.name], decode="rclpy")]
    assert recorded_odom == live  # decoded values equal the live ones, log time = stamp
    assert len({v for _, v in live}) > n_steps // 2  # the estimate really moves

    # 2. offline: replay only the sensor topics into a fresh estimator
    # its own name: the first estimator's latched "ready" must not start the player
    est2 = estimator_node.EstimatorNode("twipr_estimator_offline", context=ctx)
    again: list[tuple[int, tuple]] = []
    sink = Node("test_odom_sink", context=ctx)
    sink.create_subscription(topics.ODOM.msg_class, topics.ODOM.name, lambda m: again.append(
        (convert.stamp_to_ns(m.header.stamp), convert.odometry_values(m))), topics.ODOM.qos())
    # lockstep replay: after each instant wait for the estimate of it (unpaced bursts
    # would hand the estimator IMU and encoder samples of different instants)
    player = PlayerNode(bag, rate=0.0, topics=[topics.IMU_RAW.name, topics.JOINT_STATES.name],
                        context=ctx, wait_for_ready=["twipr_estimator_offline"], clock=True,
                        step_ack=topics.ODOM.name)
    spin = Spinner(ctx, est2, sink, player)
    try:
        stats = player.play()
        assert stats.unacked == 0
        wait_until(lambda: len(again) >= n_steps, what="re-estimated /odom")
    finally:
        spin.stop()
    assert [t for t, _ in again] == [t for t, _ in recorded_odom]
    for (_, a), (_, b) in zip(again, recorded_odom, strict=True):
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= 1e-9
    for n in (est2, sink, player, listener):
        n.destroy_node()


# A publisher in its own process, as under `twipr-bringup --record`: real rclpy, the
# graph's reliable QoS, as fast as it can (no pacing, no waiting for acks until the end).
_CROSS_PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from twipr_msgs_py import convert, topics

n_cur, n_odom = int(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = Node("test_cross_source")
cur = node.create_publisher(topics.MOTOR_CURRENTS.msg_class, topics.MOTOR_CURRENTS.name,
                            topics.MOTOR_CURRENTS.qos())
odom = node.create_publisher(topics.ODOM.msg_class, topics.ODOM.name, topics.ODOM.qos())
deadline = time.monotonic() + 15
while (cur.get_subscription_count() == 0 or odom.get_subscription_count() == 0) and (
        time.monotonic() < deadline):
    time.sleep(0.01)
time.sleep(0.2)
step = n_cur // n_odom
t0 = time.monotonic()
for k in range(n_cur):
    t = k * 250_000
    cur.publish(convert.joint_state(t, convert.WHEEL_JOINTS, effort=[1e-3 * k, -float(k)]))
    if k % step == 0 and k // step < n_odom:
        odom.publish(convert.odometry(t, 1e-3 * k, 0.0, 0.0, 0.0, float(k), 0.0, 0.0))
    if k % 500 == 499:  # never more unacknowledged than the keep-last history holds
        cur.wait_for_all_acked(Duration(seconds=10))
dt = time.monotonic() - t0
ok = cur.wait_for_all_acked(Duration(seconds=10)) and odom.wait_for_all_acked(
    Duration(seconds=10))
print(f"published {n_cur + n_odom} in {dt:.3f} s, acked {ok}", flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def test_recorder_in_other_process_than_publisher_loses_nothing(ctx: Context,
                                                                tmp_path: Path) -> None:
    """1500 /motors/currents + 150 /odom from a separate process, as fast as it can
    publish, acknowledged every 500 (a keep-last writer overwrites what no reader has
    acknowledged, as the graph's plant is paced by the recorder's progress): all in the
    bag, whatever the speed of either process."""
    import subprocess
    import sys

    n_cur, n_odom = 1500, 150
    bag = tmp_path / "cross"
    names = [topics.MOTOR_CURRENTS.name, topics.ODOM.name]
    rec = RecorderNode(bag, topics=names, context=ctx, expected_topics=names)
    spin = Spinner(ctx, rec)
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-c", _CROSS_PUBLISHER, str(n_cur), str(n_odom)],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "acked True" in proc.stdout, proc.stdout + proc.stderr[-2000:]
        wait_until(lambda: rec.received[names[0]] >= n_cur and rec.received[names[1]] >= n_odom,
                   timeout=10, what=f"all messages ({rec.received})")
    finally:
        spin.stop()
    rec.close()
    wall = time.monotonic() - t0
    assert rec.received == rec.written == {names[0]: n_cur, names[1]: n_odom}
    got = bag_by_topic(bag)
    cur = [deserialize_message(d, topics.MOTOR_CURRENTS.msg_class)
           for _, d in got[names[0]]]
    assert [t for t, _ in got[names[0]]] == [k * PERIOD_NS for k in range(n_cur)]
    assert [tuple(m.effort) for m in cur] == [(1e-3 * k, -float(k)) for k in range(n_cur)]
    assert all(list(m.name) == list(convert.WHEEL_JOINTS) for m in cur)
    step = n_cur // n_odom
    odom = [deserialize_message(d, topics.ODOM.msg_class) for _, d in got[names[1]]]
    assert [t for t, _ in got[names[1]]] == [k * step * PERIOD_NS for k in range(n_odom)]
    assert [m.twist.twist.linear.x for m in odom] == [float(k * step) for k in range(n_odom)]
    print(f"cross-process recording: {wall:.2f} s wall")


def _player_process(bag: Path, *args: str, timeout: float = 60) -> Any:
    """Run `python -m twipr_bringup.rosbag.player_node BAG ARGS` in its own process."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "twipr_bringup.rosbag.player_node",
                          str(bag), *args],
                          capture_output=True, text=True, timeout=timeout)


def test_unpaced_replay_from_other_process_loses_nothing(ctx: Context, tmp_path: Path) -> None:
    """`twipr-replay BAG --rate 0` in a separate process: every message reaches a recorder
    here, fast (a wait for acks after every message cost ~1.5-3 s each across processes)."""
    from twipr_bringup.bag.writer import BagWriter

    n_cur, step = 3000, 10
    bag = tmp_path / "src"
    with BagWriter(bag) as w:
        for s in (topics.MOTOR_CURRENTS, topics.IMU_RAW):
            w.add_topic(s.name, s.type, [s.qos()])
        for k in range(n_cur):
            t = k * PERIOD_NS
            w.write(topics.MOTOR_CURRENTS.name, serialize_message(convert.joint_state(
                t, convert.WHEEL_JOINTS, effort=[1e-3 * k, -float(k)])), t)
            if k % step == 0:
                w.write(topics.IMU_RAW.name, serialize_message(convert.imu(
                    t, (0.0, 0.1, float(k)), (0.0, 0.0, 9.81))), t)
    names = [topics.MOTOR_CURRENTS.name, topics.IMU_RAW.name]
    out = tmp_path / "replayed"
    rec = RecorderNode(out, topics=names, context=ctx, expected_topics=[])
    spin = Spinner(ctx, rec)
    t0 = time.monotonic()
    try:
        proc = _player_process(bag, "--rate", "0", "--wait-for-subscribers", "1")
        wall = time.monotonic() - t0
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "published 3300 messages" in proc.stderr, proc.stderr[-2000:]
        assert "timed out" not in proc.stderr, proc.stderr[-2000:]
        # the user sees the tool's messages, not its dependencies' (lark's sre_parse ...)
        assert "warning" not in proc.stderr.lower(), proc.stderr[-2000:]
        wait_until(lambda: rec.received[names[0]] >= n_cur
                   and rec.received[names[1]] >= n_cur // step,
                   timeout=10, what=f"all replayed messages ({rec.received})")
    finally:
        spin.stop()
    rec.close()
    assert rec.received == rec.written == {names[0]: n_cur, names[1]: n_cur // step}
    got = bag_by_topic(out)
    cur = [deserialize_message(d, topics.MOTOR_CURRENTS.msg_class) for _, d in got[names[0]]]
    assert [t for t, _ in got[names[0]]] == [k * PERIOD_NS for k in range(n_cur)]
    assert [tuple(m.effort) for m in cur] == [(1e-3 * k, -float(k)) for k in range(n_cur)]
    imu = [deserialize_message(d, topics.IMU_RAW.msg_class) for _, d in got[names[1]]]
    assert [m.angular_velocity.z for m in imu] == [float(k) for k in range(0, n_cur, step)]
    # process start-up + discovery ~1-2 s; before: ~2.5 s per message (3300 -> hours)
    print(f"unpaced replay from another process: {wall:.2f} s wall")
    rec.destroy_node()


def test_step_ack_replay_from_other_process_reestimates_exactly(ctx: Context,
                                                                 tmp_path: Path) -> None:
    """`--rate 0 --step-ack /odom` from a separate process into a fresh EstimatorNode here
    reproduces the /odom of a live lockstep run with the same sensor messages."""
    estimator_node = pytest.importorskip("twipr_estimation.estimator_node")
    from twipr_bringup.bag.writer import BagWriter

    n_steps = 400  # 1 s of sim time at 400 Hz
    sensors = (topics.IMU_RAW, topics.JOINT_STATES)
    msgs: list[tuple[int, list[tuple[str, Any]]]] = []
    for k in range(n_steps):
        t = k * 10 * PERIOD_NS
        counts = (3 * k, 2 * k + (k % 7))
        theta = 0.02 * math.sin(0.05 * k)
        msgs.append((t, [
            (topics.IMU_RAW.name, convert.imu(t, (0.0, 0.3 * math.cos(0.05 * k), 0.001 * k),
                                              (9.81 * math.sin(theta), 0.0,
                                               9.81 * math.cos(theta)))),
            (topics.JOINT_STATES.name, convert.joint_state(
                t, convert.WHEEL_JOINTS, [c * 2 * math.pi / 1768 for c in counts], [0.0, 0.0])),
        ]))
    bag = tmp_path / "sensors"
    with BagWriter(bag) as w:
        for s in sensors:
            w.add_topic(s.name, s.type, [s.qos()])
        for t, items in msgs:
            for name, m in items:
                w.write(name, serialize_message(m), t)

    def odom_sink(name: str) -> tuple[Node, list[tuple[int, tuple]]]:
        node = Node(name, context=ctx)
        out: list[tuple[int, tuple]] = []
        node.create_subscription(topics.ODOM.msg_class, topics.ODOM.name, lambda m: out.append(
            (convert.stamp_to_ns(m.header.stamp), convert.odometry_values(m))),
            topics.ODOM.qos())
        return node, out

    # 1. reference: the same messages fed live, in lockstep, to an estimator
    est = estimator_node.EstimatorNode(context=ctx)
    sink, live = odom_sink("test_odom_live")
    src = Node("test_sensor_source", context=ctx)
    pubs = {s.name: src.create_publisher(s.msg_class, s.name, s.qos()) for s in sensors}
    spin = Spinner(ctx, est, sink)
    try:
        wait_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                   and est.pub_odom.get_subscription_count() >= 1, what="live graph matched")
        for k, (_, items) in enumerate(msgs):
            for name, m in items:
                pubs[name].publish(m)
            wait_until(lambda k=k: len(live) > k, timeout=10, what=f"/odom of step {k}")
    finally:
        spin.stop()
    for n in (est, sink, src):
        n.destroy_node()
    assert [t for t, _ in live] == [t for t, _ in msgs]
    assert len({v for _, v in live}) > n_steps // 2  # the estimate really moves

    # 2. offline: the player in its own process, acked step by step by a fresh estimator
    # its own name: the first estimator's latched "ready" must not start the player
    est2 = estimator_node.EstimatorNode("twipr_estimator_offline", context=ctx)
    sink2, again = odom_sink("test_odom_again")
    spin = Spinner(ctx, est2, sink2)
    try:
        t0 = time.monotonic()
        proc = _player_process(bag, "--rate", "0", "--step-ack", topics.ODOM.name, "--clock",
                               "--wait-for-ready", "twipr_estimator_offline")
        wall = time.monotonic() - t0
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert f"{n_steps} steps acked on /odom" in proc.stderr, proc.stderr[-2000:]
        assert "timed out" not in proc.stderr, proc.stderr[-2000:]
        wait_until(lambda: len(again) >= n_steps, timeout=5, what="re-estimated /odom")
    finally:
        spin.stop()
    assert [t for t, _ in again] == [t for t, _ in live]
    for (_, a), (_, b) in zip(again, live, strict=True):
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= 1e-9
    print(f"step-ack replay from another process: {wall:.2f} s wall")
    for n in (est2, sink2):
        n.destroy_node()
