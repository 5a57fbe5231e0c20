"""Offline review of recorded runs: `twipr-review BAG [BAG ...] [--out DIR] [--json]`.

Reads rosbag2-layout MCAP bags (the folder with metadata.yaml, or the .mcap file), computes
the paper's Sec. 5 figures from the ground truth with the same `run_metrics` the live run
uses, adds current-loop figures (tracking error, step overshoot and T2%, saturation), and
writes PNG figures (paper Fig. 10-20 style) plus one self-contained HTML report.

Time base: every data series uses its header stamps (simulated time, exact integer ns);
the goal's arrival time is the /goal_pose message's log time (the recorder's sim clock
when the goal arrived), because a goal's header stamp is whatever its sender put there.
Times are shown relative to the first ground-truth sample (sim time 0 in a lockstep run).
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from twipr_bringup.cli_warnings import quiet_cli
from twipr_bringup.metrics import METRIC_KEYS
from twipr_control.current_pi import step_metrics
from twipr_control.lqr import LqrParams
from twipr_msgs_py import topics as tp
from twipr_msgs_py.cdr import JointEffortReader
from twipr_msgs_py.convert import goal_values, odometry_values, stamp_to_ns
from twipr_msgs_py.params_file import ParamsFileError, read_params_file
from twipr_msgs_py.topics import LEFT_JOINT, RIGHT_JOINT
from twipr_sim.params import RobotParams

WHEELS = ("left", "right")
# Voltage commands: both motors on one topic (effort by wheel joint name); bags recorded
# before that have one topic per motor (effort[0]), and are reviewed as well.
VOLTAGES_TOPIC = "/motors/voltages"
LEGACY_VOLTAGE_TOPICS = {"left": "/motors/left/voltage", "right": "/motors/right/voltage"}
REVIEW_TOPICS = (
    tp.GROUND_TRUTH.name, tp.ODOM.name, tp.MOTOR_CURRENTS.name, tp.CURRENT_SETPOINTS.name,
    VOLTAGES_TOPIC, *LEGACY_VOLTAGE_TOPICS.values(), tp.GOAL_POSE.name, tp.PLAN.name,
)
# the declared defaults, for bags that do not carry their parameters
DEFAULT_SUPPLY_VOLTAGE = RobotParams().supply_voltage  # [V]
DEFAULT_CURRENT_LIMIT = LqrParams().current_limit  # [A]
DEFAULT_STEP_MIN = 0.05  # [A] smallest setpoint change analysed as a step
SIMULATE_KEYS = METRIC_KEYS  # the figures twipr-simulate and twipr-goal report


class ReviewError(ValueError):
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
    stamp of the first /plan logged after it (the LQR's acknowledgement, which twipr-goal
    and the demo take as the goal's arrival), None if no plan was recorded.
    """

    t_ns: int  # [ns]
    X: float  # [m]
    Y: float  # [m]
    yaw: float  # [rad]
    accepted_ns: int | None = None  # [ns]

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
        "gt", "odom", "cur", "sp", "v", "vl", "vr", "goal", "plan")}
    key_of = {tp.GROUND_TRUTH.name: "gt", tp.ODOM.name: "odom", tp.MOTOR_CURRENTS.name: "cur",
              tp.CURRENT_SETPOINTS.name: "sp", VOLTAGES_TOPIC: "v",
              LEGACY_VOLTAGE_TOPICS["left"]: "vl", LEGACY_VOLTAGE_TOPICS["right"]: "vr",
              tp.GOAL_POSE.name: "goal", tp.PLAN.name: "plan"}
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
                cols[key].append((log_ns, *goal_values(msg)))
            else:  # /plan: stamped with the time the LQR accepted the goal
                stamp = stamp_to_ns(msg.header.stamp)
                if stamp == 0 and len(msg.poses):
                    stamp = stamp_to_ns(msg.poses[0].header.stamp)
                end_pose = goal_values(msg.poses[-1]) if len(msg.poses) else None
                cols[key].append((log_ns, stamp, end_pose))
    except BagError as exc:
        raise ReviewError(str(exc)) from None
    except (KeyError, IndexError, ValueError, AttributeError, TypeError) as exc:
        raise ReviewError(f"{path}: unexpected message content ({_reason(exc)})") from None
    if progress is not None:
        progress(read, total)
    info.counts = {t: len(cols[k]) for t, k in key_of.items() if cols[k]}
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
    for g in cols["goal"]:
        later = [(stamp, pose) for log, stamp, pose in cols["plan"] if log >= g[0]]
        # the plan that ends at this goal (as twipr-goal waits for), else the next plan
        acc = next((stamp for stamp, pose in later if pose is not None
                    and math.hypot(pose[0] - g[1], pose[1] - g[2]) < 1e-3
                    and abs(math.remainder(pose[2] - g[3], math.tau)) < 1e-3), None)
        if acc is None and later:
            acc = later[0][0]
        goals.append(Goal(int(g[0]), float(g[1]), float(g[2]), float(g[3]), acc))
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


