"""twipr_sim.params: paper defaults, derived symbols, the params file and its validation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from twipr_sim.params import (
    PARAMETER_INFO,
    ParameterError,
    RobotParams,
    SensorParams,
    SimParams,
    TwiprParams,
    load_params,
    params_from_mapping,
)

ROBOT_YAML = """\
/**:
  ros__parameters:
    seed: 7
    robot:
      body_mass: {M}
      wheel_mass: 0.04
      com_height: 0.08
      track_width: 0.16
      wheel_radius: 0.033
      gravity: 9.81
      viscous_friction: 0.005
      torque_constant: 0.41202
      armature_resistance: 7.184424168402902
      armature_inductance: 0.000883684172713557
      supply_voltage: 11.1
    sensors:
      imu_rate: 200.0
    sim:
      substeps: 3
    estimation:
      anything: 1   # other packages' sections are not ours to check
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "params.yaml"
    p.write_text(text)
    return p


def test_paper_values_and_derived_symbols() -> None:
    r = RobotParams()
    assert (r.M, r.m, r.l, r.d, r.r, r.g, r.C, r.Km) == (
        0.5, 0.04, 0.08, 0.16, 0.033, 9.81, 0.005, 0.41202)
    assert r.J == pytest.approx(0.04 * 0.033**2 / 2, rel=1e-15)
    assert r.K == pytest.approx(0.04 * 0.033**2 / 4, rel=1e-15)
    assert r.I1 == r.I3 == pytest.approx(0.5 * 0.16**2 / 2, rel=1e-15)
    assert r.I2 == pytest.approx(0.5 * 0.08**2 / 2, rel=1e-15)
    # eq. (16): k = 1/R = 0.13919 A/V, T = L/R = 1.23e-4 s
    assert r.k == pytest.approx(0.13919, rel=1e-12)
    assert r.T == pytest.approx(1.23e-4, rel=1e-12)
    assert r.R == pytest.approx(7.1844, abs=1e-4)
    assert r.L == pytest.approx(0.8837e-3, abs=1e-7)


def test_payload_folds_into_effective_mass_height_and_inertia() -> None:
    r = RobotParams(payload_mass=0.1, payload_height=0.2)
    assert r.M == pytest.approx(0.6)
    l_eff = (0.5 * 0.08 + 0.1 * 0.2) / 0.6  # 0.1 m
    assert r.l == pytest.approx(l_eff)
    shift = 0.5 * (0.08 - l_eff) ** 2 + 0.1 * (0.2 - l_eff) ** 2  # parallel axis [kg m^2]
    assert r.I2 == pytest.approx(0.5 * 0.08**2 / 2 + shift)
    assert r.I1 == pytest.approx(0.5 * 0.16**2 / 2 + shift)
    assert r.I3 == pytest.approx(0.5 * 0.16**2 / 2)


def test_default_file_holds_the_paper_robot() -> None:
    p = load_params()
    assert p.robot == RobotParams()
    assert isinstance(p.seed, int)


def test_file_values_and_ros_layout(tmp_path: Path) -> None:
    p = load_params(_write(tmp_path, ROBOT_YAML.format(M=0.7)))
    assert p.robot.body_mass == 0.7 and p.seed == 7
    assert p.sensors.imu_rate == 200.0 and p.sensors.gyro_sensitivity == 131.0
    assert p.sim.substeps == 3 and p.sim.dt == 0.25e-3


def test_a_retired_sim_dt_is_accepted_only_at_ts() -> None:
    # Ts has one owner (twipr_msgs_py.topics.PI_PERIOD); an older file may still say it
    assert params_from_mapping({"sim": {"dt": 0.25e-3, "substeps": 3}}).sim.substeps == 3
    with pytest.raises(ParameterError, match=r"sim\.dt = 0\.001: the plant step is Ts"):
        params_from_mapping({"sim": {"dt": 1e-3}})


@pytest.mark.parametrize(
    ("mass", "match"),
    [("-0.5", r"robot\.body_mass = -0\.5 kg must be positive"),
     ("0", r"robot\.body_mass = 0\.0 kg must be positive"),
     (".nan", r"robot\.body_mass must be finite"),
     ("'heavy'", r"robot\.body_mass must be a number \[kg\], got str"),
     ("true", r"robot\.body_mass must be a number")],
)
def test_bad_mass_is_a_clear_parameter_error(tmp_path: Path, mass: str, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        load_params(_write(tmp_path, ROBOT_YAML.format(M=mass)))


def test_a_params_file_overrides_only_what_it_names(tmp_path: Path) -> None:
    text = ROBOT_YAML.format(M=0.7).replace("      imu_rate: 200.0\n", "")
    p = load_params(_write(tmp_path, text))
    assert p.robot.body_mass == 0.7 and p.sensors.imu_rate == SensorParams().imu_rate
    partial = _write(tmp_path, "/**:\n  ros__parameters:\n    robot:\n      floor_slope: 0.05\n")
    p = load_params(partial)
    assert p.robot.floor_slope == 0.05 and p.robot == RobotParams(floor_slope=0.05)


def test_unknown_key_is_a_typo_error(tmp_path: Path) -> None:
    text = ROBOT_YAML.format(M=0.5).replace("      imu_rate: 200.0", "      imu_rat: 200.0")
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) sensors\.imu_rat "):
        load_params(_write(tmp_path, text))


def test_errors_are_value_errors_with_one_line() -> None:
    with pytest.raises(ValueError) as exc:
        RobotParams(wheel_radius=-0.033)
    assert "\n" not in str(exc.value) and "robot.wheel_radius" in str(exc.value)
    with pytest.raises(ParameterError, match="out of its valid range"):
        RobotParams(floor_slope=1.0)
    with pytest.raises(ParameterError, match=r"sim\.substeps must be an integer"):
        SimParams(substeps=1.5)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"sim\.integrator must be one of"):
        SimParams(integrator="euler")
    with pytest.raises(ParameterError, match="seed"):
        TwiprParams(seed=-1)
    with pytest.raises(ParameterError, match=r"sensors\.noise_enabled must be true or false"):
        SensorParams(noise_enabled=1)  # type: ignore[arg-type]


def test_ints_are_accepted_for_floats_and_stored_as_float() -> None:
    r = RobotParams(body_mass=1)
    assert isinstance(r.body_mass, float) and r.body_mass == 1.0


def test_flat_names_round_trip_and_carry_descriptions_and_ranges() -> None:
    p = TwiprParams(robot=RobotParams(body_mass=0.6), sim=SimParams(substeps=4), seed=3)
    flat = p.as_flat_dict()
    assert flat["robot.body_mass"] == 0.6 and flat["sim.substeps"] == 4 and flat["seed"] == 3
    assert TwiprParams.from_flat_dict(flat) == p
    assert set(flat) == set(PARAMETER_INFO)
    defaults = TwiprParams().as_flat_dict()
    for name, (desc, lo, hi) in PARAMETER_INFO.items():
        assert desc, name
        value = defaults[name]
        if lo is not None:
            assert lo <= value, name
        if hi is not None:
            assert value <= hi, name
    assert "[kg]" in PARAMETER_INFO["robot.body_mass"][0]
    assert PARAMETER_INFO["robot.floor_slope"][1:] == (-math.pi / 4, math.pi / 4)
