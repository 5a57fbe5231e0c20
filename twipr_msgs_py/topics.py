"""Topic names, message types, QoS and nominal rates of the TWIPR graph.

Every node, the recorder, the player and the tests take names from here; nothing else
spells a topic name. Rates are in simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from twipr_msgs_py.msg_types import message_class

PI_PERIOD = 0.25e-3  # current-loop sample time Ts [s] (paper Sec. 3)
LQR_DECIMATION = 10  # LQR, IMU and encoders run every 10th current-loop step
LQR_PERIOD = PI_PERIOD * LQR_DECIMATION  # [s] 2.5 ms (paper Sec. 4/5)
PERIOD_NS = round(PI_PERIOD * 1e9)  # current-loop step Ts [ns] = 250000 (message stamps)
LQR_PERIOD_NS = PERIOD_NS * LQR_DECIMATION  # LQR / IMU / encoder period [ns] = 2.5 ms
NEVER = 2**63 - 1  # [ns] a stamp no message reaches (`pending_ns` when no reset waits)


class Resets(Protocol):
    """Where a core learns of resets: `twipr_msgs_py.node.reset.ResetHook` in a node,
    `twipr_control.current_loop.ScheduledResets` offline."""

    pending_ns: int  # [ns] stamp of a reset not applied yet (NEVER: none)

    def apply(self) -> int: ...

CLOCK_MODES = ("lockstep", "realtime", "freerun")
"""How the plant advances sim time (docs/nodes.md): lockstep = each step once its inputs
are in, as fast as the graph allows; realtime = the same, never ahead of the wall clock
× real_time_factor; freerun = on the wall-clock schedule, late inputs held and counted."""

# ROS names of the graph's nodes (twipr_bringup.graph describes the graph with them).
PLANT = "twipr_plant"
CURRENT_PI = "twipr_current_pi"  # both motors' current loops (one dual-channel driver)
ESTIMATOR = "twipr_estimator"
LQR = "twipr_lqr"

LEFT_JOINT = "left_wheel_joint"
RIGHT_JOINT = "right_wheel_joint"

# Frames (REP-105): odom is the world-fixed start frame; base_link sits on the wheel axle,
# pitched with the body; the wheels and the IMU hang off it (twipr_sim.urdf models them).
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
LEFT_WHEEL_FRAME = "left_wheel"
RIGHT_WHEEL_FRAME = "right_wheel"
IMU_FRAME = "imu_link"

# Reliable, keep-last. The depth is large enough that a recorder that falls behind for a
# burst (up to 0.25 s of sim time at 4 kHz) loses nothing; lockstep itself never has more
# than one message in flight per topic.
RELIABLE_DEPTH = 1000


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the graph: name, ROS type ("pkg/msg/Type"), rate and QoS."""

    name: str
    type: str  # e.g. "sensor_msgs/msg/Imu"
    rate_hz: float | None  # nominal rate in sim time; None = event driven
    publisher: str  # node that publishes it
    description: str
    latched: bool = False  # transient-local durability (late joiners get the last one)
    best_effort: bool = False

    @property
    def msg_class(self) -> Any:
        """The Python message class (`twipr_msgs_py.msg_types.message_class`)."""
        return message_class(self.type)

    def qos(self) -> Any:
        """The rclpy QoSProfile publishers and subscribers of this topic use."""
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            # /clock too: a depth-1 history lets a busy reader (the recorder) lose ticks
            depth=10 if self.latched else RELIABLE_DEPTH,
            reliability=(
                ReliabilityPolicy.BEST_EFFORT if self.best_effort else ReliabilityPolicy.RELIABLE
            ),
            durability=(
                DurabilityPolicy.TRANSIENT_LOCAL if self.latched else DurabilityPolicy.VOLATILE
            ),
        )


def _hz(period: float) -> float:
    return round(1.0 / period, 6)


