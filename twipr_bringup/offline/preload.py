"""Imported by the batch's forkserver (`twipr_bringup.offline.batch`): loads the compiled
kernels there once, so every worker forked from it starts with them loaded instead of
importing numba and loading each kernel's cache on its own first run (seconds per worker,
more than a short batch computes). No rclpy.
"""

from __future__ import annotations

from twipr_bringup.offline.warm import warm

__all__: list[str] = []

warm()
