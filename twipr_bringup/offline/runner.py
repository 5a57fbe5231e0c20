"""The ROS-free closed loop: the graph's cores wired in the graph's order, in one loop.

`ClosedLoop` runs the cores the nodes run: `twipr_sim.stepper.PlantStepper` (the plant's
schedule: delay queue, pushes, reset, fall) around the plant and its sensors,
`twipr_estimation.estimator_core.EstimatorCore`, `twipr_control.outer_loop.OuterLoopCore`
(reference and LQR) and `twipr_control.current_loop.CurrentLoopCore` (both PIs, the
watchdog), in the timing/latency model of docs/architecture.md. Step k (t_k = k·Ts,
Ts = 0.25 ms, N = 10):

0. a reset requested for this step: the robot stands up at rest (`PlantStepper.reset`),
   and each core learns of it as its node does (`ScheduledResets`);
1. sample the INA219 currents of t_k; if k % N == 0 also the IMU and encoders of t_k;
2. k % N == 0: estimator update on the samples of t_k, then the estimate goes through
   the /odom message's quantities (X, Y, quaternion(yaw, pitch) → yaw, pitch, ẋ, θ̇, ψ̇);
3. k % N == 0: reference r(t_k) and LQR on that estimate → setpoints stamped t_k;
4. both PIs on the current sample of t_k and the newest setpoint stamped ≤ t_{k−1}
   (the one computed in 3 acts from step k+1); their voltages u_k are stamped t_k;
5. the plant integrates to s_{k+1} under the voltages in force: with the current loop's
   delay D = n + f (robot.current_loop_delay_samples, or each wheel's own derived from
   the driver's timing: `RobotParams.current_loop_delays`), u_{k−n} takes over at
   t_k + f·Ts and u_{k−n−1} holds until then (D = 0: u_k over [t_k, t_{k+1}); u_j = 0 for j < 0
   and for u_j stamped before a reset).

So the ROS graph in lockstep reproduces this trajectory, also past a fall and a reset.
No rclpy here (message quantities only, via twipr_msgs_py.convert's pure-math helpers).

Speed (docs/performance.md, docs/internals.md): steps 4-5 and the INA219 samples of a
tick's N steps run in one call of the compiled `twipr_sim.kernel.current_loop` (same
operations as the cores, same noise values, bit-identical RunLog; split at a reset);
steps 1-3 run on the nodes' own cores, whose arithmetic is compiled too (the IMU, the
estimator, the LQR: twipr_sim, twipr_estimation, twipr_control's kernels). In the common
case (the project's LQR following a plan, no reset, no push) whole runs of ticks go
through one call of `twipr_bringup.offline.fused` (the same texts, compiled together),
which hands a tick back to the cores here when it would do anything else (a goal, a
command, balance first, a fall). `compiled=False` runs the cores step by step, every
block as written. Many runs: `twipr_bringup.offline.batch.run_batch`.
"""

from __future__ import annotations

import copy
import math
from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from twipr_bringup.controller.contract import ControllerFactory, Estimate, OuterLoopController
from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.metrics import run_metrics
from twipr_bringup.offline.fused import LOG_WIDTH, FusedTicks
from twipr_control.current_loop import CurrentLoopCore, CurrentPiNodeParams, ScheduledResets
from twipr_control.current_pi import CurrentPiConfig, DiscretePI, current_pi_for_model
from twipr_control.lqr import make_outer_loop
from twipr_control.outer_loop import BalanceParams, OuterLoopCore
from twipr_control.pi_design import DESIGN_NAMES
from twipr_control.reference import RefSample
from twipr_control.velocity import CmdVelParams, check_command
from twipr_estimation.estimator_core import EstimatorCore
from twipr_estimation.odometry import EstimationParams, make_state_estimator
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.geometry import quaternion_to_yaw_pitch, yaw_pitch_to_quaternion
from twipr_msgs_py.params.file import read_params_file
from twipr_msgs_py.topics import LQR_DECIMATION, LQR_PERIOD_NS, PERIOD_NS
from twipr_sim.model import load_model
from twipr_sim.params import TwiprParams, params_from_mapping
from twipr_sim.plant import TwiprPlant, make_sim, push_messages
from twipr_sim.safety import SafetyParams
from twipr_sim.sensors import SensorSuite
from twipr_sim.stepper import PlantStepper

__all__ = ["ESTIMATE_NAMES", "ClosedLoop", "RunLog", "RunnerError"]

