"""`twipr-goal X Y [YAW_DEG]`: send one goal to the running graph and (optionally) wait.

Delivery is made sure of, not hoped for: the goal (geometry_msgs/PoseStamped on
/goal_pose, reliable) is published only once the graph's subscribers are matched, and
the node stays alive until the LQR acknowledges it by publishing a /plan that ends at
the goal (it is re-sent if no such plan comes within a few seconds). The goal's arrival
time in simulated time is the plan's stamp.

With `--wait` it then follows /odom (the robot's own estimate) and exits 0 once the
robot is within 2 cm and 2° of the goal and has stayed there for `--hold` seconds of
simulated time, printing the paper's Sec. 5 figures (reach time, pitch and yaw range,
final error; from /odom and, in simulation, from /ground_truth/odom). It exits 1 if that
does not happen within `--timeout` wall-clock seconds, 3 if the goal cannot be delivered,
and 4 at once when the robot falls on the way: the LQR reports `twipr_lqr: fall` ERROR
"fallen ..." on /diagnostics (stamped with the sim time of the fall, after the goal) and
disarms (docs/safety.md; `twipr-reset` re-arms it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

from twipr_bringup.graph import RECORDER
from twipr_bringup.metrics import POSITION_TOL_M, YAW_TOL_DEG, run_metrics
from twipr_control.goals import GoalRejectedError, goal_fields, validate_goal
from twipr_msgs_py.cdr import FieldReader
from twipr_msgs_py.cli import OneLineParser, positive, quiet_cli, say_waiting
from twipr_msgs_py.convert import (
    ODOM_FIELDS,
    goal_pose,
    goal_values,
    odometry,
    odometry_fields_values,
    pose_stamped_fields,
    stamp_to_ns,
    stamp_to_sec,
)
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.geometry import wrap_angle
from twipr_msgs_py.health import ERROR, OK, WARN
from twipr_msgs_py.node import make_executor
from twipr_msgs_py.topics import (
    DIAGNOSTICS,
    GOAL_POSE,
    GROUND_TRUTH,
    LQR,
    LQR_PERIOD,
    ODOM,
    PLAN,
    READY,
    split_run,
)

__all__ = [
    "Arrival",
    "ArrivalTracker",
    "GoalAck",
    "GoalClient",
    "GoalDeliveryError",
    "Trajectory",
    "check_goal",
    "estimate_offset",
    "format_figures",
    "main",
    "missed_start",
    "sample_gaps",
    "topics_matched",
]


RECORDER_RESENDS = 3  # sends after the LQR's plan while a recorder has not confirmed
# [s] the match must hold this long before the first send: our writer may have matched a
# reader whose side has not matched us yet, and a volatile reader skips what comes first
# (REFERENCE §10); within it this participant also discovers the graph's other readers
# (the recorder). 0.5 s was tried: a fresh clone's suite then had a first goal sent before
# the recorder was seen, and the bag missed it
MATCH_HOLD = 1.0


class GoalRejectedByGraphError(TwiprError, ValueError):
    """The LQR rejected the goal at the door (reported on /diagnostics)."""


class GoalDeliveryError(TwiprError, RuntimeError):
    """The goal could not be delivered / acknowledged in time."""


@dataclass
class Trajectory:
    """Samples of one Odometry topic: t [s, sim time], X, Y [m], yaw, pitch [rad]."""

    t: list[float] = field(default_factory=list)
    X: list[float] = field(default_factory=list)
    Y: list[float] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    pitch: list[float] = field(default_factory=list)

    def append(self, t: float, X: float, Y: float, yaw: float, pitch: float) -> None:
        self.t.append(t)
        self.X.append(X)
        self.Y.append(Y)
        self.yaw.append(yaw)
        self.pitch.append(pitch)

    def __len__(self) -> int:
        return len(self.t)

    def metrics(self, goal: Sequence[float], t_goal: float, position_tol: float = POSITION_TOL_M,
                yaw_tol_deg: float = YAW_TOL_DEG) -> dict[str, Any] | None:
        """`run_metrics` over the samples stamped ≥ t_goal (None if there are none)."""
        i = next((k for k, tk in enumerate(self.t) if tk >= t_goal - 1e-9), len(self.t))
        if i >= len(self.t):
            return None
        return run_metrics(self.t[i:], self.X[i:], self.Y[i:], self.yaw[i:], self.pitch[i:],
                           goal, t_goal, position_tol=position_tol, yaw_tol_deg=yaw_tol_deg)


@dataclass(frozen=True)
class Arrival:
    """The robot entered the goal tolerance at `t_enter` [s] and stayed `hold` [s]."""

    t_enter: float  # [s] sim time
    reach_time: float  # [s] t_enter − t_goal


class ArrivalTracker:
    """Incremental arrival test: within `pos_tol` [m] and `yaw_tol` [rad] for `hold` [s].

    Feed samples in time order with `update`; it returns an `Arrival` once the last
    `hold` seconds (sim time, from the goal's arrival on) were all inside the tolerance.
    """

    def __init__(self, goal: Sequence[float], t_goal: float, pos_tol: float = POSITION_TOL_M,
                 yaw_tol: float = math.radians(YAW_TOL_DEG), hold: float = 0.5) -> None:
        self.gx, self.gy, self.gyaw = (float(v) for v in goal)
        self.t_goal = float(t_goal)
        self.pos_tol, self.yaw_tol, self.hold = float(pos_tol), float(yaw_tol), float(hold)
        self.inside_since: float | None = None
        self.arrival: Arrival | None = None

    def update(self, t: float, X: float, Y: float, yaw: float) -> Arrival | None:
        if self.arrival is not None or t < self.t_goal - 1e-9:
            return self.arrival
        inside = (math.hypot(X - self.gx, Y - self.gy) <= self.pos_tol
                  and abs(wrap_angle(yaw - self.gyaw)) <= self.yaw_tol)
        if not inside:
            self.inside_since = None
        elif self.inside_since is None:
            self.inside_since = t
        if self.inside_since is not None and t - self.inside_since >= self.hold - 1e-9:
            self.arrival = Arrival(self.inside_since, max(0.0, self.inside_since - self.t_goal))
        return self.arrival


@dataclass(frozen=True)
class GoalAck:
    """The LQR acknowledged the goal with a plan stamped `t_goal` [s, sim time]."""

    t_goal: float
    plan_poses: int
    subscribers: tuple[str, ...]
    sends: int  # how many times the goal was published


class GoalClient:
    """A small rclpy node that sends goals and records /odom and /ground_truth/odom.

    Pass a Context to run it next to other rclpy code (the demo and the tests do);
    without one it uses rclpy's default context, which the caller must have initialised.
    """

    def __init__(self, context: Context | None = None, name: str = "twipr_goal") -> None:
        self.context = context
        self.node = rclpy.create_node(name, context=context, start_parameter_services=False)
        # EventsExecutor: keeps up with two 400 Hz topics of a graph several times faster
        # than real time (the SingleThreadedExecutor costs ~0.4 ms per callback)
        self.executor = make_executor("events", context=context)
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(GOAL_POSE.msg_class, GOAL_POSE.name,
                                              GOAL_POSE.qos())
        self.odom = Trajectory()
        self.ground_truth = Trajectory()
        self.plans: list[tuple[float, int, float, float, float]] = []  # t, n, X, Y, yaw
        self._tracker: ArrivalTracker | None = None
        # the two 400 Hz topics raw, their fields read at fixed offsets (cdr.FieldReader:
        # a few µs, not the tens of a deserialized Odometry)
        self._odom_reader = FieldReader(odometry(0, 0, 0, 0, 0, 0, 0, 0), ODOM_FIELDS)
        self.sub_odom = self.node.create_subscription(ODOM.msg_class, ODOM.name,
                                                      self._on_odom, ODOM.qos(), raw=True)
        self.sub_truth = self.node.create_subscription(GROUND_TRUTH.msg_class,
                                                       GROUND_TRUTH.name,
                                                       self._on_ground_truth,
                                                       GROUND_TRUTH.qos(), raw=True)
        self.node.create_subscription(PLAN.msg_class, PLAN.name, self._on_plan, PLAN.qos())
        self.verdicts: list[tuple[int, str, dict[str, str]]] = []  # LQR goal statuses
        self.recorded: list[dict[str, str]] = []  # the recorder's last goal, as reported
        self.falls: list[tuple[float, str]] = []  # (sim time [s], message) of LQR falls
        self.node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                      self._on_diagnostics, DIAGNOSTICS.qos())
        self.ready: set[str] = set()  # node names announced on /twipr/ready
        self.node.create_subscription(READY.msg_class, READY.name,
                                      lambda m: self.ready.add(split_run(m.data)[0]),
                                      READY.qos())

    # -- callbacks --------------------------------------------------------------------
    def _odometry(self, data: bytes) -> tuple[float, float, float, float, float] | None:
        """(t [s], X, Y, yaw, pitch) of raw Odometry bytes; None for bytes that are no
        Odometry (an observer skips them)."""
        try:
            stamp, fields = self._odom_reader.read(data)
        except Exception:
            return None
        X, Y, yaw, pitch, *_ = odometry_fields_values(*fields)
        sec, nanosec = divmod(stamp, 1_000_000_000)
        return sec + nanosec * 1e-9, X, Y, yaw, pitch  # as stamp_to_sec

    def _on_odom(self, data: bytes) -> None:
        got = self._odometry(data)
        if got is None:
            return
        t, X, Y, yaw, pitch = got
        self.odom.append(t, X, Y, yaw, pitch)
        if self._tracker is not None:
            self._tracker.update(t, X, Y, yaw)

    def _on_ground_truth(self, data: bytes) -> None:
        got = self._odometry(data)
        if got is not None:
            self.ground_truth.append(*got)

    def _on_plan(self, msg: Any) -> None:
        t = stamp_to_sec(msg.header.stamp)
        n = len(msg.poses)
        if n:
            if t == 0.0:
                t = stamp_to_sec(msg.poses[0].header.stamp)
            X, Y, yaw = goal_values(msg.poses[-1])
        else:
            X = Y = yaw = math.nan
        self.plans.append((t, n, X, Y, yaw))

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            if st.name == f"{RECORDER.name}: goals":
                self.recorded.append({kv.key: kv.value for kv in st.values})
            elif st.name == f"{LQR}: goal":
                self.verdicts.append((level, st.message,
                                      {kv.key: kv.value for kv in st.values}))
            elif st.name == f"{LQR}: fall" and level == ERROR and "fallen" in st.message:
                values = {kv.key: kv.value for kv in st.values}
                try:
                    t = float(values.get("fallen at [s]", "nan"))
                except ValueError:
                    t = math.nan
                if not self.falls or self.falls[-1] != (t, st.message):
                    self.falls.append((t, st.message))

    def fall_since(self, t_goal: float) -> str | None:
        """The LQR's message if it reported a fall at or after sim time `t_goal` [s]."""
        for t, message in self.falls:
            if t >= t_goal - 1e-9:
                return message
        return None

    def is_recorded(self, msg: Any) -> bool:
        """The recorder reported exactly this goal message as its last one recorded."""
        mine = goal_fields(*pose_stamped_fields(msg))
        return any(all(v.get(k) == x for k, x in mine.items()) for v in self.recorded[-20:])

    @staticmethod
    def _verdict_key(msg: Any) -> dict[str, str]:
        """The fields by which the LQR's verdict names exactly this message (its pose and
        its stamp: the same pose sent again after a reset is another goal)."""
        return goal_fields(*pose_stamped_fields(msg), stamp_ns=stamp_to_ns(msg.header.stamp))

    def readers(self, msg: Any) -> set[str] | None:
        """The goal's readers the LQR knew when it accepted exactly this goal message
        (None before its verdict arrived)."""
        mine = self._verdict_key(msg)
        for level, _message, values in reversed(self.verdicts):
            if level == OK and all(values.get(k) == v for k, v in mine.items()):
                return {n for n in values.get("goal readers", "").split(",") if n}
        return None

    def rejection(self, msg: Any) -> str | None:
        """The LQR's reason if it rejected exactly this goal message, else None."""
        mine = self._verdict_key(msg)
        for level, message, values in self.verdicts:
            if level == WARN and all(values.get(k) == v for k, v in mine.items()):
                return message
        return None

    # -- helpers ----------------------------------------------------------------------
    def spin_for(self, seconds: float) -> None:
        """Process callbacks for `seconds` of wall time."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0.0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def latest_sim_time(self) -> float:
        """Newest stamp seen on /odom or /ground_truth/odom [s] (0 before any)."""
        return max(self.odom.t[-1] if self.odom.t else 0.0,
                   self.ground_truth.t[-1] if self.ground_truth.t else 0.0)

    def inputs_matched(self) -> bool:
        """Our /odom and /ground_truth/odom readers have matched every writer of them the
        graph shows: a volatile reader that matches late misses the first samples of
        the move (the first 0.43 s of a turn, once)."""
        return all(topics_matched(sub.get_publisher_count(),
                                  len(self.node.get_publishers_info_by_topic(spec.name)))
                   for sub, spec in ((self.sub_odom, ODOM), (self.sub_truth, GROUND_TRUTH)))

    def wait_for_subscribers(self, timeout: float, ready_grace: float = 10.0
                             ) -> tuple[str, ...]:
        """Block until /goal_pose has matched subscribers (all that the graph shows).

        Graph nodes that speak the ready protocol must also have announced themselves on
        /twipr/ready (their own subscriptions matched), so that with --wait-for-goal every
        node sees the goal at the same simulated instant. A subscriber that never
        announces itself (a foreign tool) is waited for at most `ready_grace` [s].
        """
        t0 = time.monotonic()
        deadline = t0 + timeout
        stable_since: float | None = None
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            matched = self.pub.get_subscription_count()
            infos = self.node.get_subscriptions_info_by_topic(GOAL_POSE.name)
            names = tuple(sorted({i.node_name for i in infos}))
            announced = all(n in self.ready for n in names)
            # the LQR, once it announced itself, must be among them (this participant may
            # discover a reader later than the reader's ready message)
            known = {LQR} & self.ready <= set(names)
            if (matched >= 1 and matched >= len(infos) and known and self.inputs_matched()
                    and (announced or time.monotonic() - t0 >= ready_grace)):
                stable_since = stable_since or time.monotonic()
                if time.monotonic() - stable_since >= MATCH_HOLD:
                    return names
            else:
                stable_since = None
        raise GoalDeliveryError(f"no subscriber matched {GOAL_POSE.name} within {timeout:.0f} s "
                        "(is twipr-bringup running on this ROS_DOMAIN_ID?)")

    def send(self, X: float, Y: float, yaw: float, frame: str = "odom",
             timeout: float = 30.0, resend_after: float = 3.0) -> GoalAck:
        """Publish the goal (X, Y [m], yaw [rad]) and wait for a /plan that ends there."""
        deadline = time.monotonic() + timeout
        subs = self.wait_for_subscribers(max(0.1, deadline - time.monotonic()))
        self.spin_for(0.2)  # take the latched plan of an earlier goal first
        n_before = len(self.plans)
        t_pub = self.latest_sim_time()
        msg = goal_pose(X, Y, yaw, stamp_ns=round(t_pub * 1e9), frame_id=frame)
        sends = 0
        # A recorder among the subscribers confirms the goal on /diagnostics: its reader
        # may match this writer later than this writer matched it, and then skips what
        # was sent first (volatile, REFERENCE §10); the LQR ignores the goal sent again.
        ack: GoalAck | None = None
        while time.monotonic() < deadline:
            self.pub.publish(msg)
            sends += 1
            resend_at = time.monotonic() + resend_after
            while time.monotonic() < min(resend_at, deadline):
                self.executor.spin_once(timeout_sec=0.05)
                reason = self.rejection(msg)
                if reason is not None:
                    raise GoalRejectedByGraphError(reason)
                for t, n, pX, pY, pyaw in self.plans[n_before:]:
                    if (ack is None and n and t >= t_pub - 1e-9
                            and math.hypot(pX - X, pY - Y) <= 0.01
                            and abs(wrap_angle(pyaw - yaw)) <= math.radians(1.0)):
                        ack = GoalAck(t, n, subs, sends)
                if ack is None:
                    continue
                # the LQR's verdict names the goal's readers it knows (this participant
                # may not have discovered the recorder yet): a recorder among them, or
                # seen here, must confirm the goal before it is taken as delivered
                readers = self.readers(msg)
                recorder = RECORDER.name in {*subs, *(readers or ())}
                if readers is None and not recorder and time.monotonic() < resend_at - 0.1:
                    continue  # the LQR's verdict follows its plan at once, unless lost
                if not recorder or self.is_recorded(msg):
                    return GoalAck(ack.t_goal, ack.plan_poses, subs, sends)
            if ack is not None and sends >= ack.sends + RECORDER_RESENDS:
                break  # a recorder that cannot write never confirms: do not hang on it
            self.node.get_logger().warning(
                ("no /plan for the goal yet" if ack is None else
                 f"{RECORDER.name} has not confirmed the goal yet")
                + f" (sent {sends}x); sending it again")
        if ack is not None:
            self.node.get_logger().warning(f"{RECORDER.name} never confirmed the goal: it "
                                           "may be missing from the bag")
            return GoalAck(ack.t_goal, ack.plan_poses, subs, sends)
        raise GoalDeliveryError(f"goal not acknowledged on {PLAN.name} within {timeout:.0f} s")

    def wait_arrival(self, goal: Sequence[float], t_goal: float, timeout: float,
                     hold: float = 0.5, pos_tol: float = POSITION_TOL_M,
                     yaw_tol_deg: float = YAW_TOL_DEG) -> Arrival | None:
        """Follow /odom until arrival (see ArrivalTracker) or `timeout` wall seconds."""
        tracker = ArrivalTracker(goal, t_goal, pos_tol, math.radians(yaw_tol_deg), hold)
        for t, X, Y, yaw in zip(self.odom.t, self.odom.X, self.odom.Y, self.odom.yaw,
                                strict=True):
            tracker.update(t, X, Y, yaw)
        self._tracker = tracker
        deadline = time.monotonic() + timeout
        try:
            while (tracker.arrival is None and time.monotonic() < deadline
                   and self.fall_since(t_goal) is None):
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            self._tracker = None
        return tracker.arrival

    def spin_until_sim_time(self, t: float, timeout: float) -> bool:
        """Collect samples until /ground_truth/odom (or /odom) reaches sim time t [s]."""
        deadline = time.monotonic() + timeout
        while self.latest_sim_time() < t - 1e-9 and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return self.latest_sim_time() >= t - 1e-9

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def topics_matched(matched: int, writers: int) -> bool:
    """A reader has matched each of the `writers` the graph shows (none: nothing to wait
    for, e.g. no ground truth on a real robot)."""
    return matched >= writers


def missed_start(traj: Trajectory, t_goal: float, period: float = LQR_PERIOD) -> float:
    """Seconds [s] of samples missed after the goal's arrival `t_goal` [s]: the first
    sample stamped at or after it came later than one `period` [s] after it (0: none
    missed; also without samples at all)."""
    first = next((t for t in traj.t if t >= t_goal - 1e-9), None)
    if first is None or first - t_goal <= period + 1e-9:
        return 0.0
    return first - t_goal


def sample_gaps(traj: Trajectory, t_from: float, period: float = LQR_PERIOD
                ) -> list[tuple[float, float]]:
    """Stretches with no sample after sim time `t_from` [s]: each pair (last sample
    before, first sample after) [s] of consecutive stamps more than 1.5 `period` [s]
    apart. A lockstep graph never skips a stamp, so any gap is a sample lost on the way
    (a reader too slow for a graph several times faster than real time); a reach time
    judged across one is late by up to its length."""
    out: list[tuple[float, float]] = []
    prev: float | None = None
    for t in traj.t:
        if t < t_from - 1e-9:
            continue
        if prev is not None and t - prev > 1.5 * period:
            out.append((prev, t))
        prev = t if prev is None else max(prev, t)
    return out


def estimate_offset(odom: Trajectory, truth: Trajectory) -> tuple[float, float] | None:
    """(position [m], yaw [deg]) between the newest /odom sample and the ground-truth
    sample of the same stamp (or the newest before it); None without both."""
    if not len(odom) or not len(truth):
        return None
    t = odom.t[-1]
    k = max((i for i, ti in enumerate(truth.t) if ti <= t + 1e-9), default=None)
    if k is None:
        return None
    dpos = math.hypot(odom.X[-1] - truth.X[k], odom.Y[-1] - truth.Y[k])
    return dpos, abs(math.degrees(wrap_angle(odom.yaw[-1] - truth.yaw[k])))


def format_figures(title: str, m: dict[str, Any]) -> str:
    """The Sec. 5 figures of one `run_metrics` result as a few aligned lines."""
    reach = m["reach_time_s"]
    lines = [
        f"  {title}:",
        f"    reach time            {'not reached' if reach is None else f'{reach:.3f} s'}",
        f"    final position error  {100.0 * m['final_position_error_m']:.2f} cm",
        f"    final yaw error       {m['final_yaw_error_deg']:.3f} deg",
        f"    pitch range           [{m['pitch_min_deg']:+.2f}, {m['pitch_max_deg']:+.2f}] deg",
        f"    yaw range             [{m['yaw_min_deg']:+.3f}, {m['yaw_max_deg']:+.3f}] deg",
    ]
    if m.get("fallen"):
        lines.append("    FALLEN")
    return "\n".join(lines)


def _parser() -> OneLineParser:
    p = OneLineParser(prog="twipr-goal",
                                description="Send one goal pose to the TWIPR graph.")
    p.add_argument("x", type=float, help="goal X in the odom frame [m]")
    p.add_argument("y", type=float, help="goal Y in the odom frame [m]")
    p.add_argument("yaw_deg", type=float, nargs="?", default=0.0,
                   help="goal yaw [deg], counter-clockwise (default 0)")
    p.add_argument("--wait", action="store_true",
                   help="wait until the robot has arrived and print the Sec. 5 figures")
    p.add_argument("--timeout", type=positive, default=60.0, metavar="S",
                   help="give up after S wall-clock seconds (default 60)")
    p.add_argument("--hold", type=float, default=0.5, metavar="S",
                   help="sim-time seconds the robot must stay within tolerance (default 0.5)")
    p.add_argument("--tolerance", type=float, default=POSITION_TOL_M, metavar="M",
                   help="position tolerance [m] (default 0.02)")
    p.add_argument("--yaw-tolerance", type=float, default=YAW_TOL_DEG, metavar="DEG",
                   help="yaw tolerance [deg] (default 2)")
    p.add_argument("--frame", default="odom", help="frame_id of the goal (default odom)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON line")
    return p


def check_goal(x: float, y: float, yaw_deg: float, frame: str = "odom") -> str | None:
    """The LQR's own door checks that need no robot (frame, finite values), on the
    command line: the reason a goal would be rejected, or None. (The distance from the
    robot is the LQR's to check.)"""
    if not math.isfinite(yaw_deg):  # no quaternion to check: say it as the door would
        return f"pose.orientation: yaw not finite ({yaw_deg!r} deg)"
    msg = goal_pose(x, y, math.radians(yaw_deg), stamp_ns=0, frame_id=frame)
    try:
        validate_goal(*pose_stamped_fields(msg), (0.0, 0.0), math.inf)
    except GoalRejectedError as exc:
        return str(exc)
    return None


def _run(args: argparse.Namespace, client: GoalClient) -> int:
    yaw = math.radians(args.yaw_deg)
    goal = (args.x, args.y, yaw)
    start = time.monotonic()
    say_waiting("twipr-goal", f"{LQR} to take the goal on {GOAL_POSE.name} and answer on "
                f"{PLAN.name}", args.timeout)
    try:
        ack = client.send(args.x, args.y, yaw, frame=args.frame, timeout=args.timeout)
    except GoalRejectedByGraphError as exc:
        print(f"twipr-goal: {exc}", file=sys.stderr)
        return 2
    except GoalDeliveryError as exc:
        print(f"twipr-goal: {exc}", file=sys.stderr)
        return 3
    print(f"twipr-goal: goal ({args.x:.3f} m, {args.y:.3f} m, {args.yaw_deg:.1f} deg) in "
          f"frame {args.frame} acknowledged by /plan ({ack.plan_poses} poses, "
          f"t_goal = {ack.t_goal:.4f} s sim time; subscribers: {', '.join(ack.subscribers)})",
          flush=True)
    result: dict[str, Any] = {"goal": [args.x, args.y, args.yaw_deg], "t_goal": ack.t_goal}
    if not args.wait:
        if args.json:
            print(json.dumps(result))
        return 0
    left = args.timeout - (time.monotonic() - start)
    arrival = client.wait_arrival(goal, ack.t_goal, max(0.0, left), hold=args.hold,
                                  pos_tol=args.tolerance, yaw_tol_deg=args.yaw_tolerance)
    fall = client.fall_since(ack.t_goal) if arrival is None else None
    result["arrived"] = arrival is not None
    result["fallen"] = fall is not None
    result["reach_time_s"] = None if arrival is None else arrival.reach_time
    tol = {"position_tol": args.tolerance, "yaw_tol_deg": args.yaw_tolerance}
    result["odom"] = client.odom.metrics(goal, ack.t_goal, **tol)
    result["ground_truth"] = client.ground_truth.metrics(goal, ack.t_goal, **tol)
    offset = estimate_offset(client.odom, client.ground_truth)
    if offset is not None:
        result["estimate_offset_m"], result["estimate_offset_deg"] = offset
    if offset is not None and (offset[0] > args.tolerance or offset[1] > args.yaw_tolerance):
        # arrival is judged on /odom, the robot's own estimate: say when it is off
        print(f"twipr-goal: warning: /odom is {100 * offset[0]:.1f} cm and {offset[1]:.1f} deg "
              "off /ground_truth/odom: the estimate has drifted (after a fall and a reset "
              "it is not re-anchored); judge the move by the ground truth below",
              file=sys.stderr)
    if fall is not None:
        print(f"twipr-goal: the robot fell on the way: twipr_lqr reports {fall}",
              file=sys.stderr)
    elif arrival is None:
        print(f"twipr-goal: not arrived within {args.timeout:.0f} s wall time "
              f"(sim time {client.latest_sim_time():.3f} s)", file=sys.stderr)
    else:
        print(f"twipr-goal: arrived {arrival.reach_time:.3f} s after the goal (within "
              f"{100 * args.tolerance:.1f} cm and {args.yaw_tolerance:.1f} deg, held "
              f"{args.hold:.2f} s sim time)")
    for key, title in (("odom", "from /odom (estimate)"),
                       ("ground_truth", "from /ground_truth/odom (simulation truth)")):
        if result[key] is not None:
            print(format_figures(title, result[key]))
            traj = client.odom if key == "odom" else client.ground_truth
            missed = missed_start(traj, ack.t_goal)
            if missed > 0.0:
                print(f"twipr-goal: warning: the first {missed:.3f} s after the goal are "
                      f"missing from {title.split()[1]}: its figures start late",
                      file=sys.stderr)
            gaps = sample_gaps(traj, ack.t_goal)
            result[f"{key}_gaps"] = [[a, b] for a, b in gaps]
            if gaps:
                lost = sum(b - a for a, b in gaps) / LQR_PERIOD - len(gaps)
                print(f"twipr-goal: warning: {title.split()[1]} lost about {lost:.0f} "
                      f"samples in {len(gaps)} gap(s), the first from {gaps[0][0]:.4f} to "
                      f"{gaps[0][1]:.4f} s: figures"
                      + (" and the reach time" if key == "odom" else "")
                      + " judged across a gap can be late", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 4 if fall is not None else 0 if arrival is not None else 1


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of `twipr-goal` (Jazzy main() pattern)."""
    ros_argv = list(sys.argv if argv is None else ["twipr-goal", *argv])
    args = _parser().parse_args(remove_ros_args(ros_argv)[1:])
    reason = check_goal(args.x, args.y, args.yaw_deg, args.frame)
    if reason is not None:  # at once, not after the timeout
        print(f"twipr-goal: goal rejected (not sent): {reason}", file=sys.stderr)
        return 2
    rclpy.init(args=ros_argv)
    client: GoalClient | None = None
    try:
        client = GoalClient()
        return _run(args, client)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if client is not None:
            client.destroy()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
