"""Sweeps (twipr_bringup.offline.sweep): streamed rows, resume, and a real Dask cluster.

The cluster is a `dask scheduler` and two `dask worker` processes on 127.0.0.1, started
here with the console scripts as a user starts them (one module-scoped cluster). The
sweep is small: a few short runs of a 0.3 m move with a drawn payload.
"""

from __future__ import annotations

import json
import socket
import textwrap
import time
from pathlib import Path

import pytest

from twipr_bringup.offline.cluster import ClusterError, ProcessCluster, connect
from twipr_bringup.offline.scenario import load_scenario
from twipr_bringup.offline.sweep import STREAM_FILE, SweepError, read_stream, run_sweep
from twipr_bringup.session import scenario_cli

RUNS = 6
SCENARIO = """\
name: tiny_sweep
pi: robust
duration: 0.6
goals:
  - {t: 0.0, x: 0.3, y: 0.0, yaw: 0.0}
spread:
  robot.payload_mass: {uniform: [0.0, 0.2]}
  sensors.current_noise_std: {uniform: [0.5, 2.0], relative: true}
expect: {fallen: false}
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "tiny.yaml"
    p.write_text(textwrap.dedent(SCENARIO), encoding="utf-8")
    return load_scenario(p)


@pytest.fixture(scope="module")
def local_rows(tiny):
    """The reference: the sweep in this process, one run after the other."""
    sweep = run_sweep(tiny, RUNS, processes=1)
    assert sweep.complete and [r["i"] for r in sweep.rows] == list(range(RUNS))
    return sweep.rows


def _rows(path: Path) -> list[dict]:
    return read_stream(path)[1]


def test_rows_stream_to_the_file_and_hold_draw_seed_design_metrics(tiny, local_rows, tmp_path):
    out = tmp_path / STREAM_FILE
    seen = []
    sweep = run_sweep(tiny, RUNS, out_file=out, processes=2,
                      on_row=lambda row, done, total: seen.append((row["i"], len(_rows(out)))))
    # each row is in the file when the callback hears of it (written as it finished)
    assert sorted(i for i, _ in seen) == list(range(RUNS))
    assert [n for _, n in seen] == list(range(1, RUNS + 1))
    header, rows, _ = read_stream(out)
    assert header["scenario"] == "tiny_sweep" and header["total"] == RUNS
    assert sorted(rows, key=lambda r: r["i"]) == local_rows == sweep.rows
    r = local_rows[3]
    assert set(r) == {"i", "pi", "seed", "draw", "metrics", "met", "failures"}
    assert r["pi"] == "robust" and r["seed"] == 3 and set(r["draw"]) == set(tiny.draws(1)[0])
    assert r["draw"] == tiny.draws(RUNS)[3] and "reach_time_s" in r["metrics"]


def test_interrupted_sweep_resumed_has_each_run_once_and_identical(tiny, local_rows, tmp_path):
    out = tmp_path / STREAM_FILE

    def stop_after_two(row, done, total):
        if done == 2:
            raise KeyboardInterrupt

    first = run_sweep(tiny, RUNS, out_file=out, processes=1, on_row=stop_after_two)
    assert first.interrupted and not first.complete and len(first.rows) == 2
    # a kill while a row was being written leaves half a line: it is dropped, then redone
    with out.open("a", encoding="utf-8") as f:
        f.write('{"i": 2, "pi": "robust", "se')
    with pytest.raises(SweepError, match="--resume"):
        run_sweep(tiny, RUNS, out_file=out, processes=1)
    ran = []
    second = run_sweep(tiny, RUNS, out_file=out, resume=True, processes=1,
                       on_row=lambda row, done, total: ran.append(row["i"]))
    assert second.complete and second.resumed == 2 and sorted(ran) == list(range(2, RUNS))
    rows = _rows(out)
    assert sorted(r["i"] for r in rows) == list(range(RUNS))  # each once
    assert sorted(rows, key=lambda r: r["i"]) == local_rows == second.rows
    # another sweep's file is refused, naming why
    with pytest.raises(SweepError, match="another sweep"):
        run_sweep(tiny, RUNS + 1, out_file=out, resume=True, processes=1)


def test_cli_interrupt_and_bad_input_say_one_line_and_present_nothing_as_complete(
        tiny, tmp_path, capsys, monkeypatch):
    import twipr_bringup.offline.sweep as sw

    real = sw._local_results

    def interrupted(specs, processes):
        for n, item in enumerate(real(specs, processes)):
            if n == 1:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(sw, "_local_results", interrupted)
    out = tmp_path / "o"
    assert scenario_cli.main([str(tiny.path), "--runs", str(RUNS), "--out", str(out)]) == 130
    cap = capsys.readouterr()
    assert cap.out == "" and "interrupted after 1 of 6 runs, no result" in cap.err
    assert not (out / "results.json").exists() and len(_rows(out / STREAM_FILE)) == 1
    monkeypatch.setattr(sw, "_local_results", real)
    assert scenario_cli.main([str(tiny.path), "--runs", str(RUNS), "--out", str(out), "--resume",
                     "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["runs"]) == RUNS and rep["met"]
    for argv, word in ((["--runs", "0"], "--runs"), (["--resume"], "--resume needs"),
                       (["--cluster", "nowhere"], "not a scheduler address")):
        try:
            rc = scenario_cli.main([str(tiny.path), *argv])
        except SystemExit as exc:  # argparse's own errors exit from the parser
            rc = exc.code
        assert rc == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and word in err and "Traceback" not in err


def test_unreachable_scheduler_is_one_error(tiny):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=f"cannot reach the Dask scheduler at tcp://127.0.0.1:"
                                         f"{port}"):
        connect(f"127.0.0.1:{port}", timeout=0.5)
    assert time.monotonic() - t0 < 30.0  # it gives up (the bound is the timeout, not a speed)


# --------------------------------------------------------------------------- the cluster


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers (no nanny: a killed worker stays dead), as processes
    started with the dask console scripts."""
    with ProcessCluster(n_workers=2, logs=tmp_path_factory.mktemp("dask")) as c:
        yield c


