"""A bag recorded from the real graph, as a user records it, read by a strict third party.

One short run: ``twipr-bringup --composed --record DIR --wait-for-goal
--max-bag-duration 0.25`` in its own process, a goal sent from here (re-sent until the
LQR's /plan answers), about 0.6 s of simulated time, then Ctrl-C. The bag must:

- decode completely in rosbags (strict about CDR sizes), on every topic, and every
  record's length must equal the encoded size computed from the message itself;
- have counts equal to its metadata.yaml, in several files (split by log time), read as
  one by our reader, the review and the player;
- name its run: the ``twipr_run`` record (PI design, seed, clock mode, layout, the
  resolved parameters, the goal, version, command line), mirrored in custom_data;
- carry the 4 kHz JointStates in the layout the nodes' raw-bytes reader takes on its
  fast path.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("twipr_bringup.launch.composed")

from rclpy.serialization import deserialize_message  # noqa: E402
from strict_bag import private_domain, rosbags_read  # noqa: E402

from twipr_bringup.bag.metadata import read_metadata  # noqa: E402
from twipr_bringup.bag.reader import BagReader  # noqa: E402
from twipr_msgs_py import cdr, convert  # noqa: E402
from twipr_msgs_py import topics as tp  # noqa: E402
from twipr_msgs_py.cdr import leading_stamp_ns  # noqa: E402

SIM_END = 0.6  # [s] sim time to run after the goal
SPLIT_S = 0.2  # [s] --max-bag-duration
SEED = 5
WALL_TIMEOUT = 120.0  # [s] bound of every wait (a loaded 2-core machine)


class Client:
    """An rclpy node on its own Context: sends the goal, watches /plan and /clock."""

    def __init__(self, domain: int) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("strict_bag_client", context=self.ctx,
                                      start_parameter_services=False)
        self.plans: list[Any] = []
        self.clock_ns = 0
        self.goal = self.node.create_publisher(tp.GOAL_POSE.msg_class, tp.GOAL_POSE.name,
                                               tp.GOAL_POSE.qos())
        self.node.create_subscription(tp.PLAN.msg_class, tp.PLAN.name, self.plans.append,
                                      tp.PLAN.qos())
        self.node.create_subscription(tp.CLOCK.msg_class, tp.CLOCK.name, self._on_clock,
                                      tp.CLOCK.qos(), raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_clock(self, data: bytes) -> None:
        self.clock_ns = max(self.clock_ns, leading_stamp_ns(data))

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:
                return

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _wait(cond: Any, what: str, proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + WALL_TIMEOUT
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"bringup exited ({proc.returncode}) while waiting for "
                                 f"{what}:\n{log.read_text()[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def graph_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("strict")
    bag = root / "graph"
    log = root / "bringup.log"
    domain = private_domain()  # a graph of its own: nothing else publishes /clock there
    client = Client(domain)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "twipr_bringup.launch.bringup", "--composed", "--wait-for-goal",
             "--seed", str(SEED), "--record", str(bag), "--max-bag-duration", str(SPLIT_S),
             "--sigint-timeout", "5", "--sigterm-timeout", "3"],
            stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    t0 = time.monotonic()
    try:
        _wait(lambda: "ready after" in log.read_text(), "the graph to be ready", proc, log)
        t_ready = time.monotonic()
        _wait(lambda: client.goal.get_subscription_count() >= 2, "goal subscribers", proc,
              log)  # the LQR and the recorder
        goal = convert.goal_pose(0.3, 0.0, 0.0)
        deadline = time.monotonic() + WALL_TIMEOUT
        while not client.plans:  # re-send until acknowledged (REFERENCE §10)
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            client.goal.publish(goal)
            t_sent = time.monotonic()
            while not client.plans and time.monotonic() - t_sent < 1.0:
                time.sleep(0.02)
        t_goal = time.monotonic()
        _wait(lambda: client.clock_ns >= SIM_END * 1e9, f"sim time {SIM_END} s", proc, log)
        t_run = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=WALL_TIMEOUT)
        print(f"\ngraph run: ready {t_ready - t0:.1f} s, goal {t_goal - t_ready:.1f} s, "
              f"{SIM_END} s sim {t_run - t_goal:.1f} s, stop {time.monotonic() - t_run:.1f} s")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        client.close()
    # (the exit code is bringup's business, tested elsewhere; the bag must be complete)
    print(f"\nbringup exit code {proc.returncode}")
    assert "closed:" in log.read_text(), log.read_text()[-3000:]
    return bag


def test_every_record_decodes_strictly_at_its_encoded_size(graph_bag: Path) -> None:
    strict = rosbags_read(graph_bag)  # raises on any size mismatch
    reader = BagReader(graph_bag)
    periodic = [s.name for s in tp.TOPICS if s.rate_hz is not None]
    assert set(periodic) <= set(strict), sorted(strict)
    # the viewer's topics, derived by the recorder alone (no viz node in this graph)
    assert {s.name for s in tp.VIZ_TOPICS} <= set(strict), sorted(strict)
    assert {n: len(v) for n, v in strict.items()} == {
        n: t.message_count for n, t in reader.topics.items() if t.message_count}
    checked = 0
    for name, items in strict.items():
        try:
            cls = convert_class(reader.topics[name].type)
        except ImportError:  # tf2_msgs is not on PyPI: rosbags alone sizes /tf
            continue
        for _, raw in items:
            assert len(raw) == cdr.encoded_size(deserialize_message(raw, cls)), name
            checked += 1
    print(f"\n{checked} records on {len(strict)} topics: rosbags decodes all, lengths exact")
    meta = read_metadata(graph_bag)
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]} == {
        n: t.message_count for n, t in reader.topics.items()}
    assert meta["message_count"] == reader.message_count == sum(map(len, strict.values()))


def convert_class(type_name: str) -> Any:
    import importlib

    pkg, _, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


def test_bag_names_its_run(graph_bag: Path) -> None:
    r = BagReader(graph_bag)
    run = r.run_info
    assert run["pi_design"] == "robust" and run["seed"] == SEED
    assert run["clock_mode"] == "lockstep" and run["layout"] == "composed"
    assert run["parameters"]["seed"] == SEED
    assert run["parameters"]["current_pi"]["design"] == "robust"
    assert "robot" in run["parameters"] and run["node_parameters"]
    assert run["version"].startswith(("0.", "1.", "unknown"))
    assert "--record" in run["command_line"] and "twipr" in run["command_line"]
    assert run["goals"] and run["goals"][0]["x"] == pytest.approx(0.3)
    from mcap.reader import make_reader

    for path in r.mcap_paths:  # indexed in every file's summary: what mcap info lists
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert "twipr_run" in [m.name for m in summary.metadata_indexes], path
    custom = r.metadata["custom_data"]
    assert custom["twipr_run.pi_design"] == "robust" and custom["twipr_run.seed"] == str(SEED)
    assert custom["twipr_bag_status"] == "complete"
    info = subprocess.run([sys.executable, "-m", "twipr_bringup.rosbag.info", str(graph_bag)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and info.stderr == "", info.stderr
    assert f"PI robust, seed {SEED}, clock lockstep, layout composed" in info.stdout


def test_split_bag_reads_reviews_and_replays_as_one(graph_bag: Path, ctx: Any) -> None:
    from twipr_bringup import review
    from twipr_bringup.rosbag.player_node import PlayerNode

    r = BagReader(graph_bag)
    assert len(r.mcap_paths) >= 2, r.mcap_paths
    assert r.duration_ns >= SIM_END * 1e9 * 0.9
    times = [m.log_time_ns for m in r.messages(decode="raw")]
    assert times == sorted(times) and len(times) == r.message_count
    rv = review.review_bag(graph_bag)
    assert rv.run.info.label == f"graph (robust, seed {SEED})"
    assert len(rv.run.info.files) == len(r.mcap_paths)
    assert rv.run.info.counts[tp.ODOM.name] == r.topics[tp.ODOM.name].message_count
    assert rv.run.goals and rv.run.goals[-1].X == pytest.approx(0.3)
    # replay across the file boundaries: every /odom in order
    got: list[int] = []
    sink = rclpy.create_node("strict_sink", context=ctx)
    deep = tp.ODOM.qos()
    deep.depth = 20000  # a subscriber slower than the unpaced player needs the backlog
    sink.create_subscription(tp.ODOM.msg_class, "/replayed_odom", lambda m: got.append(
        convert.stamp_to_ns(m.header.stamp)), deep)
    player = PlayerNode(graph_bag, rate=0.0, topics=[tp.ODOM.name], context=ctx,
                        remap=[f"{tp.ODOM.name}:=/replayed_odom"], wait_for_subscribers=1)
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sink)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    try:
        stats = player.play()
        expect = [convert.stamp_to_ns(m.message.header.stamp)
                  for m in r.messages([tp.ODOM.name], decode="rclpy")]
        deadline = time.monotonic() + 30
        while len(got) < len(expect) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        ex.shutdown()
    assert stats.published == {"/replayed_odom": len(expect)}
    assert got == expect
    player.destroy_node()
    sink.destroy_node()


def test_fast_messages_are_read_on_the_fast_path(graph_bag: Path) -> None:
    """The 4 kHz JointStates as the graph sent them take JointStateReader's fast path."""
    r = BagReader(graph_bag)
    fast = [s.name for s in tp.TOPICS if s.type == "sensor_msgs/msg/JointState"
            and s.rate_hz is not None and s.rate_hz > 1000]
    assert tp.MOTOR_CURRENTS.name in fast
    for name in fast:
        msgs = list(r.messages([name], decode="raw"))
        assert msgs, name
        first = deserialize_message(msgs[0].message, convert_class("sensor_msgs/msg/JointState"))
        template = convert.joint_state(0, list(first.name), effort=[0.0] * len(first.name))
        template.header.frame_id = first.header.frame_id  # commands carry the run id
        reader = cdr.JointStateReader(template)
        for m in msgs:
            assert len(m.message) == reader.length, name
            reader.read(m.message)
        assert reader.slow_reads == 0, name


