"""Exact CDR: sizes from the message definition, trimming raw bytes, templates, readers.

The reference is rosbags (its own Jazzy type store, pure Python, strict about sizes):
what twipr_msgs_py.cdr makes must be byte for byte what rosbags serializes from the same
values, and rosbags must decode it. No ROS graph here.
"""

from __future__ import annotations

import math

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore

from twipr_msgs_py import cdr, convert, topics

STORE = get_typestore(Stores.ROS2_JAZZY)


def _type_name(msg: object) -> str:
    return f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"


def _rosbags_bytes(data: bytes, type_name: str) -> bytes:
    """rosbags' own encoding of what it decodes from `data` (raises on a size mismatch)."""
    return bytes(STORE.serialize_cdr(STORE.deserialize_cdr(data, type_name), type_name))


def graph_messages() -> list[object]:
    """One message of every graph topic's type, filled as the nodes fill them, plus
    shapes that exercise padding, empty and nested sequences."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from std_msgs.msg import Empty

    clk = topics.CLOCK.msg_class()
    clk.clock = convert.ns_to_stamp(1_250_000)
    plan = Path()
    plan.header.frame_id = "odom"
    plan.poses = [convert.goal_pose(0.1 * k, 0.0, 0.01 * k) for k in range(7)]
    return [
        clk,
        convert.joint_state(5, convert.WHEEL_JOINTS, effort=[0.25, -0.5]),
        convert.joint_state(5, convert.WHEEL_JOINTS, [1.0, 2.0], [3.0, 4.0]),
        convert.joint_state(5, ["left_wheel_joint"], effort=[1.0]),
        convert.joint_state(5, [], velocity=[]),
        convert.imu(5, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81)),
        convert.imu(5, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81), pitch=0.05),
        convert.odometry(5, 1.0, 2.0, 0.3, 0.01, 0.2, 0.0, 0.1),
        convert.goal_pose(1.0, 0.0, 0.0),
        plan, Path(), PoseStamped(),
        topics.READY.msg_class(data="twipr_plant"), topics.READY.msg_class(data=""),
        Empty(),
    ]


@pytest.mark.parametrize("msg", graph_messages(), ids=lambda m: type(m).__name__)
def test_serialize_is_exactly_the_encoding(msg: object) -> None:
    name = _type_name(msg)
    raw = serialize_message(msg)  # may carry a tail of uninitialised bytes
    data = cdr.serialize(msg)
    assert len(data) == cdr.encoded_size(msg) <= len(raw)
    assert data == _rosbags_bytes(data, name)  # byte for byte, padding zero
    assert cdr.CdrLayout(type(msg)).length(raw) == len(data)
    assert cdr.CdrLayout(type(msg)).trim(raw) == raw[:len(data)]
    assert deserialize_message(data, type(msg)) == msg


def test_the_tail_rosbags_rejects_is_gone() -> None:
    """REFERENCE §9: a two-joint effort-only JointState is 100 bytes, rclpy gives 108."""
    m = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0])
    raw = serialize_message(m)
    assert len(raw) > 100 + 3  # rosbags accepts at most 3 bytes of padding
    with pytest.raises(Exception, match="size mismatch"):
        STORE.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    assert len(cdr.serialize(m)) == 100
    m2 = convert.joint_state(0, convert.WHEEL_JOINTS, [1.0, 2.0], [3.0, 4.0])
    assert len(cdr.serialize(m2)) == 120


def test_layout_cache_follows_the_shape() -> None:
    from sensor_msgs.msg import JointState

    lay = cdr.CdrLayout(JointState)
    a = serialize_message(convert.joint_state(1, convert.WHEEL_JOINTS, effort=[1.0, 2.0]))
    b = serialize_message(convert.joint_state(2, ["a", "bb", "ccc"], [1.0] * 3, [2.0] * 3))
    assert lay.length(a) == 100 and lay.walks == 1
    assert lay.length(a[:100]) == 100 and lay.walks == 1  # same shape: no walk
    assert lay.length(b) == len(cdr.serialize(deserialize_message(b, JointState)))
    assert lay.walks == 2
    assert lay.length(a) == 100 and lay.walks == 3
    with pytest.raises(cdr.CdrError):
        lay.length(a[:60])  # cut inside a joint name
    with pytest.raises(cdr.CdrError):
        lay.length(b"\x00\x01")
    big = bytearray(a)
    big[20:24] = (10**6).to_bytes(4, "little")  # absurd joint count
    with pytest.raises(cdr.CdrError):
        cdr.CdrLayout(JointState).length(bytes(big))


def test_template_bytes_are_exact_and_read_on_the_fast_path() -> None:
    m = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0])
    t = cdr.CdrTemplate(m, ["effort[0]", "effort[1]"])
    data = t.pack(3_000_250_000, 0.125, -1.5e-7)
    ref = convert.joint_state(3_000_250_000, convert.WHEEL_JOINTS, effort=[0.125, -1.5e-7])
    assert data == cdr.serialize(ref) and len(data) == t.size == 100
    decoded = STORE.deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert list(decoded.effort) == [0.125, -1.5e-7] and decoded.header.stamp.sec == 3
    r = cdr.JointStateReader(m)
    assert r.length == 100
    assert r.read(data) == (3_000_250_000, (0.125, -1.5e-7)) and r.slow_reads == 0
    # bytes from an older publisher with rclpy's tail: same layout, still the fast path
    assert r.read(serialize_message(ref)) == (3_000_250_000, (0.125, -1.5e-7))
    assert r.slow_reads == 0
    # another joint order (any ROS tool) falls back to name matching
    other = convert.joint_state(7, list(reversed(convert.WHEEL_JOINTS)), effort=[1.0, 2.0])
    assert r.read(cdr.serialize(other)) == (7, (2.0, 1.0)) and r.slow_reads == 1


def test_field_reader_reads_what_deserialize_reads() -> None:
    """/odom and /imu/data_raw as the LQR and the estimator read them: the same floats as
    the deserialized message, on the fast path for the graph's own bytes (with rclpy's
    tail too), by deserializing for another layout; garbage raises."""
    from twipr_msgs_py.node import IMU_RAW_FIELDS, ODOM_FIELDS

    odom = cdr.FieldReader(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0), ODOM_FIELDS)
    msg = convert.odometry(3_000_250_000, 1.5, -2.5, 0.3, -0.2, 0.7, 0.1, -0.05)
    stamp, fields = odom.read(serialize_message(msg))
    assert stamp == 3_000_250_000 and odom.slow_reads == 0
    assert convert.odometry_fields_values(*fields) == convert.odometry_values(msg)
    # another frame id (a longer string: every later field moves) is deserialized
    moved = convert.odometry(7, 1.5, -2.5, 0.3, -0.2, 0.7, 0.1, -0.05, frame_id="map_frame")
    assert odom.read(cdr.serialize(moved)) == (7, fields) and odom.slow_reads == 1
    imu = cdr.FieldReader(convert.imu(0, (0, 0, 0), (0, 0, 0)), list(reversed(IMU_RAW_FIELDS)))
    raw = convert.imu(2_500_000, (0.1, -0.2, 0.3), (-9.5, 0.25, 1e-9))
    assert imu.read(cdr.serialize(raw)) == (2_500_000, (1e-9, 0.25, -9.5, 0.3, -0.2, 0.1))
    assert imu.slow_reads == 0
    with pytest.raises(RuntimeError):  # rclpy's RMWError: the door counts it
        imu.read(b"\x00\x01\x00\x00" + bytes(8))


@pytest.mark.parametrize("kind", ["odom", "imu", "clock", "wheel"])
def test_every_template_of_the_graph_is_exact(kind: str) -> None:
    from twipr_msgs_py.node import ODOM_FIELDS

    if kind == "odom":
        t = cdr.CdrTemplate(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0), ODOM_FIELDS)
        data = t.pack(2_500_000, *[0.5 + k for k in range(len(ODOM_FIELDS))])
        name = "nav_msgs/msg/Odometry"
    elif kind == "imu":
        fields = ["angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
                  "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z"]
        t = cdr.CdrTemplate(convert.imu(0, (0, 0, 0), (0, 0, 0)), fields)
        data = t.pack(2_500_000, *[math.pi * k for k in range(6)])
        name = "sensor_msgs/msg/Imu"
    elif kind == "clock":
        t = cdr.CdrTemplate(topics.CLOCK.msg_class(), [], stamp="clock")
        data = t.pack(2_500_000)
        name = "rosgraph_msgs/msg/Clock"
    else:
        t = cdr.CdrTemplate(convert.joint_state(0, ["left_wheel_joint"], effort=[0.0]),
                            ["effort[0]"])
        data = t.pack(2_500_000, -3.25)
        name = "sensor_msgs/msg/JointState"
    assert data == _rosbags_bytes(data, name)
