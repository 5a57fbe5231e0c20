"""`twipr-compare SCENARIO [--out DIR] [--json] [--seed N]`: the current-PI designs on one scenario.

Runs the scenario (a file or a shipped name, e.g. `line_1m`) once per compared design
(`COMPARED`), ROS-free, with the same seed and parameters: the paper's three as the
paper gives them (robust-published: its printed robust gains run by backward Euler;
MO and GA: their published gains), none redesigned for a delay the paper could not
know, and this project's own delay-aware robust design ("robust",
current_pi.robust_method: delay) as a fourth. It writes to DIR (default
runs/compare-NAME-TIME):

- the overlays of the paper's Fig. 18-20: compare_position.png, compare_pitch.png,
  compare_yaw.png (`twipr_bringup.review.figures.overlay_figures`, every design in one
  axes each);
- the current loop: hardware_steps.png, each design's unit current step as it runs on
  the modelled hardware (the gains that run, robot.current_loop_delay_samples of delay,
  `twipr_control.pi_analysis.discrete_step_response`), and current_tracking.png, each
  design's left-motor current around the run's largest setpoint change;
- one table, as compare.md, compare.html and compare.json (also printed): Table 2 with
  three columns (the paper's simulation and test columns, and this model's hardware
  figures from `twipr-design`'s report on the scenario's parameters), and per design
  Sec. 5.2's figures: pitch and yaw range, time to goal, smoothness (RMS pitch rate,
  RMS jerk), current-loop overshoot and tracking error in the run.

Exit 0 when the runs ran (whatever they show), 2 on a bad scenario or option.
"""

from __future__ import annotations

import html
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twipr_bringup.graph import CONFIGURATIONS, DEFAULT_PARAMS_FILE, configuration_name
from twipr_bringup.offline.batch import run_batch
from twipr_bringup.offline.runner import RunLog
from twipr_bringup.offline.scenario import (
    EXIT_OK,
    EXIT_USAGE,
    Scenario,
    ScenarioError,
    load_scenario,
)
from twipr_bringup.offline.scenario_run import _clean
from twipr_bringup.progress import progress_bar
from twipr_control.pi_design import DESIGN_NAMES
from twipr_msgs_py.cli import OneLineParser, integer_in, quiet_cli

__all__ = ["COMPARED", "PUBLISHED_ROBUST", "compare", "format_table", "main", "run_data",
           "smoothness"]

PUBLISHED_ROBUST = "robust-published"
"""The label of the paper's printed robust gains run by backward Euler."""

COMPARED: tuple[tuple[str, str, str | None], ...] = (
    *((d, d, None) for d in DESIGN_NAMES),
    (PUBLISHED_ROBUST, "robust", "backward_euler"),
)
"""What `twipr-compare` runs: (label, current-PI design, current_pi.robust_method or None
for the configuration's own). "robust" is the configuration's robust PI (by default the
project's delay-aware design); robust-published the paper's gains as printed."""

DESIGN_NOTE = ("robust: this project's robust PI as configured (current_pi.robust_method; "
               "by default designed for the driver's delay); robust-published: the paper's "
               "printed robust gains by backward Euler; mo, ga: the published gains. Only "
               "robust knows the delay.")
"""The labels, said under the tables."""


def _with_robust_method(sc: Scenario, method: str | None) -> Scenario:
    """The scenario with current_pi.robust_method set to `method` (None: as it is)."""
    import dataclasses

    if method is None:
        return sc
    cfg = dict(sc.config)
    cfg["current_pi"] = {**dict(cfg.get("current_pi") or {}), "robust_method": method}
    return dataclasses.replace(sc, config=cfg)


def run_data(log: RunLog, label: str) -> Any:
    """A `twipr_bringup.review.data.RunData` of a ROS-free run (what a bag of the same run
    would give the review: ground truth, estimate, currents, setpoints, voltages, goal),
    so the review's figures and current-loop metrics work on it unchanged."""
    from twipr_bringup.review.data import BagInfo, Goal, RunData, Signal, Trajectory

    t_ns = np.round(log.t * 1e9).astype(np.int64)
    tf_ns = np.round(log.t_fast * 1e9).astype(np.int64)
    s, e = log.state, log.estimate
    gt = Trajectory(t_ns, s[:, 8].copy(), s[:, 9].copy(), np.unwrap(s[:, 2]), s[:, 1].copy())
    est = Trajectory(t_ns, e[:, 0].copy(), e[:, 1].copy(), np.unwrap(e[:, 2]), e[:, 3].copy())
    sides = ("left", "right")
    currents = {w: Signal(tf_ns, log.current_meas[:, j].copy()) for j, w in enumerate(sides)}
    setpoints = {w: Signal(t_ns, log.setpoints[:, j].copy()) for j, w in enumerate(sides)}
    voltages = {w: Signal(tf_ns, log.voltage[:, j].copy()) for j, w in enumerate(sides)}
    g_ns = round(log.t_goal * 1e9)
    info = BagInfo(path=label, name=label, files=[], topic_types={}, counts={},
                   total_messages=None, start_ns=0, end_ns=int(t_ns[-1]) if t_ns.size else 0,
                   custom={})
    goal = Goal(g_ns, *log.goal, accepted_ns=g_ns)
    return RunData(info, 0, gt, est, currents, setpoints, voltages, [goal])


