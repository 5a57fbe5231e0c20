"""Test-wide environment: DDS stays on loopback and every test run has its own domain."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from domains import assign_worker_domain

# Each pytest process (and xdist worker) gets its own ROS_DOMAIN_ID (tests/domains.py) so
# parallel runs on one machine do not hear each other; discovery never leaves the loopback.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
assign_worker_domain()
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def ctx() -> Iterator[Any]:
    """A private rclpy Context for one test (node tests never share global rclpy state)."""
    import rclpy
    from rclpy.context import Context

    c = Context()
    rclpy.init(context=c)
    yield c
    c.try_shutdown()
