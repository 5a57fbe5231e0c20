"""The robot model and the viewer's topics, checked by third parties: the URDF parses as
XML with the robot's numbers, /tf bytes decode strictly in rosbags' Jazzy type store with
the schema text and type hash rosbag2 would store, and the markers round-trip."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import pytest

from twipr_bringup.bag.schema import message_definition, type_description_hash
from twipr_bringup.viz import markers, tf
from twipr_bringup.viz.robot import params_of_run
from twipr_bringup.viz.scene import Scene
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import serialize
from twipr_msgs_py.geometry import yaw_pitch_to_quaternion
from twipr_msgs_py.topics import GOAL_POSE, GROUND_TRUTH, JOINT_STATES, MARKERS, PLAN, TF
from twipr_sim.params import RobotParams, SensorParams
from twipr_sim.urdf import robot_urdf

rosbags_typesys = pytest.importorskip("rosbags.typesys")
TF_TYPE = TF.type


def store():
    return rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)


def test_urdf_is_the_simulated_robot() -> None:
    robot = RobotParams(com_height=0.1, track_width=0.2, wheel_radius=0.04, body_mass=0.7)
    root = ET.fromstring(robot_urdf(robot, imu_height=0.12))
    links = {link.get("name"): link for link in root.iter("link")}
    joints = {j.get("name"): j for j in root.iter("joint")}
    assert set(links) == {"base_link", "left_wheel", "right_wheel", "imu_link"}
    for name, y in (("left_wheel_joint", 0.1), ("right_wheel_joint", -0.1)):
        j = joints[name]
        assert j.get("type") == "continuous"
        assert j.find("parent").get("link") == "base_link"
        assert j.find("axis").get("xyz") == "0 1 0"
        assert [float(v) for v in j.find("origin").get("xyz").split()] == [0.0, y, 0.0]
    wheel = links["left_wheel"]
    assert float(wheel.find("visual/geometry/cylinder").get("radius")) == 0.04
    assert float(wheel.find("inertial/mass").get("value")) == robot.m
    assert float(wheel.find("inertial/inertia").get("iyy")) == pytest.approx(robot.J)
    body = links["base_link"]
    assert float(body.find("inertial/mass").get("value")) == pytest.approx(robot.M)
    com = [float(v) for v in body.find("inertial/origin").get("xyz").split()]
    assert com == [0.0, 0.0, pytest.approx(robot.l)]
    assert float(body.find("inertial/inertia").get("iyy")) == pytest.approx(robot.I2)
    imu = [float(v) for v in joints["imu_joint"].find("origin").get("xyz").split()]
    assert imu == [0.0, 0.0, 0.12]


def test_tf_schema_and_hash_are_rosbag2s() -> None:
    s = store()
    ours = message_definition(TF_TYPE)
    assert ours.splitlines()[0] == "geometry_msgs/TransformStamped[] transforms"
    # rosbags parses our schema text into the same type it knows
    parsed = rosbags_typesys.get_types_from_msg(ours.split("\n" + "=" * 80)[0], TF_TYPE)
    assert parsed[TF_TYPE] == s.fielddefs[TF_TYPE]
    assert type_description_hash(TF_TYPE) == s.hash_rihs01(TF_TYPE)


@pytest.mark.parametrize("frames", [("odom", "base_link"), ("o", "a_long_child_frame")])
def test_tf_bytes_decode_strictly(frames: tuple[str, str]) -> None:
    s = store()
    q = yaw_pitch_to_quaternion(0.3, -0.05)
    ts = (tf.Transform(frames[0], frames[1], (1.5, -0.25, 0.033), q),
          *tf.robot_transforms(RobotParams(), 0.2, 0.1, q, 1.0, -2.0)[1:])
    stamp = 3_250_000_123
    data = tf.encode_tf(stamp, ts)
    msg = s.deserialize_cdr(data, TF_TYPE)  # strict: the whole record, nothing left over
    assert len(s.serialize_cdr(msg, TF_TYPE)) == len(data)
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        frames, ("base_link", "left_wheel"), ("base_link", "right_wheel")]
    first = msg.transforms[0]
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (3, 250_000_123)
    assert (first.transform.translation.x, first.transform.rotation.w) == (1.5, q[3])
    left = msg.transforms[1].transform
    assert left.translation.y == pytest.approx(0.08)
    assert 2 * math.atan2(left.rotation.y, left.rotation.w) == pytest.approx(1.0)
    assert s.deserialize_cdr(tf.encode_tf(0, []), TF_TYPE).transforms == []


def test_string_bytes_are_rclpys() -> None:
    from std_msgs.msg import String

    text = "<robot name='ü'/>"
    assert tf.encode_string(text) == serialize(String(data=text))


def test_scene_follows_the_truth() -> None:
    """Ground truth and encoder bytes in, /tf and markers out, decoded by rosbags."""
    s = store()
    scene = Scene(RobotParams(), SensorParams(), tf_rate=100.0)
    static = dict((spec.name, data) for spec, data in scene.static(0))
    urdf = s.deserialize_cdr(static["/robot_description"], "std_msgs/msg/String").data
    assert ET.fromstring(urdf).get("name") == "twipr"
    out = []
    for k in range(20):  # 400 Hz for 50 ms: 100 Hz of /tf is every 4th
        t = k * 2_500_000
        js = convert.joint_state(t, convert.WHEEL_JOINTS, [0.01 * k, 0.02 * k], [0.0, 0.0])
        assert scene.feed(JOINT_STATES.name, serialize(js)) == []
        gt = convert.odometry(t, 0.001 * k, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0)
        out += scene.feed(GROUND_TRUTH.name, serialize(gt))
    tfs = [d for spec, d in out if spec is TF]
    assert len(tfs) == 5
    last = s.deserialize_cdr(tfs[-1], TF_TYPE)
    base = last.transforms[0]
    assert base.transform.translation.x == pytest.approx(0.016)
    assert base.transform.translation.z == pytest.approx(RobotParams().r)
    right = last.transforms[2].transform.rotation
    assert 2 * math.atan2(right.y, right.w) == pytest.approx(0.32)
    body = s.deserialize_cdr([d for spec, d in out if spec is MARKERS][-1], MARKERS.type)
    assert [m.ns for m in body.markers] == ["twipr/body", "twipr/left_wheel",
                                            "twipr/right_wheel"]
    # the body leans forward with a positive pitch: its centre is ahead of the axle
    assert body.markers[0].pose.position.x > 0.016
    goal = scene.feed(GOAL_POSE.name, serialize(convert.goal_pose(1.0, 0.5, 0.3)))
    plan = scene.feed(PLAN.name, serialize(convert.path(0, [(0, 0, 0), (0.5, 0.2, 0.1)])))
    for spec, data in goal + plan:  # strict decode, and the same length encoded again
        assert len(s.serialize_cdr(s.deserialize_cdr(data, spec.type), spec.type)) == len(data)
    assert len(s.deserialize_cdr(plan[0][1], MARKERS.type).markers[0].points) == 2


def test_markers_place_the_wheels_on_the_axle() -> None:
    robot = RobotParams()
    q = yaw_pitch_to_quaternion(math.pi / 2, 0.2)  # facing +Y, leaning forward
    m = markers.robot_markers(0, robot, 1.0, 2.0, q).markers
    left = m[1].pose.position
    # left of a robot facing +Y is -X; the axle does not pitch
    assert (left.x, left.y, left.z) == pytest.approx((1.0 - robot.d / 2, 2.0, robot.r))
    assert m[0].pose.position.y == pytest.approx(2.0 + robot.l * math.sin(0.2))


def test_params_of_run_takes_the_plants_overrides() -> None:
    info = {"parameters": {"robot": {"wheel_radius": 0.05}},
            "node_parameters": {"twipr_plant": {"robot.track_width": 0.3, "seed": 1}}}
    p = params_of_run(info)
    assert (p.robot.r, p.robot.d) == (0.05, 0.3)
    assert params_of_run({"parameters": {"robot": {"wheel_radius": -1}}}).robot.r == 0.033



def _field_type(type_name: str, path: str) -> str:
    """The ROS type of `path` ('pose.pose.position.x', 'effort[0]') in `type_name`."""
    import re

    from twipr_msgs_py.msg_types import message_class

    t = type_name
    for part in path.split("."):
        name, index = re.fullmatch(r"([a-z_0-9]+)(\[\d+\])?", part).groups()
        fields = message_class(t).get_fields_and_field_types()
        assert name in fields, f"{type_name}: no field {name} in {path}"
        t = fields[name]
        if index:  # an element of a sequence<T> or T[n]
            t = re.sub(r"^sequence<(.+)>$|^(.+)\[\d+\]$", lambda m: m.group(1) or m.group(2), t)
        if "/" in t and "/msg/" not in t:
            t = t.replace("/", "/msg/")
    return t


def test_shipped_layout_plots_what_the_bridge_offers() -> None:
    import json
    from importlib.resources import files

    from twipr_bringup.viz.bridge import LAYOUT_FILE
    from twipr_msgs_py.topics import TOPICS, VIZ_TOPICS

    layout = json.loads(files("twipr_bringup.viz").joinpath(LAYOUT_FILE).read_text())
    offered = {s.name: s.type for s in (*TOPICS, *VIZ_TOPICS)}
    panels = layout["configById"]
    plotted = set()
    for panel, cfg in panels.items():
        for series in cfg.get("paths", []):
            value, _, functions = series["value"].partition(".@")  # Foxglove functions
            topic, _, path = value.partition(".")
            assert topic in offered, (panel, topic)
            t = _field_type(offered[topic], path)
            if functions.startswith("rpy."):  # quaternion -> roll, pitch, yaw
                assert t == "geometry_msgs/msg/Quaternion", series["value"]
                assert functions.split(".")[1] in ("roll", "pitch", "yaw")
            else:
                assert t == "double", (panel, series["value"], t)
            plotted.add(topic)
    assert {"/odom", "/ground_truth/odom", "/motors/currents", "/motors/current_setpoints",
            "/motors/voltages"} <= plotted
    three_d = next(c for k, c in panels.items() if k.startswith("3D!"))
    assert three_d["layers"]["urdf"]["topic"] == "/robot_description"
    assert three_d["publish"]["poseTopic"] == "/goal_pose"
    assert any(k.startswith("DiagnosticSummary!") for k in panels)


def test_strip_picks_the_key_instants() -> None:
    import numpy as np

    from twipr_bringup.review.strip import key_instants, path_coordinate

    t = np.arange(0.0, 4.0, 0.0025)
    pitch = 0.05 * np.sin(2 * np.pi * t / 4.0)  # leans forward at 1 s, back at 3 s
    x = 0.25 * t
    picks = key_instants(t, x, pitch, arrivals=[3.5, 3.55])
    assert [round(t[i], 2) for i in picks] == [0.0, 1.0, 3.0, 3.5, 4.0]
    # drawings closer than 0.12 m: the arrival at 3.6 s (0.9 m) hides the end (1 m)
    picks = key_instants(t, x, pitch, arrivals=[3.6], min_dx=0.12)
    assert [round(t[i], 2) for i in picks] == [0.0, 1.0, 3.0, 3.6]
    # a quarter circle driven forward, then the same backwards: x goes up, then down
    yaw = np.linspace(0.0, np.pi / 2, 101)
    X, Y = np.sin(yaw), 1.0 - np.cos(yaw)
    x = path_coordinate(X, Y, yaw)
    assert x[-1] == pytest.approx(np.pi / 2, rel=1e-3)
    assert path_coordinate(X[::-1], Y[::-1], yaw[::-1])[-1] == pytest.approx(-np.pi / 2,
                                                                              rel=1e-3)


def test_bag_viz_writes_what_is_selected_and_survives_garbage() -> None:
    from twipr_bringup.viz.tf_bag import BagViz

    class Writer:  # the two BagWriter calls BagViz makes
        def __init__(self) -> None:
            self.topics: list[str] = []
            self.records: list[tuple[str, int]] = []

        def add_topic(self, name: str, type_name: str, qos: Any) -> int:
            self.topics.append(name)
            return len(self.topics) - 1

        def write(self, channel: int, data: bytes, log_ns: int, publish_ns: int) -> None:
            self.records.append((self.topics[channel], log_ns))

    w = Writer()
    viz = BagViz(w, {"parameters": {"robot": {"wheel_radius": 0.05}}}, tf_rate=100.0,
                 wanted=lambda name: name != MARKERS.name)
    viz.feed(GROUND_TRUTH.name, b"\x00\x01\x00\x00garbage", 0)
    assert viz.errors == 1 and w.records == []
    for k in range(8):
        t = k * 2_500_000
        viz.feed(GROUND_TRUTH.name, serialize(convert.odometry(t, 0, 0, 0, 0, 0, 0, 0)), t)
    viz.feed("/imu/data", b"anything", 0)  # not an input: ignored
    assert [n for n, _ in w.records] == ["/robot_description", "/tf_static", "/tf", "/tf"]
    assert [t for n, t in w.records if n == "/tf"] == [0, 10_000_000]
    assert MARKERS.name not in w.topics
    assert viz.scene.robot.r == 0.05


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0, 0.0), (1.25, -0.5, 2.0, -0.2),
                                  (-3.0, 7.5, -3.1, 0.05)])
def test_fast_paths_equal_the_messages(pose: tuple[float, float, float, float]) -> None:
    """The patched marker bytes are exactly the built message's; the truth read in place
    is the deserialized one, whatever the frame ids, and a tail falls back."""
    from rclpy.serialization import serialize_message

    X, Y, yaw, pitch = pose
    q = yaw_pitch_to_quaternion(yaw, pitch)
    robot = RobotParams(track_width=0.2, com_height=0.07)
    fast = markers.RobotMarkers(robot)
    stamp = 12_345_678_901
    assert fast.bytes(stamp, X, Y, q) == serialize(markers.robot_markers(stamp, robot, X, Y,
                                                                         q))
    scene = Scene(robot, SensorParams(), tf_rate=0.0)
    for frame, child in (("odom", "base_link"), ("o", "b"), ("world_frame", "")):
        msg = convert.odometry(stamp, X, Y, yaw, pitch, 0.1, 0.2, 0.3, frame, child)
        for data in (serialize(msg), serialize_message(msg) + b"\x00" * 8):
            got = scene._odom_pose(data)
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            assert got == (p.x, p.y, (o.x, o.y, o.z, o.w))
