"""Test-wide environment: DDS stays on loopback and every test run has its own domain."""

from __future__ import annotations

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