def smoothness(log: RunLog) -> dict[str, float]:
    """RMS pitch rate [deg/s] and RMS jerk [m/s^3] of the true motion over the run.

    Jerk is the second difference of the true forward speed ẋ at the LQR rate (2.5 ms):
    it carries the current-loop ripple the body feels, so it is the measure that can see
    the inner loop; the pitch rate is the paper's visible smoothness (Fig. 19).
    """
    t, xd, thd = log.t, log.state[:, 3], log.state[:, 4]
    out = {"pitch_rate_rms_deg_s": float(np.degrees(np.sqrt(np.mean(thd ** 2))))}
    if t.size >= 3:
        dt = float(t[1] - t[0])
        jerk = np.diff(xd, 2) / dt ** 2
        out["jerk_rms_m_s3"] = float(np.sqrt(np.mean(jerk ** 2)))
    else:
        out["jerk_rms_m_s3"] = math.nan
    return out


def _design_report(cfg: Mapping[str, Any], out: Path) -> dict[str, Any]:
    """`twipr-design`'s report on the scenario's parameters (written to out/params.yaml)."""
    from twipr_control.design_cli import build_report

    path = out / "params.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": dict(cfg)}}, sort_keys=False),
                    encoding="utf-8")
    return build_report(str(path))


def hardware_step_figure(cfg: Mapping[str, Any], path: Path) -> Path:
    """Each design's unit current step on the modelled hardware (true current between the
    samples as lines, the INA219 samples as dots), overlaid."""
    from twipr_bringup.review.figures import COLORS, new_figure, save_figure
    from twipr_control.current_pi import current_pi_for_model
    from twipr_control.pi_analysis import discrete_step_response
    from twipr_sim.model import load_model
    from twipr_sim.params import params_from_mapping

    p = params_from_mapping(cfg)
    robot = p.robot  # the motor as simulated; the PIs are designed from the model
    model = load_model(cfg)
    delay = robot.current_loop_delays[0]  # the left wheel's (both unless derived apart)
    fig, (ax,) = new_figure()
    for n, (label, design, method) in enumerate(COMPARED):
        pi_cfg = dict(cfg.get("current_pi") or {})
        if method is not None:
            pi_cfg["robust_method"] = method
        pi = current_pi_for_model(model, pi_cfg, p.sim.dt, design, driver_delay=delay)
        r = discrete_step_response(pi, robot.k, robot.T, duration=6e-3, delay=delay)
        c = COLORS[n % len(COLORS)]
        ax.plot(r.t_fine * 1e3, r.i_fine, lw=1.2, color=c, label=f"{label} ({pi.gains.method})")
        ax.plot(r.t * 1e3, r.i, "o", ms=3, color=c)
    for v in (0.98, 1.02):
        ax.axhline(v, color="grey", ls=":", lw=1)
    ax.set(xlabel="time [ms]", ylabel="current / setpoint",
           title=f"Unit current step on the modelled hardware ({delay:g} samples of delay)")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def tracking_figure(logs: Sequence[RunLog], labels: Sequence[str], path: Path,
                    window: float = 0.03) -> Path:
    """The left motor's current in the run, one row per design: setpoint in force, true
    and measured (INA219) current over `window` [s] around the largest setpoint change."""
    from twipr_bringup.review.figures import new_figure, save_figure

    fig, axes = new_figure(len(logs))
    for ax, log, label in zip(axes, logs, labels, strict=True):
        j = int(np.argmax(np.abs(np.diff(log.setpoints[:, 0])))) + 1 if log.t.size > 1 else 0
        t_c = float(log.t[j]) if log.t.size else 0.0
        sel = (log.t_fast >= t_c - window / 2) & (log.t_fast <= t_c + window / 2)
        t_ms = (log.t_fast[sel] - t_c) * 1e3
        ax.step(t_ms, log.current_ref[sel, 0], where="post", color="tab:red", lw=1,
                label="setpoint in force")
        ax.plot(t_ms, log.current_true[sel, 0], color="black", lw=1, label="true")
        ax.plot(t_ms, log.current_meas[sel, 0], ".", ms=2, color="tab:blue", label="INA219")
        ax.set(ylabel="current [A]", title=f"{label}: left motor at t = {t_c:.3f} s")
        ax.legend(loc="best", fontsize=7)
    axes[-1].set(xlabel="time [ms] around the largest setpoint change")
    return save_figure(fig, path)


