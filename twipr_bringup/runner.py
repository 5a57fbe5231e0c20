"""The ROS-free closed loop: the graph's cores wired in the graph's order, in one loop.

`ClosedLoop` runs the same classes the nodes run — `twipr_sim` plant and sensors, the
`twipr_estimation` estimator, `twipr_control` reference, LQR and current PIs — in the
timing/latency model of docs/architecture.md. Step k (t_k = k·Ts, Ts = 0.25 ms, N = 10):

1. sample the INA219 currents of t_k; if k % N == 0 also the IMU and encoders of t_k;
2. k % N == 0: estimator update on the samples of t_k, then the estimate goes through
   the /odom message's quantities (X, Y, quaternion(yaw, pitch) → yaw, pitch, ẋ, θ̇, ψ̇);
3. k % N == 0: reference r(t_k) and LQR on that estimate → setpoints stamped t_k;
4. both PIs on the current sample of t_k and the newest setpoint stamped ≤ t_{k−1}
   (the one computed in 3 acts from step k+1);
5. the plant holds the voltages over [t_k, t_{k+1}) and integrates to s_{k+1}.

So the ROS graph in lockstep reproduces this trajectory. No rclpy here (message
quantities only, via twipr_msgs_py.convert's pure-math helpers).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twipr_bringup.metrics import run_metrics
from twipr_control.current_pi import DESIGN_NAMES, CurrentPiConfig, current_pi_for_robot
from twipr_control.lqr import make_outer_loop
from twipr_control.reference import lqr_state
from twipr_estimation.odometry import EstimationParams, make_state_estimator
from twipr_msgs_py.convert import quaternion_to_yaw_pitch, yaw_pitch_to_quaternion
from twipr_msgs_py.params_file import read_params_file
from twipr_msgs_py.topics import LQR_DECIMATION
from twipr_sim.params import TwiprParams, params_from_mapping
from twipr_sim.plant import make_sim

__all__ = ["ESTIMATE_NAMES", "ClosedLoop", "RunLog", "RunnerError"]

ESTIMATE_NAMES = ("X", "Y", "yaw", "pitch", "x_dot", "pitch_rate", "yaw_rate")
"""Columns of `RunLog.estimate`: what /odom carries [m, m, rad, rad, m/s, rad/s, rad/s]."""


class RunnerError(ValueError):
    """Bad runner input: unknown PI design, non-finite goal, non-positive duration."""


@dataclass
class RunLog:
    """One run, sampled at the LQR rate (2.5 ms) plus the 4 kHz current-loop signals.

    LQR rate (n samples, at t_k with k % 10 == 0, before the plant steps):
      t (n,) [s]; state (n, 10) true plant state (STATE_NAMES); estimate (n, 7)
      (ESTIMATE_NAMES, after the /odom round trip); reference (n, 6) q_ref in the LQR's
      segment coordinates; feedforward (n, 2) [A]; setpoints (n, 2) [A] computed at t_k.
    Current-loop rate (m samples at every t_k):
      t_fast (m,) [s]; current_meas (m, 2) INA219 samples [A]; current_true (m, 2) [A];
      current_ref (m, 2) setpoint the PI used [A]; voltage (m, 2) PI output [V].
    goal (X [m], Y [m], yaw [rad]) given at t_goal [s].
    """

    t: np.ndarray
    state: np.ndarray
    estimate: np.ndarray
    reference: np.ndarray
    feedforward: np.ndarray
    setpoints: np.ndarray
    t_fast: np.ndarray
    current_meas: np.ndarray
    current_true: np.ndarray
    current_ref: np.ndarray
    voltage: np.ndarray
    goal: tuple[float, float, float]
    t_goal: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def current_setpoints(self) -> np.ndarray:
        """Alias of `setpoints` (n, 2) [A]."""
        return self.setpoints

    @property
    def measured_currents(self) -> np.ndarray:
        """INA219 samples at the LQR rate (n, 2) [A] (every 10th fast sample)."""
        return self.current_meas[::LQR_DECIMATION][: self.t.size]

    @property
    def voltages(self) -> np.ndarray:
        """PI voltages at the LQR rate (n, 2) [V] (every 10th fast sample)."""
        return self.voltage[::LQR_DECIMATION][: self.t.size]

    def metrics(self) -> dict[str, Any]:
        """`run_metrics` on the true X, Y, yaw, pitch (what /ground_truth/odom carries)."""
        s = self.state
        return run_metrics(self.t, s[:, 8], s[:, 9], s[:, 2], s[:, 1], self.goal, self.t_goal)


def _config_mapping(config: Mapping[str, Any] | None) -> dict[str, Any]:
    return dict(read_params_file(None) if config is None else config)


class ClosedLoop:
    """The paper's control system around the nonlinear plant, without ROS.

    params: robot/sensor/sim parameters (None = the default params file's); pi: current
    PI design 'robust' | 'mo' | 'ga' (None = the file's current_pi.design); seed: master
    noise seed (None = params.seed); config: the nested params mapping for the other
    sections (estimation, current_pi, lqr, reference; None = the default file).
    """

    def __init__(self, params: TwiprParams | None = None, pi: str | None = None,
                 seed: int | None = None, *, config: Mapping[str, Any] | None = None) -> None:
        cfg = _config_mapping(config)
        if params is None:
            params = params_from_mapping(cfg)
        if not isinstance(params, TwiprParams):
            raise RunnerError(f"params must be TwiprParams, got {type(params).__name__}")
        self.params = params
        self.pi_config = CurrentPiConfig.from_mapping(cfg.get("current_pi"))
        pi = self.pi_config.design if pi is None else pi
        if pi not in DESIGN_NAMES:
            raise RunnerError(f"unknown current PI design {pi!r}; expected one of "
                              f"{', '.join(DESIGN_NAMES)}")
        self.pi = pi
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                 or seed < 0):
            raise RunnerError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = params.seed if seed is None else seed
        self.ts = params.sim.dt  # [s] current-loop period
        self.lqr_dt = self.ts * LQR_DECIMATION  # [s] LQR / IMU / encoder period
        self.estimation = EstimationParams.from_mapping(cfg.get("estimation"))
        make_state_estimator(params, self.estimation, self.lqr_dt)  # validates
        # the same factories the nodes call (twipr_control.lqr_node & co.)
        self.outer = make_outer_loop(params.robot, cfg.get("lqr"), cfg.get("reference"))
        self.lqr_params, self.reference_params = self.outer.lqr, self.outer.reference
        self.A, self.B, self.design = self.outer.A, self.outer.B, self.outer.design

    @classmethod
    def from_file(cls, path: str | Path | None = None, pi: str | None = None,
                  seed: int | None = None) -> ClosedLoop:
        """Everything from one params YAML (None = twipr_bringup/config/twipr.yaml)."""
        cfg = read_params_file(path)
        return cls(params_from_mapping(cfg), pi=pi, seed=seed, config=cfg)

    def _check_goal(self, goal: Sequence[float], duration: float, t_goal: float
                    ) -> tuple[float, float, float]:
        try:
            gx, gy, gyaw = (float(v) for v in goal)
        except (TypeError, ValueError) as exc:
            raise RunnerError(f"goal must be (X [m], Y [m], yaw [rad]), got {goal!r}") from exc
        if not all(math.isfinite(v) for v in (gx, gy, gyaw)):
            raise RunnerError(f"goal must be finite, got {goal!r}")
        if not (math.isfinite(duration) and duration > 0.0):
            raise RunnerError(f"duration must be positive and finite [s], got {duration!r}")
        if not (math.isfinite(t_goal) and 0.0 <= t_goal < duration):
            raise RunnerError(f"t_goal must lie in [0, duration) [s], got {t_goal!r}")
        return gx, gy, gyaw

    def run(self, goal: Sequence[float] = (1.0, 0.0, 0.0), duration: float = 5.0,
            t_goal: float = 0.0) -> RunLog:
        """Balance from rest, accept `goal` (X [m], Y [m], yaw [rad]) at `t_goal` [s], run
        `duration` [s] of simulated time. Deterministic for a given seed."""
        goal3 = self._check_goal(goal, float(duration), float(t_goal))
        p = self.params
        robot = p.robot
        N = LQR_DECIMATION
        ts = self.ts
        n_fast = round(duration / ts)
        k_goal = math.ceil(t_goal / self.lqr_dt - 1e-9) * N  # first LQR tick ≥ t_goal

        plant, sensors = make_sim(p, self.seed)
        est = make_state_estimator(p, self.estimation, self.lqr_dt)
        ref = self.outer.generator()
        lqr = self.outer.controller()
        pi_l = current_pi_for_robot(robot, self.pi_config, ts, self.pi)
        pi_r = current_pi_for_robot(robot, self.pi_config, ts, self.pi)

        # LQR-rate logs (flat, reshaped at the end) and 4 kHz logs
        L_t, L_state, L_est, L_ref, L_ff, L_sp = (array("d") for _ in range(6))
        F_im, F_it, F_ir, F_v = (array("d") for _ in range(4))
        sp_l = sp_r = 0.0  # setpoint in force (stamped ≤ t_{k−1}) [A]
        new_l = new_r = 0.0
        imu, encoders, currents = sensors.imu, sensors.encoders, sensors.currents
        step, pl_step, pr_step = plant.step, pi_l.step, pi_r.step
        s = tuple(float(v) for v in plant.state)  # s_k (step() returns s_{k+1})
        for k in range(n_fast):
            t_k = k * ts
            i_ml, i_mr = currents(plant)
            tick = k % N == 0
            if tick:
                gyro, accel = imu(plant)
                c_l, c_r = encoders(plant)
                e = est.update(gyro, accel, c_l, c_r)
                # the /odom round trip: orientation travels as a quaternion
                yaw, pitch = quaternion_to_yaw_pitch(*yaw_pitch_to_quaternion(e.yaw, e.pitch))
                X, Y, x_dot, pitch_rate, yaw_rate = e.X, e.Y, e.x_dot, e.pitch_rate, e.yaw_rate
                if k == k_goal:
                    ref.plan(t_k, (X, Y, yaw), goal3)
                sample = ref.sample(t_k)
                q = lqr_state(X, Y, yaw, x_dot, pitch, pitch_rate, yaw_rate, sample)
                q_ref, u_ff = sample.q_ref, sample.u_ff
                new_l, new_r = lqr.step(q, q_ref, u_ff)
                L_t.append(t_k)
                L_state.extend(s)
                L_est.extend((X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate))
                L_ref.extend(q_ref)
                L_ff.extend(u_ff)
                L_sp.append(new_l)
                L_sp.append(new_r)
            v_l = pl_step(sp_l, i_ml)
            v_r = pr_step(sp_r, i_mr)
            F_im.append(i_ml)
            F_im.append(i_mr)
            F_it.append(s[6])
            F_it.append(s[7])
            F_ir.append(sp_l)
            F_ir.append(sp_r)
            F_v.append(v_l)
            F_v.append(v_r)
            if tick:
                sp_l, sp_r = new_l, new_r  # acts from step k+1
            s = step(v_l, v_r)

        def mat(a: array, cols: int) -> np.ndarray:
            return np.frombuffer(a, dtype=float).reshape(-1, cols).copy()

        return RunLog(
            t=np.frombuffer(L_t, dtype=float).copy(),
            state=mat(L_state, 10), estimate=mat(L_est, 7), reference=mat(L_ref, 6),
            feedforward=mat(L_ff, 2), setpoints=mat(L_sp, 2),
            t_fast=np.arange(n_fast) * ts,
            current_meas=mat(F_im, 2), current_true=mat(F_it, 2), current_ref=mat(F_ir, 2),
            voltage=mat(F_v, 2),
            goal=goal3, t_goal=k_goal * ts,
            info={"pi": self.pi, "seed": self.seed, "K": self.design.K.tolist(),
                  "arrival_time": getattr(ref, "arrival_time", None)},
        )
