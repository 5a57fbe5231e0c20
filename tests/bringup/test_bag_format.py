"""Bag format: rosbag2 MCAP layout, schemas, metadata.yaml, reader, truncation/corruption,
splitting, reindexing; the strict third-party reader (rosbags) reads what we write.

No ROS graph: messages are real rclpy message classes serialized exactly
(twipr_msgs_py.cdr.serialize).
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import yaml
from cli import run_main
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from strict_bag import rosbags_read

from twipr_bringup.bag.metadata import qos_from_dict, qos_to_dict, read_metadata
from twipr_bringup.bag.reader import BagError, BagReader, BagTruncatedWarning, read_messages
from twipr_bringup.bag.schema import SchemaError, message_definition, type_description_hash
from twipr_bringup.bag.writer import BagWriteError, BagWriter
from twipr_bringup.rosbag import info as bag_info
from twipr_msgs_py import convert, topics
from twipr_msgs_py.cdr import serialize as serialize_message

N = 4000  # current-loop steps (1 s of sim time)
INFO = [sys.executable, "-m", "twipr_bringup.rosbag.info"]  # twipr-bag-info, a real process


def info_main(*args: str) -> subprocess.CompletedProcess[str]:
    """twipr-bag-info's main() in this process (tests/cli.py): the same output and exit
    code; its one real-process check is test_bag_info_output (nothing on stderr)."""
    return run_main(bag_info.main, *args)

PERIOD_NS = 250_000  # Ts [ns]


def _fill(writer: BagWriter) -> dict[str, list[tuple[int, bytes]]]:
    """1 s of plant-like traffic: currents at 4 kHz, clock/joint states/odom at 400 Hz."""
    for spec in (topics.CLOCK, topics.MOTOR_CURRENTS, topics.JOINT_STATES, topics.ODOM,
                 topics.READY):
        writer.add_topic(spec.name, spec.type, [spec.qos()])
    sent: dict[str, list[tuple[int, bytes]]] = {}

    def put(name: str, t: int, msg: object) -> None:
        data = serialize_message(msg)
        writer.write(name, data, t)
        sent.setdefault(name, []).append((t, data))

    put(topics.READY.name, 0, topics.READY.msg_class(data="twipr_plant"))
    for k in range(N):
        t = k * PERIOD_NS
        if k % 10 == 0:
            clk = topics.CLOCK.msg_class()
            clk.clock = convert.ns_to_stamp(t)
            put(topics.CLOCK.name, t, clk)
            put(topics.JOINT_STATES.name, t, convert.joint_state(
                t, convert.WHEEL_JOINTS, [0.001 * k, -0.002 * k], [0.5, -0.5]))
            put(topics.ODOM.name, t, convert.odometry(t, 1e-4 * k, 0.0, 0.01, 0.02, 0.3,
                                                      0.0, 0.0))
        put(topics.MOTOR_CURRENTS.name, t, convert.joint_state(
            t, convert.WHEEL_JOINTS, effort=[0.1 + 1e-5 * k, -0.1]))
    return sent


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("bags") / "run1"
    w = BagWriter(d, chunk_size=256 * 1024)
    sent = _fill(w)
    w.close({"note": "test"})
    return d, sent


def test_schema_is_rosbag2_full_text() -> None:
    text = message_definition("nav_msgs/msg/Odometry")
    deps = [ln[5:] for ln in text.splitlines() if ln.startswith("MSG: ")]
    assert deps == [  # sorted per level, depth first, each once (rosbag2's order)
        "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
        "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist", "geometry_msgs/Vector3", "std_msgs/Header",
        "builtin_interfaces/Time",
    ]
    assert ("\n" + "=" * 80 + "\nMSG: std_msgs/Header\n") in text
    assert type_description_hash("nav_msgs/msg/Odometry").startswith("RIHS01_")
    assert len(type_description_hash("nav_msgs/msg/Odometry")) == len("RIHS01_") + 64
    with pytest.raises(SchemaError, match=r"no \.msg definition"):
        message_definition("nav_msgs/msg/NoSuchType")
    with pytest.raises(SchemaError, match="not of the form"):
        message_definition("not a type")


def test_mcap_layout_crc_summary_and_decoding(bag: tuple[Path, dict]) -> None:
    d, sent = bag
    mcap_file = d / "run1_0.mcap"
    assert mcap_file.is_file()
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 1
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == message_definition(schema.name)
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"])[0]["reliability"] in (
                "reliable", "best_effort")
        total = sum(len(v) for v in sent.values())
        assert summary.statistics.message_count == total == 4000 + 3 * 400 + 1
        by_topic: dict[str, list] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message.log_time, message.data,
                                                           decoded))
        rosbag2_meta = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert {k: len(v) for k, v in by_topic.items()} == {k: len(v) for k, v in sent.items()}
    for name, items in by_topic.items():
        assert [(t, data) for t, data, _ in items] == sent[name]
    k = 1234
    cur = by_topic[topics.MOTOR_CURRENTS.name][k][2]
    assert list(cur.effort) == [0.1 + 1e-5 * k, -0.1]
    assert list(cur.name) == convert.WHEEL_JOINTS
    assert cur.header.stamp.sec * 10**9 + cur.header.stamp.nanosec == k * PERIOD_NS
    odom = by_topic[topics.ODOM.name][50][2]
    assert odom.pose.pose.position.x == 1e-4 * 500 and odom.twist.twist.linear.x == 0.3
    assert by_topic[topics.READY.name][0][2].data == "twipr_plant"
    # the final rosbag2 record carries version 9 (what ros2 bag reads from a lone .mcap)
    assert yaml.safe_load(rosbag2_meta[-1].metadata["serialized_metadata"])["version"] == 9


def test_metadata_yaml_consistent(bag: tuple[Path, dict]) -> None:
    d, sent = bag
    info = read_metadata(d)
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    assert info["files"][0]["path"] == "run1_0.mcap"
    assert info["message_count"] == sum(len(v) for v in sent.values())
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert info["duration"]["nanoseconds"] == (N - 1) * PERIOD_NS
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {k: len(v) for k, v in sent.items()}
    for t in info["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == type_description_hash(tm["type"])
        (q,) = tm["offered_qos_profiles"]
        assert set(q) == {"history", "depth", "reliability", "durability", "deadline",
                          "lifespan", "liveliness", "liveliness_lease_duration",
                          "avoid_ros_namespace_conventions"}
    ready = next(t for t in info["topics_with_message_count"]
                 if t["topic_metadata"]["name"] == topics.READY.name)
    assert ready["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert info["custom_data"] == {"note": "test", "twipr_bag_status": "complete"}
    assert info["ros_distro"] == "jazzy"


def test_qos_round_trip() -> None:
    q = qos_from_dict(qos_to_dict(topics.PLAN.qos()))
    assert q.durability == topics.PLAN.qos().durability
    assert q.reliability == topics.PLAN.qos().reliability and q.depth == 10
    old = qos_from_dict({"history": 3, "depth": 0, "reliability": 1, "durability": 2})
    # v8 integers; depth 0 (unknown, as DDS discovery reports it) becomes 10
    assert old.depth == 10 and old.reliability == topics.ODOM.qos().reliability


def test_reader_api(bag: tuple[Path, dict]) -> None:
    d, sent = bag
    for path in (d, d / "run1_0.mcap"):
        r = BagReader(path)
        assert not r.truncated and r.compression == "zstd"
        assert r.topics[topics.MOTOR_CURRENTS.name].message_count == N
        assert r.topics[topics.MOTOR_CURRENTS.name].rate_hz == pytest.approx(4000.0, rel=1e-9)
        assert r.topics[topics.ODOM.name].rate_hz == pytest.approx(400.0, rel=1e-9)
        assert r.duration_ns == (N - 1) * PERIOD_NS
    times = [t for _, t, _ in read_messages(d, decode="raw")]
    assert times == sorted(times) and len(times) == sum(len(v) for v in sent.values())
    odoms = list(BagReader(d).messages([topics.ODOM.name], decode="rclpy",
                                       start_ns=10 * PERIOD_NS * 100))
    assert len(odoms) == 300 and type(odoms[0].message).__name__ == "Odometry"
    assert odoms[0].log_time_ns == 10 * PERIOD_NS * 100 == odoms[0].publish_time_ns


def test_writer_refuses_non_empty_folder(bag: tuple[Path, dict]) -> None:
    with pytest.raises(BagWriteError, match="already contains files"):
        BagWriter(bag[0])
    with pytest.raises(BagWriteError, match="compression"):
        BagWriter(bag[0].parent / "x", compression="gzip")


def test_truncated_bag_gives_readable_prefix(tmp_path: Path) -> None:
    d = tmp_path / "killed"
    w = BagWriter(d, chunk_size=64 * 1024)
    sent = _fill(w)
    w.flush()  # what the recorder does periodically
    # "hard kill": no close(); cut the file in the middle of the last chunk as well
    w._stream.flush()
    # (in this process, too, the reader's flock on its own descriptor meets the writer's)
    live = info_main(str(d))
    # while its writer lives the bag is being recorded, not truncated
    assert live.returncode == 0 and "RECORDING" in live.stdout, live.stdout + live.stderr
    assert "truncated" not in (live.stdout + live.stderr).lower()
    w._release()  # the writer's process ends: the kernel drops its lock
    data = (d / "killed_0.mcap").read_bytes()
    (d / "killed_0.mcap").write_bytes(data[: int(len(data) * 0.7)])
    with pytest.warns(BagTruncatedWarning, match="truncated"):
        r = BagReader(d)
    assert r.truncated and 0 < r.message_count < sum(len(v) for v in sent.values())
    got = list(r.messages(decode="mcap"))
    assert len(got) == r.message_count
    cur = [m for m in got if m.topic == topics.MOTOR_CURRENTS.name]
    # the prefix is exactly the first messages of each topic, values intact
    assert [m.log_time_ns for m in cur] == [t for t, _ in sent[topics.MOTOR_CURRENTS.name]][
        : len(cur)]
    assert cur[-1].message.effort[0] == 0.1 + 1e-5 * (len(cur) - 1)
    out = info_main(str(d))
    assert out.returncode == 0, out.stderr
    assert "truncated" in (out.stdout + out.stderr)


def test_corrupted_bag_clear_error(tmp_path: Path, bag: tuple[Path, dict]) -> None:
    data = bytearray((bag[0] / "run1_0.mcap").read_bytes())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = BagReader(bag[0])
    ci = next(iter(r._summary.chunk_indexes[1:]))
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid:mid + 64] = bytes(64)  # zero 64 bytes inside a compressed chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupted"):
        list(BagReader(bad).messages(decode="raw"))
    notmcap = tmp_path / "x.mcap"
    notmcap.write_bytes(b"hello world, definitely not an mcap file" * 4)
    with pytest.raises(BagError, match="not an MCAP file"):
        BagReader(notmcap)
    with pytest.raises(BagError, match="not found"):
        BagReader(tmp_path / "missing")
    for path in (bad, notmcap, tmp_path / "missing"):
        out = info_main(str(path))
        if path is bad:  # info reads only the summary: fine; --check reads every chunk
            assert out.returncode == 0, out.stderr
            out = info_main("--check", str(path))
        assert out.returncode == 2, (path, out.stdout, out.stderr)
        assert "Traceback" not in out.stderr and "error" in out.stderr


def test_bag_info_output(bag: tuple[Path, dict]) -> None:
    out = subprocess.run([*INFO, str(bag[0])], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""  # no warnings from inside dependencies
    text = out.stdout
    assert "Storage id:        mcap" in text
    assert "Messages:          5201" in text
    assert "Duration:          0.999750000s" in text
    assert "/motors/currents" in text and "Count: 4000" in text and "4000.0 Hz" in text
    assert "zstd" in text


def test_rosbags_decodes_every_message(bag: tuple[Path, dict]) -> None:
    d, sent = bag
    got = rosbags_read(d)
    assert got == sent


def test_split_by_size_and_duration_read_as_one(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    with BagWriter(whole, chunk_size=32 * 1024) as w:
        sent = _fill(w)
    by_size = tmp_path / "by_size"
    w = BagWriter(by_size, chunk_size=32 * 1024, max_bag_size=60_000)
    _fill(w)
    info = w.close()
    n_files = len(info["relative_file_paths"])
    assert n_files >= 3 and info["relative_file_paths"][:2] == ["by_size_0.mcap",
                                                                "by_size_1.mcap"]
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"]
    sizes = [(by_size / f).stat().st_size for f in info["relative_file_paths"]]
    assert all(s < 60_000 + 40_000 for s in sizes)  # at most one chunk over the limit
    by_time = tmp_path / "by_time"
    w = BagWriter(by_time, max_bag_duration=0.3)
    _fill(w)
    info_t = w.close()
    spans = [(f["starting_time"]["nanoseconds_since_epoch"], f["duration"]["nanoseconds"])
             for f in info_t["files"]]
    assert [s for s, _ in spans] == [0, 300_000_000, 600_000_000, 900_000_000]
    assert all(dur < 300_000_000 for _, dur in spans)
    ref = BagReader(whole)
    ref_msgs = [(m.topic, m.log_time_ns, m.message) for m in ref.messages(decode="raw")]
    for d in (by_size, by_time):
        r = BagReader(d)
        assert len(r.mcap_paths) > 1 and not r.truncated
        assert {t: i.message_count for t, i in r.topics.items()} == {
            t: len(v) for t, v in sent.items()}
        assert (r.start_ns, r.end_ns, r.message_count) == (ref.start_ns, ref.end_ns,
                                                           ref.message_count)
        assert r.topics[topics.MOTOR_CURRENTS.name].rate_hz == pytest.approx(4000.0)
        msgs = [(m.topic, m.log_time_ns, m.message) for m in r.messages(decode="raw")]
        assert sorted(msgs) == sorted(ref_msgs)
        assert [t for _, t, _ in msgs] == [t for _, t, _ in ref_msgs]
        assert rosbags_read(d) == sent  # rosbags reads the split bag as one, too
    out = info_main(str(by_time))
    assert out.returncode == 0, out.stderr
    assert "by_time_0.mcap, by_time_1.mcap, by_time_2.mcap, by_time_3.mcap" in out.stdout
    assert "Messages:          5201" in out.stdout


def test_metadata_yaml_is_written_early(tmp_path: Path) -> None:
    d = tmp_path / "early"
    w = BagWriter(d, custom_data={"twipr_run.seed": "3"})
    info = read_metadata(d)
    assert info["message_count"] == 0 and info["relative_file_paths"] == ["early_0.mcap"]
    assert info["custom_data"] == {"twipr_run.seed": "3", "twipr_bag_status": "recording"}
    w.add_topic(topics.CLOCK.name, topics.CLOCK.type, [topics.CLOCK.qos()])
    w.write(topics.CLOCK.name, serialize_message(topics.CLOCK.msg_class()), 5)
    w.write_metadata()
    assert read_metadata(d)["message_count"] == 1
    w.close()
    assert read_metadata(d)["custom_data"]["twipr_bag_status"] == "complete"


def test_reindex_completes_a_truncated_bag(tmp_path: Path) -> None:
    from twipr_bringup.bag.reindex import reindex
    from twipr_bringup.bag.run_info import to_custom_data

    d = tmp_path / "killed"
    w = BagWriter(d, chunk_size=64 * 1024,
                  custom_data=to_custom_data({"pi_design": "ga", "seed": 9}))
    empty = topics.DISTURBANCE  # recorded, but no message came
    w.add_topic(empty.name, empty.type, [empty.qos()])
    sent = _fill(w)
    w.flush()
    w._stream.flush()
    live = (d / "killed_0.mcap").read_bytes()
    with pytest.raises(BagError, match="being recorded"):  # its writer still lives
        reindex(d)
    assert (d / "killed_0.mcap").read_bytes() == live and not list(d.glob("*tmp"))
    w._release()  # the writer's process ends (the kernel drops its lock)
    data = (d / "killed_0.mcap").read_bytes()
    (d / "killed_0.mcap").write_bytes(data[: int(len(data) * 0.7)])  # hard kill
    with pytest.warns(BagTruncatedWarning):
        prefix = list(BagReader(d).messages(decode="raw"))
    from rosbags.highlevel import AnyReader

    with pytest.raises(Exception, match="magic"):  # rosbags refuses a file without footer
        with AnyReader([d]) as r:
            list(r.messages())
    res = reindex(d)
    assert res.rewritten == ["killed_0.mcap"] and res.messages["killed_0.mcap"] == len(prefix)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = BagReader(d)
    assert not r.truncated and r.metadata["custom_data"]["twipr_bag_status"] == "reindexed"
    assert r.topics[empty.name].message_count == 0  # kept, with its type and QoS
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in
            r.metadata["topics_with_message_count"]}[empty.name] == 0
    assert [(m.topic, m.log_time_ns, m.message) for m in r.messages(decode="raw")] == [
        (m.topic, m.log_time_ns, m.message) for m in prefix]
    assert r.run_info["pi_design"] == "ga" and r.run_info["seed"] == 9
    got = rosbags_read(d)
    assert sum(map(len, got.values())) == len(prefix)
    for name, items in got.items():
        assert items == sent[name][: len(items)]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in read_metadata(d)["topics_with_message_count"]}
    assert counts == {empty.name: 0, **{n: len(v) for n, v in got.items()}}
    # a complete bag is left alone
    before = (d / "killed_0.mcap").read_bytes()
    assert reindex(d).kept == ["killed_0.mcap"]
    assert (d / "killed_0.mcap").read_bytes() == before


def test_a_killed_file_names_its_run_after_reindex_without_metadata_yaml(
        tmp_path: Path) -> None:
    """The run record goes into each file when it is opened: the prefix of a SIGKILLed
    recorder's file names design and seed, even when metadata.yaml is lost."""
    from twipr_bringup.bag.reader import RUN_RECORD
    from twipr_bringup.bag.reindex import reindex
    from twipr_bringup.bag.run_info import to_record

    d = tmp_path / "lone"
    w = BagWriter(d, chunk_size=16 * 1024,
                  records={RUN_RECORD: to_record({"pi_design": "ga", "seed": 9})})
    _fill(w)
    w.flush()
    w._stream.flush()
    w._release()  # killed: never finished
    data = (d / "lone_0.mcap").read_bytes()
    (d / "lone_0.mcap").write_bytes(data[: int(len(data) * 0.5)])
    (d / "metadata.yaml").unlink()
    reindex(d)
    r = BagReader(d)
    assert not r.truncated
    assert r.run_info["pi_design"] == "ga" and r.run_info["seed"] == 9


