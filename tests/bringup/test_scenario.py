"""Scenario files (twipr-scenario), the three-design comparison (twipr-compare), Monte Carlo.

The loader is tested exhaustively (each bad file gives one line naming file and key);
the shipped scenarios run through the ROS-free runner to their stated outcome (those
whose feature has not landed yet are strict xfails naming the missing piece, so they flip
when it lands); a tiny sweep is checked against its individual runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from twipr_bringup.offline import scenario as scn
from twipr_bringup.offline import scenario_run
from twipr_bringup.offline.batch import RunSpec
from twipr_bringup.offline.runner import ClosedLoop
from twipr_bringup.offline.scenario import (
    Expect,
    ScenarioError,
    load_scenario,
    shipped_scenarios,
)
from twipr_bringup.offline.scenario_run import run_scenario, summarize
from twipr_bringup.session import scenario_cli

# every shipped scenario and how its outcome is tested (monte_carlo_1m: test_sweep;
# hardware_mc: its draws are valid parameters, test_hardware_monte_carlo_draws_are_valid)
RUN_CASES = ("line_1m", "designs_1m", "payload", "motor_errors", "square", "slope_up",
             "slope_down", "push_recovered", "push_fall")


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


GOOD = """\
name: t
duration: 1.0
goals:
  - {t: 0.0, x: 0.2, y: 0.0, yaw: 0.0}
