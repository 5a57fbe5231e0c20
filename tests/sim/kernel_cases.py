"""Shared inputs of the kernel's effect tests (test_backlash, test_slip): the hardware
params file, a start state away from rest, voltages that jump and saturate, and a robot
with some fields replaced."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_sim.params import TwiprParams

HARDWARE = Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"
S0 = [0.01, 0.04, 0.7, 0.2, -0.3, 1.5, 0.1, -0.2, 0.3, -0.1]


def voltages(n: int, seed: int) -> np.ndarray:
    """Voltages [V] that jump every step and saturate now and then (±11.1 V)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.25e-3
    return np.stack([14 * np.sin(2 * np.pi * 7 * t) + rng.uniform(-3, 3, n),
                     9 * np.cos(2 * np.pi * 5 * t) + rng.uniform(-3, 3, n)], axis=1)


def with_robot(p: TwiprParams, **robot: float) -> TwiprParams:
    """`p` with the named `robot` fields replaced."""
    return dataclasses.replace(p, robot=dataclasses.replace(p.robot, **robot))
