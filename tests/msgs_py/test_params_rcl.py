"""The project's params reader types every scalar as rcl does, and refuses duplicate keys.

The node test reads one file through rcl itself (a node on a private Context with
automatically declared parameters) and through `read_params_file`, value for value and
type for type: the two cannot drift apart.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from twipr_msgs_py.params.file import ParamsFileError, rcl_scalar, read_params_file

# plain scalars where YAML 1.1 (PyYAML) and rcl disagree, and some where they agree
SCALARS = ["1e9", "1.5e3", "0x10", "-0x10", "010", "08", "0o10", "1_000", "0b11", "12:30",
           "inf", "nan", ".inf", "-.Inf", ".NaN", "0x1p3", "yes", "y", "On", "N", "off",
           "null", "~", "abc", "+5", "1.", ".5", "99999999999999999999", "1e999", "1e-999",
           "0", "00", "1.0e-3", "infinity", "0x", "1e"]


def test_scalars_are_typed_as_rcl_types_them() -> None:
    expected = {"1e9": 1e9, "1.5e3": 1500.0, "0x10": 16, "-0x10": -16, "010": 8, "08": 8.0,
                "0o10": "0o10", "1_000": "1_000", "0b11": "0b11", "12:30": "12:30",
                "0x1p3": 8.0, "yes": True, "y": True, "N": False, "null": "null",
                "~": "~", "99999999999999999999": 1e20, "1e999": "1e999", "1.": 1.0}
    for text, want in expected.items():
        got = rcl_scalar(text)
        assert type(got) is type(want) and got == want, (text, got)
    assert math.isnan(rcl_scalar(".NaN")) and rcl_scalar("-.Inf") == -math.inf


def test_quoted_values_stay_strings_and_duplicate_keys_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    a: '1e9'\n    b: \"yes\"\n    c: 1e9\n")
    assert read_params_file(f) == {"a": "1e9", "b": "yes", "c": 1e9}
    f.write_text("/**:\n  ros__parameters:\n    lqr:\n      current_limit: 1.0\n"
                 "      current_limit: 2.0\n")
    with pytest.raises(ParamsFileError, match=r"duplicate key 'current_limit' at line 5"):
        read_params_file(f)
    f.write_text("/**:\n  ros__parameters: {seed: 1}\n/**:\n  ros__parameters: {seed: 2}\n")
    with pytest.raises(ParamsFileError, match="duplicate key"):
        read_params_file(f)


def test_the_reader_and_rcl_agree_on_every_scalar(ctx, tmp_path: Path) -> None:
    from rclpy.node import Node

    f = tmp_path / "scalars.yaml"
    f.write_text("rcl_probe:\n  ros__parameters:\n"
                 + "".join(f"    p{i}: {text}\n" for i, text in enumerate(SCALARS)))
    node = Node("rcl_probe", context=ctx, cli_args=["--ros-args", "--params-file", str(f)],
                automatically_declare_parameters_from_overrides=True)
    try:
        ours = read_params_file(f, "rcl_probe")
        for i, text in enumerate(SCALARS):
            theirs = node.get_parameter(f"p{i}").value
            mine = ours[f"p{i}"]
            same = type(mine) is type(theirs) and (
                mine == theirs or (isinstance(mine, float) and math.isnan(mine)
                                   and math.isnan(theirs)))
            assert same, f"{text!r}: rcl reads {theirs!r}, the project {mine!r}"
    finally:
        node.destroy_node()


@pytest.mark.parametrize(("item", "value"), [
    ("robot.rotor_inertia=3e-7", 3e-7),  # YAML 1.1 alone would read the string '3e-7'
    ("robot.ina219_conversion_time=-1e-6", -1e-6),
    ("robot.gear_ratio=34", 34),
    ("sim.substeps=0x2", 2),
    ("current_pi.design=mo", "mo"),
    ("robot.label='3e-7'", "3e-7"),  # quoted: a string, as in a params file
    ("reference.flag=yes", True),
    ("lqr.q_diag=[1, 2.5e1]", [1, 25.0]),
])
def test_set_values_are_typed_as_in_a_params_file(item: str, value: object) -> None:
    from twipr_msgs_py.params.overrides import parse_set

    key, got = parse_set(item)
    assert key == item.partition("=")[0]
    assert got == value and type(got) is type(value)


def test_a_set_value_out_of_its_range_is_one_line_not_a_type_error() -> None:
    from twipr_msgs_py.params.overrides import apply_sets
    from twipr_sim.params import params_from_mapping

    cfg = apply_sets(read_params_file(), ["robot.ina219_conversion_time=-1e-6"])
    with pytest.raises(ValueError, match="ina219_conversion_time") as info:
        params_from_mapping(cfg)
    assert "got str" not in str(info.value) and "\n" not in str(info.value)
