"""`CurrentLoopCore`: both motors' current loops per sample, one text for the current-PI
node and the ROS-free runner.

Sample k (stamp t_k [ns] of the INA219 currents) → the voltages of step k:

- the setpoint in force is the newest one stamped <= t_{k−1} (setpoints wait in a queue
  until then); in lockstep the core *waits* (`compute` returns None) until the setpoint
  of LQR tick ⌊(k−1)/10⌋·10 has arrived, so the result never depends on scheduling; in
  freerun it uses the newest one it has and counts the sample as late;
- a setpoint pair of NaN is the LQR's "no command" (disarmed): 0 V, integrals cleared;
- a setpoint older than the watchdog's timeout (sim time) at the sample: the last
  voltages ramp to 0 V (`twipr_control.current_pi.InputWatchdog`), integrals cleared;
- a reset stamped t_r (`resets.pending_ns`, the protocol of
  `twipr_msgs_py.node.reset.ResetHook`) is applied at the first sample stamped >= t_r:
  integrals cleared, setpoints stamped before t_r void (0 A).

No rclpy: the node decodes, calls `offer_setpoint`/`offer_sample`/`compute`, encodes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol

from twipr_control.current_pi import DiscretePI, InputWatchdog
from twipr_control.pi_design import DESIGN_NAMES
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import (
    CLOCK_MODES,
    LQR_PERIOD_NS,
    NEVER,
    PERIOD_NS,
    PI_PERIOD,
    Resets,
)

__all__ = ["NEVER", "Counter", "CurrentLoopCore", "CurrentPiNodeParams", "ScheduledResets"]

ARMED = InputWatchdog.ARMED

Pair = tuple[float, float]


@dataclass(frozen=True)
class CurrentPiNodeParams(Section):
    """Parameters of the current-PI node itself."""

    design: str = param("", "", "current PI design (empty: current_pi.design)",
                        choices=("", *DESIGN_NAMES))
    clock_mode: str = param("lockstep", "", "lockstep, realtime: wait for the setpoint the "
                            "latency model names; freerun: use the newest", choices=CLOCK_MODES)
    stale_timeout: float = param(0.02, "s", "a setpoint older than this (sim time) at a "
                                 "step is stale: the voltages ramp to 0 V", 1e-3, 10.0)
    stale_ramp_rate: float = param(100.0, "V/s", "rate at which stale input ramps the "
                                   "voltages to 0 V", 1e-3, 1e6)

    def watchdog(self) -> InputWatchdog:
        """The watchdog these parameters describe (at Ts)."""
        return InputWatchdog(self.stale_timeout, self.stale_ramp_rate, PI_PERIOD)


class ScheduledResets:
    """Resets known in advance (the ROS-free runner's): stamps [ns], applied in order,
    the same `pending_ns`/`apply` as `twipr_msgs_py.node.reset.ResetHook`."""

    def __init__(self, stamps: list[int] | tuple[int, ...] = ()) -> None:
        self._stamps = deque(sorted(int(s) for s in stamps))
        self.applied = 0
        self.last_ns = -1  # stamp of the newest reset announced [ns]
        self.pending_ns = NEVER

    def announce(self, t_ns: int) -> None:
        """The plant reset at t_ns: pending from now on (as /twipr/reset_event)."""
        self.pending_ns = self.last_ns = int(t_ns)

    def apply(self) -> int:
        """Mark the pending reset applied; returns its stamp [ns]."""
        t_reset, self.pending_ns = self.pending_ns, NEVER
        self.applied += 1
        return t_reset


class Misses(Protocol):
    """Misses and opportunities: `Counter`, or `twipr_msgs_py.node.MissCounter` in a node."""

    count: int
    total: int


class Counter:
    """Misses and opportunities (`twipr_msgs_py.node.MissCounter`'s two fields)."""

    def __init__(self) -> None:
        self.count = 0
        self.total = 0


class CurrentLoopCore:
    """Both wheels' PIs, their watchdog, the setpoint queue and the reset rule.

    Parameters
    ----------
    pis : (DiscretePI, DiscretePI)
        Left and right (`current_pi_for_model`).
    watchdog : InputWatchdog
    lockstep : bool
        Wait for the setpoint the latency model names (lockstep, realtime) or take the
        newest (freerun).
    resets : Resets
        The reset source (`ResetHook`, `ScheduledResets`).
    late : Misses, optional
        Counts samples computed with a setpoint older than the model's (count, total).
    """

    def __init__(self, pis: tuple[DiscretePI, DiscretePI], watchdog: InputWatchdog,
                 lockstep: bool, resets: Resets, late: Misses | None = None) -> None:
        self.pis = pis
        self.watchdog = watchdog
        self.lockstep = bool(lockstep)
        self.resets = resets
        self.late: Misses = Counter() if late is None else late
        # setpoints received but not yet in force: (stamp [ns], (left, right) [A])
        self.queue: deque[tuple[int, Pair]] = deque()
        self.sp_stamp = -1  # stamp of the setpoints in force [ns] (-1: none yet, 0 A)
        self.sp: Pair = (0.0, 0.0)  # setpoints in force [A]
        self.pending: tuple[int, Pair] | None = None  # (stamp [ns], samples [A])
        self.last_stamp = -1  # stamp of the last voltages computed [ns]
        self.v: Pair = (0.0, 0.0)  # last voltages computed [V]
        self.stale_steps = 0  # samples computed on a stale setpoint (ramped)
        self.disarmed_steps = 0  # samples at 0 V because the LQR disarmed
        self.became_stale = False  # the last `compute` entered the stale state

    def offer_setpoint(self, stamp: int, values: Pair) -> bool:
        """Queue setpoints stamped `stamp` [ns] (checked by the caller); False for a
        duplicate (re-sent) one."""
        if (self.queue and stamp <= self.queue[-1][0]) or stamp <= self.sp_stamp:
            return False
        self.queue.append((stamp, values))
        return True

    def offer_sample(self, stamp: int, values: Pair) -> bool:
        """Take the current samples of `stamp` [ns] (checked finite by the caller) as the
        next to compute; False for one already answered (<= the last computed)."""
        if stamp <= self.last_stamp:
            return False
        self.pending = (stamp, values)
        return True

    def compute(self) -> tuple[int, float, float] | None:
        """The voltages of the pending sample: (stamp [ns], left [V], right [V]), or None
        while nothing is pending or lockstep waits for the setpoint the model names."""
        if self.pending is None:
            return None
        stamp, (i_left, i_right) = self.pending
        prev = stamp - PERIOD_NS  # t_{k−1} [ns]
        q = self.queue
        while q and q[0][0] <= prev:
            self.sp_stamp, self.sp = q.popleft()
        if prev >= 0:
            need = (prev // LQR_PERIOD_NS) * LQR_PERIOD_NS  # LQR tick the model names
            if self.sp_stamp < need:
                # lockstep waits for it (it arrives via offer_setpoint), unless a newer
                # one is queued: then it was published before this node joined (a respawn)
                if self.lockstep and not (q and q[0][0] > need):
                    return None
                self.late.count += 1
        self.late.total += 1
        self.pending = None
        if stamp >= self.resets.pending_ns:
            self._apply_reset()
        sp_left, sp_right = self.sp
        pi_left, pi_right = self.pis
        wd = self.watchdog
        self.became_stale = False
        if sp_left == sp_left and (stamp - self.sp_stamp <= wd.timeout_ns
                                   or not wd.stale(stamp, self.sp_stamp)):
            v_left = pi_left.step(sp_left, i_left)  # the common case: armed, fresh
            v_right = pi_right.step(sp_right, i_right)
            wd.state = ARMED
        elif sp_left != sp_left:  # NaN (both, checked at the door): the LQR disarmed
            v_left = v_right = 0.0
            pi_left.reset()
            pi_right.reset()
            wd.state = wd.DISARMED
            self.disarmed_steps += 1
        else:  # stale: ramp the last voltages to 0 V
            v_left, v_right = wd.ramp(self.v[0]), wd.ramp(self.v[1])
            pi_left.reset()
            pi_right.reset()
            self.became_stale = wd.state != wd.STALE
            wd.state = wd.STALE
            self.stale_steps += 1
        self.v = (v_left, v_right)
        self.last_stamp = stamp
        return stamp, v_left, v_right

    def _apply_reset(self) -> None:
        """The first sample stamped at or after a reset: integrals cleared, setpoints from
        before the reset void (0 A) until the LQR's next ones."""
        t_reset = self.resets.apply()
        for pi in self.pis:
            pi.reset()
        self.queue = deque((st, (0.0, 0.0)) if st < t_reset else (st, v)
                           for st, v in self.queue)
        if self.sp_stamp < t_reset:
            self.sp = (0.0, 0.0)
        self.v = (0.0, 0.0)
