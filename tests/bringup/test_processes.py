"""twipr_bringup.processes: a child leads its own process group, dies with its parent,
and `stop_group` escalates and leaves nothing of the group behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from twipr_bringup.launch.supervisor import pid_alive
from twipr_bringup.processes import start_group, stop_group

REPO = Path(__file__).resolve().parents[2]

IGNORES_TERM = ("import os, signal, subprocess, sys, time\n"
                "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'])\n"
                "print(os.getpgrp(), g.pid, flush=True)\n"
                "time.sleep(120)\n")


def _gone(pid: int, within: float = 30.0) -> bool:
    deadline = time.monotonic() + within
    while pid_alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_stop_group_escalates_and_kills_the_whole_group():
    proc = start_group([sys.executable, "-c", IGNORES_TERM], stdout=subprocess.PIPE,
                       text=True)
    pgid, grandchild = (int(v) for v in proc.stdout.readline().split())
    assert pgid == proc.pid != os.getpgrp()  # it leads a group of its own
    rc = stop_group(proc, ((signal.SIGTERM, 0.3), (signal.SIGKILL, 10.0)))
    assert rc == -signal.SIGKILL  # SIGTERM was ignored: the next step ended it
    assert _gone(grandchild), "a process of the group outlived stop_group"
    proc.stdout.close()
    assert stop_group(proc) == -signal.SIGKILL  # stopping a stopped child is harmless


def test_a_child_dies_with_its_parent():
    parent = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\nfrom twipr_bringup.processes import start_group\n"
         "c = start_group([sys.executable, '-c', 'import time; time.sleep(120)'])\n"
         "print(c.pid, flush=True)\ntime.sleep(120)\n"],
        cwd=REPO, stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert pid_alive(child)
    parent.kill()  # no chance to clean up: only PR_SET_PDEATHSIG can stop the child
    parent.wait()
    parent.stdout.close()
    assert _gone(child), "the child outlived its killed parent"


# a stand-in for twipr-bringup: announces a child that leads a group of its own (as the
# supervisor's nodes do), exits 0 on SIGINT and leaves that child running
ANNOUNCES = ("import os, signal, sys, time\n"
             "from twipr_bringup.processes import started_line\n"
             "import subprocess\n"
             "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'],"
             " process_group=0)\n"
             "print(started_line(c.pid, 'node-1'), flush=True)\n"
             "print('env', os.environ['ROS_DOMAIN_ID'], os.environ['EXTRA'], flush=True)\n"
             "signal.signal(signal.SIGINT, lambda *_: sys.exit(0))\n"
             "time.sleep(120)\n")


def test_a_session_captures_output_and_stops_what_bringup_announced():
    from twipr_bringup.session.graph_session import GraphSession

    session = GraphSession([], domain=7, env={"EXTRA": "x"}, capture=True, clients=False)
    session.argv = [sys.executable, "-c", ANNOUNCES]  # the stand-in, on the same path
    session.start()
    deadline = time.monotonic() + 30.0
    while not any(ln.startswith("env") for ln in session.lines):
        assert time.monotonic() < deadline and session.proc.poll() is None, session.output
        time.sleep(0.02)
    bringup, node = session.pids()
    assert bringup == session.proc.pid and pid_alive(node)
    assert "env 7 x" in session.output  # the domain and the extra environment reach it
    assert session.stop() == 0 and session.context is None  # no clients were made
    assert _gone(node), "a node bringup announced outlived the session's stop"
    assert session.stop() == 0  # a second stop is harmless