expect: {fallen: false}
"""


def test_every_shipped_scenario_loads_and_is_tested():
    names = {p.stem for p in shipped_scenarios()}
    assert names == set(RUN_CASES) | {"monte_carlo_1m", "hardware_mc"}
    for p in shipped_scenarios():
        sc = load_scenario(p)
        assert sc.name == p.stem and sc.description and sc.expect.to_dict()
    assert load_scenario("line_1m").path == scn.SCENARIO_DIR / "line_1m.yaml"


BAD = [  # (file text, the key the one-line error must name, a word of the reason)
    ("", "", "empty"),
    ("- 1\n", "", "mapping"),
    ("goals: [\n", "line", "YAML"),
    (GOOD + "colour: red\n", "colour", "unknown key"),
    (GOOD.replace("duration: 1.0", "duration: -1"), "duration", "positive"),
    (GOOD.replace("duration: 1.0", "duration: fast"), "duration", "number"),
    ("expect: {fallen: false}\n", "goals", "missing"),
    (GOOD.replace("  - {t: 0.0, x: 0.2, y: 0.0, yaw: 0.0}", "  []").replace("goals:\n", "goals:"),
     "goals", "at least one"),
    (GOOD.replace("x: 0.2, ", ""), "goals[0].x", "missing"),
    (GOOD.replace("x: 0.2", "x: .nan"), "goals[0].x", "finite"),
    (GOOD.replace("yaw: 0.0", "yaw: 0.0, yaw_deg: 3"), "goals[0].yaw_deg", "not both"),
    (GOOD.replace("t: 0.0", "t: 2.0"), "goals[0].t", "not before"),
    (GOOD.replace("t: 0.0", "t: -1"), "goals[0].t", "out of its valid range"),
    (GOOD.replace("x: 0.2", "x: far"), "goals[0].x", "number [m]"),
    (GOOD.replace("yaw: 0.0}", "yaw: 0.0}\n  - {t: 0.0, x: 0.5, y: 0.0}"), "goals[1].t",
     "not after"),
    (GOOD.replace("yaw: 0.0}", "yaw: 0.0, z: 1}"), "goals[0].z", "unknown key"),
    (GOOD + "pushes: [{t: 0.5, force: 1.0}]\n", "pushes[0].duration", "missing"),
    (GOOD + "pushes: [{t: 0.5, force: 1.0, duration: 0}]\n", "pushes[0].duration",
     "positive"),
    (GOOD + "pi: pid\n", "pi", "unknown design"),
    (GOOD + "pi: [robust, robust]\n", "pi", "twice"),
    (GOOD + "pi: [robust, x]\n", "pi[1]", "unknown design"),
    (GOOD + "seeds: [-1]\n", "seeds[0]", ">= 0"),
    (GOOD + "seeds: 1.5\n", "seeds", "integer"),
    (GOOD.replace("expect: {fallen: false}\n", ""), "expect", "missing"),
    (GOOD.replace("{fallen: false}", "{}"), "expect", "at least one"),
    (GOOD.replace("{fallen: false}", "{fallen: 1}"), "expect.fallen", "true or false"),
    (GOOD.replace("{fallen: false}", "{final_error_max: 0}"), "expect.final_error_max",
     "positive"),
    (GOOD.replace("{fallen: false}", "{arrived: true}"), "expect.arrived", "unknown key"),
    (GOOD + "set: {robot.body_mass: -0.5}\n", "robot.body_mass", "set"),
    (GOOD + "set: {robot.body_mas: 0.5}\n", "body_mas", "set"),
    (GOOD + "set: {robot.body_mass.x: 1}\n", "set", "not a section"),
    (GOOD + "set: {robot.body_mass: 0.5, robot.body_mass: 0.6}\n", "robot.body_mass",
     "duplicate key"),
    (GOOD + "params: nowhere.yaml\n", "params", "nowhere.yaml"),
    (GOOD + "spread: {robot.body_mass: {uniform: [1, 0]}}\n", "spread.robot.body_mass.uniform",
     "above"),
    (GOOD + "spread: {robot.body_mass: {normal: [1, -1]}}\n", "spread.robot.body_mass.normal",
     "negative"),
    (GOOD + "spread: {robot.body_mass: {uniform: [1]}}\n", "spread.robot.body_mass.uniform",
     "two numbers"),
    (GOOD + "spread: {robot.body_mass: {poisson: [1, 2]}}\n", "spread.robot.body_mass.poisson",
     "unknown key"),
    (GOOD + "spread: {robot.body_mass: {relative: true}}\n", "spread.robot.body_mass",
     "exactly one"),
    (GOOD + "spread: {robot.nothing: {uniform: [0, 1]}}\n", "spread.robot.nothing",
     "not a parameter"),
    (GOOD + "spread: [1]\n", "spread", "mapping"),
]


@pytest.mark.parametrize(("text", "key", "word"), BAD)
def test_bad_scenario_gives_one_line_naming_file_and_key(tmp_path, capsys, text, key, word):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and key in msg and word in msg, msg
    assert scenario_cli.main([str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("twipr-scenario: error: ") and key in err


def test_missing_file_and_bad_options(tmp_path, capsys):
    assert scenario_cli.main([str(tmp_path / "none.yaml")]) == 2
    assert "cannot read" in capsys.readouterr().err
    p = _write(tmp_path, GOOD)
    with pytest.raises(SystemExit) as exc:
        scenario_cli.main([str(p), "--runs", "0"])
    assert exc.value.code == 2
    assert scenario_cli.main([str(p), "--graph", "--runs", "2"]) == 2


def test_spread_draw_outside_a_parameter_range_stops_before_running(tmp_path):
    p = _write(tmp_path, GOOD + "spread: {robot.body_mass: {uniform: [-2, -1]}}\n")
    sc = load_scenario(p)  # nominal runs are fine
    with pytest.raises(ScenarioError, match=r"spread \(run 0\): .*body_mass"):
        run_scenario(sc, runs=2, processes=1)


def test_expect_failures_name_each_miss():
    m = {"reach_time_s": None, "final_position_error_m": 0.05, "pitch_min_deg": -4.0,
         "pitch_max_deg": 1.0, "yaw_min_deg": 0.0, "yaw_max_deg": 0.5, "fallen": False}
    ex = Expect(reached=True, fallen=True, final_error_max=0.02, reach_time_max=3.6,
                pitch_max_deg=3.0, yaw_max_deg=0.3)
    fails = ex.failures(m)
    assert len(fails) == 6
    assert any("not reached" in f for f in fails) and any("did not fall" in f for f in fails)
    assert Expect(reached=False, final_error_max=0.1, pitch_max_deg=4.0,
                  yaw_max_deg=1.0).failures(m) == []


def test_goals_list_with_one_goal_is_the_single_goal_run():
    loop = ClosedLoop(seed=3)
    a = loop.run((0.3, 0.0, 0.0), duration=0.5, t_goal=0.1)
    b = loop.run(duration=0.5, goals=[(0.1, (0.3, 0.0, 0.0))])
    assert np.array_equal(a.state, b.state) and a.t_goal == b.t_goal and a.goal == b.goal


@pytest.mark.parametrize("name", RUN_CASES)
def test_shipped_scenario_meets_its_expectation(name):
    sc = load_scenario(name)
    results = run_scenario(sc, processes=1)
    assert len(results) == len(sc.designs) * len(sc.seeds)
    for r in results:
        assert r.met, f"{name} {r.design} seed {r.seed}: {r.failures}"


def test_square_visits_every_goal_in_turn():
    sc = load_scenario("square")
    spec = sc.run_spec("robust", sc.seeds[0])
    log = ClosedLoop(spec.params, pi="robust", seed=0, config=spec.config).run(
        duration=sc.duration, goals=spec.goals)
    X, Y = log.state[:, 8], log.state[:, 9]
    for g, nxt in zip(sc.goals, [*sc.goals[1:], None], strict=True):
        before = log.t < (nxt.t if nxt else sc.duration)
        d = np.hypot(X[before] - g.x, Y[before] - g.y)
        assert d.min() <= 0.02, (g, d.min())


def test_sweep_statistics_match_the_individual_runs(tmp_path):
    sc = load_scenario("monte_carlo_1m")
    sc = dataclasses.replace(sc, duration=3.0)
    calls = []
    results = run_scenario(sc, runs=2, processes=2, progress=lambda d, n: calls.append((d, n)))
    n_designs = len(sc.designs)
    assert len(results) == 2 * n_designs and calls[-1] == (len(results), len(results))
    # reproducible draws, the same for every design, inside their bounds
    assert sc.draws(2) == sc.draws(2) and sc.draws(2)[0] != sc.draws(2)[1]
    for i in range(2):
        assert len({json.dumps(r.draw, sort_keys=True) for r in results[i::2]}) == 1
    lo, hi = next(s for s in sc.spread if s.key == "robot.payload_mass").a, 0.25
    assert all(lo <= r.draw["robot.payload_mass"] <= hi for r in results)
    # one run again, alone: the same metrics
    r0 = results[1]
    spec = sc.run_spec(r0.design, r0.seed, r0.draw)
    assert isinstance(spec, RunSpec)
    alone = ClosedLoop(spec.params, pi=r0.design, seed=r0.seed, config=spec.config).run(
        duration=sc.duration, goals=spec.goals).metrics()
    assert alone == r0.metrics
    # the table's statistics from the runs
    summary = summarize(results)
    for d, s in summary.items():
        rs = [r for r in results if r.design == d]
        assert s["runs"] == len(rs) and s["met"] == sum(r.met for r in rs)
        assert s["success_rate"] == s["met"] / len(rs)
        assert s["pitch_abs_max_deg"] == max(  # from gravity: the sweep spreads the slope
            max(abs(r.metrics["pitch_gravity_min_deg"]), abs(r.metrics["pitch_gravity_max_deg"]))
            for r in rs)
        reach = [r.metrics["reach_time_s"] for r in rs if r.metrics["reach_time_s"] is not None]
        assert s["reach_time_s"]["n"] == len(reach)
        if reach:
            assert s["reach_time_s"]["max"] == max(reach)
            assert math.isclose(s["reach_time_s"]["median"], float(np.median(reach)))
    # the report files
    png = scenario_run.sweep_figure(sc, results, tmp_path / "sweep.png")
    assert png.stat().st_size > 0
    table = scenario_run.summary_table(summary)
    assert all(f"| {d} | 2 |" in table for d in sc.designs)


def test_the_monte_carlo_scenario_meets_its_own_expectation_on_its_hardest_draws():
    """`twipr-scenario monte_carlo_1m --runs 50` exited 1: its expectation was the nominal
    robot's 3 deg. Its two hardest draws of the first 60 (3.73 and 3.76 deg; the sweep's
    statistics are test_sweep_statistics_match_the_individual_runs's) meet it."""
    sc = load_scenario("monte_carlo_1m")
    draws = sc.draws(60)
    for i in (11, 56):
        spec = sc.run_spec("robust", sc.seeds[0] + i, draws[i])
        m = ClosedLoop(spec.params, pi="robust", seed=sc.seeds[0] + i, config=spec.config).run(
            duration=sc.duration, goals=spec.goals).metrics()
        assert sc.expect.failures(m) == [], (i, draws[i])
        lean = max(abs(m["pitch_gravity_min_deg"]), abs(m["pitch_gravity_max_deg"]))
        assert lean > 3.0  # what the paper's flat-floor bar would miss


