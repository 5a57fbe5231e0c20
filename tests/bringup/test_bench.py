"""twipr-bench plumbing only: the command line and the report built from stubbed figures.

No graph, no runner, no timing (figures are printed by the bench, never asserted).
"""

from __future__ import annotations

import json
import math

import pytest

from twipr_bringup.bench import cli, graph_bench, modes, report

REQUIRED = ("rtf_graph_composed", "rtf_graph_processes", "rtf_graph_composed_recording",
            "rtf_runner_single", "rtf_runner_batch", "rtf_baseline_solve_ivp",
            "realtime_achieved_factor", "recorder_lost", "review_60s_bag_s", "machine", "date")

STUB = {
    "rtf_graph_composed": 3.2, "rtf_graph_processes": 0.7,
    "rtf_graph_composed_recording": 2.5, "rtf_runner_single": 60.0,
    "rtf_runner_batch": 900.0, "rtf_baseline_solve_ivp": 0.5,
    "realtime_achieved_factor": float("nan"), "realtime_max_pitch_deg": 2.6,
    "recorder_lost": 0, "review_60s_bag_s": 12.0,
    "skeleton": {"one_process_2pi": 4.0, "processes_2pi": 0.8},
    "rtf_graph_processes_vs_skeleton": 0.875,
}
MACHINE = {"cpu": "test cpu", "cores": 2, "python": "3.11", "load_average": [0.1, 0.2, 0.3]}


def _report(figures=STUB) -> dict:
    return report.build_report(figures, quick=True, machine=MACHINE,
                              date="2026-01-01T00:00:00+00:00", notes=["stub"],
                              measured_as={"rtf_graph_composed": "2 s sim"})


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--quick", "--json", "--out"):
        assert opt in out


def test_report_has_every_key_and_is_strict_json():
    r = _report()
    assert set(REQUIRED) <= set(r)
    assert r["quick"] is True and r["machine"]["cores"] == 2
    text = json.dumps(r, allow_nan=False)  # NaN became null
    assert json.loads(text)["realtime_achieved_factor"] is None
    assert set(r["targets"]) == set(r["met"]) == {t.name for t in report.TARGETS}


def test_met_per_target():
    met = _report()["met"]
    assert met["composed_lockstep"] is True  # 3.2 >= 3
    assert met["processes_lockstep"] is True  # 0.7 < 1 but 0.875 of the skeleton
    assert met["composed_recording"] is True  # 2.5 >= 2
    assert met["runner_single"] is False  # 60 < 200
    assert met["runner_vs_baseline"] is True  # 60 >= 20 * 0.5
    assert met["runner_batch"] is True  # 900 >= 400
    assert met["recorder"] is True
    assert met["realtime"] is None  # not measured
    assert met["realtime_stays_up"] is True
    worse = _report({**STUB, "rtf_graph_processes_vs_skeleton": 0.5, "recorder_lost": 3,
                     "rtf_baseline_solve_ivp": None, "realtime_max_pitch_deg": 89.0})["met"]
    assert worse["processes_lockstep"] is False and worse["recorder"] is False
    assert worse["runner_vs_baseline"] is None and worse["realtime_stays_up"] is False


def test_missing_figures_are_null():
    r = _report({})
    assert all(r[k] is None for k in REQUIRED if k not in ("machine", "date"))
    assert all(v is None for v in r["met"].values())


def test_table_names_targets_and_verdicts():
    text = report.format_table(_report())
    assert "NOT met" in text and "met" in text and "test cpu" in text
    assert "processes_2pi" in text and "2 s sim" in text


def test_the_bench_prints_rounded_figures():
    import re

    line = report.figures_line({"rtf_runner": 52.94984233541164, "rtf_solve_ivp": 0.6123456,
                               "n": 3, "none": None}, "x")
    assert line == "rtf_runner 52.9x, rtf_solve_ivp 0.612x, n 3x, none n/a", line
    assert not re.search(r"\d\.\d{5}", report.format_table(_report()))


def test_published_lines_are_summed_over_nodes():
    lines = ["[twipr_composed-1] [INFO] [1.0] [twipr_plant]: published: /clock=401 "
             "/twipr/ready=1",
             "[twipr_composed-1] [INFO] [1.0] [twipr_lqr]: published: /plan=1 /twipr/ready=1",
             "[twipr_composed-1] unrelated line"]
    assert graph_bench.published_counts(lines) == {"/clock": 401, "/twipr/ready": 2, "/plan": 1}


def test_domains(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "57")
    assert modes.Domains().next() == 57
    monkeypatch.delenv("ROS_DOMAIN_ID")
    d = modes.Domains()
    ids = [d.next() for _ in range(5)]
    lo, hi = modes.DOMAIN_RANGE
    assert len(set(ids)) == 5 and all(lo <= i < hi for i in ids)


def test_modes_quick_is_shorter():
    q, f = modes.QUICK, modes.FULL
    assert q.quick and not f.quick
    assert q.graph_sim <= f.graph_sim and q.repeats <= f.repeats
    assert not math.isnan(q.review_bag_s) and q.review_bag_s <= 60.0 == f.review_bag_s