CLOCK = TopicSpec(
    "/clock", "rosgraph_msgs/msg/Clock", _hz(LQR_PERIOD), PLANT,
    "Simulated time, published by the plant (use_sim_time clients follow it).",
)
MOTOR_CURRENTS = TopicSpec(
    "/motors/currents", "sensor_msgs/msg/JointState", _hz(PI_PERIOD), PLANT,
    "INA219 armature-current samples [A] of both motors in `effort` (names = wheel joints).",
)
MOTOR_VOLTAGES = TopicSpec(
    "/motors/voltages", "sensor_msgs/msg/JointState", _hz(PI_PERIOD), CURRENT_PI,
    "Current-loop output: voltage commands [V] of both motors in `effort` (names = wheel "
    "joints), as one dual-channel motor driver takes them.",
)
CURRENT_SETPOINTS = TopicSpec(
    "/motors/current_setpoints", "sensor_msgs/msg/JointState", _hz(LQR_PERIOD), LQR,
    "LQR output: current setpoints [A] of both motors in `effort`. NaN on both wheels "
    "is \"no command\" (the ros2_control convention): the LQR disarmed after a fall, "
    "the current loops output 0 V with their integrals cleared (docs/safety.md).",
)
IMU_RAW = TopicSpec(
    "/imu/data_raw", "sensor_msgs/msg/Imu", _hz(LQR_PERIOD), PLANT,
    "MPU6050 gyro [rad/s] and accelerometer [m/s^2], frame imu_link; no orientation.",
)
JOINT_STATES = TopicSpec(
    "/joint_states", "sensor_msgs/msg/JointState", _hz(LQR_PERIOD), PLANT,
    "Wheel encoders: angle [rad] from 1768-count quadrature counts and its rate [rad/s].",
)
GROUND_TRUTH = TopicSpec(
    "/ground_truth/odom", "nav_msgs/msg/Odometry", _hz(LQR_PERIOD), PLANT,
    "True plant state for review: pose (X, Y, yaw, pitch) and twist (x_dot, pitch/yaw rate).",
)
IMU_FILTERED = TopicSpec(
    "/imu/data", "sensor_msgs/msg/Imu", _hz(LQR_PERIOD), ESTIMATOR,
    "Kalman tilt estimate: orientation (pitch), bias-corrected angular velocity.",
)
ODOM = TopicSpec(
    "/odom", "nav_msgs/msg/Odometry", _hz(LQR_PERIOD), ESTIMATOR,
    "State estimate, frame odom, child base_link: orientation = estimated yaw and pitch.",
)
GOAL_POSE = TopicSpec(
    "/goal_pose", "geometry_msgs/msg/PoseStamped", None, "user",
    "Goal position and yaw in frame odom (as RViz's 2D Goal Pose sends it).",
)
CMD_VEL = TopicSpec(
    "/cmd_vel", "geometry_msgs/msg/Twist", None, "user",
    "Velocity command: linear.x forward speed [m/s], angular.z yaw rate [rad/s] (as "
    "diff_drive_controller takes it; the other components are ignored).",
)
CMD_VEL_STAMPED = TopicSpec(
    "/cmd_vel", "geometry_msgs/msg/TwistStamped", None, "user",
    "The same, stamped (cmd_vel.stamped: true): applied at the first LQR tick at or after "
    "the stamp, so lockstep runs of the same commands are the same.",
)
PLAN = TopicSpec(
    "/plan", "nav_msgs/msg/Path", None, LQR,
    "The reference the LQR follows for the current goal (latched), for RViz.",
    latched=True,
)
RUN_CONFIG = TopicSpec(
    "/twipr/run_config", "std_msgs/msg/String", None, PLANT,
    "JSON of what every node must agree on (clock mode, PI design, seed), from the host "
    "with the plant (latched); a node configured differently refuses to start.",
    latched=True,
)
RECORDER_PROGRESS = TopicSpec(
    "/twipr/recorder/progress", "builtin_interfaces/msg/Time", None, "twipr_recorder",
    "Sim time up to which the recorder has received every periodic topic; a lockstep "
    "plant with recorder_lag > 0 never runs further ahead, so a recording loses nothing "
    "(latched: a late-matching plant still gets the newest).",
    latched=True,
)
DIAGNOSTICS = TopicSpec(
    "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", None, "every node",
    "Each node's health once a second of wall time: statuses named '<node>: <aspect>' "
    "with levels OK/WARN/ERROR/STALE (twipr-status prints them).",
)
READY = TopicSpec(
    "/twipr/ready", "std_msgs/msg/String", None, "every node",
    "Each node's name once all its publishers and subscriptions are matched (latched); "
    "the plant starts sim time in lockstep when every expected node is ready.",
    latched=True,
)
DISTURBANCE = TopicSpec(
    "/disturbance", "geometry_msgs/msg/WrenchStamped", None, "user",
    "A push on the body: force.x [N] along the body's forward axis, held from the "
    "message's stamp (sim time) until the next /disturbance message (a zero wrench ends "
    "it). twipr-push sends a force stamped t0, then a zero wrench stamped t0 + D.",
)
RESET_EVENT = TopicSpec(
    "/twipr/reset_event", "std_msgs/msg/Header", None, PLANT,
    "The plant stood the robot up at rest at sim time header.stamp (latched): the "
    "estimator, the LQR and the current loops re-arm before the plant steps on.",
    latched=True,
)
RESET_ACK = TopicSpec(
    "/twipr/reset_ack", "std_msgs/msg/String", None, "every node",
    "A node's name once it applied the latest /twipr/reset_event; the plant steps on "
    "when every expected node has acknowledged.",
)
# What a viewer needs (twipr_bringup.viz): derived from the graph's topics by the
# recorder (into every bag) and by the viz node (live); not part of the control graph.
ROBOT_DESCRIPTION = TopicSpec(
    "/robot_description", "std_msgs/msg/String", None, "twipr_viz",
    "The robot's URDF, generated from the robot parameters (latched, as "
    "robot_state_publisher publishes it).",
    latched=True,
)
TF = TopicSpec(
    "/tf", "tf2_msgs/msg/TFMessage", 100.0, "twipr_viz",
    "odom -> base_link (true pose and pitch) and base_link -> left_wheel / right_wheel "
    "(encoder angles); in bags and on the Foxglove bridge (tf2_msgs is not on PyPI, so "
    "not on DDS).",
)
TF_STATIC = TopicSpec(
    "/tf_static", "tf2_msgs/msg/TFMessage", None, "twipr_viz",
    "base_link -> imu_link (latched); in bags and on the Foxglove bridge.",
    latched=True,
)
MARKERS = TopicSpec(
    "/twipr/markers", "visualization_msgs/msg/MarkerArray", None, "twipr_viz",
    "The robot (body, wheels), the goal and the planned path in frame odom, for RViz "
    "without /tf.",
)
VIZ_TOPICS: tuple[TopicSpec, ...] = (ROBOT_DESCRIPTION, TF, TF_STATIC, MARKERS)