def sec5_metrics(run: RunData) -> dict[str, Any]:
    """The paper's Sec. 5 figures (keys of `twipr-simulate --json`) of one run.

    Computed as twipr-goal and the demo compute them live: twipr_bringup.metrics.run_metrics
    on the ground-truth samples stamped at or after the goal's arrival (the stamp of the
    LQR's /plan answering the goal; the goal's log time if no plan was recorded). Without
    a goal the whole run is judged against its initial pose (balancing in place).
    """
    from twipr_bringup.metrics import run_metrics

    traj = run.ground_truth if run.ground_truth is not None else run.estimate
    assert traj is not None
    t = run.seconds(traj.t_ns)
    g = final_goal(run)
    if g is not None:
        goal = (g.X, g.Y, g.yaw)
        t_goal = float(run.seconds(g.arrival_ns))
    else:
        goal = (float(traj.X[0]), float(traj.Y[0]), float(traj.yaw[0]))
        t_goal = float(t[0])
    sel = t >= t_goal - 1e-9
    if not np.any(sel):
        raise ReviewError(f"{run.info.path}: no {tp.GROUND_TRUTH.name} samples after the goal "
                          f"arrived at {t_goal:.4f} s")
    try:
        out = run_metrics(t[sel], traj.X[sel], traj.Y[sel], traj.yaw[sel], traj.pitch[sel],
                          goal, t_goal)
    except ValueError as exc:  # MetricsError: e.g. a non-finite goal in the bag
        raise ReviewError(f"{run.info.path}: cannot compute metrics ({exc})") from None
    return {k: _jsonable(v) for k, v in out.items()}


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating | float):
        return None if not math.isfinite(float(v)) else float(v)
    return v


def effective_setpoint(meas: Signal, ref: Signal) -> tuple[np.ndarray, np.ndarray]:
    """Setpoint in force at each measured sample, and the mask of samples that have one.

    Latency model (docs/architecture.md): the PI at step k uses the newest setpoint stamped
    <= t_{k-1}, i.e. strictly before t_k.
    """
    idx = np.searchsorted(ref.t_ns, meas.t_ns, side="left") - 1
    valid = idx >= 0
    sp = np.where(valid, ref.y[np.clip(idx, 0, None)], np.nan)
    return sp, valid


@dataclass
class StepResponse:
    """Response of a current loop to one setpoint step (Table 2 style)."""

    wheel: str
    t_step_s: float  # first sample at which the PI used the new setpoint [s, run time]
    start_a: float  # measured current at that sample [A]
    target_a: float  # new setpoint [A]
    overshoot_pct: float  # [%] max excursion beyond the target, relative to the step
    settling_time_s: float | None  # T2% [s] (None: not inside the band before the next change)
    window_s: float  # [s] how long the setpoint stayed constant

    @property
    def size_a(self) -> float:
        return self.target_a - self.start_a


def step_response(t_s: np.ndarray, y: np.ndarray, target: float, band: float = 0.02
                  ) -> tuple[float, float | None]:
    """(overshoot [%], T_band [s]) of samples y(t_s) of a step response to `target`.

    t_s[0] is the step instant and y[0] the starting value. The response is normalised to
    a unit step and measured with `twipr_control.current_pi.step_metrics`, the definition
    Table 2 uses (band and overshoot relative to the step size); T_band is None if the
    last sample is still outside the band.
    """
    y0 = float(y[0])
    size = target - y0
    if size == 0.0:
        return 0.0, 0.0
    if len(y) < 2:
        return 0.0, None
    m = step_metrics(np.asarray(t_s, dtype=float), (np.asarray(y, dtype=float) - y0) / size,
                     final=1.0, band=band)
    return m.overshoot_pct, (None if math.isnan(m.t_settle) else m.t_settle)


