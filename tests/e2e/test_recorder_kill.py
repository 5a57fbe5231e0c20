"""A recorder killed with SIGKILL leaves a bag whose finished chunks are still readable,
and `twipr-bag-reindex` makes it a complete bag that strict readers open.

The recorder runs as users run it (`python -m twipr_bringup.rosbag.recorder_node DIR`, its own
process); the test process publishes stamped /motors/currents over real DDS, kills the
recorder mid-stream and reads the bag back: a prefix of what was published, in order,
with the same values, and a `BagTruncatedWarning` instead of a traceback. The
metadata.yaml the recorder wrote at start says "recording". Then twipr-bag-reindex:
rosbags (which refuses the file before) reads every message of that prefix, the
metadata.yaml counts match, and the run context survives.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from strict_bag import private_domain, rosbags_read

from twipr_bringup.bag.metadata import read_metadata
from twipr_bringup.bag.reader import RUN_RECORD, BagReader, BagTruncatedWarning, parse_run_info
from twipr_msgs_py import convert, topics

pytestmark = pytest.mark.ros
PERIOD_NS = 250_000  # Ts [ns]


@pytest.fixture()
def own_domain() -> Iterator[tuple[Context, int]]:
    """A Context on a domain of its own: no other test's /motors/currents gets recorded."""
    domain = private_domain()
    c = Context()
    rclpy.init(context=c, domain_id=domain)
    yield c, domain
    c.try_shutdown()


def test_hard_killed_recorder_leaves_a_readable_prefix(own_domain: tuple[Context, int],
                                                       tmp_path: Path) -> None:
    ctx, domain = own_domain
    bag = tmp_path / "killed"
    log = (tmp_path / "recorder.log").open("w")
    rec = subprocess.Popen(
        [sys.executable, "-m", "twipr_bringup.rosbag.recorder_node", str(bag), "--topics",
         topics.MOTOR_CURRENTS.name, topics.CLOCK.name, "--chunk-size", "32768",
         "--run-info", '{"pi_design": "mo", "seed": 11}'],
        stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
    node = rclpy.create_node("kill_test_source", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spec = topics.MOTOR_CURRENTS
    pub = node.create_publisher(spec.msg_class, spec.name, spec.qos())
    clock = node.create_publisher(topics.CLOCK.msg_class, topics.CLOCK.name, topics.CLOCK.qos())
    ready: list[str] = []
    node.create_subscription(topics.READY.msg_class, topics.READY.name,
                             lambda m: ready.append(m.data), topics.READY.qos())
    try:
        # the recorder announces itself once its subscriptions matched both publishers
        deadline = time.monotonic() + 30.0
        while "twipr_recorder" not in ready or pub.get_subscription_count() < 1 or (
                clock.get_subscription_count() < 1):
            assert rec.poll() is None, (tmp_path / "recorder.log").read_text()
            assert time.monotonic() < deadline, "recorder never subscribed"
            ex.spin_once(timeout_sec=0.05)
        early = read_metadata(bag)  # written at start, before any message
        assert early["custom_data"]["twipr_bag_status"] == "recording"
        assert early["custom_data"]["twipr_run.pi_design"] == "mo"
        sent: list[tuple[int, float]] = []
        for k in range(6000):  # 1.5 s of sim time at 4 kHz, sent over ~3 s of wall time
            i_left = 0.001 * (k % 977)
            if k % 10 == 0:  # the sim clock at 400 Hz, as the plant publishes it
                clock.publish(topics.CLOCK.msg_class(clock=convert.ns_to_stamp(k * PERIOD_NS)))
            pub.publish(convert.joint_state(k * PERIOD_NS, convert.WHEEL_JOINTS,
                                            effort=[i_left, -i_left]))
            sent.append((k * PERIOD_NS, i_left))
            if k % 200 == 199:
                time.sleep(0.1)
        # kill once finished chunks hold more than 1000 messages (wait for that, bounded)
        deadline = time.monotonic() + 60.0
        while _readable_count(bag, spec.name) <= 1000:
            assert time.monotonic() < deadline, "no chunk reached the disk"
            time.sleep(0.1)
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        log.close()
        ex.shutdown()
        node.destroy_node()
    assert rec.returncode == -signal.SIGKILL
    # it never got to finalise: the early metadata.yaml still says "recording"
    assert read_metadata(bag)["custom_data"]["twipr_bag_status"] == "recording"

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = BagReader(bag)
        got = [(m.log_time_ns, m.message.effort[0])
               for m in reader.messages(topics=[spec.name])]
    assert reader.truncated
    assert any(issubclass(w.category, BagTruncatedWarning) for w in caught)
    # A prefix of what was sent: nothing reordered, skipped or altered.
    assert len(got) > 1000, f"only {len(got)} messages survived the kill"
    assert got == sent[: len(got)]

    # The command-line tool says so in one warning line and still reports the prefix.
    info = subprocess.run([sys.executable, "-m", "twipr_bringup.rosbag.info", str(bag)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "Traceback" not in info.stderr
    assert "truncated" in (info.stdout + info.stderr).lower()
    assert str(len(got)) in info.stdout
    prefix = [(m.topic, m.log_time_ns, bytes(m.message)) for m in reader.messages(decode="raw")]

    # rosbags refuses the file of a killed recorder ("File end magic is invalid") ...
    with pytest.raises(Exception, match="magic"):
        rosbags_read(bag)
    # ... twipr-bag-reindex completes it, even with metadata.yaml lost (the run record is in
    # the file from its start); then every message of the readable prefix is there
    (bag / "metadata.yaml").unlink()
    fix = subprocess.run([sys.executable, "-m", "twipr_bringup.bag.reindex", str(bag)],
                         capture_output=True, text=True, timeout=60)
    assert fix.returncode == 0, fix.stderr
    assert "rewritten as a complete MCAP" in fix.stdout and "Traceback" not in fix.stderr
    strict = rosbags_read(bag)
    assert sorted((t, n, d) for n, items in strict.items() for t, d in items) == sorted(
        (t, n, d) for n, t, d in prefix)
    assert [t for t, _ in strict[spec.name]] == [t for t, _ in got]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # complete now: no truncation warning
        fixed = BagReader(bag)
    assert not fixed.truncated and fixed.message_count == len(prefix)
    meta = read_metadata(bag)
    assert meta["custom_data"]["twipr_bag_status"] == "reindexed"
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]} == {n: len(v) for n, v in
                                                              strict.items()}
    assert fixed.run_info["pi_design"] == "mo" and fixed.run_info["seed"] == 11
    # ... and that from the MCAP file's own metadata record, not the rewritten yaml
    records = [parse_run_info(r) for f in fixed.files for name, r in f.metadata_records
               if name == RUN_RECORD]
    assert records, "no run record in the reindexed MCAP file"
    assert records[-1]["pi_design"] == "mo" and records[-1]["seed"] == 11


def _readable_count(bag: Path, topic: str) -> int:
    """Messages of `topic` in the finished chunks of the bag being written."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            t = BagReader(bag).topics.get(topic)
    except Exception:  # the first chunk may be half written
        return 0
    return t.message_count if t is not None else 0
