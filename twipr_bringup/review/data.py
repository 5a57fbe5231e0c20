"""Recorded runs as arrays: `RunData` (trajectories, wheel signals, goals) read from a bag."""

from __future__ import annotations

import math
import struct
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twipr_msgs_py import topics as tp
from twipr_msgs_py.cdr import JointEffortReader
from twipr_msgs_py.convert import goal_values, odometry_values, pose_stamped_fields, stamp_to_ns
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.geometry import wrap_angle
from twipr_msgs_py.health import WARN
from twipr_msgs_py.topics import LEFT_JOINT, RIGHT_JOINT

WHEELS = ("left", "right")
# Voltage commands: both motors on one topic (effort by wheel joint name); bags recorded
# before that have one topic per motor (effort[0]), and are reviewed as well.


VOLTAGES_TOPIC = "/motors/voltages"


LEGACY_VOLTAGE_TOPICS = {"left": "/motors/left/voltage", "right": "/motors/right/voltage"}


REVIEW_TOPICS = (
    tp.GROUND_TRUTH.name, tp.ODOM.name, tp.MOTOR_CURRENTS.name, tp.CURRENT_SETPOINTS.name,
    VOLTAGES_TOPIC, *LEGACY_VOLTAGE_TOPICS.values(), tp.GOAL_POSE.name, tp.PLAN.name,
    tp.DIAGNOSTICS.name,
)
GOAL_STATUS = f"{tp.LQR}: goal"  # the LQR's verdict on each goal, on /diagnostics
# the declared defaults, for bags that do not carry their parameters


class ReviewError(TwiprError, ValueError):
    """A bag cannot be reviewed (missing, unreadable, or without any trajectory)."""


# --------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------


@dataclass


class Signal:
    """One scalar signal: stamps [ns, sim time] and values (SI units of the topic)."""

    t_ns: np.ndarray  # int64 [ns]
    y: np.ndarray  # float64

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass


class Trajectory:
    """Planar pose and pitch of the robot (ground truth or estimate)."""

    t_ns: np.ndarray  # int64 [ns]
    X: np.ndarray  # [m]
    Y: np.ndarray  # [m]
    yaw: np.ndarray  # [rad], unwrapped
    pitch: np.ndarray  # [rad]


@dataclass


class Goal:
    """A goal pose, when it was recorded and when the LQR accepted it.

    `t_ns` is the /goal_pose message's log time (recorder's sim clock); `accepted_ns` the
    stamp of the /plan that answers it (the LQR's acknowledgement, which twipr-goal and
    the demo take as the goal's arrival), None if no plan answered it; `rejected` the
    LQR's reason when /diagnostics in the bag says it rejected this goal message.
    """

    t_ns: int  # [ns]
    X: float  # [m]
    Y: float  # [m]
    yaw: float  # [rad]
    accepted_ns: int | None = None  # [ns]
    rejected: str | None = None

    @property
    def status(self) -> str:
        """'accepted', 'rejected: <reason>' or 'not answered' (no /plan for it)."""
        if self.rejected is not None:
            return f"rejected: {self.rejected}"
        return "accepted" if self.accepted_ns is not None else "not answered"

    @property
    def arrival_ns(self) -> int:
        """The goal's arrival time [ns]: plan stamp if recorded, else the log time."""
        return self.accepted_ns if self.accepted_ns is not None else self.t_ns


@dataclass