def current_steps(meas: Signal, ref: Signal, step_min: float = DEFAULT_STEP_MIN,
                  band: float = 0.02, wheel: str = "", t0_ns: int = 0) -> list[StepResponse]:
    """Every setpoint change of at least `step_min` [A] and the measured response to it.

    The response window runs from the first current sample that uses the new setpoint to
    the next setpoint change (or the end of the data).
    """
    if len(ref) < 2 or len(meas) < 2:
        return []
    dy = np.diff(ref.y)
    changes = np.flatnonzero(np.abs(dy) > 1e-12) + 1  # ref indices where a new value starts
    out = []
    for n, j in enumerate(changes):
        if abs(dy[j - 1]) < step_min:
            continue
        start = int(np.searchsorted(meas.t_ns, ref.t_ns[j], side="right"))
        if n + 1 < len(changes):
            stop = int(np.searchsorted(meas.t_ns, ref.t_ns[changes[n + 1]], side="right"))
        else:
            stop = len(meas)
        if stop - start < 2:
            continue
        target = float(ref.y[j])
        seg_t = meas.t_ns[start:stop]
        seg_y = meas.y[start:stop]
        if abs(target - seg_y[0]) < 0.5 * step_min:
            continue
        ts = (seg_t - seg_t[0]) * 1e-9
        ov, settle = step_response(ts, seg_y, target, band)
        out.append(StepResponse(wheel, float((seg_t[0] - t0_ns) * 1e-9), float(seg_y[0]),
                                target, ov, settle, float(ts[-1])))
    return out


def current_loop_metrics(run: RunData, supply_voltage: float = DEFAULT_SUPPLY_VOLTAGE,
                         current_limit: float = DEFAULT_CURRENT_LIMIT,
                         step_min: float = DEFAULT_STEP_MIN, band: float = 0.02
                         ) -> dict[str, Any]:
    """Per wheel: tracking error (setpoint - measured), step responses, saturation.

    Keys per wheel: tracking_rms_a, tracking_max_a, steps (count >= step_min),
    largest_step (dict or None), max_overshoot_pct, median_t2_ms, voltage_saturation,
    setpoint_saturation (fractions of samples at ±supply / ±current limit).
    """
    from twipr_bringup.metrics import saturation_fraction, tracking_rms

    out: dict[str, Any] = {"supply_voltage_v": supply_voltage,
                           "current_limit_a": current_limit, "step_min_a": step_min,
                           "band": band}
    for side in WHEELS:
        w: dict[str, Any] = {}
        meas, ref = run.currents.get(side), run.setpoints.get(side)
        if meas is not None and ref is not None and len(meas) and len(ref):
            sp, valid = effective_setpoint(meas, ref)
            err = sp[valid] - meas.y[valid]
            w["tracking_rms_a"] = tracking_rms(sp[valid], meas.y[valid]) if err.size else None
            w["tracking_max_a"] = float(np.max(np.abs(err))) if err.size else None
            steps = current_steps(meas, ref, step_min, band, side, run.t0_ns)
            w["steps"] = len(steps)
            if steps:
                big = max(steps, key=lambda s: abs(s.size_a))
                w["largest_step"] = {
                    "t_s": big.t_step_s, "from_a": big.start_a, "to_a": big.target_a,
                    "overshoot_pct": big.overshoot_pct,
                    "t2_ms": None if big.settling_time_s is None else big.settling_time_s * 1e3,
                }
                w["max_overshoot_pct"] = max(s.overshoot_pct for s in steps)
                settled = [s.settling_time_s for s in steps if s.settling_time_s is not None]
                w["median_t2_ms"] = float(np.median(settled)) * 1e3 if settled else None
                w["unsettled_steps"] = len(steps) - len(settled)
            else:
                w["largest_step"] = None
        if ref is not None and len(ref):
            w["setpoint_saturation"] = saturation_fraction(ref.y, current_limit)
        if side in run.voltages and len(run.voltages[side]):
            w["voltage_saturation"] = saturation_fraction(run.voltages[side].y, supply_voltage)
        out[side] = w
    return out


