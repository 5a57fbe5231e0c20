"""Recording failures end to end: a full disk, a write error, SIGHUP on single nodes.

- a graph recording onto a full disk (a 1 MiB tmpfs, mounted in a mount namespace of the
  bringup's own): the recorder reports ERROR on /diagnostics, its memory stays bounded
  while the graph goes on (--respawn says so), bringup exits non-zero, and
  `twipr-bag-reindex` on that full disk fails in one line without leaving a temp file;
- without --respawn, a write error (a file-size limit on the bag) stops the graph by
  itself, and bringup exits 1;
- SIGHUP on single node processes is an orderly stop.

No assertion depends on the host's speed: waits are for events, and the memory bound is
per simulated second of traffic. The helpers are test_integrity.py's.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from domains import fresh_domain
from test_integrity import WALL, Watch, _pids, _wait

pytestmark = [pytest.mark.e2e, pytest.mark.ros]

from twipr_bringup.processes import LineCollector  # noqa: E402
from twipr_msgs_py import topics as tp  # noqa: E402
from twipr_msgs_py.health import ERROR, OK  # noqa: E402


def _can_mount() -> str | None:
    """None if this process may mount a tmpfs in a mount namespace of its own, else why."""
    if shutil.which("unshare") is None:
        return "no unshare(1) on this host"
    r = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                       capture_output=True, text=True)
    return None if r.returncode == 0 else f"cannot mount a tmpfs here: {r.stderr.strip()}"


def _rss(pid: int) -> int:
    """Resident memory of `pid` [bytes]."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmRSS for {pid}")


AFTER_FAILURE_NS = 3_000_000_000  # [ns] of sim time the graph runs on after the failure
MEMORY_BOUND = 5 * 2**20  # [bytes] growth allowed meanwhile (about 45000 messages, some
# 11 MiB if they were kept instead of dropped; measured: 0)


def test_a_full_disk_is_an_error_with_bounded_memory_and_a_failed_exit(tmp_path: Path
                                                                        ) -> None:
    why = _can_mount()
    if why is not None:
        pytest.skip(why)
    domain = fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    mnt = tmp_path / "small"
    mnt.mkdir()
    script = (
        f"mount -t tmpfs -o size=512k tmpfs {mnt} || exit 97\n"
        f"{sys.executable} -m twipr_bringup.launch.bringup --composed --respawn "
        f"--record {mnt}/bag & bp=$!\necho BRINGUP_PID=$bp\nwait $bp\necho BRINGUP_RC=$?\n"
        f"{sys.executable} -m twipr_bringup.bag.reindex {mnt}/bag\necho REINDEX_RC=$?\n"
        f"echo LEFT: $(ls -A {mnt}/bag)\n")
    watch = Watch(domain)
    proc = subprocess.Popen(["unshare", "-m", "sh", "-c", script], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    out = LineCollector(proc)
    status = "twipr_recorder: recording"
    try:
        failed = _wait(lambda: watch.latest.get(status, (OK,))[0] == ERROR)
        assert failed, out.output[-3000:]
        pid = _pids(out.lines)["twipr_recorder-1"]
        rss0, t0 = _rss(pid), watch.sim_ns
        assert _wait(lambda: watch.sim_ns >= t0 + AFTER_FAILURE_NS), out.output[-3000:]
        grown = _rss(pid) - rss0
        _level, message, values = watch.latest[status]
        bringup = int(re.search(r"BRINGUP_PID=(\d+)", out.output).group(1))
        os.kill(bringup, signal.SIGTERM)
        proc.wait(timeout=WALL)
        out.join()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for p in _pids(out.lines).values():
            try:
                os.killpg(p, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        watch.close()
    text = out.output
    print(f"recorder memory: {grown / 2**20:+.1f} MiB over {AFTER_FAILURE_NS * 1e-9:.0f} s of sim "
          "time after the failure")
    assert "WRITE FAILED" in message and "No space left" in message, message
    assert int(values["messages dropped"]) > 0, values
    assert grown <= MEMORY_BOUND, f"recorder grew by {grown / 2**20:.1f} MiB"
    assert "the recorder cannot write" in text and "--respawn: the graph goes on" in text
    assert re.search(r"BRINGUP_RC=1\b", text), text[-3000:]
    assert "recording INCOMPLETE" in text or "recording NOT verified" in text, text[-3000:]
    # reindex on the full disk: one line, exit 2, nothing of its own left behind
    assert re.search(r"REINDEX_RC=2\b", text), text[-2000:]
    assert "twipr-bag-reindex: error:" in text and "Traceback" not in text
    left = re.search(r"LEFT: (.*)", text).group(1).split()
    assert not [n for n in left if n.endswith("tmp")], left


# --- SIGHUP on a single node ------------------------------------------------------------

@pytest.mark.parametrize("module", ["twipr_control.current_pi_node",
                                    "twipr_bringup.rosbag.recorder_node"])
def test_sighup_is_an_orderly_stop_of_a_node(module: str, tmp_path: Path) -> None:
    domain = fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    argv = [str(tmp_path / "bag"), "--topics", tp.ODOM.name] if "recorder" in module else []
    name = "twipr_recorder" if "recorder" in module else tp.CURRENT_PI
    watch = Watch(domain)
    proc = subprocess.Popen([sys.executable, "-m", module, *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = LineCollector(proc)
    try:  # up once it reports on /diagnostics
        assert _wait(lambda: any(k.startswith(f"{name}: ") for k in watch.latest), 60.0), \
            out.output
        proc.send_signal(signal.SIGHUP)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        watch.close()
    out.join()
    assert rc == 0, out.output
    assert "published: " in out.output and "Traceback" not in out.output


def test_a_write_error_stops_the_graph_and_bringup_fails(tmp_path: Path) -> None:
    """Without --respawn the graph stops at the recorder's write error (a file-size limit
    for bringup and its children: the bag's file cannot grow past 256 KiB, EFBIG)."""
    if shutil.which("prlimit") is None:
        pytest.skip("no prlimit(1) on this host")
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()))
    proc = subprocess.Popen(
        ["prlimit", f"--fsize={256 * 1024}", sys.executable, "-m",
         "twipr_bringup.launch.bringup", "--composed", "--record", str(tmp_path / "bag")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    out = LineCollector(proc)
    try:
        rc = proc.wait(timeout=WALL)  # it stops by itself
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in _pids(out.lines).values():
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    out.join()
    text = out.output
    assert rc == 1, text[-3000:]
    assert "the recorder cannot write" in text and "stopping the graph" in text, text[-3000:]
    assert "File too large" in text and "the recording failed" in text
    assert "nothing lost" not in text
