"""Current PI designs (paper Sec. 3, Table 2) and the discrete run-time PI at Ts = 0.25 ms."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from scipy.signal import lsim

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_control.current_pi import CurrentPiConfig, DiscretePI, make_current_pi
from twipr_control.pi_analysis import (
    continuous_metrics,
    continuous_step_response,
    discrete_metrics,
    discrete_step_response,
)
from twipr_control.pi_design import (
    WIDE_GA_BOUNDS,
    DesignError,
    PiDesign,
    _step_analytic,
    design_by_name,
    design_ga,
    design_mo,
    design_robust_pi,
    discretize,
    paper_ga,
    step_metrics,
)
from twipr_msgs_py.params.file import read_params_file

K, T, TS = 0.13919, 1.23e-4, 0.25e-3  # eq. (16): [A/V], [s]; current-loop period [s]
V_MAX = 11.1  # [V]


def _zoh_plant_run(ctrl: DiscretePI, refs: list[float], clip: float = V_MAX) -> np.ndarray:
    """Sampled current of the exact ZOH plant under `ctrl`, voltage clipped at ±clip."""
    p = math.exp(-TS / T)
    i, out = 0.0, []
    for r in refs:
        u = min(clip, max(-clip, ctrl.step(r, i)))
        i = K * u + (i - K * u) * p
        out.append(i)
    return np.array(out)


# --------------------------------------------------------------------------- designs


def test_robust_pi_matches_paper_eq21() -> None:
    d = design_robust_pi(K, T, settling_time=1e-3, band=0.02)
    assert d.ti == pytest.approx(T)  # a = 1: Ti = T
    assert d.kp == pytest.approx(3.4563, abs=2e-3)  # paper: kp = 3.4563
    assert d.kp == pytest.approx(T * math.log(50.0) / (K * 1e-3), rel=1e-12)
    assert d.ki == pytest.approx(d.kp / T)
    # a > 1 keeps Ti = a T and eq. (21)
    d2 = design_robust_pi(K, T, a=2.0)
    assert d2.ti == pytest.approx(2 * T)
    assert np.all(np.abs(np.roots([2 * T * T, 2 * T * (1 + K * d2.kp), K * d2.kp]).imag) == 0)


def test_mo_and_paper_ga() -> None:
    mo = design_mo(K, T)
    assert mo.kp == 0.0 and mo.ti is None
    assert 1.0 / mo.ki == pytest.approx(3.4232e-5, rel=1e-3)  # paper: Ti = 2kT = 3.4232e-5
    ga = paper_ga()
    assert (ga.kp, ga.ki) == (0.064, 9936.0)


@pytest.mark.parametrize(
    ("name", "t2_ms", "os_pct"),
    [("robust", 1.000, 0.0), ("mo", 1.037, 4.32), ("ga", 2.422, 0.0)],
)
def test_table2_simulation_column(name: str, t2_ms: float, os_pct: float) -> None:
    m = continuous_metrics(design_by_name(name, K, T), K, T)
    assert m.t_settle * 1e3 == pytest.approx(t2_ms, abs=0.02)
    assert m.overshoot_pct == pytest.approx(os_pct, abs=0.05)


def test_bad_inputs_raise_design_error() -> None:
    for bad in [
        lambda: design_robust_pi(0.0, T),
        lambda: design_robust_pi(K, -T),
        lambda: design_robust_pi(K, T, settling_time=0.0),
        lambda: design_robust_pi(K, T, band=1.5),
        lambda: design_robust_pi(K, T, a=0.5),
        lambda: design_robust_pi("x", T),
        lambda: design_mo(K, float("nan")),
        lambda: design_by_name("pid", K, T),
        lambda: discretize(design_mo(K, T), K, T, TS, method="cancel"),  # complex poles
        lambda: discretize(paper_ga(), K, T, 0.0),
        lambda: DiscretePI(discretize(paper_ga(), K, T, TS), 1.0, -1.0),
        lambda: make_current_pi("robust", K, T, TS, v_max=0.0),
    ]:
        with pytest.raises(DesignError) as exc:
            bad()
        assert isinstance(exc.value, ValueError) and str(exc.value)


# --------------------------------------------------------------------------- metrics


def test_step_metrics_agrees_with_python_control_step_info() -> None:
    sys2 = ct.tf([1.0], [1.0, 0.6, 1.0])  # ζ = 0.3: overshoot exp(−πζ/√(1−ζ²)) = 37.23 %
    t = np.linspace(0.0, 40.0, 8001)
    y = np.asarray(ct.step_response(sys2, t).outputs).reshape(-1)
    ref = ct.step_info(y, T=t, yfinal=1.0)
    m = step_metrics(t, y, final=1.0)
    assert m.t_settle == pytest.approx(ref["SettlingTime"])
    assert m.overshoot_pct == pytest.approx(ref["Overshoot"])
    assert m.overshoot_pct == pytest.approx(37.23, abs=0.01)
    assert math.isnan(step_metrics([0.0, 1.0], [0.0, 0.5], final=1.0).t_settle)


def test_analytic_step_matches_python_control() -> None:
    t = np.linspace(0.0, 10e-3, 2001)
    for kp, ki in [(0.064, 9936.0), (0.0, 29205.0), (3.457, 28106.0), (100.0, 8e5)]:
        _, y = continuous_step_response(PiDesign("x", kp, ki, None), K, T, 10e-3, 2001)
        assert np.max(np.abs(_step_analytic(kp, ki, K, T, t) - y)) < 1e-9


# --------------------------------------------------------------------------- GA search


def test_ga_search_beats_or_matches_paper_within_its_bounds() -> None:
    r = design_ga(K, T, seed=0)
    assert r.itae <= r.paper_itae  # the search is at least as good as 0.064 + 9936/s
    assert r.itae == pytest.approx(4.278e-7, rel=1e-3)
    assert r.paper_itae == pytest.approx(4.385e-7, rel=1e-3)
    assert r.at_bound == (False, True)  # optimum on the ki bound, kp → 0
    assert r.design.ki == pytest.approx(1e4, rel=1e-6) and r.design.kp < 1e-3
    assert r.metrics.overshoot_pct == 0.0
    # the same seed gives the same answer; a wide box exploits the missing voltage limit
    assert design_ga(K, T, seed=0).design == r.design
    w = design_ga(K, T, seed=0, bounds=WIDE_GA_BOUNDS)
    assert w.at_bound[0] and w.itae < 1e-3 * r.paper_itae
    assert w.u_peak > 5 * V_MAX  # asks for ~100 V per A: not a realisable design
    with pytest.raises(DesignError):
        design_ga(K, T, bounds=((1.0, 0.0), (1.0, 2.0)))


# --------------------------------------------------------------------------- discrete


def test_discrete_robust_cancels_zoh_pole_and_places_first_order_pole() -> None:
    g = discretize(design_robust_pi(K, T), K, T, TS)
    assert g.method == "cancel"
    assert g.zero == pytest.approx(math.exp(-TS / T)) and g.zero == pytest.approx(0.131, abs=5e-4)
    r = discrete_step_response(DiscretePI(g, -V_MAX, V_MAX), K, T, duration=5e-3)
    z1 = 0.02 ** (TS / 1e-3)  # the continuous pole −ln(50)/T_set mapped by z = e^(s Ts)
    n = np.arange(r.i.size)
    assert np.max(np.abs(r.i - (1.0 - z1**n))) < 1e-12
    for key in ("sampled", "continuous"):
        m = discrete_metrics(design_robust_pi(K, T), K, T, TS)[key]
        assert m.overshoot_pct == 0.0
        assert m.t_settle <= 1.1e-3


def test_between_samples_current_matches_independent_simulation() -> None:
    ctrl = make_current_pi("mo", K, T, TS, V_MAX)
    r = discrete_step_response(ctrl, K, T, duration=3e-3, substeps=25)
    u_fine = np.repeat(r.u, 25)
    # scipy's lsim with a zero-order-hold input: an independent model of [t_k, t_k+1)
    _, y, _ = lsim(([K], [T, 1.0]), u_fine, r.t_fine[:-1], interp=False)
    assert np.max(np.abs(y - r.i_fine[:-1])) < 1e-9
    assert np.max(np.abs(y[::25] - r.i[:-1])) < 1e-9
    assert r.i_fine.max() == pytest.approx(r.i.max(), abs=1e-3)  # MO peaks near a sample


@pytest.mark.parametrize("name", ["mo", "ga", "robust"])
def test_discrete_metrics_match_the_discrete_transfer_function(name: str) -> None:
    g = discretize(design_by_name(name, K, T), K, T, TS)
    p = math.exp(-TS / T)
    z = ct.tf([1.0, 0.0], [1.0], TS)
    cz = g.kp + g.ki * TS * z / (z - 1)
    gz = K * (1 - p) / (z - p)
    n = 41
    resp = ct.step_response(ct.feedback(cz * gz, 1), np.arange(n) * TS)
    y_tf = np.asarray(resp.outputs).reshape(-1)
    r = discrete_step_response(DiscretePI(g, -V_MAX, V_MAX), K, T, duration=(n - 1) * TS)
    assert np.max(np.abs(y_tf - r.i)) < 1e-9
    m = discrete_metrics(design_by_name(name, K, T), K, T, TS)["sampled"]
    ref = ct.step_info(y_tf, T=resp.time, yfinal=1.0)
    assert m.overshoot_pct == pytest.approx(ref["Overshoot"], abs=1e-9)


def test_naive_discretisations_overshoot_as_reference_says() -> None:
    d = design_robust_pi(K, T)
    be = discrete_metrics(d, K, T, TS, method="backward_euler")["continuous"]
    fe = discrete_metrics(d, K, T, TS, method="forward_euler")["continuous"]
    assert 20.0 < be.overshoot_pct < 45.0 and 20.0 < fe.overshoot_pct < 45.0  # REFERENCE §5
    mo = discrete_metrics(design_mo(K, T), K, T, TS)["continuous"]
    assert mo.overshoot_pct == pytest.approx(10.20, abs=0.05)  # worse than continuous 4.32 %


def test_anti_windup_recovers_without_windup_overshoot() -> None:
    # 2 A is unreachable with 11.1 V (k·11.1 = 1.545 A): 50 ms of saturation, then 1 A.
    refs = [2.0] * 200 + [1.0] * 40
    for name in ("robust", "mo", "ga"):
        good = _zoh_plant_run(make_current_pi(name, K, T, TS, V_MAX), refs)
        assert good[199] == pytest.approx(K * V_MAX, rel=1e-6)
        tail = good[200:]
        m = step_metrics(np.arange(tail.size + 1) * TS, np.r_[good[199], tail], final=1.0)
        assert m.t_settle <= 2.5e-3, name
        assert tail.min() > 0.94, name  # no dive below the new setpoint from a wound-up I
        if name == "robust":
            assert m.t_settle <= 1.1e-3 and tail.min() >= 0.98
    # the same PI without limits (plant still clips): wound up, stuck at 1.545 A for >5 ms
    g = discretize(design_robust_pi(K, T), K, T, TS)
    wound = _zoh_plant_run(DiscretePI(g, -1e9, 1e9), refs)
    assert np.all(wound[200:220] > 1.5)


def test_discrete_pi_limits_reset_and_plain_floats() -> None:
    pi = make_current_pi("robust", K, T, TS, V_MAX)
    for _ in range(100):
        u = pi.step(50.0, 0.0)
        assert -V_MAX <= u <= V_MAX
    assert u == V_MAX and type(u) is float
    assert -V_MAX <= pi.integral <= V_MAX
    pi.reset()
    assert pi.integral == 0.0
    g = pi.gains
    assert pi.step(1.0, 0.0) == pytest.approx(g.kp + g.ki * TS)  # backward-Euler first step


def test_config_section_of_the_params_file() -> None:
    cfg = CurrentPiConfig.from_mapping(read_params_file(DEFAULT_PARAMS_FILE).get("current_pi"))
    assert cfg.design in ("robust", "mo", "ga") and cfg.settling_time == pytest.approx(1e-3)
    assert CurrentPiConfig.from_mapping(None) == CurrentPiConfig()
    for bad in ({"design": "pid"}, {"settling_time": -1}, {"band": 2.0}, {"gain": 1}):
        with pytest.raises(DesignError):
            CurrentPiConfig.from_mapping(bad)


# --------------------------------------------------------------------------- delayed loop


def test_delayed_zoh_matches_the_delayed_transfer_function() -> None:
    """G(z) = k (b0 z + b1) / (z^(n+1) (z − p)) against the step simulation, which holds
    u_{j−n−1} until f·Ts into each interval and u_{j−n} after it."""
    from twipr_control.pi_design import DelayedZoh

    g = discretize(design_mo(K, T), K, T, TS)
    z = ct.tf([1.0, 0.0], [1.0], TS)
    cz = g.kp + g.ki * TS * z / (z - 1)
    for delay in (0.3, 0.5, 1.0, 1.75):
        d = DelayedZoh(K, T, TS, delay)
        b0, b1 = d.b
        assert b0 + b1 == pytest.approx(1.0 - d.p)  # the same DC gain as without delay
        gz = K * (b0 * z + b1) / (z ** (d.n + 1) * (z - d.p))
        n = 41
        resp = ct.step_response(ct.feedback(cz * gz, 1), np.arange(n) * TS)
        r = discrete_step_response(DiscretePI(g, -1e9, 1e9), K, T,  # linear: no limits
                                   duration=(n - 1) * TS, delay=delay)
        assert np.max(np.abs(np.asarray(resp.outputs).reshape(-1) - r.i)) < 1e-9, delay


def test_between_samples_current_with_delay_matches_lsim() -> None:
    ctrl = make_current_pi("ga", K, T, TS, V_MAX)
    sub, delay = 20, 0.5
    r = discrete_step_response(ctrl, K, T, duration=3e-3, substeps=sub, delay=delay)
    # the voltage in force on the fine grid: u_{j−1} for the first half, then u_j
    u_prev = np.r_[0.0, r.u[:-1]]
    u_fine = np.where(np.tile(np.arange(sub) < sub * delay, r.u.size),
                      np.repeat(u_prev, sub), np.repeat(r.u, sub))
    _, y, _ = lsim(([K], [T, 1.0]), u_fine, r.t_fine[:-1], interp=False)
    assert np.max(np.abs(y - r.i_fine[:-1])) < 1e-9


def test_delay_design_is_the_cancel_design_at_zero_delay() -> None:
    d = design_robust_pi(K, T)
    a, b = discretize(d, K, T, TS, "cancel"), discretize(d, K, T, TS, "delay", 0.0)
    assert (a.kp, a.ki) == (b.kp, b.ki)
    assert discretize(d, K, T, TS).method == "cancel"
    assert discretize(d, K, T, TS, delay=0.5).method == "delay"
    pi = make_current_pi("robust", K, T, TS, V_MAX, delay=0.0)
    assert (pi.gains.kp, pi.gains.ki) == (a.kp, a.ki)


@pytest.mark.parametrize("delay", [0.1, 0.25, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0])
def test_delay_design_keeps_the_robust_pi_free_of_overshoot(delay: float) -> None:
    """The paper's method on the delayed sampled plant: the PI zero cancels p, the gain
    is the zero-delay one unless that overshoots, else the largest that does not."""
    from twipr_control.pi_analysis import gains_metrics

    d = design_robust_pi(K, T)
    cancel = discretize(d, K, T, TS, "cancel")
    g = discretize(d, K, T, TS, "delay", delay)
    assert g.zero == pytest.approx(math.exp(-TS / T), rel=1e-12)  # still cancels p
    assert g.kp <= cancel.kp
    m = gains_metrics(DiscretePI(g, -V_MAX, V_MAX), K, T, delay=delay, duration=0.05)
    assert m["continuous"].overshoot_pct < 1e-6 and m["sampled"].overshoot_pct < 1e-6
    assert m["continuous"].t_settle < (1.0 + 1.5 * delay) * 1e-3  # slower, not stuck
    base = gains_metrics(DiscretePI(cancel, -V_MAX, V_MAX), K, T, delay=delay, duration=0.05)
    if base["continuous"].overshoot_pct > 1e-6:  # the zero-delay gain overshoots here
        assert g.kp < cancel.kp
        # ... and the gain is the largest without overshoot: 1 % more overshoots
        bigger = type(g)(g.name, g.kp * 1.01, g.ki * 1.01, g.ts, g.method)
        mb = gains_metrics(DiscretePI(bigger, -V_MAX, V_MAX), K, T, delay=delay,
                           duration=0.05)
        assert mb["continuous"].overshoot_pct > 0.0
    else:
        assert (g.kp, g.ki) == (cancel.kp, cancel.ki)


def test_one_sample_of_delay_as_reference_section_5_says() -> None:
    """REFERENCE §5: with one full sample of delay the same gains overshoot 48 % (robust,
    cancel), 53 % (MO, does not settle in 20 ms) and 8 % (GA)."""
    figs = {name: discrete_metrics(design_by_name(name, K, T), K, T, TS,
                                   method="cancel" if name == "robust" else None,
                                   delay=1.0)["continuous"] for name in ("robust", "mo", "ga")}
    assert figs["robust"].overshoot_pct == pytest.approx(48.25, abs=0.1)
    assert figs["mo"].overshoot_pct == pytest.approx(53.4, abs=0.1)
    assert math.isnan(figs["mo"].t_settle)
    assert figs["ga"].overshoot_pct == pytest.approx(8.1, abs=0.1)


def test_robust_method_and_delay_inputs() -> None:
    for method in ("delay", "cancel", "backward_euler"):
        pi = make_current_pi("robust", K, T, TS, V_MAX, delay=0.5, robust_method=method)
        assert pi.gains.method == method
    assert make_current_pi("mo", K, T, TS, V_MAX, delay=0.5).gains.method == "backward_euler"
    assert CurrentPiConfig().robust_method == "delay"
    with pytest.raises(DesignError):
        make_current_pi("robust", K, T, TS, V_MAX, robust_method="tustin")
    with pytest.raises(DesignError):
        make_current_pi("robust", K, T, TS, V_MAX, delay=-0.1)
    with pytest.raises(DesignError):
        discretize(design_robust_pi(K, T), K, T, TS, "delay", 9.0)
    with pytest.raises(DesignError):
        CurrentPiConfig.from_mapping({"robust_method": "exact"})
