"""The run context bringup hands to the recorder, and its text forms (no ROS graph)."""

from __future__ import annotations

import json
from pathlib import Path

from twipr_bringup.bag import run_info as ri
from twipr_bringup.bag.reader import parse_run_info


def _recorder_argv(**cfg: object) -> list[str]:
    from twipr_bringup.launch.bringup import RECORDER, BringupConfig, build_process_specs

    specs = build_process_specs(BringupConfig(**cfg))  # type: ignore[arg-type]
    (rec,) = [s for s in specs if s.name == RECORDER.name]
    return list(rec.argv)


def test_bringup_passes_the_resolved_run_context(tmp_path: Path) -> None:
    argv = _recorder_argv(record=tmp_path / "bag", seed=3, pi="ga", max_bag_size=1000,
                          max_bag_duration=2.5)
    info = json.loads(argv[argv.index("--run-info") + 1])
    assert (info["pi_design"], info["seed"], info["clock_mode"], info["layout"]) == (
        "ga", 3, "lockstep", "processes")
    # the params file after the command line's overrides
    assert info["parameters"]["seed"] == 3
    assert info["parameters"]["current_pi"]["design"] == "ga"
    assert info["parameters"]["robot"]["body_mass"] > 0
    assert all(p.get("seed") == 3 for p in info["node_parameters"].values())
    assert Path(info["params_file"]).is_file() and info["version"]
    assert argv[argv.index("--max-bag-size") + 1] == "1000"
    assert float(argv[argv.index("--max-bag-duration") + 1]) == 2.5
    composed = json.loads((a := _recorder_argv(record=tmp_path / "b", composed=True))[
        a.index("--run-info") + 1])
    assert composed["layout"] == "composed" and composed["pi_design"] == "robust"


def test_record_and_custom_data_round_trip() -> None:
    info = {"pi_design": "mo", "seed": 7, "parameters": {"a": {"b": [1, 2.5]}},
            "goals": [{"t_s": 0.5, "x": 1.0, "y": 0.0, "yaw_deg": 90.0}], "none": None}
    rec = ri.to_record(info)
    assert rec["pi_design"] == "mo" and rec["seed"] == "7" and "none" not in rec
    assert parse_run_info(rec) == {k: v for k, v in info.items() if v is not None}
    custom = ri.to_custom_data(info)
    assert custom["twipr_run.seed"] == "7"
    assert ri.run_label(info) == "mo, seed 7"
    lines = ri.describe(info)
    assert lines[0] == "PI mo, seed 7" and "(1.000 m, 0.000 m, 90.0°) at 0.5000 s" in lines[1]
    assert ri.load_run_info('{"seed": 1}') == {"seed": 1}


def test_command_line_names_the_tool() -> None:
    assert ri.command_line(["/x/bin/twipr-bringup", "--record", "a b"]) == (
        "twipr-bringup --record 'a b'")
    mod = str(Path(ri.REPO) / "twipr_bringup" / "launch" / "bringup.py")
    assert ri.command_line([mod, "--composed"]) == \
        "python -m twipr_bringup.launch.bringup --composed"
