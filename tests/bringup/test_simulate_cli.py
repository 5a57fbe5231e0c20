"""`twipr-simulate`: its stdout, stderr and exit status (one run as a subprocess, the rest
through its main() in this process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from cli import run_main

from twipr_bringup.metrics import METRIC_KEYS, PAPER_BAR, PLAN_KEYS
from twipr_control.reference import FLOOR_1M_REST_S
from twipr_msgs_py.params.file import read_params_file

REPO = Path(__file__).resolve().parents[2]


def simulate(*args: str) -> subprocess.CompletedProcess:
    """twipr-simulate's main() in this process; the first test runs it as a subprocess."""
    from twipr_bringup.offline.simulate import main

    return run_main(main, *args)

def test_json_output_short_run():
    # short run: balancing and the start of the 1 m move (the full move is test_runner's),
    # in its own process as a user runs it
    out = subprocess.run([sys.executable, "-m", "twipr_bringup.offline.simulate", "--json",
                          "--duration", "1.0", "--seed", "3"], cwd=REPO, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    m = json.loads(lines[0])
    assert tuple(m) == (*METRIC_KEYS, *PLAN_KEYS, "configuration", "balance_events")
    assert m["configuration"] == "twipr" and m["balance_events"] == []
    assert m["fallen"] is False
    assert m["reach_time_s"] is None  # 1 m is not reachable in 1 s
    assert 0.3 < m["final_position_error_m"] < 1.0  # but it has started to move
    assert max(-m["pitch_min_deg"], m["pitch_max_deg"]) <= PAPER_BAR.pitch_abs_deg
    # the plan's rest time lies above the LP floor of resting at 1 m (REFERENCE §7)
    assert FLOOR_1M_REST_S <= m["rest_time_s"] < FLOOR_1M_REST_S + 1.0


def test_human_summary():
    out = simulate("--duration", "0.2", "--goal", "0", "0", "0", "--pi", "mo")
    assert out.returncode == 0, out.stderr
    assert "mo PI" in out.stdout and "final position error" in out.stdout
    assert "fallen:                no" in out.stdout


@pytest.mark.parametrize("args, needle", [
    (["--goal", "nan", "0", "0"], "finite"),
    (["--goal", "1", "inf", "0"], "finite"),
    (["--duration", "-1"], "positive"),
    (["--duration", "0"], "positive"),
    (["--pi", "pid"], "invalid choice"),
    (["--seed", "-3"], ">= 0"),
    (["--params", "/nonexistent/twipr.yaml"], "not found"),
])
def test_bad_input_exits_2_with_one_line(args, needle):
    out = simulate(*args)
    assert out.returncode == 2
    assert out.stdout == ""
    err = out.stderr.strip().splitlines()
    assert len(err) == 1, out.stderr
    assert err[0].startswith("twipr-simulate: error:") and needle in err[0]
    assert "Traceback" not in out.stderr


def _default_with(section: str, key: str, value: object) -> str:
    """The project's params file with one value changed, as YAML text."""
    data = read_params_file(REPO / "twipr_bringup" / "config" / "twipr.yaml", raw=True)
    sec = data["/**"]["ros__parameters"].setdefault(section, {})
    sec[key] = value
    return yaml.safe_dump(data)


@pytest.mark.parametrize("text, needle", [
    (_default_with("robot", "body_mass", -1.0), "body_mass"),
    (_default_with("robot", "bodymass", 0.5), "bodymass"),
    (_default_with("estimation", "q_angle", [1, 2]), "q_angle"),
    (_default_with("estimation", "r_angle", 0.0), "r_angle"),
    ("{not yaml: [", "cannot read"),
])
def test_invalid_params_file_exits_2(tmp_path, text, needle):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    out = simulate("--params", str(f), "--duration", "0.1")
    assert out.returncode == 2, out.stdout
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0], out.stderr
    assert "Traceback" not in out.stderr


def test_the_goal_yaw_is_optional_as_in_twipr_goal():
    out = simulate("--duration", "0.05", "--goal", "0.2", "0.1", "--json")
    assert out.returncode == 0, out.stderr
    assert simulate("--duration", "0.05", "--goal", "0.2", "0.1", "0", "--json").stdout \
        == out.stdout
    for bad in (["--goal", "1"], ["--goal", "1", "0", "0", "5"]):
        res = simulate("--duration", "0.05", *bad)
        assert res.returncode == 2 and "expected X Y [YAW_DEG]" in res.stderr, res.stderr
