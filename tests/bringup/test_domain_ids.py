"""ROS_DOMAIN_IDs Fast DDS cannot use: one line from bringup and the demo, before anything."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from twipr_msgs_py.dds import MAX_DOMAIN_ID, domain_id_error


@pytest.mark.parametrize("value, ok", [("", True), ("0", True), ("232", True), ("233", False),
                                       ("-1", False), ("abc", False), ("1e3", False)])
def test_domain_ids_fast_dds_can_use(value, ok):
    err = domain_id_error({"ROS_DOMAIN_ID": value} if value else {})
    assert (err is None) is ok, err
    if not ok:
        assert "ROS_DOMAIN_ID" in err and str(MAX_DOMAIN_ID) in err


@pytest.mark.parametrize("module, argv", [
    ("twipr_bringup.launch.bringup", ["--dry-run"]),
    ("twipr_bringup.session.demo", ["--no-record"]),
])
def test_an_impossible_domain_id_is_one_line_and_exit_2(tmp_path, module, argv):
    env = dict(os.environ, ROS_DOMAIN_ID="240")
    r = subprocess.run([sys.executable, "-m", module, *argv], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "ROS_DOMAIN_ID=240" in lines[0], r.stderr
    assert not any(tmp_path.iterdir())  # nothing started, no runs/ folder
