"""`twipr-design`: the design report, run as a subprocess like a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twipr_msgs_py.params_file import DEFAULT_PARAMS_FILE

REPO = Path(__file__).resolve().parent.parent


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twipr_control.design_cli", *args],
        cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
    )


@pytest.fixture(scope="module")
def report() -> dict:
    proc = _run("--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)  # exactly one JSON object, nothing else on stdout


def test_json_current_pi_reproduces_table2(report: dict) -> None:
    pi = report["current_pi"]
    assert pi["robust"]["kp"] == pytest.approx(3.4563, abs=2e-3)
    assert pi["robust"]["ti"] == pytest.approx(1.23e-4, rel=1e-9)
    assert pi["mo"]["kp"] == 0.0 and pi["mo"]["ti"] is None
    assert (pi["ga"]["kp"], pi["ga"]["ki"]) == (0.064, 9936.0)
    for name, t2, os_ in (("robust", 1.000, 0.0), ("mo", 1.037, 4.32), ("ga", 2.422, 0.0)):
        assert pi[name]["continuous"]["t2_ms"] == pytest.approx(t2, abs=0.02)
        assert pi[name]["continuous"]["overshoot_pct"] == pytest.approx(os_, abs=0.05)
    d = pi["robust"]["discrete"]
    assert d["method"] == "cancel" and d["overshoot_pct"] == 0.0 and d["t2_ms"] <= 1.1
    assert d["between_samples"]["overshoot_pct"] == 0.0
    assert d["naive_backward_euler"]["overshoot_pct"] > 20.0
    s = pi["ga_search"]
    assert s["itae"] <= s["paper"]["itae"] and s["at_upper_bound"]["ki"] is True
    assert s["wide_bounds"]["u_peak_v"] > report["plant"]["v_max"]


def test_json_linearization_and_lqr(report: dict) -> None:
    A = np.array(report["linearization"]["A"])
    B = np.array(report["linearization"]["B"])
    K = np.array(report["lqr"]["K"])
    assert A.shape == (6, 6) and B.shape == (6, 2) and K.shape == (2, 6)
    # REFERENCE §4: a52 = 176.808, a54 = 403.48, b51 = −548.598
    assert A[4, 1] == pytest.approx(176.808, abs=0.01)
    assert A[4, 3] == pytest.approx(403.48, abs=0.01)
    assert B[4, 0] == pytest.approx(-548.598, abs=0.01)
    assert len(report["lqr"]["Q"]) == 6 and len(report["lqr"]["R"]) == 2
    # the LQR stabilises the linearisation (u = −K q)
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0.0
    assert K[0, 1] == pytest.approx(-3.09, abs=0.02)  # eq. (32) pitch gain


def test_human_readable_default() -> None:
    proc = _run()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for word in ("robust", "mo", "ga", "GA search", "Linearisation", "LQR", "cancel"):
        assert word in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


@pytest.mark.parametrize(
    "text",
    [
        None,  # missing file
        "/**:\n  ros__parameters:\n    robot: [1, 2\n",  # not YAML
        "ROBOT_NEGATIVE_R",
        "PI_BAD_DESIGN",
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path: Path, text: str | None) -> None:
    path = tmp_path / "p.yaml"
    base = DEFAULT_PARAMS_FILE.read_text()
    if text == "ROBOT_NEGATIVE_R":
        text = base.replace("armature_resistance: 7.184424168402902",
                            "armature_resistance: -7.18")
        assert text != base
    elif text == "PI_BAD_DESIGN":
        text = base.replace("design: robust ", "design: pid    ")
        assert text != base
    if text is not None:
        path.write_text(text)
    proc = _run("--params", str(path), "--json")
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twipr-design: error:"), proc.stderr
    assert "Traceback" not in proc.stderr
