"""`PlantStepper`: the plant's per-step schedule, one text for the plant node and the runner.

Step k (t_k = k·Ts, integer stamps k·`PERIOD_NS`) of the simulated robot:

- the voltages that take over in step k are the ones stamped t_{k−n} (n = `delay_steps`,
  the whole samples of the current loop's delay robot.current_loop_delay_samples, or of
  both wheels' derived delays; the plant itself switches to them at f·Ts into the step,
  each wheel at its own f when derived); none for k < n, nor for a stamp
  before the latest reset: 0 V. Voltages that arrive before they are needed wait in a
  queue (`offer_voltages`, `inputs_in`, `take`); freerun holds the newest one stamped
  <= t_{k−n} when the one named is late (`held_voltages`);
- pushes (/disturbance: stamp [ns], force [N] along the heading) wait in a queue by
  stamp; one acts from the first step k with t_k >= its stamp, the newest wins
  (`offer_push`, `apply_pushes`; `twipr_sim.plant.force_per_step` is the same rule over
  a whole run);
- a reset at a step boundary stands the robot up at rest where it lies and voids the
  push and every voltage stamped before it (`reset`);
- the fall state: the true pitch from gravity beyond the crash angle (`is_fallen`).

No rclpy, no clock: the plant node decodes messages, calls this and encodes; the ROS-free
runner (`twipr_bringup.offline.runner`) calls the same methods in its loop. The plant
node's own parameters (`PlantNodeParams`: clock mode, pacing, door limits) are declared
here too, so a params file is checked without ROS.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import CLOCK_MODES, CURRENT_PI, ESTIMATOR, LQR, PERIOD_NS
from twipr_sim.plant import TwiprPlant
from twipr_sim.safety import pitch_from_gravity
from twipr_sim.sensors import SensorSuite

__all__ = ["DEFAULT_EXPECTED", "PlantNodeParams", "PlantStepper"]

# the nodes the plant waits for on /twipr/ready before sim time starts
DEFAULT_EXPECTED = [ESTIMATOR, LQR, CURRENT_PI]


@dataclass(frozen=True)
class PlantNodeParams(Section):
    """Parameters of the plant node itself (top-level names; docs/nodes.md)."""

    clock_mode: str = param("lockstep", "", "lockstep: step when the voltages of the step "
                            "arrived; realtime: the same, never ahead of the wall clock; "
                            "freerun: on the wall-clock schedule, late voltages held",
                            choices=CLOCK_MODES)
    wait_for_goal: bool = param(False, "", "hold sim time at 0 until the LQR accepted the "
                                "first goal (/plan)")
    expected_nodes: tuple[str, ...] = param(tuple(DEFAULT_EXPECTED), "", "node names that "
                                            "must report on /twipr/ready before sim time "
                                            "starts")
    real_time_factor: float = param(1.0, "", "realtime/freerun: sim seconds per wall second",
                                    1e-3, 1e3)
    max_lag: float = param(0.05, "s", "realtime/freerun: lag behind the wall schedule "
                           "forgiven (realtime) or dropped (freerun), in sim time", 1e-3, 10.0)
    voltage_timeout: float = param(0.01, "s", "freerun: a voltage older than this (sim time) "
                                   "counts as 0 V", 0.0, 10.0)
    duration: float = param(0.0, "s", "sim time at which the run ends (0 = run until "
                            "stopped)", 0.0, 1e7)
    stall_timeout: float = param(1.0, "s", "lockstep: re-send the step's messages after this "
                                 "long (wall time) without progress", 0.05, 1e3)
    recorder_lag: float = param(0.0, "s", "lockstep/realtime: never run more than this far "
                                "(sim time) ahead of what the recorder has received "
                                "(/twipr/recorder/progress), so a recording loses nothing; "
                                "0 = do not wait for a recorder", 0.0, 10.0)
    max_disturbance_force: float = param(100.0, "N", "largest |force.x| a /disturbance may "
                                         "carry (a larger one is rejected at the door)",
                                         0.0, 1e4)
    max_disturbance_lead: float = param(60.0, "s", "a /disturbance may be stamped at most "
                                        "this far ahead of sim time", 0.0, 1e6)
    reset_ack_timeout: float = param(5.0, "s", "lockstep/realtime: after a reset, wait at "
                                     "most this long (wall time) for every expected node's "
                                     "/twipr/reset_ack, then report the silent ones (WARN) "
                                     "and step on", 0.01, 600.0)

Volts = tuple[float, float]


class PlantStepper:
    """The plant, its sensors and the schedule of what acts at step k.

    Parameters
    ----------
    plant : TwiprPlant
        The simulated robot at its initial state (steps taken: 0).
    sensors : SensorSuite
        Its sensors (the encoders' start counts are read here, without noise draws).
    crash_angle : float
        [rad] the body has fallen beyond this lean from upright against gravity.
    """

    def __init__(self, plant: TwiprPlant, sensors: SensorSuite, crash_angle: float) -> None:
        self.plant = plant
        self.sensors = sensors
        self.crash_angle = float(crash_angle)  # [rad]
        self.delay_steps = plant.delay_steps  # whole samples of the current loop's delay
        self.k = 0  # current step: the plant state is s_k, t_k = k·Ts
        # arrived voltages not yet taken, oldest first: (stamp [ns], (left, right) [V])
        self.waiting: deque[tuple[int, Volts]] = deque()
        # the newest voltages taken or superseded (freerun holds them): (stamp, values)
        self.held: tuple[int, Volts] = (-1, (0.0, 0.0))
        self.voltage_stamp = -1  # stamp [ns] of the newest voltages offered
        # pushes: queued (stamp [ns], force.x [N]) by stamp, and the stamp of the one in
        # force (-1: none yet)
        self.pushes: list[tuple[int, float]] = []
        self.push_stamp = -1
        self.pushes_applied = 0
        self.reset_ns = 0  # sim time of the latest reset [ns]; older voltages are void
        self.resets = 0
        # encoder counts at the last LQR tick (at the start pose: not 0 when the robot
        # starts tilted, so the first velocity is a real difference, not a jump from 0)
        self.prev_counts = sensors.encoders(plant)  # noise-free: no draw

    @property
    def t_ns(self) -> int:
        """t_k [ns]."""
        return self.k * PERIOD_NS

    # --- voltages ---------------------------------------------------------------------
    def need(self) -> int:
        """Stamp [ns] of the voltages that take over in step k (< 0: none, 0 V; also for
        a stamp before the latest reset)."""
        need = (self.k - self.delay_steps) * PERIOD_NS
        return need if need >= self.reset_ns else -1

    def offer_voltages(self, stamp: int, values: Volts) -> None:
        """Queue voltages stamped `stamp` [ns] (checked finite by the caller); a repeat, an
        old one (<= the one in force) or one from before the latest reset is dropped."""
        q = self.waiting
        if stamp <= self.held[0] or stamp < self.reset_ns:
            pass  # older than the ones in force, repeated, or from before a reset
        elif not q or stamp > q[-1][0]:
            q.append((stamp, values))
        elif all(st != stamp for st, _ in q):  # out of order (not from one PI node)
            q.insert(next(i for i, (st, _) in enumerate(q) if st > stamp), (stamp, values))
        if stamp > self.voltage_stamp:
            self.voltage_stamp = stamp

    def inputs_in(self) -> bool:
        """The voltages step k needs (stamped t_{k−n}) have arrived, or it needs none."""
        need = self.need()
        if need < 0:
            return True
        q = self.waiting
        while q and q[0][0] < need:  # late ones of steps already taken (freerun)
            self.held = q.popleft()
        return bool(q) and q[0][0] == need

    def take(self) -> Volts:
        """The voltages that take over in step k (call only when `inputs_in`)."""
        if self.need() < 0:
            return (0.0, 0.0)
        self.held = self.waiting.popleft()
        return self.held[1]

    def held_voltages(self, timeout_ns: int) -> Volts:
        """freerun: the newest voltages stamped <= t_{k−n}, 0 V once older than
        `timeout_ns` [ns] (against t_{k−n}) or before any arrived."""
        stamp, values = self.held
        if stamp >= 0 and stamp >= self.need() - timeout_ns:
            return values
        return (0.0, 0.0)

    # --- pushes -----------------------------------------------------------------------
    def offer_push(self, stamp: int, force: float) -> str:
        """Queue a push stamped `stamp` [ns] of `force` [N] (checked by the caller);
        returns the verdict: accepted, repeated, superseded or too late."""
        if stamp < self.push_stamp:
            return (f"superseded: stamped {stamp * 1e-9:.6f} s, before the push in force "
                    f"(stamped {self.push_stamp * 1e-9:.6f} s); ignored")
        if stamp == self.push_stamp:
            if force != self.plant.force:
                return (f"too late to change the push in force since "
                        f"{stamp * 1e-9:.6f} s; ignored")
            return f"repeated: {force:g} N from {stamp * 1e-9:.6f} s is in force"
        q = [p for p in self.pushes if p[0] != stamp]  # a repeat replaces its stamp
        q.append((stamp, force))
        q.sort()
        self.pushes = q
        late = " (stamped in the past: from the next step)" if stamp < self.t_ns else ""
        return f"accepted: {force:g} N from {stamp * 1e-9:.6f} s{late}"

    def apply_pushes(self) -> None:
        """Put the pushes stamped <= t_k in force (the newest wins): at the samples of t_k
        (the IMU feels the push of step k) and again before step k (for one that arrived
        in between, late)."""
        pushes = self.pushes
        t_k = self.k * PERIOD_NS
        while pushes and pushes[0][0] <= t_k:
            self.push_stamp, force = pushes.pop(0)
            self.plant.force = force
            self.pushes_applied += 1

    def push_forces(self, n: int) -> list[float]:
        """The push [N] during steps k … k+n−1 by the queue, consumed as `apply_pushes`
        would at each of them (the plant is left with the push of step k+n−1; k stays).
        For a caller that integrates those n steps in one call (the runner's compiled
        loop)."""
        k0 = self.k
        pushes = self.pushes
        if not pushes or pushes[0][0] > (k0 + n - 1) * PERIOD_NS:
            return [self.plant.force] * n  # nothing comes into force in these steps
        out = []
        for j in range(n):
            self.k = k0 + j
            self.apply_pushes()
            out.append(self.plant.force)
        self.k = k0
        return out

    # --- stepping ---------------------------------------------------------------------
    def advance(self, v_left: float, v_right: float) -> None:
        """Step k → k+1 under the voltages that take over in it [V]."""
        self.apply_pushes()
        self.plant.step(v_left, v_right)
        self.k += 1

    def advanced(self, steps: int) -> None:
        """`steps` steps were integrated outside (the plant took them over already)."""
        self.k += steps

    def reset(self) -> int:
        """At the boundary t_k: stand the robot up at rest, void the push and the voltages
        computed before; returns t_k [ns] (the reset's stamp)."""
        t_ns = self.k * PERIOD_NS
        self.plant.stand_up()
        self.pushes.clear()
        self.push_stamp = t_ns  # a push stamped before the reset is superseded
        self.reset_ns = t_ns
        self.waiting.clear()
        self.held = (-1, (0.0, 0.0))
        self.prev_counts = self.sensors.encoders(self.plant)  # no velocity jump
        self.resets += 1
        return t_ns

    # --- samples ----------------------------------------------------------------------
    def tick_counts(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """The encoder counts of t_k (an LQR tick) and those of the previous tick."""
        counts = self.sensors.encoders(self.plant)
        prev, self.prev_counts = self.prev_counts, counts
        return counts, prev

    # --- fall -------------------------------------------------------------------------
    def pitch_from_gravity(self) -> float:
        """The true body's lean from upright against gravity [rad] (ground truth)."""
        q = self.plant.q
        return pitch_from_gravity(float(q[1]), float(q[2]), self.plant.robot.floor_slope)

    def is_fallen(self) -> bool:
        """The body leans beyond the crash angle (from gravity)."""
        return abs(self.pitch_from_gravity()) > self.crash_angle