def estimation_metrics(run: RunData) -> dict[str, Any] | None:
    """RMS/max error of the estimate (/odom) against the ground truth at common stamps."""
    gt, est = run.ground_truth, run.estimate
    if gt is None or est is None:
        return None
    common, ig, ie = np.intersect1d(gt.t_ns, est.t_ns, return_indices=True)
    if common.size == 0:
        return None
    dpitch = np.degrees(est.pitch[ie] - gt.pitch[ig])
    dyaw = np.degrees(est.yaw[ie] - gt.yaw[ig])
    dpos = np.hypot(est.X[ie] - gt.X[ig], est.Y[ie] - gt.Y[ig])
    return {
        "samples": int(common.size),
        "pitch_rms_error_deg": float(np.sqrt(np.mean(dpitch**2))),
        "pitch_max_error_deg": float(np.max(np.abs(dpitch))),
        "yaw_rms_error_deg": float(np.sqrt(np.mean(dyaw**2))),
        "position_rms_error_m": float(np.sqrt(np.mean(dpos**2))),
        "position_max_error_m": float(np.max(dpos)),
    }


# --------------------------------------------------------------------------------------
# Review of one bag, reports
# --------------------------------------------------------------------------------------


@dataclass
class Review:
    """Everything `twipr-review` reports about one bag."""

    run: RunData
    metrics: dict[str, Any]  # keys of `twipr-simulate --json`
    current_loop: dict[str, Any]
    estimation: dict[str, Any] | None
    figures: list[Path] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        """The `--json` value of this bag: simulate keys plus extras under own keys."""
        info = self.run.info
        out: dict[str, Any] = dict(self.metrics)
        out["current_loop"] = self.current_loop
        out["estimation"] = self.estimation
        out["bag"] = {
            "name": info.name, "files": info.files, "design": info.design, "seed": info.seed,
            "run": info.run,
            "counts": info.counts, "total_messages": info.total_messages,
            "duration_s": None if info.start_ns is None or info.end_ns is None
            else (info.end_ns - info.start_ns) * 1e-9,
            "goals": [{"t_s": float(self.run.seconds(g.t_ns)),
                       "accepted_s": None if g.accepted_ns is None
                       else float(self.run.seconds(g.accepted_ns)),
                       "X": g.X, "Y": g.Y, "yaw_deg": math.degrees(g.yaw)}
                      for g in self.run.goals],
            "warnings": info.warnings,
        }
        return out


def limits_from_params(path: str | Path | None) -> tuple[float, float]:
    """(supply voltage [V], LQR current limit [A]) from a ROS params file (None = default)."""
    try:
        p = read_params_file(path)
    except ParamsFileError as exc:
        raise ReviewError(str(exc)) from None
    robot = p.get("robot") or {}
    lqr = p.get("lqr") or {}
    try:
        v = float(robot.get("supply_voltage", DEFAULT_SUPPLY_VOLTAGE))
        i = float(lqr.get("current_limit", DEFAULT_CURRENT_LIMIT))
    except (TypeError, ValueError) as exc:
        raise ReviewError(f"params file: bad supply_voltage/current_limit ({exc})") from None
    if not (v > 0 and i > 0 and math.isfinite(v) and math.isfinite(i)):
        raise ReviewError("params file: supply_voltage and current_limit must be > 0")
    return v, i


def review_bag(path: str | Path, supply_voltage: float = DEFAULT_SUPPLY_VOLTAGE,
               current_limit: float = DEFAULT_CURRENT_LIMIT,
               step_min: float = DEFAULT_STEP_MIN,
               progress: ProgressFn | None = None) -> Review:
    """Read one bag and compute its Sec. 5, current-loop and estimation figures."""
    run = load_run(path, progress)
    cl = current_loop_metrics(run, supply_voltage, current_limit, step_min)
    if not run.currents or not run.setpoints:
        run.info.warnings.append(
            f"no {tp.MOTOR_CURRENTS.name} or {tp.CURRENT_SETPOINTS.name} messages: "
            "current tracking and step figures are missing")
    return Review(run, sec5_metrics(run), cl, estimation_metrics(run))


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return f"{v:.{digits}f}" if isinstance(v, float) else str(v)
    return str(v)


def metrics_rows(r: Review) -> list[tuple[str, str]]:
    """(label, value) rows of the Sec. 5 table."""
    m = r.metrics
    rows = [
        ("time to reach the goal [s]", _fmt(m.get("reach_time_s"), 3)),
        ("final position error [m]", _fmt(m.get("final_position_error_m"), 4)),
        ("final yaw error [deg]", _fmt(m.get("final_yaw_error_deg"), 3)),
        ("pitch range [deg]", f"[{_fmt(m.get('pitch_min_deg'), 2)}, "
                              f"{_fmt(m.get('pitch_max_deg'), 2)}]"),
        ("yaw range [deg]", f"[{_fmt(m.get('yaw_min_deg'), 3)}, "
                            f"{_fmt(m.get('yaw_max_deg'), 3)}]"),
        ("fallen", _fmt(m.get("fallen"))),
    ]
    e = r.estimation
    if e:
        rows.append(("estimate pitch error RMS [deg]", _fmt(e["pitch_rms_error_deg"], 3)))
        rows.append(("estimate position error RMS [m]", _fmt(e["position_rms_error_m"], 4)))
    return rows