RESET_SERVICE = "/twipr/reset"  # std_srvs/srv/Trigger, served by the plant


TOPICS: tuple[TopicSpec, ...] = (
    CLOCK, MOTOR_CURRENTS, MOTOR_VOLTAGES, CURRENT_SETPOINTS, IMU_RAW, JOINT_STATES,
    GROUND_TRUTH, IMU_FILTERED, ODOM, GOAL_POSE, PLAN, RUN_CONFIG, READY, DIAGNOSTICS,
    RECORDER_PROGRESS, DISTURBANCE, RESET_EVENT, RESET_ACK,
)

# --- the run: which graph a message belongs to ------------------------------------------
# Bringup on the host with the plant names each run (`run_id` in the run config, 12 hex
# digits); a host without the plant learns it from the plant's /twipr/run_config. The
# run's messages carry it, so latched messages of another graph on the same domain are
# never taken for this one's: /twipr/ready and /twipr/reset_ack as "<node> <run id>", and
# the commands (/motors/voltages, /motors/current_setpoints, /twipr/reset_event) in
# header.frame_id (docs/safety.md, "One graph per domain").
RUN_ID_KEY = "run_id"
RUN_IDENTITY_KEYS = (RUN_ID_KEY, "host", "started", "started_ns")  # not compared


def tag_run(name: str, run_id: str) -> str:
    """`name` as /twipr/ready and /twipr/reset_ack carry it: "<name> <run id>" (just the
    name when there is no run id)."""
    return f"{name} {run_id}" if run_id else name


def split_run(data: str) -> tuple[str, str]:
    """The (node name, run id) of a /twipr/ready or /twipr/reset_ack message ("" when it
    carries none: a tool that does not know runs)."""
    name, _, run_id = str(data).strip().partition(" ")
    return name.lstrip("/"), run_id.strip()


def run_order(config: dict[str, Any]) -> tuple[int, str]:
    """Which of two runs came first (the smaller): by start time [ns], then run id. Of two
    graphs on one domain the later one refuses, whenever it hears the earlier."""
    return int(config.get("started_ns") or 0), str(config.get(RUN_ID_KEY) or "")


def describe_run(config: dict[str, Any]) -> str:
    """One phrase naming a run from its run config: "run 3f2a… (plant on host h, started
    at 10:52:01)"."""
    out = f"run {config.get(RUN_ID_KEY) or '(unnamed)'}"
    where = [f"plant on host {config['host']}"] if config.get("host") else []
    if config.get("started"):
        where.append(f"started at {config['started']}")
    return out + (f" ({', '.join(where)})" if where else "")


# Topics on which a node takes commands only from the one publisher the graph expects
# (the run's own): topic name -> the graph node that publishes it (docs/safety.md).
COMMANDED: dict[str, str | tuple[str, ...]] = {
    MOTOR_VOLTAGES.name: CURRENT_PI, CURRENT_SETPOINTS.name: LQR, RESET_EVENT.name: PLANT,
    CLOCK.name: PLANT,
    RESET_ACK.name: (CURRENT_PI, ESTIMATOR, LQR, RECORDER_PROGRESS.publisher),
}
