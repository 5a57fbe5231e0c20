"""`twipr-design`: the design report, run as a subprocess like a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli import run_main

from twipr_bringup.graph import DEFAULT_PARAMS_FILE

REPO = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    """twipr-design's main() in this process; the report fixture runs it as a subprocess."""
    from twipr_control.design_cli import main

    return run_main(main, *args)

@pytest.fixture(scope="module")
def report() -> dict:
    proc = subprocess.run([sys.executable, "-m", "twipr_control.design_cli", "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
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


def test_json_hardware_figures_of_each_design(report: dict) -> None:
    """`current_pi.<design>.hardware`: the unit step of what runs, on the loop with the
    default sensing + computation delay (0.5 samples); Table 2's test column lies
    between the zero- and one-sample figures (REFERENCE §5)."""
    pi = report["current_pi"]
    for name in ("robust", "mo", "ga"):
        h = pi[name]["hardware"]
        assert h["delay_samples"] == 0.5
        assert h["t2_ms"] is not None and h["overshoot_pct"] >= 0.0
        assert set(h["sampled"]) == {"t2_ms", "overshoot_pct"}
        assert set(h["paper_test"]) == {"t2_ms", "overshoot_pct"}
    rob = pi["robust"]["hardware"]
    assert rob["method"] == "delay" and rob["overshoot_pct"] < 1e-6  # designed for it
    assert rob["kp"] < pi["robust"]["discrete"]["kp"] and 1.0 < rob["t2_ms"] < 1.5
    assert rob["compare"]["cancel"]["overshoot_pct"] == pytest.approx(4.18, abs=0.05)
    assert rob["compare"]["continuous_gains"]["overshoot_pct"] > 20.0
    assert pi["mo"]["hardware"]["overshoot_pct"] == pytest.approx(30.93, abs=0.05)
    assert pi["ga"]["hardware"]["overshoot_pct"] < 0.1
    hm = report["hardware_model"]
    assert hm["delay_s"] == pytest.approx(125e-6)
    one = hm["at_delay"]["1.0"]
    assert one["robust"]["overshoot_pct"] == pytest.approx(48.25, abs=0.1)
    assert one["mo"]["overshoot_pct"] == pytest.approx(53.4, abs=0.1)
    assert one["ga"]["overshoot_pct"] == pytest.approx(8.1, abs=0.1)
    assert hm["at_delay"]["0.0"]["mo"]["overshoot_pct"] == pytest.approx(10.2, abs=0.05)
    fit = hm["delay_for_test_overshoot"]
    assert 0.35 < fit["robust"] < 0.45 and 0.45 < fit["mo"] < 0.55 and 0.7 < fit["ga"] < 0.85


def test_json_hardware_with_the_ideal_loop_is_the_discrete_loop(tmp_path: Path) -> None:
    path = tmp_path / "ideal.yaml"
    path.write_text("/**:\n  ros__parameters:\n    robot:\n"
                    "      current_loop_delay_samples: 0.0\n")
    proc = _run("--params", str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    pi = json.loads(proc.stdout)["current_pi"]
    for name in ("robust", "mo", "ga"):
        h, d = pi[name]["hardware"], pi[name]["discrete"]
        assert (h["method"], h["kp"], h["ki"]) == (d["method"], d["kp"], d["ki"])
        assert h["sampled"]["overshoot_pct"] == pytest.approx(d["overshoot_pct"], abs=1e-9)
        assert h["overshoot_pct"] == pytest.approx(d["between_samples"]["overshoot_pct"],
                                                   abs=1e-9)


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
    # the paper's LQR (eq. 32) stabilises the linearisation (u = −K q)
    K32 = np.array(report["lqr"]["without_integral"]["K"])
    assert np.max(np.linalg.eigvals(A - B @ K32).real) < 0.0
    assert K32[0, 1] == pytest.approx(-3.09, abs=0.02)  # eq. (32) pitch gain
    # what runs: the augmented LQR's K and K_i on ξ = ∫(x − x_ref) dt stabilise the
    # linearisation with the integrator
    lq = report["lqr"]
    Ki = np.array(lq["K_i"])
    assert lq["integral_weight"] > 0.0 and Ki.shape == (2,)
    Aa = np.zeros((7, 7))
    Aa[0, 1] = 1.0
    Aa[1:, 1:] = A - B @ K
    Aa[1:, 0] = -B @ Ki
    assert np.max(np.linalg.eigvals(Aa).real) < 0.0
    assert Ki == pytest.approx(-np.sqrt(lq["integral_weight"] / 2.0) * np.ones(2), rel=1e-6)


def test_human_readable_default() -> None:
    proc = _run()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for word in ("robust", "mo", "ga", "GA search", "Linearisation", "LQR", "cancel",
                 "modelled hardware", "paper test"):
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


def test_json_hardware_with_the_derived_delay_gives_each_wheel_its_figures() -> None:
    """hardware.yaml derives each wheel's delay from the driver's timing (left 0.58, right
    0.892 samples): `hardware` is the left wheel's, `hardware.right` the right's, the
    robust PI designed for each, MO and GA as published."""
    proc = _run("--params", str(Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"), "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    hm = rep["hardware_model"]
    assert hm["derived"] is True and hm["timing_s"]["ina219_read"] == pytest.approx(73e-6)
    assert hm["delays_samples"] == {"left": pytest.approx(0.58), "right": pytest.approx(0.892)}
    pi = rep["current_pi"]
    for name in ("robust", "mo", "ga"):
        left, right = pi[name]["hardware"], pi[name]["hardware"]["right"]
        assert (left["delay_samples"], right["delay_samples"]) == (
            hm["delays_samples"]["left"], hm["delays_samples"]["right"])
    rob = pi["robust"]["hardware"]
    assert rob["kp"] > rob["right"]["kp"]  # designed for each wheel's own delay
    assert rob["overshoot_pct"] < 1e-6 and rob["right"]["overshoot_pct"] < 1e-6
    assert (pi["mo"]["hardware"]["kp"], pi["mo"]["hardware"]["ki"]) == (
        pi["mo"]["hardware"]["right"]["kp"], pi["mo"]["hardware"]["right"]["ki"])
    # the longer delay: MO and GA overshoot more on the right wheel
    for name in ("mo", "ga"):
        h = pi[name]["hardware"]
        assert h["right"]["overshoot_pct"] > h["overshoot_pct"]
