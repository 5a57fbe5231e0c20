"""twipr-bench's review figure: `twipr-review` of a 60 s bag written from ClosedLoop.

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import contextlib
import math
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.bench.modes import GOAL, Mode
from twipr_bringup.graph import NODES, RECORDER

__all__ = [
    "review_figure",
    "write_review_bag",
]


def write_review_bag(folder: Path, duration: float = 60.0, run_sim: float | None = None,
                     seed: int = 0) -> dict[str, Any]:
    """A bag like the recorder writes of a 1 m run, `duration` s long, from ClosedLoop.

    Every graph topic at its rate, the graph's types and QoS. With `run_sim` <
    `duration`, a `run_sim` s run is extended by repeating its last second (the robot at
    rest at the goal, balancing) up to `duration`. Returns what it wrote.
    """
    from rclpy.serialization import serialize_message

    from twipr_bringup.bag.writer import BagWriter
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_msgs_py import convert
    from twipr_msgs_py import topics as tp

    run_sim = duration if run_sim is None else min(run_sim, duration)
    log = ClosedLoop(pi="robust", seed=seed).run(goal=GOAL, duration=run_sim)
    n_src = log.t.size
    dec = tp.LQR_DECIMATION
    period = max(1, min(n_src, round(1.0 / tp.LQR_PERIOD)))  # samples repeated: 1 s
    n_out = round(duration / tp.LQR_PERIOD)
    lqr_ns = round(tp.LQR_PERIOD * 1e9)
    fast_ns = round(tp.PI_PERIOD * 1e9)

    def src(j: int) -> int:
        return j if j < n_src else n_src - period + (j - n_src) % period

    try:
        from twipr_msgs_py.cdr import CdrTemplate
    except ImportError:  # pragma: no cover - the graph's own serializer
        CdrTemplate = None

    class _Tpl:
        """CdrTemplate when available, else serialize_message per message."""

        def __init__(self, build: Callable[..., Any], fields: Sequence[str], n: int,
                     stamp: str = "header.stamp") -> None:
            self.build = build
            self.t = None
            if CdrTemplate is not None:
                with contextlib.suppress(Exception):
                    self.t = CdrTemplate(build(0, *([0.0] * n)), fields, stamp=stamp)

        def __call__(self, ns: int, *v: float) -> bytes:
            if self.t is not None:
                return self.t.pack(ns, *v)
            return serialize_message(self.build(ns, *v))

    wheels = convert.WHEEL_JOINTS
    odom_fields = ("pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.x",
                   "pose.pose.orientation.y", "pose.pose.orientation.z",
                   "pose.pose.orientation.w", "twist.twist.linear.x", "twist.twist.angular.y",
                   "twist.twist.angular.z")

    odom_t = _Tpl(lambda ns, *_v: convert.odometry(ns, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1),
                  odom_fields, 0)

    def odom_bytes(ns: int, *v: float) -> bytes:  # v = X, Y, yaw, pitch, x_dot, rates
        if odom_t.t is None:
            return serialize_message(convert.odometry(ns, *v))
        qx, qy, qz, qw = convert.yaw_pitch_to_quaternion(v[2], v[3])
        return odom_t(ns, v[0], v[1], qx, qy, qz, qw, v[4], v[5], v[6])

    js2 = _Tpl(lambda ns, *v: convert.joint_state(ns, wheels, effort=v or (0.0, 0.0)),
               ["effort[0]", "effort[1]"], 2)
    enc = _Tpl(lambda ns, *v: convert.joint_state(ns, wheels, position=v[:2] or (0.0, 0.0),
                                                  velocity=v[2:] or (0.0, 0.0)),
               ["position[0]", "position[1]", "velocity[0]", "velocity[1]"], 4)
    volt = {side: _Tpl(lambda ns, *v, j=j: convert.joint_state(ns, [j], effort=v or (0.0,)),
                       ["effort[0]"], 1) for side, j in (("left", tp.LEFT_JOINT),
                                                         ("right", tp.RIGHT_JOINT))}
    imu_fields = ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
                  "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z")
    imu_t = _Tpl(lambda ns, *v: convert.imu(ns, v[:3] or (0, 0, 0), v[3:] or (0, 0, 0)),
                 imu_fields, 6)
    clock_t = _Tpl(lambda ns, *_v: _clock_msg(ns), (), 0, stamp="clock")

    specs = {s.name: s for s in tp.TOPICS}
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    with BagWriter(folder) as w:
        for s in tp.TOPICS:
            w.add_topic(s.name, s.type, [s.qos()])

        def put(name: str, data: bytes, ns: int) -> None:
            if name in specs:
                w.write(name, data, ns)
                counts[name] = counts.get(name, 0) + 1

        from std_msgs.msg import String

        for node in [n.name for n in (*NODES, RECORDER)]:
            put(tp.READY.name, serialize_message(String(data=node)), 0)
        put(tp.GOAL_POSE.name, serialize_message(convert.goal_pose(*GOAL)), 0)
        from nav_msgs.msg import Path as PathMsg

        path = PathMsg()
        path.header.frame_id = "odom"
        path.poses = [convert.goal_pose(0.0, 0.0, 0.0), convert.goal_pose(*GOAL)]
        put(tp.PLAN.name, serialize_message(path), 0)
        # the voltage topics the graph has: one per motor, or both wheels in one message
        volt_names = [(side, name, col) for name in specs for side, col in
                      (("left", 0), ("right", 1))
                      if name.endswith("/voltage") and f"/{side}/" in name]
        both_name = next((n for n in specs if n.endswith("/voltages")), None)
        m_fast = log.t_fast.size
        for j in range(n_out):
            js = src(j)
            ns = j * lqr_ns
            s, e = log.state[js], log.estimate[js]
            put(tp.CLOCK.name, clock_t(ns), ns)
            put(tp.IMU_RAW.name, imu_t(ns, 0.0, float(s[4]), float(s[5]), 0.0, 0.0, 9.81), ns)
            put(tp.JOINT_STATES.name, enc(ns, float(s[0]), float(s[0]), float(s[3]),
                                          float(s[3])), ns)
            put(tp.GROUND_TRUTH.name, odom_bytes(ns, float(s[8]), float(s[9]), float(s[2]),
                                                 float(s[1]), float(s[3]), float(s[4]),
                                                 float(s[5])), ns)
            put(tp.IMU_FILTERED.name, imu_t(ns, 0.0, float(e[5]), float(e[6]), 0.0, 0.0,
                                            9.81), ns)
            put(tp.ODOM.name, odom_bytes(ns, *(float(x) for x in e)), ns)
            sp = log.setpoints[js]
            put(tp.CURRENT_SETPOINTS.name, js2(ns, float(sp[0]), float(sp[1])), ns)
            for i in range(dec):
                k_src = min(js * dec + i, m_fast - 1)
                kns = ns + i * fast_ns
                cm = log.current_meas[k_src]
                put(tp.MOTOR_CURRENTS.name, js2(kns, float(cm[0]), float(cm[1])), kns)
                for side, name, col in volt_names:
                    put(name, volt[side](kns, float(log.voltage[k_src, col])), kns)
                if both_name is not None:
                    vv = log.voltage[k_src]
                    put(both_name, js2(kns, float(vv[0]), float(vv[1])), kns)
        w.close({"pi_design": "robust"})
    return {"duration_s": duration, "run_sim_s": run_sim, "messages": sum(counts.values()),
            "write_s": time.perf_counter() - t0,
            "size_mb": round(sum(f.stat().st_size for f in folder.iterdir()) / 1e6, 2)}


def _clock_msg(ns: int) -> Any:
    from rosgraph_msgs.msg import Clock

    from twipr_msgs_py import convert

    c = Clock()
    c.clock = convert.ns_to_stamp(ns)
    return c


def review_figure(mode: Mode, tmp: Path) -> tuple[float, dict[str, Any]]:
    """Wall seconds of `twipr-review BAG --json --out DIR` on a 60 s bag (a shorter bag
    scaled linearly to 60 s in --quick)."""
    bag = tmp / "review_bag"
    length = mode.review_bag_s
    info = write_review_bag(bag, length, run_sim=mode.review_run_sim)
    out = tmp / "review_out"
    cmd = [sys.executable, "-m", "twipr_bringup.review.cli", str(bag), "--json", "--out", str(out),
           "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    det = {**info, "command": "twipr-review BAG --json --out DIR --quiet (figures and HTML "
           "included; interpreter start included)", "exit_code": r.returncode}
    if mode.review_run_sim < length:
        det["bag"] = (f"{length:g} s: a {mode.review_run_sim:g} s ClosedLoop 1 m run, its "
                      f"last second (at rest at the goal) repeated to {length:g} s")
    else:
        det["bag"] = (f"{length:g} s: a ClosedLoop 1 m run (robot balancing at the goal "
                      "after ~4 s)")
    det["measured_wall_s"] = wall
    if length < 60.0:
        det["scaled"] = f"measured on a {length:g} s bag, scaled linearly x{60.0 / length:g}"
    if r.returncode != 0:
        det["stderr"] = r.stderr[-1500:]
        return math.nan, det
    return wall * 60.0 / length, det
