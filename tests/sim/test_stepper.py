"""`PlantStepper`, the plant's per-step schedule (the plant node's and the runner's core):
which voltages act at step k, the push queue, the reset, the fall."""

from __future__ import annotations

import dataclasses
import math

import pytest

from twipr_msgs_py.topics import PERIOD_NS
from twipr_sim.params import TwiprParams
from twipr_sim.plant import make_sim
from twipr_sim.stepper import PlantStepper


def _stepper(delay: float = 1.0, pitch: float = 0.0) -> PlantStepper:
    p = TwiprParams()
    p = dataclasses.replace(p, robot=dataclasses.replace(p.robot,
                                                         current_loop_delay_samples=delay),
                            sim=dataclasses.replace(p.sim, initial_pitch=pitch))
    plant, sensors = make_sim(p)
    return PlantStepper(plant, sensors, crash_angle=math.radians(30.0))


def test_step_k_takes_the_voltages_stamped_n_steps_earlier():
    st = _stepper(delay=2.0)
    taken = []
    for k in range(5):
        assert st.inputs_in()  # steps 0, 1 need none; later ones were offered in time
        taken.append(st.take())
        st.offer_voltages(k * PERIOD_NS, (float(k), -float(k)))
        st.advance(*taken[-1])
    assert taken == [(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (1.0, -1.0), (2.0, -2.0)]
    assert [stamp for stamp, _ in st.waiting] == [3 * PERIOD_NS, 4 * PERIOD_NS]
    assert st.need() == 3 * PERIOD_NS and st.inputs_in()  # step 5: the one of step 3


def test_a_late_or_repeated_voltage_is_held_not_taken_twice():
    st = _stepper(delay=1.0)
    st.advance(*st.take())  # step 0: no voltage needed
    assert not st.inputs_in()  # step 1 needs the voltages of step 0
    st.offer_voltages(0, (1.0, 1.0))
    assert st.inputs_in() and st.take() == (1.0, 1.0)
    st.offer_voltages(0, (9.0, 9.0))  # a repeat of the one in force: dropped
    assert list(st.waiting) == []
    st.advance(1.0, 1.0)
    # freerun: step 2's voltage is late; the held one counts until the timeout
    assert st.held_voltages(timeout_ns=PERIOD_NS) == (1.0, 1.0)
    assert st.held_voltages(timeout_ns=0) == (0.0, 0.0)


def test_pushes_act_from_the_first_step_at_or_after_their_stamp():
    st = _stepper()
    assert st.offer_push(2 * PERIOD_NS + 1, 3.0).startswith("accepted: 3 N")
    assert st.offer_push(5 * PERIOD_NS, 0.0).startswith("accepted: 0 N")
    forces = st.push_forces(7)
    assert forces == [0.0, 0.0, 0.0, 3.0, 3.0, 0.0, 0.0] and st.k == 0
    assert st.plant.force == 0.0 and st.pushes == [] and st.pushes_applied == 2
    assert st.offer_push(PERIOD_NS, 1.0).startswith("superseded")


def test_a_reset_stands_the_robot_up_and_voids_what_came_before():
    st = _stepper(delay=1.0, pitch=0.7)
    assert st.is_fallen()
    for k in range(3):
        st.offer_voltages(k * PERIOD_NS, (2.0, 2.0))
        assert st.inputs_in()
        st.advance(*st.take())
    st.offer_push(10 * PERIOD_NS, 4.0)
    t_r = st.reset()
    assert t_r == 3 * PERIOD_NS and st.resets == 1 and not st.is_fallen()
    assert st.pushes == [] and st.plant.force == 0.0 and list(st.waiting) == []
    assert st.need() == -1 and st.take() == (0.0, 0.0)  # step 3 runs on 0 V
    st.offer_voltages(2 * PERIOD_NS, (5.0, 5.0))  # computed before the reset: void
    assert list(st.waiting) == []
    assert st.offer_push(2 * PERIOD_NS, 1.0).startswith("superseded")
    s = st.plant.state
    assert s[1] == pytest.approx(0.0, abs=1e-12) and all(v == 0.0 for v in s[3:8])