def test_reindex_of_a_split_bag_killed_in_its_last_file(tmp_path: Path) -> None:
    from twipr_bringup.bag.reindex import reindex

    d = tmp_path / "split_killed"
    w = BagWriter(d, chunk_size=16 * 1024, max_bag_duration=0.3)
    sent = _fill(w)
    w.flush()
    w._stream.flush()
    w._release()  # killed
    last = w.path
    assert last.name == "split_killed_3.mcap"
    data = last.read_bytes()
    last.write_bytes(data[: int(len(data) * 0.6)])  # killed while writing the 4th file
    (d / "split_killed_4.mcap").write_bytes(b"\x89MC")  # and a 5th begun, header cut
    with pytest.warns(BagTruncatedWarning):
        before = BagReader(d)
    res = reindex(d)
    assert res.kept == [f"split_killed_{i}.mcap" for i in range(3)]
    assert res.rewritten == ["split_killed_3.mcap"] and res.dropped == ["split_killed_4.mcap"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        after = BagReader(d)
    assert len(after.mcap_paths) == 4 and after.message_count == before.message_count
    got = rosbags_read(d)
    for name, items in got.items():
        assert items == sent[name][: len(items)]
    assert sum(map(len, got.values())) == after.message_count


def test_writer_stores_exactly_the_encoding_of_tailed_bytes(tmp_path: Path) -> None:
    from rclpy.serialization import serialize_message as rclpy_serialize

    d = tmp_path / "tails"
    msgs = [convert.joint_state(k * PERIOD_NS, convert.WHEEL_JOINTS, effort=[0.1 * k, -1.0])
            for k in range(50)]
    with BagWriter(d) as w:
        w.add_topic(topics.MOTOR_CURRENTS.name, topics.MOTOR_CURRENTS.type)
        for k, m in enumerate(msgs):
            w.write(topics.MOTOR_CURRENTS.name, rclpy_serialize(m) + b"\0" * (k % 3), k)
        assert w.trimmed == {topics.MOTOR_CURRENTS.name: 50} and w.untrimmable == {}
    got = rosbags_read(d)[topics.MOTOR_CURRENTS.name]
    assert [len(b) for _, b in got] == [100] * 50
    assert [deserialize(b) for _, b in got] == msgs


def deserialize(data: bytes) -> object:
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, topics.MOTOR_CURRENTS.msg_class)
