"""A recorder killed with SIGKILL leaves a bag whose finished chunks are still readable.

The recorder runs as users run it (`python -m twipr_bringup.recorder_node DIR`, its own
process); the test process publishes stamped /motors/currents over real DDS, kills the
recorder mid-stream and reads the bag back: a prefix of what was published, in order,
with the same values, and a `BagTruncatedWarning` instead of a traceback.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from twipr_bringup.bag.reader import BagReader, BagTruncatedWarning
from twipr_msgs_py import convert, topics

pytestmark = pytest.mark.ros
PERIOD_NS = 250_000  # Ts [ns]


def test_hard_killed_recorder_leaves_a_readable_prefix(ctx: Context, tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    log = (tmp_path / "recorder.log").open("w")
    rec = subprocess.Popen(
        [sys.executable, "-m", "twipr_bringup.recorder_node", str(bag), "--topics",
         topics.MOTOR_CURRENTS.name, topics.CLOCK.name, "--chunk-size", "32768"],
        stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
    node = rclpy.create_node("kill_test_source", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spec = topics.MOTOR_CURRENTS
    pub = node.create_publisher(spec.msg_class, spec.name, spec.qos())
    clock = node.create_publisher(topics.CLOCK.msg_class, topics.CLOCK.name, topics.CLOCK.qos())
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1 or clock.get_subscription_count() < 1:
            assert rec.poll() is None, (tmp_path / "recorder.log").read_text()
            assert time.monotonic() < deadline, "recorder never subscribed"
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)  # let the reader side finish matching too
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
        time.sleep(1.5)  # > the recorder's 1 s flush period: finished chunks are on disk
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
    assert not (bag / "metadata.yaml").exists()  # it never got to finalise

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
    info = subprocess.run([sys.executable, "-m", "twipr_bringup.bag_info", str(bag)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "Traceback" not in info.stderr
    assert "truncated" in (info.stdout + info.stderr).lower()
    assert str(len(got)) in info.stdout
