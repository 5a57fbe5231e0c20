"""Plant node: the simulated robot, its sensors and the simulated time.

Integrates `twipr_sim.plant.TwiprPlant` one Ts = 0.25 ms step at a time under the two
motor voltages (/motors/voltages, both wheels, zero-order hold), samples
`twipr_sim.sensors.SensorSuite` and publishes, stamped t_k = k·250000 ns (integers, no
float accumulation):

- every step: /motors/currents (INA219 samples of both motors, `effort` [A]);
- every 10th step (400 Hz): /imu/data_raw (MPU6050), /joint_states (encoder angle
  counts·2π/N_c [rad] and its difference quotient [rad/s]), /ground_truth/odom, /clock.

The current loop's delay (robot.current_loop_delay_samples = n + f, docs/current_loop.md):
the voltages computed from the sample of t_j take over at t_j + (n + f)·Ts, so step k
needs the voltages stamped t_{k−n} (none for k < n: 0 V), which take over at f·Ts into
the step, the ones in force before holding until then (the plant's two ZOH segments).
Voltages that arrive before they are needed wait in a queue. With n >= 1 the plant
needs nothing computed from the sample it has just published, so it steps while the
current PI answers: the graph pipelines (in lockstep and realtime the sample after an
LQR tick's first PI step waits for that step's answer, `_gate_open`).

Time (parameter clock_mode, docs/nodes.md):

- lockstep (default): step k → k+1 happens only when the voltages stamped t_{k−n} have
  arrived, so a run is deterministic and as fast as the graph allows. Sim time starts
  when every name in expected_nodes has said ready on /twipr/ready (and, with
  wait_for_goal, once /plan shows the LQR accepted the first goal). If no voltage comes
  for stall_timeout [s] (a message lost while endpoints were still matching), the
  step's messages are sent again; every node answers a repeated stamp with its
  previous answer, so this changes nothing but liveness.
- realtime: paced lockstep. Every step waits for its inputs exactly as in lockstep (same
  seed, same trajectory), and in addition never happens before its wall time
  (k+1)·Ts / real_time_factor after the start. A graph too slow for that pace falls
  behind the wall (sim time slows down; the robot does not fall); a lag of more than
  max_lag [s] of sim time is forgiven, so a graph that speeds up again does not sprint.
  The achieved factor is logged every 5 s of wall time.
- freerun: the deadline mode, for studying jitter. Step k → k+1 happens at its wall time
  whether its voltages arrived or not; a late voltage is held (as a motor driver holds
  its PWM: the newest one stamped <= t_{k−n}) and counted, and one older than
  voltage_timeout [s] of sim time (against t_{k−n}) counts as 0 V (a free motor). The
  plant never steps twice on the same stale inputs in a row; more than max_lag [s]
  behind the schedule it drops the backlog and says so. It can fall when the host
  cannot hold the rates.

duration [s] > 0 ends the run (shuts the context down, exit 0) at that sim time.

Pushes (/disturbance, geometry_msgs/WrenchStamped): force.x [N] along the body's heading
at its centre of mass, held from header.stamp until the next message's stamp. Checked at
the door (finite, only force.x non-zero, |force.x| <= max_disturbance_force, frame empty
or base_link, 0 <= stamp <= sim time + max_disturbance_lead); a rejected one is counted
and reported. A message acts from the first step k with t_k >= its stamp (the same rule
as the ROS-free runner's pushes, `twipr_sim.plant.force_per_step`); one stamped in the
past acts from the next step; one stamped before the message already in force is
superseded and ignored. Every verdict goes out on /diagnostics at once
(`twipr_plant: disturbance`, the stamp and force echoed), which is how twipr-push knows
its messages arrived.

Reset (std_srvs/Trigger on /twipr/reset): scheduled at the next step boundary t_r; there
the robot stands up at rest where it lies (`TwiprPlant.stand_up`), the push and every
voltage computed before t_r are dropped (steps that would need one run on 0 V, as at the
start), /twipr/reset_event (std_msgs/Header stamped t_r, frame odom, latched) goes out,
and in lockstep and realtime the plant waits, before it publishes the samples of t_r,
until every expected node has acknowledged on /twipr/reset_ack (at most
reset_ack_timeout [s] of wall time; then it reports the silent ones, WARN, and steps on).
freerun steps on at once.

Fall state (`twipr_plant: fall` on /diagnostics): ERROR "fallen" while the true pitch from
gravity exceeds safety.crash_angle, OK otherwise (published at once when it changes).

The per-step schedule (the delay queue, the freerun hold, the push queue, the reset's
bookkeeping, the fall) is `twipr_sim.stepper.PlantStepper`, the ROS-free runner's own
core; this node adds the I/O: decoding and the door, the clock modes' timers and pacing,
the lockstep gate and re-sends, the recorder's back-pressure, the reset handshake, the
sensor messages.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from math import isfinite
from typing import Any

from std_srvs.srv import Trigger

from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, JointStateReader
from twipr_msgs_py.health import ERROR, OK, WARN, Status
from twipr_msgs_py.node import (
    IMU_RAW_FIELDS,
    ODOM_FIELDS,
    PERIOD_NS,
    SHUTDOWN_ACK_TIMEOUT,
    GraphNode,
    MissCounter,
    ReadyGate,
    declare_sections,
    run_node,
    steady_timer,
)
from twipr_msgs_py.topics import (
    CLOCK,
    DISTURBANCE,
    GROUND_TRUTH,
    IMU_RAW,
    JOINT_STATES,
    LQR_DECIMATION,
    LQR_PERIOD,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    PI_PERIOD,
    PLAN,
    PLANT,
    READY,
    RECORDER_PROGRESS,
    RESET_ACK,
    RESET_EVENT,
    RESET_SERVICE,
    split_run,
)
from twipr_sim.params import SECTIONS, params_from_mapping
from twipr_sim.plant import make_sim
from twipr_sim.safety import SafetyParams
from twipr_sim.stepper import PlantNodeParams, PlantStepper

# freerun: how long [steps of wall time, 4 = 1 ms at x1] a due step waits for its voltages
FREERUN_GRACE_STEPS = 4
PACE_REPORT_PERIOD = 5.0  # [s] of wall time between real-time-factor log lines
DISTURBANCE_FRAMES = ("", "base_link")  # frames a /disturbance may be given in


def disturbance_values(stamp_ns: int, force_x: float) -> dict[str, str]:
    """The values of `twipr_plant: disturbance` that echo one /disturbance message (its
    stamp [ns] and force.x [N], exactly), so a sender can find the verdict on its own."""
    return {"stamp [ns]": str(int(stamp_ns)), "force.x [N]": repr(float(force_x))}





class PlantNode(GraphNode):
    """The simulated TWIPR: owns sim time, publishes sensors, integrates on voltages."""

    SIM_TIME = False  # the plant publishes /clock
    PUBLISHES_RUN_CONFIG = True  # the host with the plant decides clock, design, seed

    def __init__(self, node_name: str = PLANT, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)
        values = declare_sections(self, [*SECTIONS, PlantNodeParams, SafetyParams])
        self.params = params_from_mapping(values)
        self.safety = SafetyParams.from_mapping(values.get("safety"))
        self.clock_mode: str = values["clock_mode"]
        # lockstep and realtime wait for each step's inputs; freerun keeps the wall schedule
        self.lockstep = self.clock_mode != "freerun"
        self.paced = self.clock_mode != "lockstep"
        self.max_lag: float = values["max_lag"]
        self.voltage_timeout_ns = round(values["voltage_timeout"] * 1e9)
        self.wait_for_goal: bool = values["wait_for_goal"]
        self.expected = set(values["expected_nodes"])
        self.real_time_factor: float = values["real_time_factor"]
        self.end_step = round(values["duration"] / PI_PERIOD) if values["duration"] else -1
        self.stall_timeout: float = values["stall_timeout"]
        self._recorder_lag_ns = round(values["recorder_lag"] * 1e9)
        self._recorder_ns = -1  # sim time up to which the recorder has everything [ns]
        self.max_disturbance_force: float = values["max_disturbance_force"]
        self._disturbance_lead_ns = round(values["max_disturbance_lead"] * 1e9)
        self.reset_ack_timeout: float = values["reset_ack_timeout"]

        self.plant, self.sensors = make_sim(self.params)  # as the offline runner does
        # the per-step schedule (delay queue, pushes, reset, fall): the runner's own core
        self.stepper = PlantStepper(self.plant, self.sensors, self.safety.crash_angle)
        self._rad_per_count = 2.0 * math.pi / self.params.sensors.encoder_counts_per_rev

        # pre-serialized messages, patched per step
        self._currents_msg = CdrTemplate(convert.joint_state(0, convert.WHEEL_JOINTS,
                                                      effort=[0.0, 0.0]),
                                  ["effort[0]", "effort[1]"])
        self._joints_msg = CdrTemplate(
            convert.joint_state(0, convert.WHEEL_JOINTS, position=[0.0, 0.0],
                                velocity=[0.0, 0.0]),
            ["position[0]", "position[1]", "velocity[0]", "velocity[1]"])
        self._imu_t = CdrTemplate(convert.imu(0, (0, 0, 0), (0, 0, 0)), IMU_RAW_FIELDS)
        self._ground_truth_msg = CdrTemplate(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0,
                                                  child_frame_id="base_link"), ODOM_FIELDS)
        self._clock_t = CdrTemplate(CLOCK.msg_class(), [], stamp="clock")
        # the run's current PI tags its voltages with the run id (header.frame_id): only
        # those command the motors (`twipr_msgs_py.node.commander`)
        self._voltage_reader = self.tagged(
            convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0]), JointStateReader)
        self._voltage_gate = self.commands.gate(MOTOR_VOLTAGES.name)

        self.pub_cur = self.create_publisher(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name,
                                             MOTOR_CURRENTS.qos())
        self._publish_cur = self.pub_cur.publish  # bound once: every step publishes
        self.pub_imu = self.create_publisher(IMU_RAW.msg_class, IMU_RAW.name, IMU_RAW.qos())
        self.pub_enc = self.create_publisher(JOINT_STATES.msg_class, JOINT_STATES.name,
                                             JOINT_STATES.qos())
        self.pub_gt = self.create_publisher(GROUND_TRUTH.msg_class, GROUND_TRUTH.name,
                                            GROUND_TRUTH.qos())
        self.pub_clock = self.create_publisher(CLOCK.msg_class, CLOCK.name, CLOCK.qos())
        self.sub_voltages = self.create_subscription(
            MOTOR_VOLTAGES.msg_class, MOTOR_VOLTAGES.name, self._on_voltages,
            MOTOR_VOLTAGES.qos(), raw=True)
        self.sub_ready = self.create_subscription(READY.msg_class, READY.name, self._on_ready,
                                                  READY.qos())
        self.sub_plan = self.create_subscription(PLAN.msg_class, PLAN.name, self._on_plan,
                                                 PLAN.qos())
        if self._recorder_lag_ns:
            self.sub_progress = self.create_subscription(
                RECORDER_PROGRESS.msg_class, RECORDER_PROGRESS.name, self._on_recorder,
                RECORDER_PROGRESS.qos())
        self.sub_disturbance = self.create_subscription(
            DISTURBANCE.msg_class, DISTURBANCE.name, self._on_disturbance, DISTURBANCE.qos())
        self.sub_reset_ack = self.create_subscription(
            RESET_ACK.msg_class, RESET_ACK.name, self._on_reset_ack, RESET_ACK.qos())
        self._ack_gate = self.commands.gate(RESET_ACK.name)  # untagged: the recorder's
        self.pub_reset = self.create_publisher(RESET_EVENT.msg_class, RESET_EVENT.name,
                                               RESET_EVENT.qos())
        self.reset_service = self.create_service(Trigger, RESET_SERVICE,
                                                 self._on_reset_request)

        self.running = False
        self.finished = False
        self.ready_nodes: set[str] = set()
        self.plan_seen = False
        # step k takes the voltages stamped t_{k−n} (n whole samples of the current
        # loop's delay; the plant switches to them at f·Ts into the step)
        self.delay_steps = self.stepper.delay_steps
        # `_gate_open` is always True unless a pipelined plant runs lockstep or realtime
        self._gate_always = not self.lockstep or not self.delay_steps
        # for re-sends: the current samples of steps k−n … k (the oldest of them is the
        # one whose answer step k waits for), and the IMU/encoder samples of the last LQR
        # tick (a lost one of those stalls the chain until step k's setpoint)
        self._recent_cur: deque[bytes] = deque(maxlen=self.delay_steps + 1)
        self._deferred = False  # the sample of step k waits for the PI (`_gate_open`)
        self._tick_msgs: list[tuple[Any, bytes]] = []
        self._progress_k = -1
        self.resends = 0
        self.misses = MissCounter(self, "steps whose voltage command was not there in time",
                                  enabled=not self.lockstep)
        self.dropped_steps = 0  # freerun: steps skipped to catch up with the schedule
        self.lag_forgiven = 0.0  # realtime: sim time [s] the wall schedule was moved on by
        self.pub_clock.publish(self._clock_t.pack(0))
        self.ready_gate = ReadyGate(self, [self.pub_cur, self.pub_imu, self.pub_enc],
                                    [self.sub_voltages], on_ready=self._maybe_start)
        self._wait_log = steady_timer(self, 5.0, self._log_waiting)
        self._stall_timer = steady_timer(self, self.stall_timeout, self._check_stall) \
            if self.lockstep else None
        self._pace_timer: Any = None
        self._pace_report: Any = None
        self._disturbance_status = Status("disturbance", OK, "no push yet")
        # reset: requested (applied at the next step boundary), nodes whose ack is missing
        self._reset_pending = False
        self._reset_waiting: set[str] = set()
        self._reset_hold = False  # the samples of the reset's step wait for the acks
        self._reset_timer: Any = None
        self._reset_status = Status("reset", OK, "no reset yet")
        self._fallen = False
        self._recorder_mark = (-2, 0)  # (recorder's stamp, checks without progress)
        for provider in (self._fall_status, lambda: self._disturbance_status,
                         lambda: self._reset_status):
            self.health.add(provider)
        self._wall0 = 0.0  # wall time [s] (steady) at which sim time t_0 = 0 was due
        self._start_wall: float | None = None  # wall time [s] (steady) sim time started
        self._report_mark = (0.0, 0)  # (wall [s], step) of the last pace report

    @property
    def k(self) -> int:
        """Current step: the plant state is s_k, t_k = k·Ts (the stepper's)."""
        return self.stepper.k

    @property
    def resets(self) -> int:
        """Resets applied so far."""
        return self.stepper.resets

    @property
    def pushes_applied(self) -> int:
        """/disturbance messages that came into force so far."""
        return self.stepper.pushes_applied

    # --- start ------------------------------------------------------------------------
    def _on_ready(self, msg: Any) -> None:
        name, run = split_run(msg.data)
        if run and run != self.run_id:
            return  # another graph's node (a latched announcement): not ours
        self.ready_nodes.add(name)
        self._maybe_start()

    def _on_plan(self, msg: Any) -> None:
        self.plan_seen = True
        self._maybe_start()

    def sim_time(self) -> float:
        """Sim time t_k = k·Ts [s] (the plant owns it; its ROS clock is the wall)."""
        return getattr(self, "k", 0) * PI_PERIOD

    def waiting_for(self) -> list[str]:
        """What keeps sim time from starting (empty once running)."""
        if self.running or self.finished:
            return []
        out = sorted(self.expected - self.ready_nodes)
        if not self.ready_gate.ready:
            out += [f"topic {t}" for t in self.ready_gate.missing()]
        if self.wait_for_goal and not self.plan_seen:
            out.append("first goal (/plan)")
        return out

    def _log_waiting(self) -> None:
        if self.running or self.finished:
            self._wait_log.cancel()
            return
        self.get_logger().info(f"sim time waits for: {', '.join(self.waiting_for())}")

    def _maybe_start(self) -> None:
        if self.running or self.finished or self.waiting_for():
            return
        self.running = True
        self._wait_log.cancel()
        mode = self.clock_mode
        if self.paced:
            mode += f" x{self.real_time_factor:g}"
        d_l, d_r = self.plant.delays
        delay = f"{d_l:g}" if d_l == d_r else f"{d_l:g} (left), {d_r:g} (right)"
        self.get_logger().info(
            f"sim time starts ({mode}; current-loop delay {delay} samples"
            f"{', pipelined' if self.delay_steps else ''})")
        self._start_wall = time.monotonic()
        if self.paced:
            self._wall0 = self._start_wall
            self._report_mark = (self._wall0, 0)
            period = max(PI_PERIOD / self.real_time_factor, 1e-4)
            self._pace_timer = steady_timer(self, period, self._on_pace_timer)
            self._pace_report = steady_timer(self, PACE_REPORT_PERIOD, self.report_pace)
        self._publish_step()
        self._try_step()  # steps 0 … n−1 need no voltages (lockstep: go on at once)

    # --- stepping ---------------------------------------------------------------------
    def _on_voltages(self, data: bytes) -> None:
        if not self._voltage_gate.passes(data):  # one bytes compare: the run's own PI?
            return
        stamp, values = self._voltage_reader.read(data)
        v_left, v_right = values  # both wheels, in template order (4 kHz: no generator)
        if not (isfinite(v_left) and isfinite(v_right)):  # the door: NaN would poison it
            raise ValueError(f"non-finite voltages {values}")
        self.check_stamp(stamp, "voltages")
        self.stepper.offer_voltages(stamp, values)
        if self._deferred and not self._reset_hold and self._gate_open():
            self._deferred = False
            self._publish_step()
        self._try_step()

    def _on_recorder(self, msg: Any) -> None:
        self._recorder_ns = max(self._recorder_ns, msg.sec * 1_000_000_000 + msg.nanosec)
        self._try_step()

    def _inputs_in(self) -> bool:
        """The voltages step k needs (stamped t_{k−n}) have arrived, or it needs none; and
        a recorder that must keep up (recorder_lag) is not too far behind."""
        return not self._waiting_for_recorder() and self.stepper.inputs_in()

    def _due(self, now: float) -> int:
        """Steps whose wall time has come at `now` [s]: step k → k+1 is due once
        k + 1 <= due (paced modes)."""
        return int((now - self._wall0) * self.real_time_factor / PI_PERIOD)

    def _try_step(self) -> None:
        """Advance while the step's inputs are complete (and, paced, it is due): one step
        per arrival without delay, several when voltages were queued (delay >= 1)."""
        stepper = self.stepper
        while self.running and not self._deferred and not self._reset_hold \
                and not (self._recorder_lag_ns and self._waiting_for_recorder()) \
                and stepper.inputs_in():  # `_inputs_in`, without a call per step
            if self.paced and stepper.k >= self._due(time.monotonic()):
                return  # ahead of the wall clock: the pace timer advances it when due
            if not self.lockstep:
                self.misses.total += 1
            self._advance(*stepper.take())

    def _advance(self, v_left: float, v_right: float) -> None:
        stepper = self.stepper
        stepper.advance(v_left, v_right)
        if stepper.k == self.end_step:
            self._finish()
            return
        if self._reset_pending:
            self._apply_reset()
            return
        if self._gate_always or self._gate_open():
            self._publish_step()
        else:
            self._deferred = True  # published by _on_voltages once the gate opens

    def _gate_open(self) -> bool:
        """Whether the sample of step k may go out now (pipelined lockstep/realtime).

        The current PI waits at sample j·10+1 for the setpoint of LQR tick j·10 and
        holds one waiting sample only; a pipelined plant (delay >= 1 sample) would send
        it sample j·10+2 meanwhile. So that one sample waits until the PI's answer to
        j·10+1 has arrived. Scheduling only: the states and messages stay the same.
        """
        k = self.k
        if not self.lockstep or not self.delay_steps or k % LQR_DECIMATION != 2:
            return True
        return self.stepper.voltage_stamp >= (k - 1) * PERIOD_NS

    def _waiting_for_recorder(self) -> bool:
        """The step is held back only by a recorder that has not caught up."""
        return bool(self._recorder_lag_ns) and (
            (self.k + 1) * PERIOD_NS - self._recorder_ns > self._recorder_lag_ns)

    def _check_stall(self) -> None:
        if self._reset_hold:
            pass  # waiting for reset acknowledgements: bounded by reset_ack_timeout
        elif self.running and self.k == self._progress_k and self._waiting_for_recorder():
            self.get_logger().info(
                f"step {self.k} waits for the recorder (it has everything up to "
                f"{self._recorder_ns * 1e-9:.3f} s)", throttle_duration_sec=5.0)
            # no progress at all for 3 checks: a recorder that missed messages (a
            # respawned one, or a respawned publisher it matched late); the re-sent step
            # and its answers give it something to report
            mark = self._recorder_mark
            n = mark[1] + 1 if mark[0] == self._recorder_ns else 0
            self._recorder_mark = (self._recorder_ns, n)
            if n >= 3:
                for pub, data in self._tick_msgs:
                    pub.publish(data)
                for data in self._recent_cur:
                    self.pub_cur.publish(data)
        elif self.running and self.k == self._progress_k:
            self.resends += 1
            self.get_logger().warning(
                f"lockstep: no progress at step {self.k} for {self.stall_timeout} s; "
                "re-sending its samples and the last LQR tick's")
            for pub, data in self._tick_msgs:
                pub.publish(data)
            for data in self._recent_cur:  # oldest first; the PI answers what it can
                self.pub_cur.publish(data)
        self._progress_k = self.k

    # --- pacing (realtime, freerun) -------------------------------------------------------
    def _on_pace_timer(self) -> None:
        """Wall-clock tick of the paced modes.

        realtime: advance the current step if its inputs are in and it is due; forgive a
        lag beyond max_lag. freerun: a due step whose voltages are missing waits
        FREERUN_GRACE_STEPS, then advances on the held voltages (one step per tick, so the
        controllers can answer in between); beyond max_lag the backlog is dropped.
        """
        if not self.running or self._reset_hold:
            return
        now = time.monotonic()
        due = self._due(now)
        if self.k >= due:
            return
        lag_steps = due - self.k
        max_lag_steps = max(1, round(self.max_lag / PI_PERIOD))
        if lag_steps > max_lag_steps:
            # move the schedule on so that only the allowed lag remains
            shift = (lag_steps - max_lag_steps) * PI_PERIOD / self.real_time_factor
            self._wall0 += shift
            if self.lockstep:
                self.lag_forgiven += (lag_steps - max_lag_steps) * PI_PERIOD
            else:
                self.dropped_steps += lag_steps - max_lag_steps
                self.get_logger().warning(
                    f"freerun: {lag_steps * PI_PERIOD * 1e3:.1f} ms behind the wall "
                    f"schedule at t = {self.k * PI_PERIOD:.4f} s; dropped "
                    f"{lag_steps - max_lag_steps} steps of backlog", throttle_duration_sec=5.0)
        if self._inputs_in():
            self._try_step()  # due: at least this step, and any queued ones due too
        elif not self.lockstep and lag_steps > FREERUN_GRACE_STEPS:
            self.misses.total += 1
            self.misses.count += 1
            self._advance(*self.stepper.held_voltages(self.voltage_timeout_ns))

    def achieved_factor(self) -> float:
        """Sim seconds per wall second since sim time started (0 before)."""
        if not self.running or not self.paced:
            return 0.0
        wall = time.monotonic() - self._wall0 + self.lag_forgiven / self.real_time_factor
        return self.k * PI_PERIOD / wall if wall > 0 else 0.0

    def report_pace(self) -> None:
        """Log the real-time factor achieved since the last report."""
        if not self.running:
            return
        now = time.monotonic()
        wall0, k0 = self._report_mark
        self._report_mark = (now, self.k)
        if now <= wall0:
            return
        rtf = (self.k - k0) * PI_PERIOD / (now - wall0)
        extra = (f", {self.misses.count} of {self.misses.total} steps late, "
                 f"{self.dropped_steps} dropped") if not self.lockstep else ""
        self.get_logger().info(
            f"real-time factor {rtf:.3f} (target {self.real_time_factor:g}) over the last "
            f"{now - wall0:.1f} s, sim time {self.k * PI_PERIOD:.3f} s{extra}")

    # --- publishing ---------------------------------------------------------------------
    def _publish_step(self) -> None:
        """Sensor messages of t_k (the runner's sampling order: currents, IMU, encoders)."""
        stepper = self.stepper
        if stepper.pushes:  # one due comes into force at the samples of t_k
            stepper.apply_pushes()
        k = stepper.k
        t_ns = k * PERIOD_NS
        plant, sensors = self.plant, self.sensors
        i_l, i_r = sensors.currents(plant)
        cur = self._currents_msg.pack(t_ns, i_l, i_r)
        if k % LQR_DECIMATION == 0:
            gyro, accel = sensors.imu(plant)
            (c_l, c_r), (p_l, p_r) = self.stepper.tick_counts()
            rpc = self._rad_per_count
            w = rpc / LQR_PERIOD
            enc = self._joints_msg.pack(t_ns, c_l * rpc, c_r * rpc, (c_l - p_l) * w,
                                   (c_r - p_r) * w)
            imu = self._imu_t.pack(t_ns, float(gyro[0]), float(gyro[1]), float(gyro[2]),
                                   float(accel[0]), float(accel[1]), float(accel[2]))
            s = plant.state  # true state (10,) at t_k
            fallen = self._is_fallen()
            if fallen != self._fallen:  # say it at once, not at the next 1 Hz report
                self._fallen = fallen
                self.health.publish()
            clock = self._clock_t.pack(t_ns)
            # /clock too: a node that joins later (a respawn) learns sim time from it
            self._tick_msgs = [(self.pub_clock, clock), (self.pub_imu, imu),
                               (self.pub_enc, enc)]
            self._recent_cur.append(cur)
            # the estimator's samples first (the LQR tick's chain: estimator, LQR, the
            # PI's next sample waits for its setpoint), then the PI's; /clock and the
            # ground truth after them, while the others compute (a node's sim time may
            # trail a sample's stamp by this tick: the stamp door allows STAMP_HORIZON)
            self.pub_imu.publish(imu)
            self.pub_enc.publish(enc)
            self.pub_cur.publish(cur)
            self.pub_clock.publish(clock)
            qx, qy, qz, qw = convert.yaw_pitch_to_quaternion(s[2], s[1])
            self.pub_gt.publish(self._ground_truth_msg.pack(t_ns, s[8], s[9], qx, qy, qz, qw,
                                                            s[3], s[4], s[5]))
        else:
            self._recent_cur.append(cur)
            self._publish_cur(cur)

    # --- fall state ------------------------------------------------------------------------
    def pitch_from_gravity(self) -> float:
        """The true body's lean from upright against gravity [rad] (ground truth)."""
        return self.stepper.pitch_from_gravity()

    def _is_fallen(self) -> bool:
        return self.stepper.is_fallen()

    def _fall_status(self) -> Status:
        pitch = math.degrees(self.pitch_from_gravity())
        crash = math.degrees(self.safety.crash_angle)
        values = {"pitch from gravity [deg]": round(pitch, 3), "crash angle [deg]": crash,
                  "on the floor": self.plant.on_floor()}
        if abs(pitch) > crash:
            where = ", resting on the floor" if self.plant.on_floor() else ""
            return Status("fall", ERROR, f"fallen: pitch {pitch:+.1f} deg from upright "
                          f"(gravity), beyond the crash angle {crash:g} deg{where}", values)
        return Status("fall", OK, f"upright: pitch {pitch:+.1f} deg from upright (gravity), "
                      f"within the crash angle {crash:g} deg", values)

    # --- pushes ------------------------------------------------------------------------------
    def _on_disturbance(self, msg: Any) -> None:
        """The door of /disturbance: check, then queue by stamp (see the module docstring).
        Raises ValueError for a message it rejects (the guard counts it)."""
        stamp = convert.stamp_to_ns(msg.header.stamp)
        force = float(msg.wrench.force.x)
        values = disturbance_values(stamp, force)
        try:
            self._check_disturbance(msg, stamp, force)
        except ValueError as exc:
            self._disturbance_status = Status("disturbance", WARN,
                                              f"disturbance rejected: {exc}", values)
            self.health.publish()
            raise
        verdict = self.stepper.offer_push(stamp, force)
        values["sender"] = self.senders(DISTURBANCE.name)  # welcome from any node: named
        self.get_logger().info(f"push from {values['sender']}: {verdict}")
        self._disturbance_status = Status("disturbance", OK, verdict, values)
        self.health.publish()

    def _check_disturbance(self, msg: Any, stamp: int, force: float) -> None:
        w = msg.wrench
        comps = {"force.x": w.force.x, "force.y": w.force.y, "force.z": w.force.z,
                 "torque.x": w.torque.x, "torque.y": w.torque.y, "torque.z": w.torque.z}
        bad = [k for k, v in comps.items() if not math.isfinite(v)]
        if bad:
            raise ValueError(f"{', '.join(bad)} not finite")
        other = [k for k, v in comps.items() if k != "force.x" and v != 0.0]
        if other:
            raise ValueError(f"only force.x is modelled (a push along the heading); got "
                             f"non-zero {', '.join(other)}")
        if abs(force) > self.max_disturbance_force:
            raise ValueError(f"force.x = {force:g} N, more than max_disturbance_force = "
                             f"{self.max_disturbance_force:g} N")
        if msg.header.frame_id not in DISTURBANCE_FRAMES:
            raise ValueError(f"frame {msg.header.frame_id!r}: expected base_link or empty")
        now = self.k * PERIOD_NS
        if stamp < 0 or stamp > now + self._disturbance_lead_ns:
            raise ValueError(f"stamped {stamp * 1e-9:.6g} s, more than max_disturbance_lead "
                             f"= {self._disturbance_lead_ns * 1e-9:g} s ahead of sim time "
                             f"{now * 1e-9:.6g} s")

    # --- reset -------------------------------------------------------------------------------
    def _on_reset_request(self, request: Any, response: Any) -> Any:
        """/twipr/reset: schedule a reset at the next step boundary (see the module
        docstring); refuse one while another is pending or sim time is not running."""
        t_next = (self.k + 1) * PI_PERIOD
        if self._reset_pending or self._reset_hold:
            response.success = False
            t_r = self._reset_ns() * 1e-9
            response.message = (f"a reset is already pending (at t={t_r:.4f}"
                                " s)" if self._reset_hold else "a reset is already pending")
        elif not self.running:
            response.success = False
            response.message = ("sim time has ended" if self.finished else
                                "sim time has not started: nothing to reset")
        else:
            self._reset_pending = True
            response.success = True
            response.message = f"reset at t={t_next:.4f} s"
            self.get_logger().info(f"reset requested: at t = {t_next:.4f} s")
        return response

    def _apply_reset(self) -> None:
        """At the boundary t_k: stand the robot up, void what came before, announce."""
        self._reset_pending = False
        t_ns = self.stepper.reset()
        self._recent_cur.clear()
        self._tick_msgs = []
        self._deferred = False
        self._fallen = self._is_fallen()
        event = RESET_EVENT.msg_class()
        event.stamp = convert.ns_to_stamp(t_ns)
        event.frame_id = self.run_id or "odom"  # the run's own plant (ResetHook checks)
        self._reset_waiting = (self.expected - {self.get_name()}) if self.lockstep else set()
        self._reset_hold = True
        self.pub_reset.publish(event)
        self.get_logger().info(
            f"reset at t = {t_ns * 1e-9:.4f} s: robot stood up at rest"
            + (f"; waiting for {', '.join(sorted(self._reset_waiting))}"
               if self._reset_waiting else ""))
        if self._reset_waiting:
            self._reset_status = Status(
                "reset", OK, f"reset at t={t_ns * 1e-9:.4f} s; waiting for "
                f"{', '.join(sorted(self._reset_waiting))}", {"resets": self.resets})
            self._reset_timer = steady_timer(self, self.reset_ack_timeout,
                                             self._on_reset_timeout)
        else:
            self._resume_after_reset("nothing to wait for" if self.lockstep else "freerun")

    def _on_reset_ack(self, msg: Any) -> None:
        name, run = split_run(msg.data)
        if not self._ack_gate.passes_run(run, untagged=True):
            return  # another graph's node (ignored, counted, named)
        if not self._reset_hold or name not in self._reset_waiting:
            return  # not waited for (a late or foreign acknowledgement)
        self._reset_waiting.discard(name)
        if not self._reset_waiting:
            self._resume_after_reset("acknowledged by every expected node")

    def _on_reset_timeout(self) -> None:
        if self._reset_timer is not None:
            self._reset_timer.cancel()
        if not self._reset_hold:
            return
        silent = ", ".join(sorted(self._reset_waiting))
        self.get_logger().warning(
            f"reset at t = {self._reset_ns() * 1e-9:.4f} s: no /twipr/reset_ack from {silent} "
            f"within {self.reset_ack_timeout:g} s; stepping on")
        self._resume_after_reset(f"no acknowledgement from {silent} within "
                                 f"{self.reset_ack_timeout:g} s; stepped on", level=WARN)

    def _reset_ns(self) -> int:
        return self.stepper.reset_ns

    def _resume_after_reset(self, how: str, level: int = OK) -> None:
        if self._reset_timer is not None:
            self._reset_timer.cancel()
            self.destroy_timer(self._reset_timer)
            self._reset_timer = None
        self._reset_waiting = set()
        self._reset_hold = False
        self._reset_status = Status("reset", level,
                                    f"reset at t={self._reset_ns() * 1e-9:.4f} s: {how}",
                                    {"resets": self.resets})
        self.health.publish()
        if not self.running:
            return
        if self._gate_open():
            self._publish_step()
        else:
            self._deferred = True
        self._try_step()

    def _finish(self) -> None:
        self.running = False
        self.finished = True
        self.get_logger().info(
            f"duration reached at t = {self.k * PI_PERIOD:.4f} s ({self.k} steps); stopping")
        self.flush(time.monotonic() + SHUTDOWN_ACK_TIMEOUT)
        self.context.try_shutdown()

    def destroy_node(self) -> None:
        if self.paced and self.k:
            self.get_logger().info(
                f"final: real-time factor {self.achieved_factor():.3f} (target "
                f"{self.real_time_factor:g}) over {self.k * PI_PERIOD:.3f} s of sim time")
        elif self.k and self._start_wall is not None:
            wall = time.monotonic() - self._start_wall
            self.get_logger().info(
                f"final: {self.k * PI_PERIOD:.3f} s of sim time in {wall:.3f} s of wall time "
                f"(real-time factor {self.k * PI_PERIOD / wall:.3f})")
        if not self.lockstep:
            self.misses.report(final=True)
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-plant."""
    return run_node(lambda: PlantNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
