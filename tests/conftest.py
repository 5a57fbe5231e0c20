"""Test-wide environment: DDS stays on loopback and every test run has its own domain."""

from __future__ import annotations

import faulthandler
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from domains import assign_worker_domain, node_test_domain

from twipr_msgs_py.dds import apply_loopback_profile

# Each pytest process (and xdist worker) gets its own ROS_DOMAIN_ID (tests/domains.py) so
# parallel runs on one machine do not hear each other; discovery never leaves the loopback.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
apply_loopback_profile(os.environ)  # ... and every socket on 127.0.0.1 (twipr_msgs_py.dds)
assign_worker_domain()
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def ctx(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """A private rclpy Context for one test, on a ROS_DOMAIN_ID of its own (node tests
    never share global rclpy state, nor hear an earlier test's processes); the processes
    the test starts inherit that domain."""
    import rclpy
    from rclpy.context import Context

    domain = node_test_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    c = Context()
    rclpy.init(context=c, domain_id=domain)
    yield c
    c.try_shutdown()


# The last resort against a hang (after pytest-timeout's 300 s, pyproject.toml): a test
# blocked in a C call that holds the GIL (a DDS participant torn down while a middleware
# thread waits for Python, a compiled loop that never ends) stops every Python thread,
# pytest-timeout's own among them. faulthandler's watchdog is a C thread: it writes every
# thread's stack to the real stderr and ends the process; xdist reports the test as failed
# and goes on with a new worker.
HARD_TIMEOUT = 330.0  # [s] per test, setup and teardown included
_STDERR: Any = None


def pytest_configure(config: pytest.Config) -> None:
    global _STDERR
    _STDERR = os.fdopen(os.dup(2), "w")  # before output capture replaces sys.stderr


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    faulthandler.dump_traceback_later(HARD_TIMEOUT, exit=True, file=_STDERR)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()