def test_scenario_help_says_what_out_does_without_ros() -> None:
    text = scenario_cli.build_parser().format_help()
    assert "Without --out a ROS-free run writes nothing" in " ".join(text.split())


def test_cli_json_and_exit_codes(tmp_path, capsys):
    ok = _write(tmp_path, GOOD, "ok.yaml")
    assert scenario_cli.main([str(ok), "--json", "--out", str(tmp_path / "o")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["met"] and rep["runs"][0]["met"] and rep["summary"]["robust"]["runs"] == 1
    assert json.loads((tmp_path / "o" / "results.json").read_text()) == rep
    bad = _write(tmp_path, GOOD.replace("{fallen: false}", "{reach_time_max: 0.1}"), "no.yaml")
    assert scenario_cli.main([str(bad)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert "NOT met" in out[0] and "reach time" in out[0] and "0/1 runs met" in out[-1]


def test_compare_writes_figures_and_table_from_the_design_report(tmp_path, monkeypatch):
    from twipr_bringup.offline.compare import PUBLISHED_ROBUST, compare, format_table
    from twipr_control import design_cli
    from twipr_control.design_cli import PAPER_TABLE2
    from twipr_control.pi_design import DESIGN_NAMES

    reports = []  # what twipr-design's report said on the scenario's parameters

    def build_report(path, *a, **kw):
        reports.append((path, real(path, *a, **kw)))
        return reports[-1][1]

    real = design_cli.build_report
    monkeypatch.setattr(design_cli, "build_report", build_report)
    sc = load_scenario(_write(tmp_path, GOOD))
    out = tmp_path / "cmp"
    table = compare(sc, out, processes=1)
    assert list(table["designs"]) == [*DESIGN_NAMES, PUBLISHED_ROBUST]
    for f in ("compare_position.png", "compare_pitch.png", "compare_yaw.png",
              "hardware_steps.png", "current_tracking.png", "compare.md", "compare.html",
              "compare.json"):
        assert (out / f).stat().st_size > 0, f
    (path, rep), = reports
    assert path == str(out / "params.yaml")
    for label, v in table["designs"].items():
        d = "robust" if label == PUBLISHED_ROBUST else label
        hw = rep["current_pi"][d]["hardware"]
        if label == PUBLISHED_ROBUST:  # the paper's printed gains, not the delay-aware ones
            hw = hw["compare"]["continuous_gains"]
            assert v["table2"]["this_model"]["method"] == "backward_euler"
        assert v["table2"]["this_model"]["overshoot_pct"] == hw["overshoot_pct"]
        assert v["table2"]["paper_test"]["t2_ms"] == PAPER_TABLE2[d]["test"][0]
        assert v["run"]["pitch_rate_rms_deg_s"] > 0.0
    # the published robust gains are not the delay-aware design that the default runs
    assert table["designs"]["robust"]["table2"]["this_model"]["method"] != "backward_euler"
    published = ClosedLoop(pi="robust", seed=sc.seeds[0], config={
        **sc.config, "current_pi": {**sc.config.get("current_pi", {}),
                                    "robust_method": "backward_euler"}}).run(
        duration=sc.duration, goals=[(0.0, sc.goals[0].pose)]).metrics()
    assert table["designs"][PUBLISHED_ROBUST]["run"]["pitch_max_deg"] == \
        published["pitch_max_deg"]
    single = ClosedLoop(pi="ga", seed=sc.seeds[0], config=sc.config).run(
        duration=sc.duration, goals=[(0.0, sc.goals[0].pose)]).metrics()
    assert table["designs"]["ga"]["run"]["pitch_max_deg"] == single["pitch_max_deg"]
    md = format_table(table)
    assert md.count("| robust |") == 2 and "paper test" in md


def test_scenarios_run_with_no_ros_package_importable(tmp_path):
    """twipr-scenario (without --graph) is ROS-free, as twipr-simulate is (the package list
    is test_layers.py's), and so is the check of its parameters."""
    import importlib.util
    import subprocess
    import sys

    spec = importlib.util.spec_from_file_location(
        "_layers", Path(__file__).resolve().parents[1] / "test_layers.py")
    layers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(layers)
    code = layers.BLOCK_ROS.format(blocked=layers.ROS_PACKAGES).replace(
        'from twipr_bringup.offline.simulate import main\nrc = main(["--json", "--duration", '
        '"0.5"])',
        'from twipr_bringup.session.scenario_cli import main\n'
        f'rc = main([{str(_write(tmp_path, GOOD))!r}, "--json"])\n'
        # a node's own parameter out of range is refused without ROS too (the nodes'
        # sections are declared in the cores)
        f'bad = main([{str(_write(tmp_path, GOOD))!r}, "--set", "stall_timeout=0.001"])\n'
        'rc = rc if bad == 2 else 100 + bad')
    assert "scenario_cli import main" in code
    out = subprocess.run([sys.executable, "-c", code], cwd=layers.REPO, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"rc": 0, "ros": []}


def test_set_on_the_command_line_goes_on_top_of_the_file(tmp_path, capsys):
    p = _write(tmp_path, GOOD + "set: {robot.payload_mass: 0.1}\n")
    sc = load_scenario(p, ["robot.payload_mass=0.2", "seed=4"])
    assert sc.config["robot"]["payload_mass"] == 0.2 and sc.config["seed"] == 4
    assert load_scenario(p).config["robot"]["payload_mass"] == 0.1
    assert scenario_cli.main([str(p), "--set", "robot.payload_mass=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "robot.payload_mass" in err, err


def test_set_in_the_file_is_typed_as_set_on_the_command_line(tmp_path, capsys):
    # 3e-7 has no dot: YAML 1.1 reads the string '3e-7', rcl (a params file, --set) a number
    p = _write(tmp_path, GOOD + "set:\n  robot.rotor_inertia: 3e-7\n")
    from_file = load_scenario(p).config["robot"]["rotor_inertia"]
    from_cli = load_scenario(_write(tmp_path, GOOD, "plain.yaml"),
                             ["robot.rotor_inertia=3e-7"]).config["robot"]["rotor_inertia"]
    assert type(from_file) is float and from_file == from_cli == 3e-7
    assert scenario_cli.main([str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["met"]
    bad = _write(tmp_path, GOOD + "set:\n  robot.rotor_inertia: 3e-7kg\n", "bad.yaml")
    assert scenario_cli.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("twipr-scenario: error: "), err
    assert "robot.rotor_inertia" in err and "'3e-7kg'" in err, err


def test_hardware_monte_carlo_draws_are_valid():
    # the robot as hardware, drawn: every draw is a valid robot unknown to the controllers
    sc = load_scenario("hardware_mc")
    draws = sc.draws(20)
    for i, draw in enumerate(draws):
        spec = sc.run_spec("robust", sc.seeds[0] + i, draw)
        r = spec.params.robot
        assert 1e-7 <= r.rotor_inertia <= 1e-6 and 0.6 <= r.gear_efficiency <= 0.9
        assert r.battery_cells == 3 and spec.params.sensors.gyro_filter_delay > 0
        assert spec.config.get("model") is None or "rotor_inertia" not in spec.config["model"]
    assert len({d["robot.rotor_inertia"] for d in draws}) == 20
