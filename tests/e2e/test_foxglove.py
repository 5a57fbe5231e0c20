"""The live view, seen by an outside client written from the Foxglove WebSocket protocol.

One graph, as a user starts it: ``twipr-bringup --composed --wait-for-goal --foxglove
--foxglove-port P``. The clients here use only the `websockets` library and
the protocol (subprotocol, serverInfo/advertise JSON, subscribe, binary message data
0x01 + u32 subscription + u64 time + payload, client advertise + publish); every payload
is decoded as ROS 2 CDR by rosbags' Jazzy type store, a third party. The goal of a 1 m
move is published from a client (client-publish), in CDR encoded by rosbags.

While the robot drives: one client sends garbage (not JSON, unknown opcodes, bytes that
are no PoseStamped, a channel the server does not take, a goal too far), another drops
its connection mid-stream; the graph must not notice. After it, a late client still gets
the robot description and the plan. (The same topics in a bag: tests/e2e/test_bag_strict.py.)
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

websockets = pytest.importorskip("websockets")
rosbags_typesys = pytest.importorskip("rosbags.typesys")
pytest.importorskip("foxglove")

from strict_bag import private_domain  # noqa: E402

from twipr_bringup.viz.bridge import free_port  # noqa: E402
from twipr_msgs_py import topics as tp  # noqa: E402

GOAL_X = 1.0  # [m] the paper's move
WALL_TIMEOUT = 120.0  # [s] bound of every wait (a loaded 2-core machine)
SUBPROTOCOL = "foxglove.sdk.v1"
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)


class Received(list):
    """The CDR payloads of one channel, in arrival order; an item is decoded (rosbags)
    when it is read, so a 400 Hz channel costs this process nothing until a check looks
    at it (the client keeps up with a lockstep graph running faster than real time)."""

    def __init__(self, schema: str) -> None:
        super().__init__()
        self.schema = schema

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [STORE.deserialize_cdr(b, self.schema) for b in super().__getitem__(i)]
        return STORE.deserialize_cdr(super().__getitem__(i), self.schema)


class Client:
    """A Foxglove WebSocket client from the protocol spec (websockets only)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.by_sub: dict[int, str] = {}  # subscription id -> topic
        self.got: dict[str, Received] = {}  # topic -> messages (decoded when read)
        self.statuses: list[str] = []
        self.times: list[int] = []  # server time messages [ns]
        self.server_info: dict[str, Any] = {}
        self.next_look = 1  # /odom count at which at_rest_at_goal looks again

    @classmethod
    async def connect(cls, port: int, proc: subprocess.Popen, log: Path) -> Client:
        deadline = time.monotonic() + WALL_TIMEOUT
        while True:  # the server comes up with the viz node
            try:
                # max_queue=None: a bounded queue pauses reading once it is full, and
                # close() then waits its 10 s for a close frame it cannot read
                ws = await websockets.connect(f"ws://127.0.0.1:{port}",
                                              subprotocols=[SUBPROTOCOL], max_size=None,
                                              max_queue=None)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"no Foxglove server:\n{log.read_text()[-3000:]}"
                                         ) from None
                await asyncio.sleep(0.1)
        assert ws.subprotocol == SUBPROTOCOL
        return cls(ws)

    async def pump(self, until: Any, what: str, timeout: float = WALL_TIMEOUT) -> None:
        """Read frames until `until()` holds."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {what}; got "
                                     f"{ {t: len(v) for t, v in self.got.items()} }")
            try:
                frame = await asyncio.wait_for(self.ws.recv(), min(left, 1.0))
            except TimeoutError:
                continue
            self.handle(frame)

    def handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            elif msg["op"] == "status":
                self.statuses.append(msg["message"])
            return
        if frame[0] == 0x02:  # time: the server's clock (sim time here)
            self.times.append(struct.unpack_from("<Q", frame, 1)[0])
            return
        assert frame[0] == 0x01, frame[:1]  # message data
        sub, _log_ns = struct.unpack_from("<IQ", frame, 1)
        topic = self.by_sub[sub]
        ch = self.channels[topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        if topic not in self.got:
            self.got[topic] = Received(ch["schemaName"])
        self.got[topic].append(frame[13:])

    async def subscribe(self, *topics: str) -> None:
        await self.pump(lambda: all(t in self.channels for t in topics), "channels")
        subs = []
        for t in topics:
            sid = len(self.by_sub) + 1
            self.by_sub[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def advertise(self, cid: int, topic: str, schema: str) -> None:
        await self.ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": cid, "topic": topic, "encoding": "cdr", "schemaName": schema}]}))

    async def publish(self, cid: int, payload: bytes) -> None:
        await self.ws.send(b"\x01" + struct.pack("<I", cid) + payload)


def goal_cdr(x: float, y: float) -> bytes:
    """A PoseStamped goal in frame odom, encoded by rosbags."""
    T = STORE.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=0, nanosec=0), frame_id="odom"),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    return bytes(STORE.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def at_rest_at_goal(c: Client) -> bool:
    """The newest /odom is at the goal and at rest (looked at once per 40 new messages,
    0.1 s of sim time: it stays true once it holds)."""
    odom = c.got.get(tp.ODOM.name) or []
    if len(odom) < c.next_look:
        return False
    c.next_look = len(odom) + 40
    last = odom[-1]
    return abs(last.pose.pose.position.x - GOAL_X) < 0.01 \
        and abs(last.twist.twist.linear.x) < 0.01


async def session(port: int, proc: subprocess.Popen, log: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    main = await Client.connect(port, proc, log)
    await main.subscribe(tp.ODOM.name, tp.TF.name, tp.TF_STATIC.name,
                         tp.ROBOT_DESCRIPTION.name, tp.PLAN.name, tp.GROUND_TRUTH.name)
    out["server_info"] = main.server_info
    out["channels"] = dict(main.channels)
    await main.pump(lambda: tp.ROBOT_DESCRIPTION.name in main.got, "the robot description")
    # a client that subscribes to everything (the 4 kHz topics too), then vanishes
    gone = await Client.connect(port, proc, log)
    await gone.pump(lambda: tp.MOTOR_CURRENTS.name in gone.channels, "channels")
    await gone.subscribe(*[s.name for s in tp.TOPICS if s.name in gone.channels])
    # the goal from a client, re-sent until the plan answers (REFERENCE §10)
    await main.advertise(1, tp.GOAL_POSE.name, tp.GOAL_POSE.type)
    deadline = time.monotonic() + WALL_TIMEOUT
    while tp.PLAN.name not in main.got:
        assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-3000:]
        await main.publish(1, goal_cdr(GOAL_X, 0.0))
        try:
            await main.pump(lambda: tp.PLAN.name in main.got, "the plan", timeout=2.0)
        except AssertionError:
            pass
    await gone.pump(lambda: len(gone.got.get(tp.MOTOR_CURRENTS.name, [])) >= 3, "currents")
    gone.ws.transport.abort()  # mid-stream, no close handshake
    # garbage from a third client while the robot drives
    bad = await Client.connect(port, proc, log)
    await bad.ws.send("this is not json")
    await bad.ws.send(json.dumps({"op": "no such op"}))
    await bad.ws.send(b"\x07\x00\x01garbage")
    await bad.advertise(5, tp.GOAL_POSE.name, tp.GOAL_POSE.type)
    await bad.publish(5, b"\x00\x01\x00\x00 not a pose at all")
    await bad.publish(5, goal_cdr(100.0, 0.0))  # valid CDR, but 100 m away
    await bad.advertise(6, "/cmd_vel", "geometry_msgs/msg/Twist")
    await bad.publish(6, b"\x00\x01\x00\x00" + bytes(48))
    await bad.publish(99, b"unadvertised")
    await bad.pump(lambda: sum("refused" in s or "not accepted" in s or "not an accepted" in s
                               for s in bad.statuses) >= 4, "refusals")
    out["refusals"] = list(bad.statuses)
    n_before = len(main.got.get(tp.ODOM.name, []))
    await main.pump(lambda: at_rest_at_goal(main), "/odom at rest at the goal")
    out["odom_after_garbage"] = len(main.got[tp.ODOM.name]) - n_before
    out["main"] = main.got
    out["times"] = main.times
    await bad.ws.close()
    # a late client still gets what is latched
    late = await Client.connect(port, proc, log)
    await late.subscribe(tp.ROBOT_DESCRIPTION.name, tp.PLAN.name, tp.RUN_CONFIG.name,
                         tp.TF_STATIC.name)
    await late.pump(lambda: all(t in late.got for t in (
        tp.ROBOT_DESCRIPTION.name, tp.PLAN.name, tp.RUN_CONFIG.name, tp.TF_STATIC.name)),
        "the latched topics")
    out["late"] = late.got
    await late.ws.close()
    await main.ws.close()
    return out


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("foxglove")
    log = root / "bringup.log"
    port = free_port()
    env = dict(os.environ, ROS_DOMAIN_ID=str(private_domain()))
    with log.open("w") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "twipr_bringup.launch.bringup", "--composed",
             "--wait-for-goal", "--foxglove", "--foxglove-port", str(port),
             "--sigint-timeout", "5", "--sigterm-timeout", "3"],
            stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        out = asyncio.run(session(port, proc, log))
        out["alive"] = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out["exit"] = proc.wait(timeout=WALL_TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out["log"] = log.read_text()
    return out


def test_client_sees_the_robot_drive_to_the_goal(live: dict[str, Any]) -> None:
    assert set(live["server_info"]["capabilities"]) == {"clientPublish", "time"}
    for topic in (tp.ODOM.name, tp.TF.name, tp.ROBOT_DESCRIPTION.name, tp.PLAN.name):
        ch = live["channels"][topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
    assert live["channels"][tp.TF.name]["schemaName"] == "tf2_msgs/msg/TFMessage"
    got = live["main"]
    odom = got[tp.ODOM.name][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert odom.pose.pose.position.x == pytest.approx(GOAL_X, abs=0.01)
    tf = got[tp.TF.name][-1].transforms
    assert (tf[0].header.frame_id, tf[0].child_frame_id) == ("odom", "base_link")
    assert tf[0].transform.translation.x == pytest.approx(GOAL_X, abs=0.02)
    assert {t.child_frame_id for t in tf[1:]} == {"left_wheel", "right_wheel"}
    static = got[tp.TF_STATIC.name][-1].transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in static] == [("base_link",
                                                                        "imu_link")]
    plan = got[tp.PLAN.name][-1]
    assert plan.poses[-1].pose.position.x == pytest.approx(GOAL_X)
    # the app's clock is sim time: it moves on with the robot, up to the newest /odom
    times = live["times"]
    assert times == sorted(times) and times[-1] > 0
    stamp = odom.header.stamp.sec * 1_000_000_000 + odom.header.stamp.nanosec
    assert times[-1] <= stamp + 1_000_000_000


def urdf_joints(desc: Any) -> dict[str, str]:
    root = ET.fromstring(desc.data)
    assert root.tag == "robot"
    assert "base_link" in {link.get("name") for link in root.iter("link")}
    return {j.get("name"): j.get("type") for j in root.iter("joint")}


def test_urdf_has_the_body_and_two_wheel_joints(live: dict[str, Any]) -> None:
    joints = urdf_joints(live["main"][tp.ROBOT_DESCRIPTION.name][0])
    assert joints[tp.LEFT_JOINT] == joints[tp.RIGHT_JOINT] == "continuous"


def test_late_client_gets_the_latched_topics(live: dict[str, Any]) -> None:
    late = live["late"]
    assert urdf_joints(late[tp.ROBOT_DESCRIPTION.name][0])[tp.LEFT_JOINT] == "continuous"
    assert late[tp.PLAN.name][-1].poses[-1].pose.position.x == pytest.approx(GOAL_X)
    assert json.loads(late[tp.RUN_CONFIG.name][-1].data)["clock_mode"] == "lockstep"


def test_garbage_and_a_vanished_client_do_not_disturb_the_graph(live: dict[str, Any]
                                                                ) -> None:
    refusals = live["refusals"]
    assert any("100 m" in s or "max_goal_distance" in s for s in refusals), refusals
    assert any(tp.GOAL_POSE.type in s and "CDR" in s for s in refusals), refusals
    assert any("/cmd_vel" in s for s in refusals), refusals
    assert live["odom_after_garbage"] > 0  # the graph went on
    assert live["alive"], live["log"][-3000:]
    assert live["exit"] == 0, live["log"][-3000:]
    assert "died" not in live["log"]



def test_a_port_in_use_is_one_line_before_any_node() -> None:
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "twipr_bringup.launch.bringup",
                              "--foxglove", "--foxglove-port", str(port)],
                             capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and f"127.0.0.1:{port} is not free" in res.stderr
    assert "process started" not in res.stdout + res.stderr and "Traceback" not in res.stderr
