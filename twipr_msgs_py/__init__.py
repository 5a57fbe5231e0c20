"""The graph's interface in one place: topic names, types, QoS, rates and converters.

Only standard ROS 2 interfaces are used (sensor_msgs, nav_msgs, geometry_msgs,
rosgraph_msgs, std_msgs), so `ros2 topic`, RViz, Foxglove and rosbag2 understand every
topic without any package of ours.
"""

from twipr_msgs_py.topics import (
    CLOCK,
    CURRENT_SETPOINTS,
    GOAL_POSE,
    GROUND_TRUTH,
    IMU_FILTERED,
    IMU_RAW,
    JOINT_STATES,
    LEFT_JOINT,
    LQR_DECIMATION,
    LQR_PERIOD,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    ODOM,
    PI_PERIOD,
    PLAN,
    READY,
    RIGHT_JOINT,
    TOPICS,
    TopicSpec,
)

__all__ = [
    "CLOCK",
    "CURRENT_SETPOINTS",
    "GOAL_POSE",
    "GROUND_TRUTH",
    "IMU_FILTERED",
    "IMU_RAW",
    "JOINT_STATES",
    "LEFT_JOINT",
    "LQR_DECIMATION",
    "LQR_PERIOD",
    "MOTOR_CURRENTS",
    "MOTOR_VOLTAGES",
    "ODOM",
    "PI_PERIOD",
    "PLAN",
    "READY",
    "RIGHT_JOINT",
    "TOPICS",
    "TopicSpec",
]