def test_bag_shows_the_robot(graph_bag: Path) -> None:
    """/tf follows the ground truth (base_link) and the encoders (the wheels),
    /robot_description is the URDF, the markers draw the robot, the goal and the plan."""
    import math
    import xml.etree.ElementTree as ET

    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    strict = rosbags_read(graph_bag)

    def decoded(spec: Any) -> list[Any]:
        return [store.deserialize_cdr(raw, spec.type) for _t, raw in strict[spec.name]]

    def at(msgs: list[Any]) -> dict[tuple[int, int], Any]:
        return {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in msgs}

    truth, joints = at(decoded(tp.GROUND_TRUTH)), at(decoded(tp.JOINT_STATES))
    tfs = decoded(tp.TF)
    assert len(tfs) == pytest.approx(len(truth) / 4, abs=2)  # 100 Hz of the 400 Hz truth
    base, left, right = tfs[-1].transforms
    assert (base.header.frame_id, base.child_frame_id) == ("odom", "base_link")
    stamp = (base.header.stamp.sec, base.header.stamp.nanosec)
    where = truth[stamp].pose.pose
    assert (base.transform.translation.x, base.transform.translation.y) == (
        where.position.x, where.position.y)  # base_link ends where the robot went
    assert base.transform.rotation == where.orientation
    assert where.position.x != 0.0
    for t, angle in ((left, joints[stamp].position[0]), (right, joints[stamp].position[1])):
        q = t.transform.rotation
        turned = 2 * math.atan2(q.y, q.w)
        assert math.remainder(turned - angle, 2 * math.pi) == pytest.approx(0.0, abs=0.05)
    urdf = ET.fromstring(decoded(tp.ROBOT_DESCRIPTION)[0].data)
    assert {j.get("name"): j.get("type") for j in urdf.iter("joint")} == {
        tp.LEFT_JOINT: "continuous", tp.RIGHT_JOINT: "continuous", "imu_joint": "fixed"}
    assert [t.child_frame_id for t in decoded(tp.TF_STATIC)[0].transforms] == ["imu_link"]
    ns = {m.ns for a in decoded(tp.MARKERS) for m in a.markers}
    assert {"twipr/body", "twipr/left_wheel", "twipr/right_wheel", "twipr/goal",
            "twipr/plan"} <= ns
