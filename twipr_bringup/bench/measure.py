"""twipr-bench's run: every figure, one section after the other, into the report.

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import datetime as _dt
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from twipr_bringup.bench.graph_bench import (
    _kill_leftovers,
    graph_layout,
    lockstep_run,
    pipelined_params,
    realtime_run,
    recorder_loss,
    skeleton_figures,
    two_hosts_figure,
)
from twipr_bringup.bench.modes import Domains, Mode, _log, _median, _ros_env_defaults
from twipr_bringup.bench.report import _num, build_report, figures_line, machine_info
from twipr_bringup.bench.review_bench import review_figure
from twipr_bringup.bench.runner_bench import runner_figures
from twipr_bringup.progress import progress_bar

__all__ = [
    "measure_all",
]


def measure_all(mode: Mode, quiet: bool = False) -> dict[str, Any]:
    """Every figure of the bench; quiet: no progress bar (--json)."""
    _ros_env_defaults()
    t_bench = time.monotonic()
    machine = machine_info()
    date = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    domains = Domains()
    figs: dict[str, Any] = {}
    det: dict[str, Any] = {}
    how: dict[str, str] = {}
    errors: dict[str, str] = {}
    notes: list[str] = []
    if mode.quick:
        notes.append(f"--quick: graph runs {mode.graph_sim:g} s sim, once each; realtime "
                     f"window {mode.realtime_window:g} s; runner {mode.runner_sim:g} s; batch "
                     f"{mode.batch_runs} x {mode.batch_sim:g} s; review bag: a "
                     f"{mode.review_run_sim:g} s run, its last second repeated to "
                     f"{mode.review_bag_s:g} s; skeleton {mode.skeleton_sim:g} s, 2-PI rows "
                     "and the graph's layout only")
    else:
        notes.append(f"full: graph runs {mode.graph_sim:g} s sim, median of {mode.repeats}; "
                     f"realtime window {mode.realtime_window:g} s; skeleton {mode.skeleton_sim:g}"
                     f" s, median of {mode.skeleton_repeats} for the 2-PI rows and the graph's "
                     "layout")
    tmp = Path(tempfile.mkdtemp(prefix="twipr-bench-"))
    # one step per section below (the pipelined one is skipped on a pipelined graph)
    n_sections = 9 + int(mode.pipelined_run) + int(not mode.quick)
    bar = progress_bar(n_sections, "twipr-bench", unit="section", quiet=quiet)
    _log(f"{'quick' if mode.quick else 'full'} run; ROS_DOMAIN_ID "
         f"{domains.fixed if domains.fixed is not None else 'chosen per run'}; "
         f"scratch {tmp}")

    def section(name: str, fn: Callable[[], None]) -> None:
        bar.set_postfix_str(name)
        t0 = time.monotonic()
        try:
            fn()
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            errors[name] = repr(exc)
            _log(f"{name} failed: {exc!r}")
        det.setdefault("section_wall_s", {})[name] = round(time.monotonic() - t0, 1)
        bar.update()

    try:
        layout = graph_layout()
        det["graph_layout"] = layout

        def skeleton() -> None:
            sk, d = skeleton_figures(mode, domains, layout)
            figs["skeleton"] = sk
            det["skeleton"] = d

        def lockstep(key: str, args: list[str], listeners: int = 1,
                     bag: bool = False) -> None:
            rtfs, runs = [], []
            losses = []
            for i in range(mode.repeats):
                extra = list(args)
                bag_dir = tmp / f"{key}_{i}" / "bag"
                if bag:
                    extra += ["--record", str(bag_dir)]
                rtf, run, d = lockstep_run(extra, mode.graph_sim, domains.next(), listeners)
                if bag:
                    loss = recorder_loss(run, bag_dir) if bag_dir.exists() else {
                        "lost": None, "error": "no bag written"}
                    if loss.get("lost") is None and not d["stopped_cleanly"]:
                        loss["error"] = (f"{loss.get('error')}: the graph did not stop "
                                         "cleanly on SIGINT (" + "; ".join(
                                             d["shutdown"]) + ")")
                    if loss.get("lost") is None:
                        errors["recorder_lost"] = str(loss.get("error"))
                    d["recorder"] = loss
                    losses.append(loss.get("lost"))
                    shutil.rmtree(bag_dir.parent, ignore_errors=True)
                rtfs.append(rtf)
                runs.append(d)
                if not d["stopped_cleanly"]:
                    errors[f"{key}_shutdown"] = (
                        f"run {i + 1}: twipr-bringup exit code {d['exit_code']}: "
                        + ("; ".join(d["shutdown"]) or "see details"))
                _log(f"{key} run {i + 1}/{mode.repeats}: {rtf:.3f}x"
                     + (f", recorder lost {losses[-1]}" if bag else ""))
            figs[key] = _median(rtfs)
            how[key] = (f"{mode.graph_sim:g} s sim, 1 m goal"
                        + (f", median of {mode.repeats} (runs " + ", ".join(
                            f"{x:.2f}" for x in rtfs) + ")" if mode.repeats > 1 else ""))
            det[key] = {"args": ["--wait-for-goal", *args], "sim_s": mode.graph_sim,
                        "runs": runs, "rtfs": rtfs}
            if bag:
                known = [x for x in losses if x is not None]
                figs["recorder_lost"] = max(known) if known else None
                how["recorder_lost"] = ("worst of the recording runs" if mode.repeats > 1
                                        else "the recording run")
                det["recorder_lost"] = {"per_run": losses, "reported": "worst run"}

        def processes_fraction() -> None:
            sk = figs.get("skeleton") or {}
            from twipr_bringup.bench.skeleton import variant_name

            ref = variant_name("processes", layout["pis"], layout["pipelined"])
            p = _num(figs.get("rtf_graph_processes"))
            s = _num(sk.get(ref))
            figs["rtf_graph_processes_vs_skeleton"] = p / s if p is not None and s else None
            det["rtf_graph_processes_vs_skeleton"] = {"skeleton_row": ref}
            how["rtf_graph_processes_vs_skeleton"] = f"vs skeleton {ref}"

        def pipelined() -> None:
            from twipr_bringup.bench.skeleton import variant_name

            params = pipelined_params(tmp)
            if params is None:
                notes.append("no current_loop_delay_samples in the params file: no "
                             "pipelined run")
                return
            key = "rtf_graph_processes_pipelined"
            lockstep(key, ["--params", str(params)])
            how[key] += ", current_loop_delay_samples = 1"
            ref = variant_name("processes", layout["pis"], True)
            p, sk = _num(figs.get(key)), _num((figs.get("skeleton") or {}).get(ref))
            figs[f"{key}_vs_skeleton"] = p / sk if p is not None and sk else None
            how[f"{key}_vs_skeleton"] = f"vs skeleton {ref}"

        def realtime() -> None:
            r = realtime_run(mode.realtime_window, domains.next())
            figs["realtime_achieved_factor"] = r["realtime_achieved_factor"]
            figs["realtime_max_pitch_deg"] = r["realtime_max_pitch_deg"]
            det["realtime"] = r["details"]
            how["realtime_achieved_factor"] = (f"{mode.realtime_window:g} s wall window, "
                                               "1 m goal")
            how["realtime_max_pitch_deg"] = "/ground_truth/odom, every sample"
            _log(f"realtime: {r['realtime_achieved_factor']:.3f}x, max |pitch| "
                 f"{r['realtime_max_pitch_deg']:.2f} deg")

        def runner() -> None:
            f, d = runner_figures(mode, errors)
            figs.update(f)
            for k, info in d.items():
                if "n_runs" in info:
                    how[k] = f"{info['n_runs']} runs x {info['duration']:g} s"
                elif "duration" in info:
                    how[k] = f"{info['duration']:g} s sim"
                if "fallback" in info.get("source", ""):
                    how[k] = how.get(k, "") + " (bench fallback)"
            det.update({f"{k}_info": v for k, v in d.items()})
            _log("runner: " + figures_line(f, "x"))

        def review() -> None:
            wall, d = review_figure(mode, tmp)
            figs["review_60s_bag_s"] = wall
            det["review_60s_bag_s"] = d
            how["review_60s_bag_s"] = (f"{mode.review_bag_s:g} s bag, scaled x"
                                       f"{60.0 / mode.review_bag_s:g}"
                                       if mode.review_bag_s < 60.0 else "60 s bag")
            _log(f"review of a 60 s bag: {wall:.1f} s")

        section("skeleton", skeleton)
        section("rtf_graph_composed", lambda: lockstep("rtf_graph_composed", ["--composed"]))
        section("rtf_graph_processes", lambda: lockstep("rtf_graph_processes", []))
        section("rtf_graph_processes_vs_skeleton", processes_fraction)
        if mode.pipelined_run and not layout["pipelined"]:
            section("rtf_graph_processes_pipelined", pipelined)
        section("rtf_graph_composed_recording",
                lambda: lockstep("rtf_graph_composed_recording", ["--composed"], 2, True))
        from twipr_bringup.viz.bridge import free_port  # its server's port: any free one

        section("rtf_graph_composed_foxglove", lambda: lockstep(
            "rtf_graph_composed_foxglove",
            ["--composed", "--foxglove", "--foxglove-port", str(free_port())], 2))
        section("realtime", realtime)
        if not mode.quick:
            section("rtf_graph_two_hosts", lambda: two_hosts_figure(figs, det, how, notes,
                                                                    domains.next()))
        def sweep() -> None:
            from twipr_bringup.offline.cluster import ProcessCluster
            from twipr_bringup.offline.sweep import sweep_rate

            n, d = mode.batch_runs, mode.batch_sim
            figs["sweep_local_runs_per_s"] = sweep_rate(n, d)
            how["sweep_local_runs_per_s"] = f"{n} runs x {d:g} s, one process per core"
            with ProcessCluster(n_workers=2, logs=tmp) as cluster:
                figs["sweep_cluster_runs_per_s"] = sweep_rate(n, d, cluster=cluster.address)
            how["sweep_cluster_runs_per_s"] = (f"{n} runs x {d:g} s, scheduler + 2 workers "
                                               "(1 thread each), one task per run")
            _log(f"sweep: local {figs['sweep_local_runs_per_s']:.1f} runs/s, cluster "
                 f"{figs['sweep_cluster_runs_per_s']:.1f} runs/s")

        section("runner", runner)
        section("sweep", sweep)
        section("review_60s_bag_s", review)
    finally:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        _kill_leftovers()
    return build_report(figs, quick=mode.quick, machine=machine, date=date, details=det,
                        notes=notes, errors=errors, measured_as=how,
                        wall_s=round(time.monotonic() - t_bench, 1))
