"""The per-tick contract of an outer-loop controller, without ROS.

An outer-loop controller takes the LQR's place: every 2.5 ms (`LQR_PERIOD`) it gets the
state estimate that /odom carries, stamped t_k, and returns the two current setpoints
[A] that act from the next current-loop step. The same object runs in the ROS-free
runner (`ClosedLoop(controller=FACTORY)`) and in the graph (`twipr-bringup --replace
twipr_lqr=MODULE:CLASS`, hosted by `twipr_bringup.controller.host_node`). The whole
contract, with the graph's topics, QoS, stamps and protocols: docs/controller_contract.md.

    class MyController:
        def __init__(self, model: ModelParams, dt: float): ...      # the factory
        def reset(self, t, pose): ...            # first tick, and after /twipr/reset
        def goal(self, t, pose, goal): return [pose, ..., goal]   # the plan's poses
        def step(self, t, est): return i_left, i_right            # [A]

Times in seconds of sim time (t_k = k·Ts), poses (X [m], Y [m], yaw [rad]) in odom.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, Protocol, runtime_checkable

from twipr_msgs_py.errors import TwiprError
from twipr_sim.model import ModelParams

__all__ = ["ControllerError", "ControllerFactory", "Estimate", "OuterLoopController",
           "Pose", "load_controller"]

Pose = tuple[float, float, float]  # (X [m], Y [m], yaw [rad]) in odom


class Estimate(NamedTuple):
    """What /odom carries at t_k (the runner's `ESTIMATE_NAMES`, in that order)."""

    X: float  # [m] odom
    Y: float  # [m] odom
    yaw: float  # [rad] ψ, counter-clockwise
    pitch: float  # [rad] θ from gravity (the accelerometer's tilt), forward positive
    x_dot: float  # [m/s] forward speed
    pitch_rate: float  # [rad/s]
    yaw_rate: float  # [rad/s]


@runtime_checkable
class OuterLoopController(Protocol):
    """The per-tick contract (see the module docstring)."""

    def reset(self, t: float, pose: Pose) -> None:
        """Hold at `pose` from sim time t [s]: before the first step, and at the first
        estimate stamped at or after a /twipr/reset (the goal is dropped)."""

    def goal(self, t: float, pose: Pose, goal: Pose) -> Sequence[Pose]:
        """A new goal taken at tick t from the estimated `pose`; returns the planned
        path's poses (at least the goal) for /plan. Raise ValueError to reject it."""

    def step(self, t: float, est: Estimate) -> tuple[float, float]:
        """The current setpoints (i_left, i_right) [A] from the estimate stamped t; they
        act from the next current-loop step. Must not block (a lockstep graph waits)."""


ControllerFactory = Callable[[ModelParams, float], OuterLoopController]
"""factory(model, dt) -> controller: model = what the controllers assume about the robot
(the `model` section, never the simulated `robot`); dt = the tick [s] (2.5 ms). A class
with that constructor is a factory."""


class ControllerError(TwiprError, ValueError):
    """A controller target that cannot be loaded or does not keep the contract."""


def load_controller(target: str) -> ControllerFactory:
    """The factory named by ``MODULE:CLASS`` (a class or a function), imported.

    MODULE is found as `python -m` finds it: on sys.path and in the current directory.
    Raises ControllerError (one line) on a bad form, a module that does not import, a
    missing name, or a class without the three methods of the contract.
    """
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    module_name, sep, attr = str(target).partition(":")
    if not sep or not module_name or not attr:
        raise ControllerError(f"controller {target!r}: expected MODULE:CLASS, e.g. "
                              "examples.pole_placement:PolePlacement")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module may raise anything while importing
        raise ControllerError(f"controller {target!r}: cannot import {module_name} "
                              f"({type(exc).__name__}: {exc})") from None
    obj: Any = module
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ControllerError(f"controller {target!r}: {module_name} has no {attr}")
    if not callable(obj):
        raise ControllerError(f"controller {target!r}: {attr} is not a class or function")
    if inspect.isclass(obj):
        missing = [m for m in ("reset", "goal", "step") if not callable(getattr(obj, m, None))]
        if missing:
            raise ControllerError(f"controller {target!r}: {attr} lacks {', '.join(missing)}"
                                  " (the per-tick contract: reset, goal, step)")
    return obj
