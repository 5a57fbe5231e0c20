"""LQR design (paper eq. 25-32) and the 2.5 ms controller: against the paper and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_control.lqr import (
    DEFAULT_Q,
    PAPER_K,
    PAPER_Q,
    LqrController,
    LqrDesignError,
    LqrParams,
    LqrParamsError,
    design_lqr,
    load_lqr_params,
)
from twipr_msgs_py.params.file import read_params_file
from twipr_sim.params import RobotParams
from twipr_sim.plant import linearize


@pytest.fixture(scope="module")
def model() -> tuple[np.ndarray, np.ndarray]:
    return linearize(RobotParams())


def test_default_q_reproduces_eq32_with_the_plants_own_linearisation(model):
    A, B = model
    d = design_lqr(A, B, DEFAULT_Q, np.eye(2))
    assert d.K.shape == (2, 6)
    err = np.abs(d.K - PAPER_K)
    assert err.max() <= 0.012, f"K = {d.K}, max deviation {err.max():.4f}"
    # the yaw gain is sqrt(Q_psi / 2) exactly (decoupled chain, R = I)
    assert d.K[1, 2] == pytest.approx(math.sqrt(10.0), rel=1e-6)
    assert d.K[0, 2] == pytest.approx(-math.sqrt(10.0), rel=1e-6)


def test_paper_q_reproduces_all_but_the_yaw_entries(model):
    A, B = model
    K = design_lqr(A, B, PAPER_Q, np.eye(2)).K
    non_yaw = [0, 1, 3, 4]
    assert np.abs(K[:, non_yaw] - PAPER_K[:, non_yaw]).max() <= 0.012
    assert abs(K[1, 5] - PAPER_K[1, 5]) <= 0.012  # ψ̇ gain does not discriminate
    assert K[1, 2] == pytest.approx(1.0, rel=1e-6)  # sqrt(2/2), not the printed 3.16
    assert abs(K[1, 2] - PAPER_K[1, 2]) > 2.0


def test_riccati_solution_and_poles(model):
    A, B = model
    d = design_lqr(A, B, DEFAULT_Q, np.eye(2))
    S = d.S
    assert np.allclose(S, S.T)
    assert np.linalg.eigvalsh(S).min() > 0.0
    residual = S @ B @ B.T @ S - S @ A - A.T @ S - DEFAULT_Q  # eq. (27)
    assert np.abs(residual).max() < 1e-8 * np.abs(S).max()
    assert np.allclose(d.K, B.T @ S)  # eq. (26), R = I
    assert np.all(d.poles.real < 0.0)
    assert np.allclose(np.sort_complex(d.poles), np.sort_complex(np.linalg.eigvals(A - B @ d.K)))
    # open loop has the unstable pendulum pole ≈ +8.07 1/s (REFERENCE §4)
    assert np.linalg.eigvals(A).real.max() == pytest.approx(8.07, abs=0.02)


def test_double_integrator_closed_form():
    # ẍ = u, Q = diag(q1, q2), R = r: K = [sqrt(q1/r), sqrt(q2/r + 2 sqrt(q1/r))]
    q1, q2, r = 9.0, 4.0, 0.25
    d = design_lqr([[0, 1], [0, 0]], [[0], [1]], [q1, q2], [r])
    k1 = math.sqrt(q1 / r)
    assert d.K[0, 0] == pytest.approx(k1, rel=1e-9)
    assert d.K[0, 1] == pytest.approx(math.sqrt(q2 / r + 2 * k1), rel=1e-9)


def test_diagonals_and_matrices_agree(model):
    A, B = model
    a = design_lqr(A, B, np.diag(DEFAULT_Q), [1.0, 1.0]).K
    b = design_lqr(A.tolist(), B.tolist(), DEFAULT_Q, np.eye(2)).K
    assert np.allclose(a, b)


@pytest.mark.parametrize(
    ("A", "B", "Q", "R", "match"),
    [
        (np.eye(2), np.ones((3, 1)), np.eye(2), [1.0], "rows"),
        (np.ones((2, 3)), np.ones((2, 1)), np.eye(2), [1.0], "square"),
        (np.eye(2), np.ones((2, 1)), np.eye(3), [1.0], "Q must be 2x2"),
        (np.eye(2), np.ones((2, 1)), [[1, 1], [0, 1]], [1.0], "symmetric"),
        (np.eye(2), np.ones((2, 1)), [1.0, -1.0], [1.0], "semi-definite"),
        (np.eye(2), np.ones((2, 1)), np.eye(2), [0.0], "positive definite"),
        (np.eye(2), np.ones((2, 1)), np.eye(2), [[1.0, 0.0]], "R must be 1x1"),
        (np.diag([1.0, -1.0]), [[0.0], [1.0]], np.eye(2), [1.0], "not stabilisable"),
        (np.eye(2), np.ones((2, 1)), ["a", "b"], [1.0], "numeric"),
        (np.eye(2) * np.nan, np.ones((2, 1)), np.eye(2), [1.0], "finite"),
    ],
)
def test_design_errors(A, B, Q, R, match):
    with pytest.raises(LqrDesignError, match=match):
        design_lqr(A, B, Q, R)
    assert issubclass(LqrDesignError, ValueError)


def test_undetectable_imaginary_mode_is_reported():
    # ẋ = 0·x + u with Q = 0: the marginal mode is invisible to the cost
    with pytest.raises(LqrDesignError):
        design_lqr([[0.0]], [[1.0]], [0.0], [1.0])


def test_load_lqr_params_defaults_and_file():
    d = load_lqr_params(None)
    assert d == LqrParams()
    assert d.q == (4.0, 3.0, 20.0, 3.5, 0.001, 0.9)
    assert d.current_limit == 1.5
    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    p = load_lqr_params(cfg.get("lqr"))
    assert p == d  # the project file states the defaults
    p2 = load_lqr_params({"q": [1, 2, 3, 4, 5, 6], "r": [2, 3], "current_limit": 1})
    assert p2.q == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0) and p2.r == (2.0, 3.0)
    assert p2.current_limit == 1.0


@pytest.mark.parametrize(
    ("section", "match"),
    [
        ({"q": [1, 2, 3]}, "6 entries"),
        ({"q": "1 2 3 4 5 6"}, "list"),
        ({"q": [1, 2, 3, 4, 5, -6]}, ">= 0"),
        ({"r": [1, 0]}, "> 0"),
        ({"r": [1, float("nan")]}, "finite"),
        ({"current_limit": 0.0}, "> 0"),
        ({"current_limit": True}, "number"),
        ({"current_limit": "big"}, "number"),
        ({"gain": 3}, "unknown"),
        ([1, 2], "mapping"),
    ],
)
def test_load_lqr_params_errors(section, match):
    with pytest.raises(LqrParamsError, match=match):
        load_lqr_params(section)


def test_params_design_matches_direct(model):
    A, B = model
    plain = LqrParams(integral_weight=0.0).design(A, B)
    assert np.allclose(plain.K, design_lqr(A, B, DEFAULT_Q).K) and not plain.K_i.any()


def test_controller_law_matches_numpy(model):
    A, B = model
    K = design_lqr(A, B).K
    c = LqrController(K, current_limit=100.0)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(scale=0.05, size=6)
        q_ref = rng.normal(scale=0.05, size=6)
        u_ff = rng.normal(scale=0.1, size=2)
        i = c.step(q.tolist(), q_ref.tolist(), u_ff.tolist())
        assert np.allclose(i, u_ff - K @ (q - q_ref), atol=1e-12)
        assert all(type(v) is float for v in i)


def test_controller_wraps_yaw_and_clips(model):
    A, B = model
    K = design_lqr(A, B).K
    c = LqrController(K, current_limit=1.5)
    # 179° seen from −179°: the error is −2°, not 358°
    q = [0.0, 0.0, math.radians(179.0), 0.0, 0.0, 0.0]
    q_ref = [0.0, 0.0, math.radians(-179.0), 0.0, 0.0, 0.0]
    i_l, i_r = c.step(q, q_ref, (0.0, 0.0))
    e = math.radians(-2.0)
    assert i_l == pytest.approx(-K[0, 2] * e) and i_r == pytest.approx(-K[1, 2] * e)
    assert not c.saturated
    # 1 m position error asks for 1.41 A·... per wheel beyond the limit → clipped
    i_l, i_r = c.step([-2.0, 0, 0, 0, 0, 0], [0.0] * 6, (0.0, 0.0))
    assert (i_l, i_r) == (-1.5, -1.5) and c.saturated
    i_l, i_r = c.step([0.0] * 6, [0.0] * 6, (3.0, -3.0))
    assert (i_l, i_r) == (1.5, -1.5)
    with pytest.raises(LqrDesignError):
        LqrController(np.ones((2, 5)))
    with pytest.raises(LqrDesignError):
        LqrController(K, current_limit=-1.0)


def test_continuous_gain_is_stable_at_the_2_5ms_lqr_rate(model):
    A, B = model
    K = design_lqr(A, B).K
    Ts = 2.5e-3
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 8))]]) * Ts)
    Ad, Bd = E[:6, :6], E[:6, 6:]
    rho = np.abs(np.linalg.eigvals(Ad - Bd @ K)).max()
    assert rho < 0.999


# --- integral action: the augmented LQR and its anti-windup ------------------------------

def test_augmented_lqr_is_the_lqr_of_the_model_with_the_integrator(model):
    """design_lqr_integral = python-control's `lqr` of the 7-state model
    [ξ̇; q̇] = [[0, e₁ᵀ], [0, A]] [ξ; q] + [0; B] u with Q_a = diag(q_ξ, Q)."""
    import control

    from twipr_control.lqr import DEFAULT_INTEGRAL_WEIGHT, design_lqr_integral

    A, B = model
    d = design_lqr_integral(A, B, DEFAULT_Q, np.eye(2), DEFAULT_INTEGRAL_WEIGHT)
    Aa = np.zeros((7, 7))
    Aa[0, 1] = 1.0
    Aa[1:, 1:] = A
    Ba = np.vstack([np.zeros((1, 2)), B])
    Ka, _, poles = control.lqr(Aa, Ba, np.diag([DEFAULT_INTEGRAL_WEIGHT,
                                                *np.diag(DEFAULT_Q)]), np.eye(2))
    assert np.allclose(np.column_stack([d.K_i, d.K]), Ka, rtol=1e-6, atol=1e-9)
    assert np.allclose(np.sort_complex(d.poles), np.sort_complex(poles), rtol=1e-6)
    assert np.all(d.poles.real < 0.0) and d.poles.size == 7
    # like the yaw gain, the integral gain is sqrt(q_ξ / (R_L + R_R)) (ARE constant term)
    assert d.K_i == pytest.approx([-math.sqrt(DEFAULT_INTEGRAL_WEIGHT / 2.0)] * 2, rel=1e-6)
    assert d.K[0, 2] == pytest.approx(-math.sqrt(10.0), rel=1e-6)  # yaw untouched
    # weight 0 is the paper's LQR exactly
    plain = design_lqr_integral(A, B, DEFAULT_Q, np.eye(2), 0.0)
    assert np.array_equal(plain.K, design_lqr(A, B, DEFAULT_Q).K) and not plain.K_i.any()
    with pytest.raises(LqrDesignError):
        design_lqr_integral(A, B, DEFAULT_Q, np.eye(2), -1.0)


def test_integrator_steps_clamps_and_stops_while_clipped():
    K = np.zeros((2, 6))
    c = LqrController(K, current_limit=1.0, K_i=[-2.0, -2.0], dt=0.01, integral_limit=0.5)
    q_ref = (0.0,) * 6
    # ξ += dt·(x − x_ref) after the step: the first output has no integral part
    assert c.step((0.1, 0, 0, 0, 0, 0), q_ref) == (0.0, 0.0)
    assert c.xi == pytest.approx(0.001)
    i_l, i_r = c.step((0.1, 0, 0, 0, 0, 0), q_ref)
    assert i_l == pytest.approx(2.0 * 0.001) and i_r == i_l
    for _ in range(1000):  # clamped at |K_i ξ| = 0.5 A
        c.step((0.1, 0, 0, 0, 0, 0), q_ref)
    assert c.xi == pytest.approx(0.25) and c.step((0, 0, 0, 0, 0, 0), q_ref)[0] == 0.5
    # a clipped setpoint stops the integrator (conditional integration)
    xi = c.xi
    assert c.step((0.1, 0, 0, 0, 0, 0), q_ref, (0.9, 0.9)) == (1.0, 1.0) and c.saturated
    assert c.xi == xi
    c.reset()
    assert c.xi == 0.0 and c.step((0, 0, 0, 0, 0, 0), q_ref) == (0.0, 0.0)
    with pytest.raises(LqrDesignError):
        LqrController(K, K_i=[-1.0, -1.0], dt=0.0)  # integral action needs the period