def current_rows(r: Review) -> list[tuple[str, str, str]]:
    """(label, left, right) rows of the current-loop table."""
    cl = r.current_loop

    def get(side: str, key: str, scale: float = 1.0, digits: int = 3) -> str:
        v = cl.get(side, {}).get(key)
        return _fmt(v * scale if isinstance(v, float) else v, digits)

    def step(side: str, key: str, digits: int = 2) -> str:
        s = cl.get(side, {}).get("largest_step")
        return _fmt(s.get(key) if s else None, digits)

    def step_desc(side: str) -> str:
        s = cl.get(side, {}).get("largest_step")
        if not s:
            return "–"
        return f"{s['from_a']:.3f} → {s['to_a']:.3f} A at {s['t_s']:.4f} s"

    rows = [
        ("tracking error RMS [mA]", get("left", "tracking_rms_a", 1e3, 2),
         get("right", "tracking_rms_a", 1e3, 2)),
        ("tracking error max [mA]", get("left", "tracking_max_a", 1e3, 2),
         get("right", "tracking_max_a", 1e3, 2)),
        (f"setpoint steps ≥ {cl['step_min_a'] * 1e3:.0f} mA", get("left", "steps"),
         get("right", "steps")),
        ("largest step", step_desc("left"), step_desc("right")),
        ("largest step overshoot [%]", step("left", "overshoot_pct"),
         step("right", "overshoot_pct")),
        ("largest step T2% [ms]", step("left", "t2_ms", 3), step("right", "t2_ms", 3)),
        ("max overshoot of all steps [%]", get("left", "max_overshoot_pct", 1, 2),
         get("right", "max_overshoot_pct", 1, 2)),
        ("median T2% of all steps [ms]", get("left", "median_t2_ms", 1, 3),
         get("right", "median_t2_ms", 1, 3)),
        (f"time at ±{cl['supply_voltage_v']:g} V supply [%]",
         get("left", "voltage_saturation", 100, 2), get("right", "voltage_saturation", 100, 2)),
        (f"time at ±{cl['current_limit_a']:g} A setpoint limit [%]",
         get("left", "setpoint_saturation", 100, 2),
         get("right", "setpoint_saturation", 100, 2)),
    ]
    return rows


def text_report(r: Review) -> str:
    """Human-readable summary of one bag (what `twipr-review` prints)."""
    from twipr_bringup.bag.run_info import describe

    info = r.run.info
    lines = [f"bag {info.path}" + (f"  (PI design: {info.design})" if info.design else "")]
    lines += [f"  run: {text}" for text in describe(info.run)]
    for w in info.warnings:
        lines.append(f"  warning: {w}")
    width = max(len(k) for k, _ in metrics_rows(r))
    for k, v in metrics_rows(r):
        lines.append(f"  {k:<{width}}  {v}")
    rows = current_rows(r)
    w2 = max(len(k) for k, _, _ in rows)
    lines.append(f"  {'current loop':<{w2}}  {'left':>12}  {'right':>12}")
    for k, a, b in rows:
        if k == "largest step":
            lines.append(f"  {'largest step, left':<{w2}}  {a}")
            lines.append(f"  {'largest step, right':<{w2}}  {b}")
        else:
            lines.append(f"  {k:<{w2}}  {a:>12}  {b:>12}")
    return "\n".join(lines)


def _table(rows: Sequence[Sequence[str]], head: Sequence[str] | None = None) -> str:
    h = ""
    if head:
        h = "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table>{h}{body}</table>"


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(path.stem)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(path.stem)}'
            f"</figcaption></figure>")


