"""The TWIPR node graph described once: its nodes, where they live, how they stop.

Bringup (one process per node), composed mode (one process) and the tools that name
nodes all read this table; nothing else lists the graph's nodes.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twipr_msgs_py.topics import CURRENT_PI, ESTIMATOR, LQR, PLANT

__all__ = ["CONFIGURATIONS", "DEFAULT_PARAMS_FILE", "NODES", "PLANT", "RECORDER", "REPLACEABLE",
           "VIZ", "NodeSpec", "configuration_name", "node_spec", "replaced"]

# the project's params file: what bringup, the runner and the tools read by default
DEFAULT_PARAMS_FILE = Path(__file__).resolve().parent / "config" / "twipr.yaml"


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph.

    Parameters
    ----------
    name : ROS node name.
    module : Python module with the node class and a `main()` console entry.
    cls : name of the node class in `module`.
    params : parameters fixed for this node on top of the params file.
    stop_group : shutdown order, lowest first (the plant first: sim time freezes).
    """

    name: str
    module: str
    cls: str
    params: Mapping[str, Any] = field(default_factory=dict)
    stop_group: int = 1

    def node_class(self) -> type:
        """The node class (imported on demand: importing rclpy is not free)."""
        return getattr(importlib.import_module(self.module), self.cls)


NODES: tuple[NodeSpec, ...] = (
    NodeSpec(PLANT, "twipr_sim.plant_node", "PlantNode", stop_group=0),
    NodeSpec(CURRENT_PI, "twipr_control.current_pi_node", "CurrentPiNode"),
    NodeSpec(ESTIMATOR, "twipr_estimation.estimator_node", "EstimatorNode"),
    NodeSpec(LQR, "twipr_control.lqr_node", "LqrNode"),
)
"""The control graph, in bringup's start order (composed mode builds the plant last)."""

RECORDER = NodeSpec("twipr_recorder", "twipr_bringup.rosbag.recorder_node", "RecorderNode",
                    stop_group=2)
"""The recorder, started with `--record` (it stops last, after every publisher)."""

VIZ = NodeSpec("twipr_viz", "twipr_bringup.viz.viz_node", "VizNode")
"""The viewer's node (URDF, markers, the Foxglove bridge), started with `--viz` or
`--foxglove`; optional: the plant does not wait for it."""


def node_spec(name: str) -> NodeSpec:
    """The spec of the graph node `name` (recorder included); KeyError if unknown."""
    for spec in (*NODES, RECORDER, VIZ):
        if spec.name == name:
            return spec
    raise KeyError(f"no node {name!r} in the graph; nodes: "
                   f"{', '.join(s.name for s in (*NODES, RECORDER, VIZ))}")


CONFIGURATIONS: dict[str, str] = {
    "twipr": "the project's default: the paper's robot, the paper's LQR with integral "
             "action, the robust PI designed for the current loop's delay, the "
             "acceleration-corrected estimator",
    "paper": "the paper's controller as printed: eq. (32) without integral action, the "
             "robust PI's printed gains, the Kalman filter of eq. 7-12 on the raw "
             "accelerometer tilt",
    "hardware": "the project's default controller on the robot as hardware: reflected "
                "rotor inertia, gear losses, the battery, the PWM driver, the IMU's filter "
                "delay and uncalibrated accelerometer offsets, all unknown to the "
                "controllers (docs/plant.md)",
}
"""The params files shipped in twipr_bringup/config/, by name, with what each one runs."""


def configuration_name(params_file: str | Path | None) -> str:
    """Which configuration a params file is: a CONFIGURATIONS name for the shipped files,
    else the file's path (None: the default file)."""
    path = Path(DEFAULT_PARAMS_FILE if params_file is None else params_file).resolve()
    if path.parent == Path(DEFAULT_PARAMS_FILE).resolve().parent and path.stem in CONFIGURATIONS:
        return path.stem
    return str(path)


REPLACEABLE = (LQR,)
"""Nodes `twipr-bringup --replace NAME=MODULE:CLASS` may put your controller in place of:
the outer loop (the per-tick contract, docs/controller_contract.md)."""

CONTROLLER_HOST = ("twipr_bringup.controller.host_node", "ControllerHostNode")


def replaced(spec: NodeSpec, target: str) -> NodeSpec:
    """`spec` with its class swapped for the controller host running `target`
    (MODULE:CLASS), under the same name and stop group."""
    return NodeSpec(spec.name, *CONTROLLER_HOST, params={**spec.params, "controller": target},
                    stop_group=spec.stop_group)
