"""The controller's model of the robot: the `model` section (what the designs assume).

The `robot` section (`twipr_sim.params.RobotParams`) is the simulated truth: the plant
integrates it, and it may hold what no designer knows (a payload, a slope, motor
errors). The LQR, the reference generator, the current-PI designs and the estimator are
built from the `model` section instead, so a payload or a motor error in `robot` only is
unknown to them, as on the real robot. Put the same value in both sections to let the
controllers know it.

One owner per fact: `ModelParams` has no declarations of its own for the physics. It
is a `twipr_sim.params.RobotPhysics`, the base RobotParams is built on too (its fields
`MODEL_FIELDS`: default, unit, valid range, and the paper's symbols M, l, k, T, ...;
here each description says "model:"), so both sections default to the paper's robot
and change together when a declaration changes. A params file overrides only what it
names: `model: {payload_mass: 0.25}` changes the designs and nothing else.

It lives in twipr_sim, next to the declarations it reuses, because both the estimator
(twipr_estimation) and the controllers (twipr_control) are built from it, and those two
packages do not import each other (tests/test_layers.py).

Left out of the model: the floor (the designs linearise on a flat floor, eq. 22-29),
and the current loop's delay. The delay is the motor driver's own sensing + computation
time, which its designer sets (docs/current_loop.md): `model.current_loop_delay_samples`
is −1 by default, meaning "the driver's delay as configured", i.e.
`robot.current_loop_delay_samples`, or each wheel's own delay derived from the driver's
timing (`robot.current_loop_delay_derived`, `twipr_sim.params.DriverDelay.delays`), so
the ideal loop stays one parameter away; a value ≥ 0 designs the robust PI for that
delay instead (a mismatch study).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from twipr_msgs_py.params.schema import ParamSpec, param
from twipr_sim.params import MAX_DELAY_SAMPLES, RobotParams, RobotPhysics

__all__ = ["DELAY_AS_ROBOT", "MODEL_FIELDS", "ModelParams", "load_model"]

MODEL_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(RobotPhysics))
"""The RobotParams fields the controllers read (LQR and reference: the linearisation;
current PIs: R, L, supply voltage; estimator: r, d, g): RobotPhysics' fields."""

DELAY_AS_ROBOT = -1.0
"""`model.current_loop_delay_samples` default: design for robot.current_loop_delay_samples."""


@dataclass(frozen=True)
class ModelParams(RobotPhysics):
    """The `model` section: the robot as the controllers assume it (defaults: the paper's
    robot, RobotPhysics' declarations; see the module docstring)."""

    SECTION: ClassVar[str] = "model"

    current_loop_delay_samples: float = param(
        DELAY_AS_ROBOT, "samples of Ts", "current-loop delay the robust PI is designed for "
        "(-1 = the driver's configured delay of each wheel: robot.current_loop_delay_samples, "
        "or derived from its timing)", -1.0, MAX_DELAY_SAMPLES)

    @classmethod
    def specs(cls) -> tuple[ParamSpec, ...]:
        """The declared parameters, each description prefixed "model: " (the same
        declarations as the robot's, told apart in a node's parameter list)."""
        return tuple(dataclasses.replace(s, description="model: " + s.description)
                     for s in super().specs())

    def as_robot(self) -> RobotParams:
        """The model as a robot on a flat floor (what `twipr_sim.plant.linearize` and the
        designs take): RobotParams with the model's values and the defaults elsewhere."""
        return RobotParams(**{k: getattr(self, k) for k in MODEL_FIELDS})

    def design_delay(self, robot_delay: float) -> float:
        """The delay [samples] the robust PI is designed for: the model's own if ≥ 0,
        else the driver's configured delay `robot_delay` [samples]."""
        d = self.current_loop_delay_samples
        return float(robot_delay) if d < 0.0 else float(d)


def load_model(data: Mapping[str, Any] | None) -> ModelParams:
    """ModelParams from a whole nested params mapping (its `model` key; None = defaults).

    Raises ParameterError for a bad or unknown key."""
    return ModelParams.from_mapping(None if data is None else data.get("model"))