def html_report(reviews: Sequence[Review], overlay: Sequence[Path] = ()) -> str:
    """One self-contained HTML page: bag info, tables and embedded PNG figures."""
    css = ("body{font-family:sans-serif;margin:2em;max-width:1100px}"
           "table{border-collapse:collapse;margin:.5em 0 1.5em}"
           "td,th{border:1px solid #bbb;padding:.25em .6em;text-align:left}"
           "th{background:#eee}figure{display:inline-block;margin:.5em}"
           "img{max-width:520px}.warn{color:#a40}")
    parts = ["<!DOCTYPE html><html><head><meta charset=\"utf-8\">",
             "<title>twipr review</title>", f"<style>{css}</style></head><body>",
             "<h1>twipr review</h1>"]
    if len(reviews) > 1:
        head = ["bag", "reach [s]", "pitch range [deg]", "yaw range [deg]",
                "final error [m]", "fallen"]
        rows = []
        for r in reviews:
            m = r.metrics
            rows.append([r.run.info.label, _fmt(m.get("reach_time_s")),
                         f"[{_fmt(m.get('pitch_min_deg'), 2)}, {_fmt(m.get('pitch_max_deg'), 2)}]",
                         f"[{_fmt(m.get('yaw_min_deg'))}, {_fmt(m.get('yaw_max_deg'))}]",
                         _fmt(m.get("final_position_error_m"), 4), _fmt(m.get("fallen"))])
        parts += ["<h2>Comparison</h2>", _table(rows, head)]
        parts += [_img(p) for p in overlay]
    for r in reviews:
        info = r.run.info
        parts.append(f"<h2>{html.escape(info.label)}</h2>")
        parts += [f'<p class="warn">warning: {html.escape(w)}</p>' for w in info.warnings]
        dur = (None if info.start_ns is None or info.end_ns is None
               else (info.end_ns - info.start_ns) * 1e-9)
        from twipr_bringup.bag.run_info import describe

        bag_rows = [["path", info.path], ["files", ", ".join(info.files)],
                    ["PI design", info.design or "not recorded"],
                    ["seed", _fmt(info.seed) if info.seed is not None else "not recorded"],
                    ["duration (log time) [s]", _fmt(dur, 3)],
                    ["messages in bag", _fmt(info.total_messages)]]
        bag_rows += [["run", text] for text in describe(info.run)]
        bag_rows += [[f"{k} = {v}", "custom metadata"] for k, v in sorted(info.custom.items())]
        bag_rows += [[g_row, ""] for g_row in (
            f"goal ({g.X:.3f} m, {g.Y:.3f} m, {math.degrees(g.yaw):.1f}°) logged at "
            f"{float(r.run.seconds(g.t_ns)):.4f} s, accepted (/plan) at "
            f"{_fmt(None if g.accepted_ns is None else float(r.run.seconds(g.accepted_ns)), 4)}"
            " s" for g in r.run.goals)]
        parts += ["<h3>Bag</h3>", _table(bag_rows)]
        topic_rows = [[t, info.topic_types.get(t, ""), str(n)]
                      for t, n in sorted(info.counts.items())]
        parts.append(_table(topic_rows, ["topic", "type", "messages read"]))
        parts += ["<h3>Sec. 5 figures</h3>", _table(metrics_rows(r), ["quantity", "value"])]
        parts += ["<h3>Current loops</h3>",
                  _table(current_rows(r), ["quantity", "left", "right"])]
        parts += [_img(p) for p in r.figures]
    parts.append("</body></html>")
    return "\n".join(parts)


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


class ProgressLine:
    """Throttled stderr progress line ("name: 42% (12000/28000 msgs)").

    Silent for short reads: it first prints after `delay` seconds, then at most every
    `interval` seconds, and ends its line when `done()` is called. On a terminal it
    rewrites one line (carriage return); otherwise (a log file) it prints whole lines,
    at most every `log_interval` seconds.
    """

    def __init__(self, label: str, stream: TextIO | None = None, delay: float = 1.0,
                 interval: float = 0.5, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None, log_interval: float = 5.0) -> None:
        self.label, self.stream = label, stream if stream is not None else sys.stderr
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
        self.tty = tty
        self.delay, self.clock = delay, clock
        self.interval = interval if tty else max(interval, log_interval)
        self.t_start = clock()
        self.t_last: float | None = None
        self.shown = False
        self.final: tuple[int, int | None] | None = None
        self.last: tuple[int, int | None] | None = None

    def __call__(self, read: int, total: int | None) -> None:
        self.final = (read, total)
        now = self.clock()
        if now - self.t_start < self.delay:
            return
        if self.t_last is not None and now - self.t_last < self.interval:
            return
        self.t_last = now
        self.shown = True
        self._write(read, total)

    def _write(self, read: int, total: int | None) -> None:
        self.last = (read, total)
        if total:
            text = f"{self.label}: {min(100.0, 100.0 * read / total):5.1f}% ({read}/{total} msgs)"
        else:
            text = f"{self.label}: {read} msgs"
        if self.tty:
            self.stream.write("\r[twipr-review] " + text)
        else:
            self.stream.write("[twipr-review] " + text + "\n")
        self.stream.flush()

    def done(self) -> None:
        """Show the final count (unthrottled) and end the line, if anything was shown."""
        if self.shown:
            if self.final is not None and self.final != self.last:
                self._write(*self.final)
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()


