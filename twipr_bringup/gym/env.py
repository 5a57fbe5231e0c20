"""`TwiprBalanceEnv`: the robot on the ROS-free runner, your policy in the LQR's place.

Each `step` is one LQR tick (2.5 ms, 400 Hz) of `twipr_bringup.offline.runner.ClosedLoop`
with the nonlinear plant, sensor noise, the Kalman estimator and both 4 kHz current PIs
exactly as in `twipr-simulate`; the policy's action takes the place of the LQR's output.

- **Action** ``Box(-1.5, 1.5, (2,), float64)``: the current setpoints (i_left, i_right)
  [A] of both motors (the LQR's place, clipped at its ±1.5 A), acting from the next
  current-loop step, as the graph's /motors/current_setpoints.
- **Observation** ``Box(-inf, inf, (7,), float64)``: the state estimate /odom carries,
  ``(X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate)`` [m, m, rad, rad, m/s, rad/s,
  rad/s] (`twipr_bringup.controller.contract.Estimate`); or with
  ``observation="sensors"`` ``Box(-inf, inf, (8,), float64)``: the raw samples of the
  tick, MPU6050 gyro (3) [rad/s] and accelerometer (3) [m/s^2] in the body frame and the
  two encoder counts (left, right; 1768 per wheel turn, relative to the body), the
  estimator still running beside them. ``info`` adds ``t`` [s] (sim time of the
  observation), ``state`` (the true plant state, STATE_NAMES) and ``estimate``.
- **Reward**: +1 for every step taken with the body upright, as in Gymnasium's
  InvertedPendulum (the goal is to keep it up as long as possible).
- **Termination**: the true pitch from gravity (`twipr_sim.safety.pitch_from_gravity`)
  passes `max_pitch` [rad] (default 0.2 rad, InvertedPendulum's bound).
- **Truncation**: after `duration` [s] of sim time (default 5 s = 2000 steps).
- **Seeding**: ``reset(seed=s)`` runs the project's master noise seed s (the same noise
  as ``twipr-simulate --seed s``); ``reset()`` without a seed draws one from the env's
  generator. The start is the params file's (at rest, upright).

The runner runs in a worker thread that waits at each tick for the next action, so one
env holds one thread; `close()` (or the next `reset`) ends it.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from twipr_bringup.controller.contract import Estimate
from twipr_bringup.offline.runner import ClosedLoop, _config_mapping
from twipr_control.lqr import make_outer_loop
from twipr_control.reference import lqr_state
from twipr_msgs_py.errors import TwiprError
from twipr_sim.model import load_model
from twipr_sim.safety import pitch_from_gravity

__all__ = ["ENV_ID", "LqrPolicy", "TwiprBalanceEnv"]

ENV_ID = "twipr/Balance-v0"
CURRENT_LIMIT = 1.5  # [A] the action's bound (the LQR's current limit)
MAX_PITCH = 0.2  # [rad] termination (Gymnasium InvertedPendulum's bound)
OBSERVATIONS = ("estimate", "sensors")
SENSOR_SIZE = 8  # gyro (3), accelerometer (3), encoder counts (2)


class EpisodeLeftError(TwiprError):
    """Raised inside a runner thread whose episode the env has left (ends the run)."""


class _Episode:
    """One `ClosedLoop.run` in a thread; the controller hands each tick to the env."""

    def __init__(self, loop: _EnvLoop, duration: float) -> None:
        self.loop = loop
        self.ticks: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.actions: queue.SimpleQueue[tuple[float, float] | None] = queue.SimpleQueue()
        loop.controller = lambda model, dt: self
        self.thread = threading.Thread(target=self._run, args=(duration,), daemon=True,
                                       name="twipr-gym-episode")
        self.thread.start()

    def _run(self, duration: float) -> None:
        try:
            self.loop.run(goal=(0.0, 0.0, 0.0), duration=duration)
        except EpisodeLeftError:
            return
        except BaseException as exc:  # handed to the env's thread
            self.ticks.put(("error", exc))
            return
        self.ticks.put(("end", None))

    # the per-tick contract
    def reset(self, t: float, pose: tuple[float, float, float]) -> None:
        pass

    def goal(self, t: float, pose: Any, goal: Any) -> list[Any]:
        return [pose, goal]

    def step(self, t: float, est: Estimate) -> tuple[float, float]:
        gyro, accel = self.loop.last_imu
        sensors = (*map(float, gyro), *map(float, accel), *map(float, self.loop.last_counts))
        self.ticks.put(("tick", (t, est, tuple(self.loop.plant.state), sensors)))
        action = self.actions.get()
        if action is None:
            raise EpisodeLeftError
        return action

    def next(self) -> tuple[str, Any]:
        return self.ticks.get()

    def stop(self) -> None:
        if self.thread.is_alive():
            self.actions.put(None)
            self.thread.join()


class _EnvLoop(ClosedLoop):
    """ClosedLoop that keeps its plant (the true state) and the newest IMU and encoder
    samples (recorded as the runner takes them: the noise streams are unchanged)."""

    def _make_sim(self) -> Any:
        self.plant, sensors = super()._make_sim()
        imu, encoders = sensors.imu, sensors.encoders

        def imu_sample(plant: Any) -> Any:
            self.last_imu = imu(plant)
            return self.last_imu

        def encoder_counts(plant: Any) -> Any:
            self.last_counts = encoders(plant)
            return self.last_counts

        sensors.imu, sensors.encoders = imu_sample, encoder_counts
        return self.plant, sensors


class TwiprBalanceEnv(gym.Env):
    """Balance the robot with current setpoints at 400 Hz (see the module docstring).

    The action space is in amperes, not normalised to [-1, 1], and the observation is
    unbounded (env_checker recommends otherwise, and says so in two warnings).

    Parameters
    ----------
    duration : episode length [s] of sim time (truncation).
    observation : "estimate" (what /odom carries) or "sensors" (IMU and encoder samples).
    max_pitch : termination bound on |pitch from gravity| [rad].
    pi : current-PI design (None = the params file's).
    config : the nested params mapping (None = the default params file).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, duration: float = 5.0, max_pitch: float = MAX_PITCH,
                 pi: str | None = None, config: Mapping[str, Any] | None = None,
                 observation: str = "estimate") -> None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be positive [s], got {duration!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        self.observation = observation
        self.duration, self.max_pitch = float(duration), float(max_pitch)
        self.config = _config_mapping(config)
        self._base = _EnvLoop(pi=pi, config=self.config)
        self.dt = self._base.lqr_dt  # [s] one step
        self.action_space = gym.spaces.Box(-CURRENT_LIMIT, CURRENT_LIMIT, (2,), np.float64)
        size = len(Estimate._fields) if observation == "estimate" else SENSOR_SIZE
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float64)
        self._episode: _Episode | None = None
        self._last: tuple[np.ndarray, dict[str, Any]] | None = None

    def _observe(self, tick: tuple[float, Estimate, tuple[float, ...], tuple[float, ...]]
                 ) -> tuple[np.ndarray, dict[str, Any]]:
        t, est, state, sensors = tick
        obs = est if self.observation == "estimate" else sensors
        return np.asarray(obs, dtype=np.float64), {"t": t, "state": np.asarray(state),
                                                   "estimate": est}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._stop()
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._episode = _Episode(self._base.reseeded(run_seed), self.duration)
        kind, payload = self._episode.next()
        if kind != "tick":
            raise payload if kind == "error" else RuntimeError("episode ended at once")
        self._last = self._observe(payload)
        self._last[1]["seed"] = run_seed
        return self._last

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode is None or self._last is None:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -CURRENT_LIMIT,
                    CURRENT_LIMIT)
        self._episode.actions.put((float(a[0]), float(a[1])))
        kind, payload = self._episode.next()
        if kind == "error":
            raise payload
        if kind == "end":  # the run reached its duration: truncated
            self._episode = None
            return self._last[0], 1.0, False, True, self._last[1]
        self._last = self._observe(payload)
        state = self._last[1]["state"]
        lean = pitch_from_gravity(float(state[1]), float(state[2]),
                                  self._base.params.robot.floor_slope)
        terminated = not abs(lean) <= self.max_pitch
        if terminated:
            self._stop()
        return self._last[0], 0.0 if terminated else 1.0, terminated, False, self._last[1]

    def _stop(self) -> None:
        if self._episode is not None:
            self._episode.stop()
            self._episode = None

    def close(self) -> None:
        self._stop()
        super().close()


class LqrPolicy:
    """The project's LQR as a scripted policy: ``action = policy(obs, info)`` holds the
    robot where it started (a baseline and a check of the env; the LQR node's law)."""

    def __init__(self, config: Mapping[str, Any] | None = None, dt: float = 2.5e-3) -> None:
        cfg = _config_mapping(config)
        outer = make_outer_loop(load_model(cfg), cfg.get("lqr"), cfg.get("reference"))
        self.controller, self.reference = outer.controller(dt), outer.generator()

    def __call__(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate = (float(v) for v in info["estimate"])
        sample = self.reference.sample(float(info["t"]))
        q = lqr_state(X, Y, yaw, x_dot, pitch, pitch_rate, yaw_rate, sample)
        return np.array(self.controller.step(q, sample.q_ref, sample.u_ff))
