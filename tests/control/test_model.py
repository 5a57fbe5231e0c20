"""The controllers' model (`model` section) apart from the simulated robot (`robot`)."""

from __future__ import annotations

from dataclasses import fields

import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.offline.runner import ClosedLoop
from twipr_control.current_pi import current_pi_for_model
from twipr_control.lqr import make_outer_loop
from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.file import read_params_file
from twipr_sim.model import MODEL_FIELDS, ModelParams, load_model
from twipr_sim.params import RobotParams

PAYLOAD = {"payload_mass": 0.25, "payload_height": 0.12}  # [kg], [m]


def _loop(robot: dict | None = None, model: dict | None = None,
          lqr: dict | None = None) -> ClosedLoop:
    """A runner on the default params file with some sections' values changed."""
    cfg = dict(read_params_file(DEFAULT_PARAMS_FILE))
    cfg["robot"] = {**cfg["robot"], **(robot or {})}
    if model is not None:
        cfg["model"] = model
    if lqr is not None:
        cfg["lqr"] = {**cfg["lqr"], **lqr}
    return ClosedLoop(config=cfg)


def test_model_reuses_the_robots_declarations():
    by_name = {s.name.split(".", 1)[1]: s for s in RobotParams.specs()}
    specs = {s.name.split(".", 1)[1]: s for s in ModelParams.specs()}
    assert set(specs) == {*MODEL_FIELDS, "current_loop_delay_samples"}
    for name in MODEL_FIELDS:
        r, m = by_name[name], specs[name]
        assert (m.default, m.unit, m.min, m.max) == (r.default, r.unit, r.min, r.max), name
        assert m.description == "model: " + r.description
    assert ModelParams().as_robot() == RobotParams()  # the paper's robot by default
    assert ModelParams().k == RobotParams().k and ModelParams().T == RobotParams().T
    assert not {f.name for f in fields(ModelParams)} & {"floor_slope",
                                                        "left_motor_resistance_scale"}


def test_model_fields_are_the_robots_own():
    """One owner: the model's physics are RobotParams' first fields, the same declarations
    (field objects' metadata), and the paper's symbols are RobotParams' computation."""
    robot_fields = {f.name: f for f in fields(RobotParams)}
    model_fields = [f for f in fields(ModelParams) if f.name != "current_loop_delay_samples"]
    assert tuple(f.name for f in model_fields) == MODEL_FIELDS
    assert MODEL_FIELDS == tuple(robot_fields)[:len(MODEL_FIELDS)]
    for f in model_fields:
        assert f.metadata is robot_fields[f.name].metadata, f.name
    m = ModelParams(**PAYLOAD, armature_resistance=8.0)
    r = m.as_robot()
    for symbol in ("M", "m", "l", "d", "r", "g", "C", "Km", "R", "L", "J", "K", "I1", "I2",
                   "I3", "k", "T"):
        assert getattr(m, symbol) == getattr(r, symbol), symbol
    with pytest.raises(AttributeError):
        m.floor_slope  # noqa: B018 - the robot's only: no catch-all on the model


def test_a_params_file_overrides_only_what_it_names():
    m = load_model({"model": {"payload_mass": 0.25}, "robot": {"body_mass": 9.0}})
    assert m == ModelParams(payload_mass=0.25)
    assert load_model({}) == ModelParams() == load_model(None)
    with pytest.raises(ParameterError, match=r"model\.floor_slope"):
        load_model({"model": {"floor_slope": 0.05}})  # the floor is the robot's
    with pytest.raises(ParameterError, match=r"model\.body_mass"):
        load_model({"model": {"body_mass": -1.0}})


def test_a_payload_in_robot_only_is_unknown_to_the_lqr():
    """The consequence of the split: the truth changes, the gains do not; the same payload
    in `model` changes them as before the split (designed from that robot)."""
    plain = {"integral_weight": 0.0}  # the paper's LQR (eq. 32)
    nominal, unknown = _loop(lqr=plain), _loop(robot=PAYLOAD, lqr=plain)
    known = _loop(robot=PAYLOAD, model=PAYLOAD, lqr=plain)
    assert unknown.params.robot.payload_mass == 0.25  # the plant carries it
    assert nominal.design.K[0, 1] == pytest.approx(-3.098, abs=1e-3)
    assert (unknown.design.K == nominal.design.K).all()  # K_θ stays −3.098
    before_split = make_outer_loop(RobotParams(**PAYLOAD), plain).design.K
    assert (known.design.K == before_split).all()
    assert known.design.K[0, 1] < nominal.design.K[0, 1] - 0.1  # a heavier, taller body
    # the default (with integral action) likewise: gains from the model only
    assert (_loop(robot=PAYLOAD).design.K == _loop().design.K).all()
    assert (_loop(robot=PAYLOAD, model=PAYLOAD).design.K != _loop().design.K).any()


def test_pi_design_and_estimator_take_the_model():
    wrong = {"armature_resistance": 8.0, "wheel_radius": 0.035}
    loop, base = _loop(robot=wrong), _loop()
    assert loop.params.robot.wheel_radius == 0.035 and loop.model.wheel_radius == 0.033
    pi = current_pi_for_model(loop.model, loop.pi_config, loop.ts, driver_delay=0.5)
    ref = current_pi_for_model(base.model, base.pi_config, base.ts, driver_delay=0.5)
    assert pi.gains == ref.gains  # designed for the model's R, not the robot's
    assert (loop.outer.A == base.outer.A).all()
    # the delay: -1 = the driver's configured one; a value >= 0 designs for it instead
    assert ModelParams().design_delay(0.5) == 0.5
    assert current_pi_for_model(ModelParams(), None, driver_delay=0.5).gains.method == "delay"
    assert current_pi_for_model(ModelParams(current_loop_delay_samples=0.0), None,
                                driver_delay=0.5).gains.method == "cancel"


def test_outer_loop_from_model_equals_from_the_same_robot():
    assert (make_outer_loop(ModelParams(**PAYLOAD)).design.K
            == make_outer_loop(RobotParams(**PAYLOAD)).design.K).all()


def test_params_check_knows_the_model_section(tmp_path):
    from twipr_bringup.params_check import ParamsCheckError, check_params_file

    good = tmp_path / "good.yaml"
    good.write_text("/**:\n  ros__parameters:\n    model:\n      payload_mass: 0.25\n")
    check_params_file(good)
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    model:\n      floor_slope: 0.05\n")
    with pytest.raises(ParamsCheckError, match=r"model\.floor_slope"):
        check_params_file(bad)
