"""The rclpy side shared by the graph's nodes.

- `params`: ROS parameters declared from the cores' schema.
- `graph_node`: `GraphNode` (sim time, run config, /diagnostics, the door on every
  subscription), counters and steady timers.
- `ready`: `ReadyGate`, the /twipr/ready announcement on matched events.
- `runtime`: executors, `spin_nodes`, `run_node` (the Jazzy `main()`).
"""

from twipr_msgs_py.node.graph_node import (
    IMU_RAW_FIELDS,
    LQR_PERIOD_NS,
    ODOM_FIELDS,
    PERIOD_NS,
    STAMP_HORIZON,
    CountingPublisher,
    GraphNode,
    MissCounter,
    steady_timer,
)
from twipr_msgs_py.node.params import NodeParameterError, declare_sections, descriptor
from twipr_msgs_py.node.ready import ReadyGate
from twipr_msgs_py.node.runtime import (
    EXECUTORS,
    SHUTDOWN_ACK_TIMEOUT,
    make_executor,
    run_node,
    spin_nodes,
    steady_ns,
    wait_for_start,
)

__all__ = [
    "EXECUTORS", "IMU_RAW_FIELDS", "LQR_PERIOD_NS", "ODOM_FIELDS", "PERIOD_NS",
    "SHUTDOWN_ACK_TIMEOUT",
    "STAMP_HORIZON", "CountingPublisher", "GraphNode", "MissCounter", "NodeParameterError",
    "ReadyGate", "declare_sections", "descriptor", "make_executor", "run_node", "spin_nodes",
    "steady_ns", "steady_timer", "wait_for_start",
]