def with_params(sc: Scenario, params_file: str | Path) -> Scenario:
    """The scenario on another params file (its `set` overrides applied on top), e.g. the
    paper's configuration (twipr_bringup/config/paper.yaml). Raises ScenarioError."""
    import dataclasses

    from twipr_bringup.params_check import check_mapping
    from twipr_msgs_py.params.file import read_params_file
    from twipr_msgs_py.params.overrides import apply_values

    try:
        cfg = apply_values(read_params_file(params_file), sc.sets)
        check_mapping(cfg)
    except (ValueError, OSError) as exc:
        raise sc.error("params", f"{params_file}: {' '.join(str(exc).split())}") from None
    return dataclasses.replace(sc, config=cfg)


def compare_steps(n_beside: int = 0) -> int:
    """Progress steps of a comparison with `n_beside` more configurations: every run, the
    design report, the figures, the tables."""
    return len(COMPARED) * (1 + n_beside) + 3


def compare(sc: Scenario, out: Path, seed: int | None = None,
            processes: int | None = None,
            beside: Mapping[str, Scenario] | None = None,
            progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the compared designs (`COMPARED`) on `sc`, write the figures and tables to
    `out`, return the table as a JSON-ready dict. beside: more configurations by name
    (`with_params`), each run with every design too and labelled "NAME: design";
    progress(step): after each
    of `compare_steps(len(beside))` steps. Raises ScenarioError."""
    from twipr_bringup.review import figures
    from twipr_bringup.review.current_loop import current_loop_metrics
    from twipr_control.design_cli import PAPER_TABLE2

    seed = sc.seeds[0] if seed is None else seed
    out.mkdir(parents=True, exist_ok=True)
    step = progress or (lambda name: None)
    cases = [("", sc), *(beside or {}).items()]
    specs = [(name, _with_robust_method(c, method), d, shown) for name, c in cases
             for shown, d, method in COMPARED]
    labels = [f"{name}: {shown}" if name else shown for name, _, _, shown in specs]
    logs: list[RunLog] = run_batch([c.run_spec(d, seed) for _, c, d, _ in specs],
                                   processes=processes,
                                   progress=lambda done, n: step(f"run {done}/{n}"))
    reports = {}
    for name, c in cases:
        (out / name).mkdir(parents=True, exist_ok=True)
        reports[name] = _design_report(c.config, out / name)
    rep = reports[""]
    step("design report")
    robot = sc.config.get("robot", {})
    supply = float(robot.get("supply_voltage", 11.1))
    limit = float(sc.config.get("lqr", {}).get("current_limit", 1.5))
    runs = [run_data(log, label) for label, log in zip(labels, logs, strict=True)]
    paths = figures.overlay_figures(runs, out)
    paths.append(hardware_step_figure(sc.config, out / "hardware_steps.png"))
    paths.append(tracking_figure(logs, labels, out / "current_tracking.png"))
    step("figures")
    designs: dict[str, Any] = {}
    for (name, c, d, shown), label, log, run in zip(specs, labels, logs, runs, strict=True):
        m = log.metrics()
        cl = current_loop_metrics(run, supply, limit)
        hw = reports[name]["current_pi"][d]["hardware"]
        if shown == PUBLISHED_ROBUST:  # the report's robust PI with the continuous gains
            hw = {**hw, **hw["compare"]["continuous_gains"],
                  **({"right": {**hw["right"], **hw["right"]["compare"]["continuous_gains"]}}
                     if "right" in hw else {})}
        wheels = [cl[w] for w in ("left", "right")]
        rms = [w["tracking_rms_a"] for w in wheels if w.get("tracking_rms_a") is not None]
        mx = [w["tracking_max_a"] for w in wheels if w.get("tracking_max_a") is not None]
        os_ = [w["max_overshoot_pct"] for w in wheels if "max_overshoot_pct" in w]
        designs[label] = {
            "table2": {
                "paper_simulation": dict(zip(("t2_ms", "overshoot_pct"),
                                             PAPER_TABLE2[d]["simulation"], strict=True)),
                "paper_test": dict(zip(("t2_ms", "overshoot_pct"), PAPER_TABLE2[d]["test"],
                                       strict=True)),
                "this_model": {"t2_ms": hw["t2_ms"], "overshoot_pct": hw["overshoot_pct"],
                               "delay_samples": hw["delay_samples"], "method": hw["method"]},
                # each wheel its own derived delay: the right wheel's (the above: left)
                "this_model_right": None if "right" not in hw else {
                    key: hw["right"][key]
                    for key in ("t2_ms", "overshoot_pct", "delay_samples", "method")},
            },
            "run": {
                **m,
                **smoothness(log),
                "current_tracking_rms_a": float(np.mean(rms)) if rms else None,
                "current_tracking_max_a": float(max(mx)) if mx else None,
                # overshoot of the run's setpoint steps >= step_min_a (None: no such step)
                "current_max_overshoot_pct": float(max(os_)) if os_ else None,
                "current_step_min_a": cl["step_min_a"],
                "setpoint_change_max_a": float(np.max(np.abs(np.diff(log.setpoints, axis=0))))
                if log.t.size > 1 else 0.0,
                "met": not c.expect.failures(m),
                "failures": c.expect.failures(m),
            },
        }
    table = _clean({"scenario": sc.to_dict(), "seed": seed, "designs": designs,
                    "design_note": DESIGN_NOTE,
                    "configurations": [name or "default" for name, _ in cases],
                    "delay_samples": rep["hardware_model"]["delay_samples"],
                    "delays_samples": rep["hardware_model"]["delays_samples"],
                    "figures": [str(p) for p in paths]})
    (out / "compare.json").write_text(json.dumps(table, indent=1, allow_nan=False) + "\n",
                                      encoding="utf-8")
    md = format_table(table)
    (out / "compare.md").write_text(md + "\n", encoding="utf-8")
    (out / "compare.html").write_text(_html(table, md, paths, out), encoding="utf-8")
    step("tables")
    return table


def _ma(v: float | None) -> float | None:
    return None if v is None else 1e3 * v


def _f(v: Any, fmt: str) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def format_table(table: Mapping[str, Any]) -> str:
    """The comparison as Markdown: Table 2 (three columns) and the Sec. 5.2 figures."""
    ds = table["designs"]
    wheels = table.get("delays_samples") or {}
    d_l, d_r = wheels.get("left"), wheels.get("right")
    delay = (f"{table['delay_samples']:g}" if d_l is None or d_l == d_r
             else f"left {d_l:.3f}, right {d_r:.3f} (derived from the driver's timing)")
    out = [f"Scenario {table['scenario']['name']}, seed {table['seed']}, current-loop delay "
           f"{delay} samples.", "",
           "Table 2 (current loop, unit step): T2% [ms] / overshoot [%]", "",
           "| design | paper simulation | paper test | this model (hardware) |",
           "|---|---|---|---|"]
    for d, v in ds.items():
        t2 = v["table2"]
        cols = [f"{_f(c['t2_ms'], '.2f')} / {_f(c['overshoot_pct'], '.2f')}"
                for c in (t2["paper_simulation"], t2["paper_test"], t2["this_model"])]
        right = t2.get("this_model_right")
        if right:  # each wheel its own delay: left; right
            cols[2] = (f"{cols[2]} (left); {_f(right['t2_ms'], '.2f')} / "
                       f"{_f(right['overshoot_pct'], '.2f')} (right)")
        out.append(f"| {d} | " + " | ".join(cols) + " |")
    out += ["", "Sec. 5.2 figures of the run (true state):", "",
            "| design | time to goal [s] | final error [cm] | pitch range [deg] | "
            "yaw range [deg] | RMS pitch rate [deg/s] | RMS jerk [m/s³] | current overshoot: "
            "unit step on the hardware / run's steps [%] | largest setpoint change per LQR "
            "tick [mA] | current tracking RMS / max [mA] | expectation |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for d, v in ds.items():
        r = v["run"]
        out.append(
            f"| {d} | {_f(r['reach_time_s'], '.3f')} | "
            f"{_f(100 * r['final_position_error_m'], '.2f')} | "
            f"{r['pitch_min_deg']:.2f} … {r['pitch_max_deg']:.2f} | "
            f"{r['yaw_min_deg']:.3f} … {r['yaw_max_deg']:.3f} | "
            f"{_f(r['pitch_rate_rms_deg_s'], '.3f')} | {_f(r['jerk_rms_m_s3'], '.2f')} | "
            f"{_f(v['table2']['this_model']['overshoot_pct'], '.2f')} / "
            f"{_f(r['current_max_overshoot_pct'], '.1f')} | "
            f"{_f(1e3 * r['setpoint_change_max_a'], '.2f')} | "
            f"{_f(_ma(r['current_tracking_rms_a']), '.2f')} / "
            f"{_f(_ma(r['current_tracking_max_a']), '.1f')}"
            f" | {'met' if r['met'] else 'NOT met'} |")
    out += ["", table.get("design_note", DESIGN_NOTE), "",
            "(run's steps: setpoint changes of at least "
            f"{1e3 * next(iter(ds.values()))['run']['current_step_min_a']:g} mA, as "
            "twipr-review counts them; – = the run has none)"]
    return "\n".join(out)


def _html(table: Mapping[str, Any], md: str, paths: Sequence[Path], out: Path) -> str:
    """A self-contained-enough HTML page: the tables and the PNGs (relative links)."""
    rows: list[str] = []
    body: list[str] = []
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            tag = "th" if not rows else "td"
            rows.append("<tr>" + "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in cells)
                        + "</tr>")
        else:
            if rows:
                body.append("<table>" + "".join(rows) + "</table>")
                rows = []
            if line:
                body.append(f"<p>{html.escape(line)}</p>")
    if rows:
        body.append("<table>" + "".join(rows) + "</table>")
    imgs = "".join(f'<p><img src="{html.escape(str(p.relative_to(out)))}"></p>' for p in paths
                   if p.is_relative_to(out))
    return ("<!doctype html><meta charset='utf-8'><title>twipr-compare "
            f"{html.escape(table['scenario']['name'])}</title><style>table{{border-collapse:"
            "collapse}td,th{border:1px solid #999;padding:2px 6px;font:13px sans-serif}"
            f"</style>{''.join(body)}{imgs}")


_seed = integer_in(0)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `twipr-compare`; returns the exit status."""
    p = OneLineParser(prog="twipr-compare", description=(
        "Run the paper's three current PIs as published (robust-published, MO, GA) and "
        "this project's delay-aware robust PI on one scenario (ROS-free) and write the "
        "Fig. 18-20 overlays, the current-loop figures and one table (Table 2, Sec. 5.2)."))
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario YAML or a shipped name (twipr-scenario --list)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default runs/compare-NAME-TIME)")
    p.add_argument("--seed", type=_seed, default=None,
                   help="noise seed (default: the scenario's first seed)")
    p.add_argument("--json", action="store_true", help="print the table as one JSON object")
    p.add_argument("--beside", action="append", default=[], metavar="CONFIG",
                   help="also run the designs on another configuration: a shipped one by "
                   f"name ({', '.join(CONFIGURATIONS)}) or a params file (repeatable), e.g. "
                   "--beside paper puts the paper's controller beside the default")
    args = p.parse_args(argv)
    try:
        sc = load_scenario(args.scenario)
        out = args.out or Path("runs") / f"compare-{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        beside = {}
        for ref in args.beside:
            path = (DEFAULT_PARAMS_FILE.parent / f"{ref}.yaml" if ref in CONFIGURATIONS
                    else Path(ref))
            beside[configuration_name(path) if ref in CONFIGURATIONS else path.stem] = \
                with_params(sc, path)
        with progress_bar(compare_steps(len(beside)), f"compare {sc.name}", unit="step",
                          quiet=args.json) as bar:
            def advance(name: str) -> None:
                bar.set_postfix_str(name, refresh=False)
                bar.update()

            table = compare(sc, out, seed=args.seed, beside=beside, progress=advance)
    except ScenarioError as exc:
        sys.stderr.write(f"twipr-compare: error: {' '.join(str(exc).split())}\n")
        return EXIT_USAGE
    except (ValueError, TypeError) as exc:
        sys.stderr.write(f"twipr-compare: error: {args.scenario}: {' '.join(str(exc).split())}\n")
        return EXIT_USAGE
    if args.json:
        print(json.dumps(table, allow_nan=False))
    else:
        print(format_table(table))
        print(f"\ntwipr-compare: figures and compare.md/.html/.json in {out}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
