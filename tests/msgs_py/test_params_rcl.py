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