class BagInfo:
    """What the bag holds: files, per-topic types and counts, custom metadata."""

    path: str  # as given on the command line
    name: str
    files: list[str]
    topic_types: dict[str, str]
    counts: dict[str, int]  # messages read per reviewed topic
    total_messages: int | None  # all messages in the bag (from its summary), if known
    start_ns: int | None  # first log time [ns]
    end_ns: int | None  # last log time [ns]
    custom: dict[str, str]
    warnings: list[str] = field(default_factory=list)
    run: dict[str, Any] = field(default_factory=dict)  # the bag's twipr_run context

    @property
    def design(self) -> str | None:
        """The PI design of the run context (robust / mo / ga), if the bag has one."""
        v = self.run.get("pi_design")
        return str(v) if v else None

    @property
    def seed(self) -> int | None:
        """The noise seed of the run context, if the bag has one."""
        v = self.run.get("seed")
        return int(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

    @property
    def label(self) -> str:
        """Legend label: bag name, plus PI design and seed from the run context."""
        from twipr_bringup.bag.run_info import run_label

        extra = run_label(self.run)
        return f"{self.name} ({extra})" if extra else self.name


@dataclass


class RunData:
    """The reviewed series of one bag, as numpy arrays in SI units."""

    info: BagInfo
    t0_ns: int  # time origin of plots and tables [ns]
    ground_truth: Trajectory | None
    estimate: Trajectory | None
    currents: dict[str, Signal]  # measured current per wheel [A] (4 kHz)
    setpoints: dict[str, Signal]  # LQR current setpoint per wheel [A] (400 Hz)
    voltages: dict[str, Signal]  # PI voltage command per wheel [V] (4 kHz)
    goals: list[Goal]

    def seconds(self, t_ns: np.ndarray | int) -> np.ndarray:
        """Stamps [ns] -> seconds [s] since the run's time origin."""
        return (np.asarray(t_ns, dtype=np.int64) - self.t0_ns) * 1e-9


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


ProgressFn = Callable[[int, int | None], None]


def load_run(path: str | Path, progress: ProgressFn | None = None) -> RunData:
    """Read one bag's reviewed topics into numpy arrays. Raises ReviewError.

    Reading goes through twipr_bringup.bag.reader.BagReader (summary-based, CRC-checked;
    a truncated file yields its readable prefix with a warning kept in `info.warnings`).
    """
    from twipr_bringup.bag.reader import BagError, BagReader, BagTruncatedWarning

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BagTruncatedWarning)
            reader = BagReader(path)
    except BagError as exc:
        raise ReviewError(str(exc)) from None
    folder = reader.bag_dir
    name = folder.name if folder is not None else reader.mcap_path.stem
    info = BagInfo(path=str(path), name=name, files=[str(p) for p in reader.mcap_paths],
                   topic_types={t: ti.type for t, ti in reader.topics.items()}, counts={},
                   total_messages=reader.message_count, start_ns=None, end_ns=None, custom={},
                   run=dict(reader.run_info))
    for w in caught:
        if issubclass(w.category, BagTruncatedWarning):
            info.warnings.append(f"{w.message}; reviewing the readable prefix")
    custom = (reader.metadata or {}).get("custom_data") or {}
    if isinstance(custom, dict):  # the run context is shown from `run`, not twice
        info.custom.update({str(k): str(v) for k, v in custom.items()
                            if not str(k).startswith("twipr_run.")})
    total = sum(reader.topics[t].message_count for t in REVIEW_TOPICS if t in reader.topics)
    cols: dict[str, list[Any]] = {k: [] for k in (
        "gt", "odom", "cur", "sp", "v", "vl", "vr", "goal", "plan", "diag")}
    key_of = {tp.GROUND_TRUTH.name: "gt", tp.ODOM.name: "odom", tp.MOTOR_CURRENTS.name: "cur",
              tp.CURRENT_SETPOINTS.name: "sp", VOLTAGES_TOPIC: "v",
              LEGACY_VOLTAGE_TOPICS["left"]: "vl", LEGACY_VOLTAGE_TOPICS["right"]: "vr",
              tp.GOAL_POSE.name: "goal", tp.PLAN.name: "plan", tp.DIAGNOSTICS.name: "diag"}
    start = end = None
    read = 0
    # the 4 kHz JointState topics raw (a few us a message instead of a generic decode)
    wheel_topics = [t for t, k in key_of.items() if k in ("cur", "sp", "v", "vl", "vr")]
    efforts = JointEffortReader()
    try:
        for topic, log_ns, data, _, _ in reader.messages(topics=wheel_topics, decode="raw"):
            if start is None:
                start = log_ns
            end = log_ns
            read += 1
            if progress is not None and read % 20000 == 0:
                progress(read, total)
            key = key_of[topic]
            stamp, names, values = efforts.read(data)
            if key in ("vl", "vr"):
                cols[key].append((stamp, float(values[0])))
                continue
            by_name = dict(zip(names, values, strict=True))
            cols[key].append((stamp, float(by_name[LEFT_JOINT]), float(by_name[RIGHT_JOINT])))
        other_topics = [t for t in REVIEW_TOPICS if t not in wheel_topics]
        for topic, log_ns, msg, _, _ in reader.messages(topics=other_topics, decode="mcap"):
            start = log_ns if start is None else min(start, log_ns)
            end = log_ns if end is None else max(end, log_ns)
            read += 1
            if progress is not None and read % 2000 == 0:
                progress(read, total)
            key = key_of[topic]
            if key in ("gt", "odom"):
                X, Y, yaw, pitch = odometry_values(msg)[:4]
                cols[key].append((stamp_to_ns(msg.header.stamp), X, Y, yaw, pitch))
            elif key == "goal":
                cols[key].append((log_ns, *goal_values(msg), _goal_key(msg)))
            elif key == "diag":
                for st in msg.status:
                    level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                    if st.name == GOAL_STATUS and level == WARN:
                        cols[key].append((log_ns, st.message,
                                          {kv.key: kv.value for kv in st.values}))
            else:  # /plan: stamped with the time the LQR accepted the goal
                stamp = stamp_to_ns(msg.header.stamp)
                if stamp == 0 and len(msg.poses):
                    stamp = stamp_to_ns(msg.poses[0].header.stamp)
                end_pose = goal_values(msg.poses[-1]) if len(msg.poses) else None
                cols[key].append((log_ns, stamp, end_pose))
    except BagError as exc:
        raise ReviewError(str(exc)) from None
    except (KeyError, IndexError, ValueError, AttributeError, TypeError, struct.error) as exc:
        # e.g. a foreign JointState body shorter than its own lengths say
        raise ReviewError(f"{path}: unexpected message content ({_reason(exc)})") from None
    if progress is not None:
        progress(read, total)
    info.counts = {t: len(cols[k]) for t, k in key_of.items() if cols[k] and k != "diag"}
    if reader.message_count:
        info.start_ns, info.end_ns = int(reader.start_ns), int(reader.end_ns)
    else:
        info.start_ns, info.end_ns = start, end
    gt, odom = _trajectory(cols["gt"]), _trajectory(cols["odom"])
    if gt is None and odom is None:
        raise ReviewError(f"{path}: no {tp.GROUND_TRUTH.name} or {tp.ODOM.name} messages")
    if gt is None:
        info.warnings.append(f"no {tp.GROUND_TRUTH.name} in the bag: metrics use the estimate "
                             f"{tp.ODOM.name}")
    ref = gt if gt is not None else odom
    assert ref is not None
    t0 = int(ref.t_ns[0])
    currents = _wheels(cols["cur"])
    setpoints = _wheels(cols["sp"])
    voltages = _wheels(cols["v"])
    for side, key in (("left", "vl"), ("right", "vr")):
        if cols[key] and side not in voltages:
            voltages[side] = _signal([r[0] for r in cols[key]], [r[1] for r in cols[key]])
    goals = []
    for n, g in enumerate(cols["goal"]):
        # the next goal that is not this one sent again (twipr-goal re-sends)
        nxt = next((h[0] for h in cols["goal"][n + 1:] if h[4] != g[4]), None)
        rejected = _rejection([v for v in cols["diag"] if v[0] >= g[0]
                               and (nxt is None or v[0] < nxt)], g[4])
        later = [(stamp, pose) for log, stamp, pose in cols["plan"]
                 if log >= g[0] and (nxt is None or log < nxt)]
        # the plan that ends at this goal (as twipr-goal waits for), else the next plan
        # before the next goal; a goal the LQR rejected has none. The plan may also come
        # before this copy, after the previous other goal: when the recorder had not yet
        # matched the sender, only a re-send of the goal is in the bag, and the LQR
        # answered the first copy (it ignores the re-sends)
        prev = max((h[0] for h in cols["goal"][:n] if h[4] != g[4]), default=-1)
        answers = [(stamp, pose) for log, stamp, pose in cols["plan"]
                   if log > prev and (nxt is None or log < nxt)]
        acc = next((stamp for stamp, pose in answers if pose is not None
                    and math.hypot(pose[0] - g[1], pose[1] - g[2]) < 1e-3
                    and abs(wrap_angle(pose[2] - g[3])) < 1e-3), None)
        if acc is None and later and rejected is None:
            acc = later[0][0]
        goals.append(Goal(int(g[0]), float(g[1]), float(g[2]), float(g[3]),
                          None if rejected is not None else acc, rejected))
    if not goals and cols["plan"]:
        # The goal message itself was not recorded (e.g. sent before the recorder had
        # matched its publisher): every /plan ends at the goal it answers, and its stamp
        # is the goal's arrival, so the goals are recovered from the plans.
        info.warnings.append(f"no {tp.GOAL_POSE.name} in the bag: goals taken from "
                             f"{tp.PLAN.name}")
        last = None
        for log, stamp, pose in cols["plan"]:
            if pose is not None and pose != last:
                goals.append(Goal(int(log), float(pose[0]), float(pose[1]), float(pose[2]),
                                  stamp))
                last = pose
    return RunData(info, t0, gt, odom, currents, setpoints, voltages, goals)


