"""No silent loss, at the core: the recording check, the bag lock, params bringup decides,
and one-line errors for bad input (no ROS graph; the e2e side is tests/e2e/test_integrity.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from rclpy.serialization import serialize_message

from twipr_bringup.bag.lock import LOCK_FILE, BagLock, BagLockedError, live_writer
from twipr_bringup.bag.writer import BagWriteError, BagWriter, prepare_bag_dir
from twipr_bringup.params_check import ParamsCheckError, check_params_file
from twipr_bringup.rosbag.verify import PublishedTally, compare_recording, parse_published
from twipr_msgs_py import convert, topics

NODES = ["twipr_plant", "twipr_recorder"]


def _bag(d: Path, clock: int, currents: int) -> None:
    with BagWriter(d) as w:
        for spec in (topics.CLOCK, topics.MOTOR_CURRENTS, topics.DIAGNOSTICS):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        for k in range(clock):
            msg = topics.CLOCK.msg_class(clock=convert.ns_to_stamp(k))
            w.write(topics.CLOCK.name, serialize_message(msg), k)
        for k in range(currents):
            w.write(topics.MOTOR_CURRENTS.name, serialize_message(convert.joint_state(
                k, convert.WHEEL_JOINTS, effort=[0.0, 0.0])), k)


def _tally(*lines: str) -> PublishedTally:
    t = PublishedTally()
    for line in lines:
        t.feed("x-1", line)
    return t


PLANT = "[twipr_composed-2] [INFO] [1.0] [twipr_plant]: published: /clock={c} " \
        "/motors/currents={m} /diagnostics=9"
REC = "[twipr_recorder-1] [INFO] [1.0] [twipr_recorder]: published: /twipr/ready=1"


def test_parse_published() -> None:
    assert parse_published(PLANT.format(c=3, m=4)) == (
        "twipr_plant", {"/clock": 3, "/motors/currents": 4, "/diagnostics": 9})
    assert parse_published("[twipr_plant]: sim time starts") is None


def test_nothing_lost_only_when_the_bag_holds_what_was_published(tmp_path: Path) -> None:
    _bag(tmp_path / "ok", clock=10, currents=100)
    # /clock may lack the one announce sent before any reader matched; /diagnostics is
    # not compared; the recorder's own /twipr/ready is not in this bag's topics
    for clock in (10, 11):
        check = compare_recording(tmp_path / "ok", _tally(PLANT.format(c=clock, m=100), REC),
                                  NODES)
        assert check.complete and "nothing lost" in check.summary, check.summary
    lost = compare_recording(tmp_path / "ok", _tally(PLANT.format(c=10, m=101), REC), NODES)
    assert not lost.complete and "/motors/currents 100 on disk of 101" in lost.summary
    assert "nothing lost" not in lost.summary
    clock = compare_recording(tmp_path / "ok", _tally(PLANT.format(c=12, m=100), REC), NODES)
    assert not clock.complete
    silent = compare_recording(tmp_path / "ok", _tally(PLANT.format(c=10, m=100)), NODES)
    assert not silent.complete and "twipr_recorder" in silent.summary
    twice = _tally(PLANT.format(c=5, m=50), PLANT.format(c=5, m=50), REC)
    assert "respawned" in compare_recording(tmp_path / "ok", twice, NODES).summary


def test_the_lock_is_held_while_the_writer_lives(tmp_path: Path) -> None:
    d = tmp_path / "bag"
    w = BagWriter(d)
    assert (d / LOCK_FILE).is_file() and live_writer(d) is not None
    with pytest.raises(BagLockedError):
        BagLock(d)
    with pytest.raises(BagWriteError, match="being recorded"):
        prepare_bag_dir(d, resume=True)  # a second recorder into a live bag
    w.close()
    assert live_writer(d) is None and not (d / LOCK_FILE).exists()


def test_a_bad_record_path_is_one_line_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from twipr_bringup.launch import bringup

    f = tmp_path / "file"
    f.write_text("x")
    old = tmp_path / "old"
    BagWriter(old).close()
    for path, reason in ((f, "not a directory"), (f / "bag", "is not a directory"),
                         (old, "already contains files")):
        rc = bringup.main(["--record", str(path)])  # not a dry run: it would start
        out = capsys.readouterr()
        assert rc == 2 and reason in out.err, out.err
        assert len(out.err.strip().splitlines()) == 1 and "started" not in out.out


def test_a_node_section_may_not_set_what_bringup_decides(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "p.yaml"
    for section, key in (("twipr_plant", "clock_mode: freerun"),
                         ("twipr_current_pi", "current_pi: {design: mo}"),
                         ("/twipr_estimator", "seed: 3")):
        f.write_text(f"/**:\n  ros__parameters:\n    seed: 1\n{section}:\n  ros__parameters:\n"
                     f"    {key}\n")
        with pytest.raises(ParamsCheckError, match=f"section {section} sets"):
            check_params_file(f)
    f.write_text("/**:\n  ros__parameters:\n    seed: 1\ntwipr_plant:\n  ros__parameters:\n"
                 "    recorder_lag: 0.5\n")
    check_params_file(f)  # not bringup's unless it passes it to that node
    with pytest.raises(ParamsCheckError, match="recorder_lag"):
        check_params_file(f, decided={"twipr_plant": ["recorder_lag"]})
    from twipr_bringup.launch import bringup

    rc = bringup.main(["--params", str(f), "--record", str(tmp_path / "b"), "--dry-run"])
    err = capsys.readouterr().err
    assert rc == 2 and "section twipr_plant sets recorder_lag" in err, err


def test_tools_give_one_line_for_bad_metadata_and_a_short_joint_state(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from twipr_bringup.bag import reindex
    from twipr_bringup.review import cli as review
    from twipr_bringup.rosbag import info
    from twipr_bringup.tools import goal

    d = tmp_path / "bag"
    with BagWriter(d, exact_cdr=False) as w:
        for spec in (topics.MOTOR_CURRENTS, topics.GROUND_TRUTH):
            w.add_topic(spec.name, spec.type, [spec.qos()])
        w.write(topics.GROUND_TRUTH.name, serialize_message(
            convert.odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), 0)
        w.write(topics.MOTOR_CURRENTS.name, b"\x00\x01\x00\x00" + b"\x01" * 5, 1)  # 9 bytes

    def one_line(rc: int, want: str) -> None:
        err = capsys.readouterr().err
        assert rc == 2 and want in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1, err

    one_line(review.main([str(d), "--no-figures", "--quiet"]), "unexpected message content")
    (d / "metadata.yaml").write_bytes(b"\xff\xfe not utf-8")
    one_line(info.main([str(d)]), "not UTF-8")
    one_line(review.main([str(d), "--no-figures", "--quiet"]), "not UTF-8")
    assert reindex.main([str(d)]) == 0  # rebuilt from the files
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        goal.main(["1", "0", "--timeout", "-5"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--timeout: must be positive" in err, err