ESTIMATE_NAMES = ("X", "Y", "yaw", "pitch", "x_dot", "pitch_rate", "yaw_rate")
"""Columns of `RunLog.estimate`: what /odom carries [m, m, rad, rad, m/s, rad/s, rad/s]."""


class RunnerError(TwiprError, ValueError):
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
        """`run_metrics` on the true X, Y, yaw, pitch (what /ground_truth/odom carries),
        with the floor slope (pitch from gravity), plus `PLAN_KEYS`: rest_time_s, when the
        last plan's reference comes to rest at its goal, from t_goal [s]."""
        s = self.state
        m = run_metrics(self.t, s[:, 8], s[:, 9], s[:, 2], s[:, 1], self.goal, self.t_goal,
                        floor_slope=self.info.get("floor_slope", 0.0))
        arrival = self.info.get("arrival_time")
        m["rest_time_s"] = None if arrival is None else float(arrival) - self.t_goal
        return m


def _config_mapping(config: Mapping[str, Any] | None) -> dict[str, Any]:
    return dict(read_params_file(DEFAULT_PARAMS_FILE) if config is None else config)


class ClosedLoop:
    """The paper's control system around the nonlinear plant, without ROS.

    params: robot/sensor/sim parameters (None = the default params file's); pi: current
    PI design 'robust' | 'mo' | 'ga' (None = the file's current_pi.design); seed: master
    noise seed (None = params.seed); config: the nested params mapping for the other
    sections (model, estimation, current_pi, lqr, reference; None = the default file;
    the controllers are built from `model`, the plant from `params.robot`);
    compiled: run each LQR tick's 10 current-loop steps (INA219, PIs, plant) in one call
    of the numba kernel (twipr_sim.kernel.current_loop; default), or False: the plain
    per-step Python loop with the pure-Python plant, the reference. Both give the same
    RunLog bit for bit (`compiled_ticks`: the last run's LQR ticks in the compiled
    tick loop, twipr_bringup.offline.fused). controller: your own outer loop in the LQR's
    place, a factory
    `controller(model, dt)` of an object with the per-tick contract of
    `twipr_bringup.controller.contract` (None = the reference generator and the LQR).
    """

    def __init__(self, params: TwiprParams | None = None, pi: str | None = None,
                 seed: int | None = None, *, config: Mapping[str, Any] | None = None,
                 compiled: bool = True, controller: ControllerFactory | None = None) -> None:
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
        self.compiled = bool(compiled)
        self.controller = controller
        self.ts = params.sim.dt  # [s] current-loop period
        self.lqr_dt = self.ts * LQR_DECIMATION  # [s] LQR / IMU / encoder period
        self.estimation = EstimationParams.from_mapping(cfg.get("estimation"))
        # the controllers' side is built from the `model` section, never from `robot`
        self.model = load_model(cfg)
        make_state_estimator(params, self.estimation, self.lqr_dt, model=self.model)  # validates
        # the same factories the nodes call (twipr_control.lqr_node & co.)
        self.outer = make_outer_loop(self.model, cfg.get("lqr"), cfg.get("reference"))
        self.lqr_params, self.reference_params = self.outer.lqr, self.outer.reference
        self.A, self.B, self.design = self.outer.A, self.outer.B, self.outer.design
        self.balance = BalanceParams.from_mapping(cfg.get("balance"))
        self.cmd_vel = CmdVelParams.from_mapping(cfg.get("cmd_vel"))
        self.crash_angle = SafetyParams.from_mapping(cfg.get("safety")).crash_angle
        # the current-PI node's own (top-level) parameters as the file sets them: its
        # watchdog (stale_timeout, stale_ramp_rate)
        own = {s.name for s in CurrentPiNodeParams.specs()}
        self.current_loop = CurrentPiNodeParams.from_mapping(
            {k: v for k, v in cfg.items() if k in own})
        self.events: list[tuple[float, str]] = []  # of the last run
        # (model, pi_config, (Ts, design, d_l, d_r), the PI pair) designed last (_current_pis)
        self._pi_designs: tuple[Any, Any, tuple[float, str, float, float],
                                tuple[DiscretePI, ...]] | None = None
        self.compiled_ticks = 0  # LQR ticks of the last run in the compiled tick loop

    @classmethod
    def from_file(cls, path: str | Path | None = None, pi: str | None = None,
                  seed: int | None = None, *, compiled: bool = True) -> ClosedLoop:
        """Everything from one params YAML (None = twipr_bringup/config/twipr.yaml)."""
        cfg = read_params_file(DEFAULT_PARAMS_FILE if path is None else path)
        return cls(params_from_mapping(cfg), pi=pi, seed=seed, config=cfg, compiled=compiled)

    def reseeded(self, seed: int) -> ClosedLoop:
        """The same loop (params, design, gains: nothing is redone) with another seed."""
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise RunnerError(f"seed must be a non-negative integer, got {seed!r}")
        other = copy.copy(self)
        other.seed = seed
        return other

    def _current_pis(self, ts: float, d_l: float, d_r: float) -> tuple[DiscretePI, DiscretePI]:
        """Fresh PIs of both wheels, each for its driver's delay d [samples]: copies of
        the pair designed for these inputs once per loop (a PI's only state is its
        integral, 0 in a copy of one never stepped)."""
        inputs = (ts, self.pi, d_l, d_r)
        made = self._pi_designs
        if (made is None or made[0] is not self.model or made[1] is not self.pi_config
                or made[2] != inputs):
            pair = tuple(current_pi_for_model(self.model, self.pi_config, ts, self.pi,
                                              driver_delay=d) for d in (d_l, d_r))
            made = self._pi_designs = (self.model, self.pi_config, inputs, pair)
        return copy.copy(made[3][0]), copy.copy(made[3][1])

    def _make_sim(self) -> tuple[TwiprPlant, SensorSuite]:
        """The plant and its sensors for one run (a hook for other integrators)."""
        return make_sim(self.params, self.seed, compiled=self.compiled)

    def _check_commands(self, velocity: Sequence[Sequence[float]]
                        ) -> list[tuple[float, tuple[float, float]]]:
        """Velocity commands ((t [s], v [m/s], ω [rad/s]), ...) checked at the door the
        LQR node checks /cmd_vel at (finite, within cmd_vel.reject_*), sorted by t."""
        out = []
        for item in velocity:
            try:
                tc, v, w = (float(x) for x in item)
            except (TypeError, ValueError) as exc:
                raise RunnerError(f"a velocity command is (t [s], v [m/s], w [rad/s]), got "
                                  f"{item!r}") from exc
            try:
                check_command(v, w, self.cmd_vel)
            except ValueError as exc:
                raise RunnerError(f"velocity command at t = {tc}: {exc}") from None
            if not (math.isfinite(tc) and tc >= 0.0):
                raise RunnerError(f"a velocity command's time must be >= 0 [s], got {tc!r}")
            out.append((tc, (v, w)))
        return sorted(out, key=lambda c: c[0])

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

    def run(self, goal: Sequence[float] | None = (1.0, 0.0, 0.0), duration: float = 5.0,
            t_goal: float = 0.0, *,
            goals: Sequence[tuple[float, Sequence[float]]] | None = None,
            pushes: Sequence[Sequence[float]] = (),
            velocity: Sequence[Sequence[float]] = (),
            resets: Sequence[float] = ()) -> RunLog:
        """Balance from rest, accept `goal` (X [m], Y [m], yaw [rad]) at `t_goal` [s], run
        `duration` [s] of simulated time. Deterministic for a given seed.

        goals: several goals instead of goal/t_goal, ((t [s], (X, Y, yaw)), ...); each is
        taken at the first LQR tick ≥ its t, as the LQR node takes a new /goal_pose (a
        goal mid-motion brakes to rest first). The RunLog's goal is the last one, its
        t_goal the first one's tick (so `metrics()` times the whole sequence).

        pushes: ((t [s], force [N], duration [s]), ...): a force on the body along its
        heading at its centre of mass during the plant steps whose start time lies in
        [t, t + duration) (`twipr_sim.plant.force_per_step`, as the plant node applies
        /disturbance); they must not overlap.

        velocity: ((t [s], v [m/s], ω [rad/s]), ...): velocity commands, each taken at the
        first LQR tick ≥ its t as the LQR node takes a /cmd_vel (TwistStamped) stamped t;
        goal=None with no goals: velocity commands only (the log's goal is the origin).

        resets: times t [s] of /twipr/reset requests; each is applied at the first step
        boundary t_r >= t as the plant node applies one (the robot stands up at rest,
        pushes and voltages from before t_r are void), and every core takes it as its
        node does: the PIs at the sample of t_r, the estimator and the outer loop at the
        first LQR tick at or after it (a goal of that tick is taken after the reset).
        """
        if goals:
            sched = [(float(tg), self._check_goal(g, float(duration), float(tg)))
                     for tg, g in sorted(goals, key=lambda item: float(item[0]))]
        elif goal is not None:
            sched = [(float(t_goal), self._check_goal(goal, float(duration), float(t_goal)))]
        else:
            self._check_goal((0.0, 0.0, 0.0), float(duration), 0.0)
            sched = []
        goal3 = sched[-1][1] if sched else (0.0, 0.0, 0.0)
        commands = self._check_commands(velocity)
        p = self.params
        robot = p.robot
        N = LQR_DECIMATION
        ts = self.ts
        n_fast = round(duration / ts)
        try:
            msgs = push_messages(pushes)  # the /disturbance messages that carry them
        except ValueError as exc:
            raise RunnerError(str(exc)) from None
        reset_steps = self._check_resets(resets, n_fast)
        # first LQR tick ≥ each goal's time -> that goal
        plans = {math.ceil(tg / self.lqr_dt - 1e-9) * N: g for tg, g in sched}
        k_goal = min(plans) if plans else 0
        cmds = {math.ceil(tc / self.lqr_dt - 1e-9) * N: vw for tc, vw in commands}

        plant, sensors = self._make_sim()
        # the cores the nodes run, each with its own view of the resets (a node applies
        # one to its first input stamped at or after it)
        stepper = PlantStepper(plant, sensors, self.crash_angle)
        for stamp, force in msgs:  # sent before sim time starts, as the tests do
            stepper.offer_push(stamp, force)
        est_resets, lqr_resets, pi_resets = (ScheduledResets() for _ in range(3))
        est = EstimatorCore(lambda: make_state_estimator(p, self.estimation, self.lqr_dt,
                                                         model=self.model,
                                                         compiled=self.compiled), est_resets)
        core = OuterLoopCore(self.outer, self.crash_angle, self.balance, self.lqr_dt,
                             self.cmd_vel, compiled=self.compiled)
        ref = core.generator
        # each wheel's PI for the driver's own delay of that wheel (model: -1)
        d_l, d_r = robot.current_loop_delays  # [samples]
        pis = self._current_pis(ts, d_l, d_r)
        pi_core = CurrentLoopCore(pis, self.current_loop.watchdog(), True, pi_resets)

        def reset() -> None:
            """At the boundary t_k: the plant stands up; every node learns of it."""
            t_r = stepper.reset()
            for hook in (est_resets, lqr_resets, pi_resets):
                hook.announce(t_r)
            events.append((t_r * 1e-9, "reset"))

        # the LQR-rate log: one row per tick, flat (twipr_bringup.offline.fused.LOG_WIDTH
        # columns: t, state 10, estimate 7, reference 6, feedforward 2, setpoints 2)
        rows = array("d")
        imu, encoders = sensors.imu, sensors.encoders
        tick, est_update = core.tick, est.update
        events = self.events = []  # (t [s], what) of the outer loop: stops, resumes, a fall
        user = None if self.controller is None else self.controller(self.model, self.lqr_dt)

        def lqr_tick(k: int, s: tuple[float, ...]) -> tuple[float, float]:
            """Steps 1-3 at t_k (k % N == 0): IMU, encoders, estimator, /odom round trip,
            reference and LQR; returns the setpoints that act from step k+1."""
            t_k = k * ts
            t_ns = k * PERIOD_NS
            gyro, accel = imu(plant)
            c_l, c_r = encoders(plant)
            X, Y, yaw_e, e = est_update(t_ns, gyro, accel, c_l, c_r)
            # the /odom round trip: orientation travels as a quaternion
            yaw, pitch = quaternion_to_yaw_pitch(*yaw_pitch_to_quaternion(yaw_e, e.pitch))
            x_dot, pitch_rate, yaw_rate = e.x_dot, e.pitch_rate, e.yaw_rate
            g = plans.get(k)
            rearm = t_ns >= lqr_resets.pending_ns
            if rearm:  # the first estimate at or after a reset (twipr_control.lqr_node)
                lqr_resets.apply()
            if user is not None:
                est_k = Estimate(X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate)
                return user_tick(user, k, s, est_k, g, rearm)
            if rearm:  # goal cleared, hold where the robot stands, armed
                core.take_goal(None)
                core.hold(t_k, (X, Y, yaw))
            if g is not None:
                core.take_goal(g)
            c = cmds.get(k)
            if c is not None:
                core.take_velocity(*c)
            new_l, new_r, ev = tick(t_k, X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate)
            if ev.retimed or ev.resumed or ev.fell is not None:
                events.append((t_k, ev.retimed or ("resumed" if ev.resumed else "fallen")))
            if ev.clipped:
                events.append((t_k, f"cmd_vel clipped: {ev.clipped}"))
            if ev.timed_out:
                events.append((t_k, "cmd_vel timeout: stopping"))
            if ev.mode:
                events.append((t_k, f"mode {ev.mode}"))
            if core.armed:
                sample = core.sample
                assert sample is not None  # every armed tick sets it
            else:
                sample = _DISARMED
            q_ref, u_ff = sample.q_ref, sample.u_ff
            rows.append(t_k)
            rows.extend(s[:10])
            rows.extend((X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate))
            rows.extend(q_ref)
            rows.extend(u_ff)
            rows.append(new_l)
            rows.append(new_r)
            return new_l, new_r

        armed = [True]  # your controller commands the motors (False: fallen, until a reset)

        def user_tick(user: OuterLoopController, k: int, s: tuple[float, ...], est: Estimate,
                      g: tuple[float, float, float] | None, rearm: bool) -> tuple[float, float]:
            """Step 3 by your own controller (the per-tick contract), with what the graph's
            host node (twipr_bringup.controller.host_node) adds: reset at the first tick
            and at a reset (re-armed), disarmed past the crash angle (NaN: no command, goals
            dropped) until a reset. No reference logged."""
            t_k = k * ts
            pose = (est.X, est.Y, est.yaw)
            if k == 0 or rearm:
                armed[0] = armed[0] or rearm
                user.reset(t_k, pose)
            if armed[0] and abs(est.pitch) > self.crash_angle:
                armed[0] = False
                events.append((t_k, "fallen"))
            if armed[0]:
                if g is not None:
                    user.goal(t_k, pose, g)
                new_l, new_r = (float(v) for v in user.step(t_k, est))
            else:
                new_l = new_r = math.nan
            no_command = math.isnan(new_l) and math.isnan(new_r)  # 0 V, as in the graph
            if not (no_command or (math.isfinite(new_l) and math.isfinite(new_r))):
                raise RunnerError(f"the controller returned setpoints {new_l!r}, {new_r!r} at "
                                  f"t = {t_k:.4f} s (finite currents, or NaN on both wheels "
                                  "for no command)")
            rows.append(t_k)
            rows.extend(s[:10])
            rows.extend(est)
            rows.extend((math.nan,) * 8)  # no reference, no feedforward
            rows.extend((new_l, new_r))
            return new_l, new_r

        # the compiled loop has no watchdog: a stale_timeout below the LQR period (the
        # only way lockstep setpoints go stale) runs the per-step loop of the cores
        fused = self.compiled and pi_core.watchdog.timeout_ns >= LQR_PERIOD_NS
        ticks = None
        if fused:
            if FusedTicks.applies(self, user, reset_steps, msgs):

                def log_rows(block: np.ndarray) -> None:
                    """The compiled ticks' rows (LOG_WIDTH columns, C-contiguous)."""
                    rows.frombytes(block.tobytes())

                ticks = FusedTicks(stepper, est, core, n_fast, ts, log_rows)
            fast = self._fused_loop(stepper, pi_core, lqr_tick, n_fast, reset_steps, reset,
                                    ticks, sorted({*plans, *cmds}))
        else:
            fast = self._reference_loop(stepper, pi_core, lqr_tick, n_fast, reset_steps,
                                        reset)

        self.compiled_ticks = 0 if ticks is None else ticks.ticks_run

        ticks_log = np.frombuffer(rows, dtype=float).reshape(-1, LOG_WIDTH)

        def part(a: int, b: int) -> np.ndarray:
            return ticks_log[:, a:b].copy()

        return RunLog(
            t=ticks_log[:, 0].copy(), state=part(1, 11), estimate=part(11, 18),
            reference=part(18, 24), feedforward=part(24, 26), setpoints=part(26, 28),
            t_fast=np.arange(n_fast) * ts,
            current_meas=fast[0], current_true=fast[1], current_ref=fast[2], voltage=fast[3],
            goal=goal3, t_goal=k_goal * ts,
            info={"pi": self.pi, "seed": self.seed, "K": self.design.K.tolist(),
                  "arrival_time": getattr(ref, "arrival_time", None),
                  "events": list(events),
                  "resets": [k * ts for k in sorted(reset_steps)],
                  "K_i": np.asarray(self.design.K_i).tolist(), "floor_slope": robot.floor_slope},
        )

    @staticmethod
    def _check_resets(resets: Sequence[float], n_fast: int) -> set[int]:
        """Reset times [s] -> the steps they are applied at (the first step boundary at
        or after each, as the plant node applies /twipr/reset); within the run, > 0."""
        steps = set()
        for t in resets:
            try:
                t = float(t)
            except (TypeError, ValueError):
                raise RunnerError(f"a reset time is a number [s], got {t!r}") from None
            k = math.ceil(t * 1e9 / PERIOD_NS - 1e-6) if math.isfinite(t) else -1
            if not 0 < k < n_fast:
                raise RunnerError(f"reset at t = {t!r} s: must lie in (0, duration) [s]")
            steps.add(k)
        return steps

    @staticmethod
    def _fused_loop(stepper: PlantStepper, pi_core: CurrentLoopCore, lqr_tick: _Tick,
                    n_fast: int, reset_steps: set[int], reset: Callable[[], None],
                    ticks: FusedTicks | None = None, stops: Sequence[int] = ()
                    ) -> np.ndarray:
        """The compiled path: twipr_sim.kernel.current_loop runs each LQR tick's N steps
        4-5 (INA219 samples, both PIs, plant) in one call, split at a reset. Returns the
        4 kHz log (4, n_fast, 2): measured, true, setpoint, voltage (L, R each).

        ticks: the common case's ticks run whole in one compiled call
        (twipr_bringup.offline.fused) from each tick where `ticks.ready()` up to the next
        of `stops` (the ticks where a goal or a command is taken) or to a tick the cores
        must run here."""
        from twipr_sim.kernel import LOG_GROUPS, current_loop

        plant, sensors = stepper.plant, stepper.sensors
        pi_l, pi_r = pi_core.pis
        N = LQR_DECIMATION
        log = np.empty((LOG_GROUPS, n_fast, 2))
        forces = np.zeros(n_fast)  # [N] the push during each step (from the stepper)
        il, ir = sensors.ina_left, sensors.ina_right
        noise_l, noise_r = il.noise(n_fast), ir.noise(n_fast)  # as Ina219.sample draws
        ina = np.array([il.std, il.range, il.lsb, ir.std, ir.range, ir.lsb], dtype=float)
        pi = np.array([*pi_l.kernel_gains(), *pi_r.kernel_gains(), pi_l.integral,
                       pi_r.integral], dtype=float)
        c, sloped, lawson, nsub = plant.kernel_config()
        s = plant.kernel_state
        nd = plant.delay_steps  # whole samples of the current loop's delay
        ring = np.zeros((max(nd, 1), 2))  # PI voltages not yet in force (u_j at j % nd)
        vin = np.array(plant.v_applied, dtype=float)  # voltages in force [V]
        sp_l = sp_r = 0.0  # setpoint in force (stamped ≤ t_{k−1}) [A]

        def segment(k: int, n: int, s: tuple[float, ...], sp: tuple[float, float],
                    new: tuple[float, float]) -> tuple[float, ...]:
            s, done = current_loop(s, c, sloped, lawson, nsub, pi, ina, noise_l, noise_r,
                                   sp[0], sp[1], new[0], new[1], k, n, log, nd, ring, vin,
                                   forces)
            plant.advance(s, done)
            stepper.advanced(done)
            if done < n:  # what Ina219.sample raises on a NaN current (round(nan))
                raise ValueError("cannot convert float NaN to integer")
            if forces[k + n - 1] != forces[k]:
                plant.force = forces[k + n - 1]  # the push in force at the segment's end
            return s

        def reset_here(s: tuple[float, ...]) -> tuple[float, ...]:
            """A reset at this boundary: what the PI node and the plant void, here."""
            plant.advance(s, 0, (float(vin[0]), float(vin[1])))
            reset()
            pi[8] = pi[9] = 0.0  # the PIs' integrals, cleared
            ring[:] = 0.0
            vin[:] = 0.0  # stand_up: no voltage in force
            return plant.kernel_state

        arrays = SimpleNamespace(c=c, sloped=sloped, lawson=lawson, nsub=nsub, pi=pi, ina=ina,
                                 noise_l=noise_l, noise_r=noise_r, log=log, nd=nd, ring=ring,
                                 vin=vin, forces=forces)
        special = set(stops)
        k = 0
        while k < n_fast:
            if ticks is not None and k not in special and ticks.ready():
                k_stop = min(next((j for j in stops if j > k), n_fast), n_fast)
                k_next, s, (sp_l, sp_r) = ticks.run(k, k_stop, s, (sp_l, sp_r), arrays)
                if k_next > k:
                    k = k_next
                    continue
            n = min(N, n_fast - k)
            if k in reset_steps:
                s = reset_here(s)
                sp_l = sp_r = 0.0  # setpoints from before the reset: void (0 A)
            # a reset inside the tick splits it (the PI node voids the tick's setpoints)
            r = k + n if not reset_steps else next(
                (j for j in range(k + 1, k + n) if j in reset_steps), k + n)
            if stepper.pushes or plant.force:  # else: no push, forces stay 0
                forces[k:r] = stepper.push_forces(r - k)
                plant.force = forces[k]  # the IMU sample of t_k feels the push of step k
            new_l, new_r = lqr_tick(k, s)
            s = segment(k, r - k, s, (sp_l, sp_r), (new_l, new_r))
            sp_l, sp_r = new_l, new_r  # act from step k+1 (the kernel switched already)
            if r < k + n:
                s = reset_here(s)
                forces[r:k + n] = stepper.push_forces(k + n - r)
                s = segment(r, k + n - r, s, (0.0, 0.0), (0.0, 0.0))
                sp_l = sp_r = 0.0  # the tick's setpoints were stamped before the reset
            k += N
        if n_fast:
            plant.advance(s, 0, (float(vin[0]), float(vin[1])))
        pi_l.reset(float(pi[8]))
        pi_r.reset(float(pi[9]))
        return log

    @staticmethod
    def _reference_loop(stepper: PlantStepper, pi_core: CurrentLoopCore, lqr_tick: _Tick,
                        n_fast: int, reset_steps: set[int], reset: Callable[[], None]
                        ) -> np.ndarray:
        """The per-step loop over the nodes' cores (compiled=False): the reference of the
        fused one, step by step in the order of the module docstring."""
        plant = stepper.plant
        N = LQR_DECIMATION
        F_im, F_it, F_ir, F_v = (array("d") for _ in range(4))
        currents = stepper.sensors.currents
        offer_sample, offer_setpoint, compute = (pi_core.offer_sample, pi_core.offer_setpoint,
                                                 pi_core.compute)
        s = tuple(float(v) for v in plant.state)  # s_k
        for k in range(n_fast):
            if k in reset_steps:
                reset()
                s = tuple(float(v) for v in plant.state)
            stepper.apply_pushes()  # the push of step k (felt by the IMU at t_k)
            t_ns = k * PERIOD_NS
            i_ml, i_mr = currents(plant)
            offer_sample(t_ns, (i_ml, i_mr))
            if k % N == 0:  # the setpoints stamped t_k act from step k+1
                offer_setpoint(t_ns, lqr_tick(k, s))
            out = compute()
            if out is None:  # lockstep never waits here: the setpoint named was offered
                raise RunnerError(f"no setpoint in force for the sample of step {k}")
            _, v_l, v_r = out
            sp_l, sp_r = pi_core.sp
            F_im.append(i_ml)
            F_im.append(i_mr)
            F_it.append(s[6])
            F_it.append(s[7])
            F_ir.append(sp_l)
            F_ir.append(sp_r)
            F_v.append(v_l)
            F_v.append(v_r)
            stepper.offer_voltages(t_ns, (v_l, v_r))
            stepper.inputs_in()  # u_{k−n} takes over in this step (queued n steps ago)
            stepper.advance(*stepper.take())
            s = tuple(float(v) for v in plant.state)
        return np.stack([np.frombuffer(a, dtype=float).reshape(-1, 2)
                         for a in (F_im, F_it, F_ir, F_v)])


_Tick = Callable[[int, tuple[float, ...]], tuple[float, float]]

_NAN = math.nan
_DISARMED = RefSample(0.0, (_NAN,) * 6, (_NAN, _NAN), (_NAN,) * 3, "disarmed")
"""What the reference log holds while the loop is disarmed (NaN: no command)."""
