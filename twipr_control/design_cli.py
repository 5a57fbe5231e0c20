"""`twipr-design`: the design report (current PIs, linearisation, LQR) from one params file.

    twipr-design [--params FILE] [--json]

Reads k = 1/R and T = L/R from the `robot` section, Ts from `sim.dt`, the voltage limit
from `robot.supply_voltage`, the `current_pi` and `lqr` sections, and prints:

- the three current PIs (robust, MO, GA) with their continuous metrics (Table 2
  "Simulation") and the metrics of the discrete loop that actually runs at Ts;
- the evolutionary ITAE search beside the paper's GA gains (about 0.5 s, so it always
  runs): once with the bound ki <= 1e4 the paper's result suggests, once with wide bounds;
- the linearisation (A, B) of the project's own plant and the LQR gain K (u = −K q).

`--json` prints exactly one JSON object. Bad input: exit status 2, one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from twipr_control.current_pi import (
    DESIGN_NAMES,
    WIDE_GA_BOUNDS,
    CurrentPiConfig,
    design_by_name,
    design_ga,
    discrete_metrics,
    discretize,
)

__all__ = ["build_report", "format_report", "main"]


def build_report(params_path: str | None = None, ga_seed: int = 0) -> dict[str, Any]:
    """The report as a JSON-ready dict. Raises ValueError subclasses on bad input."""
    import numpy as np

    from twipr_control.current_pi import continuous_metrics
    from twipr_control.lqr import load_lqr_params
    from twipr_msgs_py.params_file import read_params_file
    from twipr_sim.params import params_from_mapping
    from twipr_sim.plant import linearize

    data = read_params_file(params_path)
    params = params_from_mapping(data)
    cfg = CurrentPiConfig.from_mapping(data.get("current_pi"))
    lqr_params = load_lqr_params(data.get("lqr"))
    robot = params.robot
    k, T = robot.k, robot.T  # [A/V], [s]
    Ts = params.sim.dt  # [s]
    v_max = robot.supply_voltage  # [V]

    pis: dict[str, Any] = {}
    for name in DESIGN_NAMES:
        d = design_by_name(name, k, T, cfg.settling_time, cfg.band)
        g = discretize(d, k, T, Ts)
        cm = continuous_metrics(d, k, T, band=cfg.band)
        dm = discrete_metrics(d, k, T, Ts, v_max, band=cfg.band)
        pis[name] = {
            "kp": d.kp,
            "ki": d.ki,
            "ti": d.ti,
            "continuous": cm.to_dict(),
            "discrete": {
                "method": g.method,
                "ts": Ts,
                "kp": g.kp,
                "ki": g.ki,
                **dm["sampled"].to_dict(),
                "between_samples": dm["continuous"].to_dict(),
            },
        }
    naive = discrete_metrics(design_by_name("robust", k, T, cfg.settling_time, cfg.band),
                             k, T, Ts, v_max, method="backward_euler", band=cfg.band)
    pis["robust"]["discrete"]["naive_backward_euler"] = naive["continuous"].to_dict()

    ga = design_ga(k, T, seed=ga_seed)
    wide = design_ga(k, T, seed=ga_seed, bounds=WIDE_GA_BOUNDS)
    search = ga.to_dict()
    search["wide_bounds"] = {
        key: wide.to_dict()[key]
        for key in ("bounds", "kp", "ki", "itae", "t2_ms", "overshoot_pct", "u_peak_v",
                    "at_upper_bound", "itae_ratio_found_over_paper")
    }
    search["note"] = (
        "The ITAE objective has no voltage limit, so the optimum lies on the upper ki bound "
        "(and kp hits its bound when ki's is wide). With ki <= 1e4 the search finds kp ~ 0, "
        "ki = 1e4, a slightly lower ITAE than the paper's 0.064 + 9936/s: the paper's GA sat "
        "near that bound and stopped short of it. The loop runs the paper's gains."
    )
    pis["ga_search"] = search

    A, B = linearize(robot)
    lqr = lqr_params.design(A, B)
    return {
        "plant": {"k": k, "T": T, "ts": Ts, "v_max": v_max, "pi_in_loop": cfg.design},
        "current_pi": pis,
        "linearization": {"A": np.asarray(A).tolist(), "B": np.asarray(B).tolist()},
        "lqr": {"Q": list(lqr_params.q), "R": list(lqr_params.r),
                "K": np.asarray(lqr.K).tolist()},
    }


def _ms(x: float | None) -> str:
    return "   n/a" if x is None else f"{x:6.3f}"


def format_report(rep: dict[str, Any]) -> str:
    """Human-readable text of `build_report`'s dict."""
    pl = rep["plant"]
    pis = rep["current_pi"]
    out = [
        f"Current loop plant (eq. 15): k = {pl['k']:.5f} A/V, T = {pl['T'] * 1e3:.4f} ms, "
        f"Ts = {pl['ts'] * 1e3:.3f} ms, |u| <= {pl['v_max']:.2f} V; "
        f"runs: {pl['pi_in_loop']}",
        "",
        "design   kp [V/A]  ki [V/(A s)]  Ti [s]      | continuous T2%  OS%  "
        "| discrete (method)  T2% sampled  OS%  T2% true  OS%",
    ]
    for name in DESIGN_NAMES:
        d = pis[name]
        c, q = d["continuous"], d["discrete"]
        bs = q["between_samples"]
        ti = "None" if d["ti"] is None else f"{d['ti']:.4e}"
        out.append(
            f"{name:<7} {d['kp']:9.4f} {d['ki']:12.1f}  {ti:<11} | {_ms(c['t2_ms'])} ms  "
            f"{c['overshoot_pct']:5.2f} | {q['method']:<15} {_ms(q['t2_ms'])} ms  "
            f"{q['overshoot_pct']:5.2f}  {_ms(bs['t2_ms'])} ms {bs['overshoot_pct']:5.2f}"
        )
    nv = pis["robust"]["discrete"]["naive_backward_euler"]
    out.append(f"(robust PI run with its continuous gains, backward Euler: T2% "
               f"{_ms(nv['t2_ms'])} ms, overshoot {nv['overshoot_pct']:.1f} %)")
    s = pis["ga_search"]
    w = s["wide_bounds"]
    out += [
        "",
        f"GA search ({s['method']}, seed {s['seed']}, horizon {s['horizon_ms']:g} ms, "
        f"{s['nfev']} evaluations):",
        f"  bounds kp {s['bounds']['kp']}, ki {s['bounds']['ki']}: kp = {s['kp']:.4g}, "
        f"ki = {s['ki']:.1f}, ITAE {s['itae']:.4e} (paper 0.064 + 9936/s: "
        f"{s['paper']['itae']:.4e}, ratio {s['itae_ratio_found_over_paper']:.3f}), "
        f"T2% {_ms(s['t2_ms'])} ms",
        f"  bounds kp {w['bounds']['kp']}, ki {w['bounds']['ki']}: kp = {w['kp']:.4g}, "
        f"ki = {w['ki']:.1f}, ITAE {w['itae']:.4e}, T2% {_ms(w['t2_ms'])} ms, "
        f"peak voltage {w['u_peak_v']:.1f} V per A",
        f"  {s['note']}",
        "",
        "Linearisation q = [x, th, psi, xd, thd, psid], u = [i_L, i_R] (eq. 28-29):",
    ]
    for name, M in (("A", rep["linearization"]["A"]), ("B", rep["linearization"]["B"])):
        for j, row in enumerate(M):
            lead = f"  {name} =" if j == 0 else "     "
            out.append(lead + " [" + " ".join(f"{v:9.3f}" for v in row) + "]")
    lq = rep["lqr"]
    out.append(f"LQR (u = -K q), Q = diag{tuple(lq['Q'])}, R = diag{tuple(lq['R'])}:")
    for j, row in enumerate(lq["K"]):
        lead = "  K =" if j == 0 else "     "
        out.append(lead + " [" + " ".join(f"{v:7.3f}" for v in row) + "]")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status (0 ok, 2 bad input)."""
    ap = argparse.ArgumentParser(prog="twipr-design", description=__doc__.split("\n")[0])
    ap.add_argument("--params", metavar="FILE", default=None,
                    help="ROS params YAML (default: the project's twipr_bringup/config/twipr.yaml)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--ga-seed", type=int, default=0, help="seed of the GA search (default 0)")
    args = ap.parse_args(argv)
    try:
        rep = build_report(args.params, ga_seed=args.ga_seed)
    except (ValueError, TypeError, KeyError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"twipr-design: error: {msg}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rep, allow_nan=False))
    else:
        print(format_report(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
