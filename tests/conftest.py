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



# --- the order of the test files ------------------------------------------------------
# xdist (--dist loadfile, --no-loadscope-reorder) hands out whole files in collection
# order, so the longest go first and the short ones fill in at the end: the workers
# finish together. A file's length is its wall time in the last run that ran it (kept in
# pytest's cache); without one (a fresh clone), the graph tests (marker e2e) go first,
# LONGEST_GRAPH_FILES ahead, then the rest by their number of tests.
FILE_SECONDS = "twipr/file_seconds"  # pytest cache key: {file: wall time [s]}
# a first guess, for a run with no timing yet: the graph files that run longest
LONGEST_GRAPH_FILES = ("tests/e2e/test_faults.py", "tests/e2e/test_e2e_graph.py",
                       "tests/e2e/test_multihost.py")
_file_seconds: dict[str, float] = {}


def _file_of(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    cache = getattr(config, "cache", None)
    last: dict[str, float] = cache.get(FILE_SECONDS, {}) if cache is not None else {}
    first: dict[str, int] = {}
    count: dict[str, int] = {}
    graph: set[str] = set()
    for i, item in enumerate(items):
        f = _file_of(item.nodeid)
        first.setdefault(f, i)
        count[f] = count.get(f, 0) + 1
        if item.get_closest_marker("e2e") is not None:
            graph.add(f)

    def length(item: pytest.Item) -> tuple[float, float, int]:
        f = _file_of(item.nodeid)
        if f in last:
            return (0.0, -float(last[f]), first[f])
        if f in graph:  # never timed: ahead of every timed file
            guess = LONGEST_GRAPH_FILES.index(f) - len(LONGEST_GRAPH_FILES) \
                if f in LONGEST_GRAPH_FILES else 0
            return (-1.0, guess, first[f])
        return (0.0, -0.1 * count[f], first[f])  # a guess: 0.1 s a test

    items.sort(key=length)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # runs in the xdist controller for every worker's report (and without xdist)
    _file_seconds[_file_of(report.nodeid)] = (_file_seconds.get(_file_of(report.nodeid), 0.0)
                                              + report.duration)


def pytest_sessionfinish(session: pytest.Session) -> None:
    cache = getattr(session.config, "cache", None)
    if cache is None or hasattr(session.config, "workerinput") or not _file_seconds:
        return
    merged = dict(cache.get(FILE_SECONDS, {}))
    merged.update({f: round(s, 2) for f, s in _file_seconds.items()})
    cache.set(FILE_SECONDS, merged)