def default_out_dir(bags: Sequence[str]) -> Path:
    """<bag>/review for one bag folder, else ./review-<name>[-vs-<name>...]."""
    if len(bags) == 1 and Path(bags[0]).is_dir():
        return Path(bags[0]) / "review"
    names = []
    for b in bags:
        p = Path(b).resolve()
        if p.is_file() and (p.parent / "metadata.yaml").is_file():
            names.append(p.parent.name)
        else:
            names.append(p.stem if p.suffix == ".mcap" else p.name)
    return Path.cwd() / ("review-" + "-vs-".join(names))[:120]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="twipr-review",
        description="Review recorded runs (rosbag2 MCAP): paper Sec. 5 figures, current-loop "
                    "figures, PNG plots and one self-contained HTML report.")
    ap.add_argument("bags", nargs="+", metavar="BAG",
                    help="bag folder (with metadata.yaml) or .mcap file; several are overlaid")
    ap.add_argument("--out", metavar="DIR",
                    help="output folder (default: BAG/review, or ./review-NAME)")
    ap.add_argument("--json", action="store_true",
                    help="print one JSON object keyed by bag path (keys of twipr-simulate "
                         "--json plus current_loop, estimation, bag)")
    ap.add_argument("--params", metavar="FILE",
                    help="params file for the supply voltage and LQR current limit "
                         "(default: the project's twipr.yaml)")
    ap.add_argument("--step-min", type=float, default=DEFAULT_STEP_MIN, metavar="A",
                    help="smallest setpoint change analysed as a current step [A] "
                         f"(default {DEFAULT_STEP_MIN})")
    ap.add_argument("--no-figures", action="store_true", help="tables/JSON only")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    return ap


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point `twipr-review`; exit 0 on success, 2 on bad input."""
    args = _parser().parse_args(argv)
    try:
        if not (args.step_min > 0 and math.isfinite(args.step_min)):
            raise ReviewError(f"--step-min must be a positive number, got {args.step_min}")
        supply, limit = limits_from_params(args.params)
        reviews = []
        for bag in args.bags:
            prog = None if args.quiet else ProgressLine(Path(bag).name or bag)
            try:
                reviews.append(review_bag(bag, supply, limit, args.step_min, prog))
            finally:
                if prog is not None:
                    prog.done()
        for r in reviews:
            for w in r.run.info.warnings:
                print(f"twipr-review: warning: {r.run.info.path}: {w}", file=sys.stderr)
        html_path = None
        if not args.no_figures:
            html_path = write_outputs(reviews, Path(args.out) if args.out
                                      else default_out_dir(args.bags))
    except ReviewError as exc:
        print(f"twipr-review: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"twipr-review: error: {_reason(exc)}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({r.run.info.path: r.as_json() for r in reviews}, indent=2))
    else:
        for r in reviews:
            print(text_report(r))
        if html_path is not None:
            print(f"report: {html_path}")
    return 0


def write_outputs(reviews: Sequence[Review], out: Path) -> Path:
    """Write per-bag PNGs, overlay PNGs (several bags) and report.html into `out`."""
    from twipr_bringup import figures

    out.mkdir(parents=True, exist_ok=True)
    many = len(reviews) > 1
    used: set[str] = set()
    for r in reviews:
        sub = out
        if many:
            name = r.run.info.name
            while name in used:
                name += "_"
            used.add(name)
            sub = out / name
        r.figures = figures.run_figures(r.run, sub, r.current_loop)
    overlay = figures.overlay_figures([r.run for r in reviews], out) if many else []
    path = out / "report.html"
    path.write_text(html_report(reviews, overlay), encoding="utf-8")
    return path


if __name__ == "__main__":
    sys.exit(main())
