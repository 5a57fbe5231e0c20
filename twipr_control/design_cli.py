"""`twipr-design`: the design report (current PIs, linearisation, LQR) from one params file.

    twipr-design [--params FILE] [--json]

Designs from the controller's model (the `model` section, twipr_sim.model: k = 1/R,
T = L/R, the voltage limit `supply_voltage`, the linearisation), Ts from `sim.dt`, the
`current_pi` and `lqr` sections; the `hardware` figures run the designs on the
simulated robot (the `robot` section: its k, T and current_loop_delay_samples). Prints:

- the three current PIs (robust, MO, GA) with their continuous metrics (Table 2
  "Simulation"), the metrics of the ideal discrete loop at Ts (no delay) and, as
  `hardware`, each design's unit step as it runs on the modelled hardware: the gains
  that run (the robust PI designed for the delay) on the loop with
  robot.current_loop_delay_samples of sensing + computation delay (docs/current_loop.md);
  for the robust PI also today's zero-delay design and the paper's continuous gains on
  that hardware, and for all three the delays that reproduce the paper's test overshoots;
- the evolutionary ITAE search beside the paper's GA gains (about 0.5 s, so it always
  runs): once with the bound ki <= 1e4 the paper's result suggests, once with wide bounds;
- the linearisation (A, B) of the model and the LQR gains (u = −K q − K_i ξ, K_i the
  integral action's gain on ξ = ∫(x − x_ref) dt; 0 with lqr.integral_weight 0).

`--json` prints exactly one JSON object. Bad input: exit status 2, one line on stderr.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any

from twipr_control.current_pi import CurrentPiConfig, DiscretePI, current_pi_for_model
from twipr_control.pi_analysis import discrete_metrics, gains_metrics
from twipr_control.pi_design import (
    DESIGN_NAMES,
    WIDE_GA_BOUNDS,
    DiscretePiGains,
    StepMetrics,
    design_by_name,
    design_ga,
    discretize,
)
from twipr_msgs_py.cli import OneLineParser, quiet_cli

__all__ = ["PAPER_TABLE2", "build_report", "format_report", "main"]

PAPER_TABLE2 = {  # Table 2: (T2% [ms], overshoot [%]) in simulation and on the motor
    "robust": {"simulation": (1.0, 0.0), "test": (1.1, 1.36)},
    "mo": {"simulation": (1.04, 4.32), "test": (3.0, 29.92)},
    "ga": {"simulation": (2.42, 0.0), "test": (2.5, 1.0)},
}
HARDWARE_HORIZON = 30e-3  # [s] unit-step length for the hardware figures


def _figures(gains: DiscretePiGains, k: float, T: float, v_max: float, band: float,
             delay: float) -> dict[str, Any]:
    """{t2_ms, overshoot_pct} of the true current, plus `sampled` (what the INA219 sees),
    of `gains` on the loop with `delay` samples."""
    m: dict[str, StepMetrics] = gains_metrics(DiscretePI(gains, -v_max, v_max), k, T,
                                              band=band, delay=delay,
                                              duration=HARDWARE_HORIZON)
    return {**m["continuous"].to_dict(), "sampled": m["sampled"].to_dict()}


def _delay_for_overshoot(gains: DiscretePiGains, k: float, T: float, v_max: float,
                         target_pct: float) -> float | None:
    """The delay [samples] in [0, 1] at which `gains`' true-current overshoot reaches
    `target_pct` (bisection; overshoot grows with the delay there), None if outside."""
    def os_(d: float) -> float:
        return gains_metrics(DiscretePI(gains, -v_max, v_max), k, T, delay=d,
                             duration=HARDWARE_HORIZON)["continuous"].overshoot_pct

    lo, hi = 0.0, 1.0
    if not os_(lo) <= target_pct <= os_(hi):
        return None
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if os_(mid) < target_pct else (lo, mid)
    return round(0.5 * (lo + hi), 4)


def build_report(params_path: str | None = None, ga_seed: int = 0) -> dict[str, Any]:
    """The report as a JSON-ready dict. Raises ValueError subclasses on bad input."""
    import numpy as np

    from twipr_control.lqr import design_lqr, load_lqr_params
    from twipr_control.pi_analysis import continuous_metrics
    from twipr_msgs_py.params.file import read_params_file
    from twipr_sim.model import load_model
    from twipr_sim.params import params_from_mapping
    from twipr_sim.plant import linearize

    data = read_params_file(params_path)
    params = params_from_mapping(data)
    cfg = CurrentPiConfig.from_mapping(data.get("current_pi"))
    lqr_params = load_lqr_params(data.get("lqr"))
    robot = params.robot  # the simulated truth: the hardware figures run on it
    model = load_model(data)  # what the designs assume
    k, T = model.k, model.T  # [A/V], [s]
    Ts = params.sim.dt  # [s]
    v_max = model.supply_voltage  # [V]
    k_hw, T_hw = robot.k, robot.T  # the robot's motor [A/V], [s]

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

    # the modelled hardware: the robot's motor with its sensing + computation delay, of
    # each wheel (fitted: one for both; derived from the driver's timing: the left's and
    # the right's); `hardware` is the left wheel's, `hardware.right` the right's if apart
    driver = robot.driver_delay
    delays = driver.delays  # (left, right) [samples]
    delay = delays[0]
    robust = design_by_name("robust", k, T, cfg.settling_time, cfg.band)

    def hardware(name: str, d: float) -> dict[str, Any]:
        g = current_pi_for_model(model, cfg, Ts, name, driver_delay=d).gains  # what runs
        return {"delay_samples": d, "method": g.method, "kp": g.kp, "ki": g.ki,
                **_figures(g, k_hw, T_hw, v_max, cfg.band, d)}

    def compare(d: float) -> dict[str, Any]:
        out = {}
        for key, method in (("cancel", "cancel"), ("continuous_gains", "backward_euler")):
            g = discretize(robust, k, T, Ts, method)
            out[key] = {"method": method, "kp": g.kp, "ki": g.ki,
                        **_figures(g, k_hw, T_hw, v_max, cfg.band, d)}
        return out

    for name in DESIGN_NAMES:
        pis[name]["hardware"] = {**hardware(name, delay),
                                 "paper_test": dict(zip(("t2_ms", "overshoot_pct"),
                                                        PAPER_TABLE2[name]["test"],
                                                        strict=True))}
    pis["robust"]["hardware"]["compare"] = compare(delay)
    if delays[1] != delay:
        for name in DESIGN_NAMES:
            pis[name]["hardware"]["right"] = hardware(name, delays[1])
        pis["robust"]["hardware"]["right"]["compare"] = compare(delays[1])
    reference = {  # the gains as a designer who ignores the delay runs them
        "robust": discretize(robust, k, T, Ts, "cancel"),
        "mo": discretize(design_by_name("mo", k, T), k, T, Ts),
        "ga": discretize(design_by_name("ga", k, T), k, T, Ts),
    }
    hardware_model = {
        "delay_samples": delay,
        "delay_s": delay * Ts,
        "delays_samples": {"left": delays[0], "right": delays[1]},
        "derived": driver.current_loop_delay_derived,
        "timing_s": {"ina219_conversion": driver.ina219_conversion_time,
                     "ina219_read": driver.ina219_read_time,
                     "compute": driver.controller_compute_time,
                     "pwm_period": 1.0 / driver.pwm_frequency}
        if driver.current_loop_delay_derived else None,
        "at_delay": {str(d): {name: _figures(g, k_hw, T_hw, v_max, cfg.band, d)
                              for name, g in reference.items()} for d in (0.0, 1.0)},
        "delay_for_test_overshoot": {
            name: _delay_for_overshoot(g, k_hw, T_hw, v_max, PAPER_TABLE2[name]["test"][1])
            for name, g in reference.items()},
        "note": ("robust = the zero-delay pole-cancelling design, mo and ga their "
                 "published gains (backward Euler), true current; delay_for_test_overshoot: "
                 "the delay at which each reproduces the paper's test overshoot"),
    }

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

    A, B = linearize(model.as_robot())
    lqr = lqr_params.design(A, B)
    paper = design_lqr(A, B, np.diag(lqr_params.q), np.diag(lqr_params.r))  # eq. (32)
    return {
        "plant": {"k": k, "T": T, "ts": Ts, "v_max": v_max, "pi_in_loop": cfg.design},
        "current_pi": pis,
        "hardware_model": hardware_model,
        "linearization": {"A": np.asarray(A).tolist(), "B": np.asarray(B).tolist()},
        "lqr": {"Q": list(lqr_params.q), "R": list(lqr_params.r),
                "K": np.asarray(lqr.K).tolist(), "integral_weight": lqr.integral_weight,
                "K_i": np.asarray(lqr.K_i).tolist(),
                "integral_limit_a": lqr_params.integral_limit,
                "without_integral": {"K": np.asarray(paper.K).tolist(),
                                     "note": "the paper's LQR (eq. 32): the same Q, R "
                                             "with lqr.integral_weight 0"}},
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
    hm = rep["hardware_model"]
    dl, dr = hm["delays_samples"]["left"], hm["delays_samples"]["right"]
    if hm["derived"]:
        tm = hm["timing_s"]
        how = (f"left {dl:.3f}, right {dr:.3f} samples, derived from the driver's timing "
               f"(conversion {tm['ina219_conversion'] * 1e6:.0f} us / 2, reads of "
               f"{tm['ina219_read'] * 1e6:.0f} us left then right, compute "
               f"{tm['compute'] * 1e6:.0f} us, PWM period {tm['pwm_period'] * 1e6:.0f} us / 2)")
    else:
        how = (f"{hm['delay_samples']:g} samples ({hm['delay_s'] * 1e6:.0f} us, "
               "robot.current_loop_delay_samples)")
    out += [
        "",
        f"On the modelled hardware: voltage applied {how} after its current sample; "
        "true current (sampled) against the paper's test:",
        "design                           method          kp [V/A]  ki [V/(A s)] | T2% true  OS%"
        "   | T2% sampled OS%  | paper test T2%  OS%",
    ]
    rows = [(name, pis[name]["hardware"]) for name in DESIGN_NAMES]
    rows += [(f"robust, {key}", h) for key, h in pis["robust"]["hardware"]["compare"].items()]
    if "right" in pis["robust"]["hardware"]:  # each wheel its own delay: left, then right
        rows = [(f"{n} (left)", h) for n, h in rows]
        rows += [(f"{name} (right)", pis[name]["hardware"]["right"]) for name in DESIGN_NAMES]
        rows += [(f"robust, {key} (right)", h)
                 for key, h in pis["robust"]["hardware"]["right"]["compare"].items()]
    for name, h in rows:
        pt = h.get("paper_test")
        paper = f"{pt['t2_ms']:6.2f} ms {pt['overshoot_pct']:6.2f}" if pt else ""
        sm = h["sampled"]
        out.append(
            f"{name:<32} {h['method']:<15} {h['kp']:9.4f} {h['ki']:12.1f}  | "
            f"{_ms(h['t2_ms'])} ms {h['overshoot_pct']:6.2f} | {_ms(sm['t2_ms'])} ms "
            f"{sm['overshoot_pct']:6.2f} | {paper}")
    fit = hm["delay_for_test_overshoot"]
    out.append("delay that reproduces the paper's test overshoot with the delay-unaware "
               "gains: " + ", ".join(f"{n} {'n/a' if v is None else f'{v:.2f}'}"
                                     for n, v in fit.items()) + " samples")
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
    out.append(f"LQR (u = -K q), Q = diag{tuple(lq['Q'])}, R = diag{tuple(lq['R'])}, the "
               "paper's (eq. 32):")
    for j, row in enumerate(lq["without_integral"]["K"]):
        lead = "  K =" if j == 0 else "     "
        out.append(lead + " [" + " ".join(f"{v:7.3f}" for v in row) + "]")
    out.append("what runs (u = -K q - K_i xi, augmented LQR, docs/robustness.md):")
    for j, row in enumerate(lq["K"]):
        lead = "  K =" if j == 0 else "     "
        out.append(lead + " [" + " ".join(f"{v:7.3f}" for v in row) + "]")
    out.append(f"  integral action: q_xi = {lq['integral_weight']:g}, K_i = "
               f"[{lq['K_i'][0]:.3f} {lq['K_i'][1]:.3f}] A/(m s) on xi = int(x - x_ref) dt, "
               f"|K_i xi| <= {lq['integral_limit_a']:g} A")
    return "\n".join(out)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status (0 ok, 2 bad input)."""
    ap = OneLineParser(prog="twipr-design", description=__doc__.split("\n")[0])
    ap.add_argument("--params", metavar="FILE", default=None,
                    help="ROS params YAML (default: none, every parameter at its declared default)")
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
