"""Test-wide environment: DDS stays on loopback and every test run has its own domain."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Each pytest run picks its own ROS_DOMAIN_ID (unless the caller chose one) so parallel
# runs on one machine do not hear each other; discovery never leaves the loopback.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parent.parent