def _goal_key(msg: Any) -> dict[str, str]:
    """The fields by which the LQR's verdict on /diagnostics names this goal message."""
    from twipr_control.goals import goal_fields

    return goal_fields(*pose_stamped_fields(msg), stamp_ns=stamp_to_ns(msg.header.stamp))


def _rejection(verdicts: list[tuple[int, str, dict[str, str]]], key: dict[str, str]
               ) -> str | None:
    """The LQR's reason if one of its WARN verdicts (logged while this goal was the
    newest) names exactly this goal message, by its pose and by its stamp where the
    verdict has one; else None."""
    for _log, message, values in verdicts:
        if all(values.get(k, v) == v if k == "goal stamp [ns]" else values.get(k) == v
               for k, v in key.items()):
            return message.removeprefix("goal rejected: ")
    return None


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _signal(t: Iterable[Any], y: Iterable[Any]) -> Signal:
    t_ns = np.fromiter((int(v) for v in t), dtype=np.int64)
    vals = np.fromiter((float(v) for v in y), dtype=np.float64)
    if t_ns.size > 1 and np.any(np.diff(t_ns) < 0):
        order = np.argsort(t_ns, kind="stable")
        t_ns, vals = t_ns[order], vals[order]
    return Signal(t_ns, vals)


def _wheels(rows: list[tuple[int, float, float]]) -> dict[str, Signal]:
    if not rows:
        return {}
    t = [r[0] for r in rows]
    return {"left": _signal(t, (r[1] for r in rows)), "right": _signal(t, (r[2] for r in rows))}


def _trajectory(rows: list[tuple[int, float, float, float, float]]) -> Trajectory | None:
    if not rows:
        return None
    rows.sort(key=lambda r: r[0])
    t_ns = np.fromiter((r[0] for r in rows), dtype=np.int64)
    a = np.array([r[1:] for r in rows], dtype=np.float64)
    return Trajectory(t_ns, a[:, 0], a[:, 1], np.unwrap(a[:, 2]), a[:, 3])


# --------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------


def final_goal(run: RunData) -> Goal | None:
    """The goal the run ends with: the first of the last run of identical goal messages.

    (twipr-goal re-sends a goal that was not acknowledged; the first copy counts.)
    """
    if not run.goals:
        return None
    last = run.goals[-1]
    first = last
    for g in reversed(run.goals):
        if (g.X, g.Y, g.yaw) != (last.X, last.Y, last.yaw):
            break
        first = g
    return first