def test_cluster_sweep_gives_exactly_the_local_runs(tiny, local_rows, cluster, tmp_path):
    out = tmp_path / STREAM_FILE
    sweep = run_sweep(tiny, RUNS, out_file=out, cluster=cluster.address)
    assert sweep.complete and sweep.rows == local_rows
    assert sorted(_rows(out), key=lambda r: r["i"]) == local_rows


def test_batch_api_on_the_cluster_is_the_local_batch(tiny, cluster):
    from twipr_bringup.offline.batch import run_batch

    specs = [tiny.run_spec(*p) for p in tiny.plan(2)]
    assert run_batch(specs, metrics_only=True, cluster=cluster.address) == \
        run_batch(specs, metrics_only=True, processes=1)


# runs in the sweep whose worker B is killed: enough that B still holds some of those the
# scheduler handed it at the start when the first row comes back (a run takes
# milliseconds, so with a handful B may have finished its share by then)
KILL_RUNS = 40


def test_a_worker_killed_mid_sweep_loses_nothing(tiny, cluster, tmp_path):
    local = run_sweep(tiny, KILL_RUNS, processes=1).rows  # the reference, in this process
    client = cluster.client
    victim = cluster.worker_address("w1")
    killed = []

    def kill_b_while_it_runs(row, done, total):
        if killed:
            return
        deadline = time.monotonic() + 60.0
        # the scheduler hands out every run at once, so B is normally busy already; each
        # question is a round trip to the scheduler
        while not client.processing(workers=[victim]).get(victim):
            if time.monotonic() > deadline:
                pytest.fail("worker B never got a run")
        lost = list(client.processing(workers=[victim])[victim])
        cluster.kill("w1")
        killed.append(lost)

    out = tmp_path / STREAM_FILE
    sweep = run_sweep(tiny, KILL_RUNS, out_file=out, cluster=cluster.address,
                      on_row=kill_b_while_it_runs)
    assert killed and killed[0], "the kill came while B was running a run"
    rows = _rows(out)
    assert sorted(r["i"] for r in rows) == list(range(KILL_RUNS))  # every run, once
    assert sweep.complete and sorted(rows, key=lambda r: r["i"]) == local


# --------------------------------------------------------------------------- the report


def test_wilson_interval():
    from twipr_bringup.metrics import wilson

    lo, hi = wilson(10, 20)
    assert (round(lo, 4), round(hi, 4)) == (0.2993, 0.7007)  # the textbook 10/20 interval
    assert wilson(0, 10)[0] == 0.0 and 0.0 < wilson(0, 10)[1] < 0.35
    assert wilson(10, 10)[1] == pytest.approx(1.0) and wilson(0, 0) == (0.0, 1.0)


def test_rank_correlation_finds_the_parameter_that_matters():
    from twipr_bringup.offline.sweep_report import rank_correlations

    rows = [{"met": i < 5, "draw": {"a": float(i), "b": float((7 * i) % 10), "c": 1.0},
             "metrics": {"pitch_min_deg": -i, "pitch_max_deg": 0.5 * i}} for i in range(10)]
    rho = rank_correlations(rows)
    assert rho["a"]["peak_pitch"] == pytest.approx(1.0) and rho["a"]["failure"] > 0.8
    assert abs(rho["b"]["peak_pitch"]) < 0.5 and rho["c"] == {"failure": None,
                                                              "peak_pitch": None}


def test_report_and_the_worst_runs_command_reproduces_the_run(tiny, local_rows, tmp_path,
                                                             capsys):
    import shlex

    from twipr_bringup.offline.simulate import main as simulate
    from twipr_bringup.offline.sweep_report import reproduce_command, worst_rows, write_sweep_report

    page = write_sweep_report(tiny, local_rows, tmp_path).read_text()
    assert "Wilson 95 % CI" in page and "pitch from gravity" in page
    assert "incomplete" not in page and "sweep_histograms" in page
    worst = worst_rows(local_rows, 1)[0]
    cmd = reproduce_command(tiny, worst)
    assert cmd in page
    argv = shlex.split(cmd)
    assert argv[0] == "twipr-simulate"
    assert simulate([*argv[1:], "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert {k: alone[k] for k in worst["metrics"] if k in alone} == \
        {k: v for k, v in worst["metrics"].items() if k in alone}
    part = write_sweep_report(tiny, local_rows[:2], tmp_path / "p", total=RUNS).read_text()
    assert "incomplete: 2 of 6 runs" in part


def test_a_run_line_prints_one_pitch_the_one_it_is_judged_by(tiny):
    from twipr_bringup.offline.scenario import Expect
    from twipr_bringup.offline.scenario_run import RunResult, format_run

    m = {"reach_time_s": 3.4, "final_position_error_m": 0.01, "final_yaw_error_deg": 0.0,
         "pitch_min_deg": -3.81, "pitch_max_deg": 2.05, "yaw_min_deg": 0.0, "yaw_max_deg": 0.0,
         "fallen": False, "pitch_gravity_min_deg": -2.90, "pitch_gravity_max_deg": 3.17}
    fails = Expect(pitch_max_deg=3.0).failures(m)
    line = format_run(tiny, RunResult("robust", 0, {}, m, fails))
    assert "pitch from gravity -2.90..3.17 deg" in line and "3.81" not in line
    assert "|pitch from gravity| 3.17 deg > 3 deg" in line
