"""Tuning recipe vs an independent computation of the paper's formulas (eqs. 19, 20, 28)."""

from __future__ import annotations

import cmath
import math

import control as ct
import numpy as np
import pytest

from swarmctl.control import tuning
from swarmctl.control.tuning import (
    DEFAULT_MIN_PHASE_MARGIN_DEG,
    check_design,
    closed_loop_poles,
    closed_loop_step,
    design_pid,
    fit_reference_model,
    loop_margins,
    loop_shaping_gains,
    pid_freqresp,
    reduce_model,
    step_prediction,
)

NUM, DEN, DELAY = (0.319, 29.92), (1.0, 14.03, 3.099), 0.02


def independent_paper_gains():
    """Eqs. 19, 20, 28 by hand with complex arithmetic (no swarmctl code)."""
    w1 = w2 = 10.0
    w_c, a, b, tau_f = 5.0, 0.1, 4.0, 0.022
    s1 = 1j * w1
    g1 = (0.319 * s1 + 29.92) / (s1**2 + 14.03 * s1 + 3.099) * cmath.exp(-0.02 * s1)
    mu_red = w1 * abs(g1)  # |mu/(j w1)| = |G(j w1)|
    s2 = 1j * w2
    # phase of G at w2: numerator angle - denominator angle (denominator is in quadrant II at
    # 10 rad/s, so its angle is in (pi/2, pi) and atan2 is already the continuous one)
    num = 0.319 * s2 + 29.92
    den = s2**2 + 14.03 * s2 + 3.099
    phase = math.atan2(num.imag, num.real) - math.atan2(den.imag, den.real) - 0.02 * w2
    tau_red = (-math.pi / 2 - phase) / w2  # -pi/2 - w2 tau_red = phase
    tau1 = 1 / (w_c * a)
    tau2 = 1 / (b * w_c)
    mu = w_c / tau1
    ki = mu / mu_red
    kp = (tau1 + tau2) * ki - ki * tau_f
    kd = tau1 * tau2 * ki - kp * tau_f
    return mu_red, tau_red, kp, ki, kd


def test_shipped_model_gains_match_independent_computation():
    mu_red, tau_red, kp, ki, kd = independent_paper_gains()
    res = design_pid(NUM, DEN, DELAY, w1=10, w2=10, w_c=5, a=0.1, b=4, tau_f=0.022)
    assert res.mu_red == pytest.approx(mu_red, rel=1e-9)
    assert res.tau_red == pytest.approx(tau_red, rel=1e-9)
    assert res.kp == pytest.approx(kp, rel=1e-9)
    assert res.ki == pytest.approx(ki, rel=1e-9)
    assert res.kd == pytest.approx(kd, rel=1e-9)
    # sanity of the numbers themselves (documented in docs/control.md)
    assert mu_red == pytest.approx(1.7647, abs=1e-4)
    assert tau_red == pytest.approx(0.06982, abs=1e-5)
    assert (kp, ki, kd) == pytest.approx((2.8731, 1.4167, 0.07846), abs=1e-4)


def test_reduced_model_matches_at_w1_w2():
    mu_red, tau_red = reduce_model(NUM, DEN, DELAY, 10.0, 10.0)
    s = 10j
    g = np.polyval(NUM, s) / np.polyval(DEN, s) * np.exp(-DELAY * s)
    g_red = mu_red / s * np.exp(-tau_red * s)
    assert abs(g_red) == pytest.approx(abs(g), rel=1e-12)
    assert cmath.phase(g_red / g) == pytest.approx(0.0, abs=1e-12)


def test_pid_factorization_is_exact():
    """eq. PID b: kp + ki/s + kd s/(tau_f s+1) == ki (1+tau1 s)(1+tau2 s)/(s (tau_f s+1))."""
    g = loop_shaping_gains(1.7, 5.0, 0.1, 4.0, 0.022)
    for w in (0.1, 1.0, 5.0, 50.0):
        s = 1j * w
        lhs = g["kp"] + g["ki"] / s + g["kd"] * s / (0.022 * s + 1)
        rhs = g["ki"] * (1 + g["tau1_s"] * s) * (1 + g["tau2_s"] * s) / (s * (0.022 * s + 1))
        assert lhs == pytest.approx(rhs, rel=1e-12)


def test_margins_agree_with_python_control_pade():
    res = design_pid(NUM, DEN, DELAY)
    s = ct.tf("s")
    pn, pd = ct.pade(DELAY, 6)
    loop = (res.kp + res.ki / s + res.kd * s / (res.tau_f * s + 1)) * ct.tf(NUM, DEN) * ct.tf(pn, pd)
    gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(loop)
    m = res.margins
    assert m.gain_margin == pytest.approx(gm, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert m.w_gain_crossover_rps == pytest.approx(wgc, rel=1e-4)
    assert m.w_phase_crossover_rps == pytest.approx(wpc, rel=1e-3)
    # honest numbers: the full-model crossover is NOT at w_c = 5 (reduction matched at 10 rad/s)
    assert 5.5 < m.w_gain_crossover_rps < 6.2
    assert res.margins_reduced.w_gain_crossover_rps == pytest.approx(5.15, abs=0.05)


def test_margins_of_known_loop():
    """Integrator with delay, L = k e^{-tau s}/s: w_gc = k, PM = 90 - k tau [deg], GM = pi/(2 k tau)."""
    k, tau = 2.0, 0.1
    m = loop_margins([1.0], [1.0, 0.0], tau, kp=k, ki=0.0, kd=0.0, tau_f_s=0.0)
    assert m.w_gain_crossover_rps == pytest.approx(k, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * tau), abs=1e-4)
    assert m.w_phase_crossover_rps == pytest.approx(math.pi / (2 * tau), rel=1e-6)
    assert m.gain_margin == pytest.approx(math.pi / (2 * tau) / k, rel=1e-6)


def test_reduce_model_rejects_phase_above_minus_90():
    with pytest.raises(ValueError):
        reduce_model([1.0], [1.0, 100.0], 0.0, 10.0, 10.0)


def test_reference_model_fit_is_unit_dc_companion():
    res = design_pid(NUM, DEN, DELAY)
    fit = fit_reference_model(NUM, DEN, DELAY, res.kp, res.ki, res.kd, res.tau_f)
    assert fit.a_m[0].tolist() == [0.0, 1.0]
    assert fit.b_m[1] == pytest.approx(-fit.a_m[1, 0])  # unit DC gain
    assert np.all(np.linalg.eigvals(fit.a_m).real < 0)
    assert fit.rms_fit_error < 0.05


# ---- designs from other models (docs/control.md, "Designs from other models") -------------------

SIH_NUM, SIH_DEN, SIH_DELAY = (20.0,), (1.0, 21.0, 20.0), 0.04  # 1/((s+1)(0.05 s+1)) e^{-0.04 s}, 1 kg


def test_default_match_frequencies_are_twice_the_crossover():
    """w1 = w2 = 2 w_c by default: the paper's 10 rad/s for 5, so its numbers do not move."""
    assert design_pid(NUM, DEN, DELAY).kp == design_pid(NUM, DEN, DELAY, w1=10.0, w2=10.0).kp
    res = design_pid(NUM, DEN, DELAY, w_c=3.0)
    assert (res.design["w1"], res.design["w2"]) == (6.0, 6.0)
    assert res.mu_red == pytest.approx(reduce_model(NUM, DEN, DELAY, 6.0, 6.0)[0])


def test_crossover_method_puts_the_full_loop_crossover_at_w_c():
    res = design_pid(NUM, DEN, DELAY, method="crossover")
    g = np.polyval(NUM, 5j) / np.polyval(DEN, 5j) * np.exp(-5j * DELAY)
    assert abs(pid_freqresp(res.kp, res.ki, res.kd, res.tau_f, 5.0) * g) == pytest.approx(1.0, rel=1e-12)
    assert res.margins.w_gain_crossover_rps == pytest.approx(5.0, rel=1e-6)
    paper = design_pid(NUM, DEN, DELAY)
    assert (res.tau1_s, res.tau2_s) == (paper.tau1_s, paper.tau2_s)  # same zeros, only the gain moves
    assert res.kp / paper.kp == pytest.approx(res.ki / paper.ki) == pytest.approx(res.kd / paper.kd)
    assert res.ki / paper.ki == pytest.approx(0.8407, abs=1e-3)  # |G(j5)| is 19 % above the reduction's


def test_sih_model_gets_a_sane_design_with_either_method():
    for method in ("paper", "crossover"):
        res = design_pid(SIH_NUM, SIH_DEN, SIH_DELAY, method=method)
        assert 4.5 < res.margins.w_gain_crossover_rps < 6.0
        assert res.margins.phase_margin_deg > 70.0 and res.margins.gain_margin_db > 12.0
        assert check_design(SIH_NUM, SIH_DEN, SIH_DELAY, res) == []
    # a first-order view of it (the app sees tau 1.13 s, 45 ms): the same recipe applies
    res = design_pid([1 / 1.13], [1.0, 1 / 1.13], 0.045)
    assert res.margins.phase_margin_deg > 80.0


def test_plant_without_integrator_equivalent_needs_the_crossover_method():
    with pytest.raises(ValueError, match="method: crossover"):
        design_pid([1.0], [1.0, 100.0], 0.0)
    res = design_pid([1.0], [1.0, 100.0], 0.0, method="crossover")
    assert math.isnan(res.mu_red) and res.margins_reduced is None
    assert check_design([1.0], [1.0, 100.0], 0.0, res) == []


def test_check_design_names_the_margin():
    res = design_pid(SIH_NUM, SIH_DEN, 0.15)  # 0.15 s of delay eats the phase margin
    assert DEFAULT_MIN_PHASE_MARGIN_DEG == 45.0
    problems = check_design(SIH_NUM, SIH_DEN, 0.15, res)
    assert len(problems) == 1 and problems[0].startswith("phase margin 40.8 deg is below the minimum 45 deg")
    assert check_design(SIH_NUM, SIH_DEN, 0.15, res, min_phase_margin_deg=40.0) == []
    res = design_pid(SIH_NUM, SIH_DEN, 0.35)
    problems = check_design(SIH_NUM, SIH_DEN, 0.35, res)
    assert any("closed loop unstable" in p for p in problems)
    assert res.margins.phase_margin_deg < 0


def test_closed_loop_poles_of_the_paper_design_are_stable():
    res = design_pid(NUM, DEN, DELAY)
    poles = closed_loop_poles(NUM, DEN, DELAY, res.kp, res.ki, res.kd, res.tau_f)
    assert np.all(poles.real < 0) and poles.size == 2 + 2 + 6  # plant, PID (integrator + filter), Pade-6


def test_step_prediction_reads_overshoot_and_settling_like_the_flight_summary():
    t = np.linspace(0.0, 2.0, 2001)
    y = 1.0 - np.exp(-t / 0.1) * np.cos(20.0 * t)  # peaks above 1, then settles
    over, settle = step_prediction(t, y, band=0.1)
    assert over == pytest.approx((float(np.max(y)) - 1.0) * 100.0)
    last_out = t[np.flatnonzero(np.abs(y - 1.0) > 0.1)[-1] + 1]
    assert settle == pytest.approx(last_out)
    assert step_prediction(t, np.ones_like(t), band=0.1) == (0.0, 0.0)


def test_paper_design_predicts_its_closed_loop_step():
    t, y = closed_loop_step(NUM, DEN, DELAY, 2.8730521643108973, 1.4166923887134604,
                            0.07846209125650631, 0.022)
    over, settle = step_prediction(t, y, band=0.1)
    assert over == pytest.approx(4.3, abs=0.2)  # docs/control.md: 4.3 % on a unit step
    assert 0.2 < settle < 0.4


# ----------------------------------------------------------------------------- by hand
def test_companion_reference_model_by_hand():
    a_m, b_m = tuning.companion_reference_model(3.0, 0.6)
    np.testing.assert_array_equal(a_m, [[0.0, 1.0], [-9.0, -2.0 * 0.6 * 3.0]])
    np.testing.assert_array_equal(b_m, [0.0, 9.0])


def test_closed_loop_poles_by_hand():
    # R = 2 + 2/s + 0.5 s / (0.1 s + 1), G = 1 / (s + 1): characteristic polynomial
    # s (0.1 s + 1)(s + 1) + 2 s (0.1 s + 1) + 2 (0.1 s + 1) + 0.5 s^2 = 0.1 (s^3 + 18 s^2 + 32 s + 20)
    poles = tuning.closed_loop_poles([1.0], [1.0, 1.0], 0.0, 2.0, 2.0, 0.5, 0.1)
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.roots([1.0, 18.0, 32.0, 20.0])),
                               rtol=1e-9)


def test_closed_loop_step_by_hand():
    # PI 2 + 2/s on 1/(s + 1): L/(1 + L) = 2 (s + 1) / ((s + 1)(s + 2)) = 2 / (s + 2) -> 1 - exp(-2 t)
    t, y = tuning.closed_loop_step([1.0], [1.0, 1.0], 0.0, 2.0, 2.0, 0.0, 0.0, horizon_s=3.0, n_points=61)
    assert len(t) == 61 and t[-1] == 3.0
    np.testing.assert_allclose(y, 1.0 - np.exp(-2.0 * t), atol=1e-9)
    t, _ = tuning.closed_loop_step([1.0], [1.0, 1.0], 0.0, 2.0, 2.0, 0.0, 0.0)
    assert (len(t), t[-1]) == (801, 4.0)  # the defaults


def test_reference_model_fit_of_an_exact_second_order_loop():
    # P = 4 on 1 / (s (s + 2)): closed loop 4 / (s^2 + 2 s + 4): wn = 2, zeta = 0.5 exactly
    fit = tuning.fit_reference_model([1.0], [1.0, 2.0, 0.0], 0.0, 4.0, 0.0, 0.0, 0.0)
    assert (fit.wn_rps, fit.zeta) == pytest.approx((2.0, 0.5), rel=1e-6)
    assert fit.rms_fit_error < 1e-9
    np.testing.assert_allclose(fit.a_m, [[0.0, 1.0], [-4.0, -2.0]], rtol=1e-6)
    # a derivative term with its filter: 4 + 1 s / (0.5 s + 1) is not second order; its fit differs
    other = tuning.fit_reference_model([1.0], [1.0, 2.0, 0.0], 0.0, 4.0, 0.0, 1.0, 0.5)
    assert abs(other.wn_rps - 2.0) > 0.05
    assert other.zeta != pytest.approx(
        tuning.fit_reference_model([1.0], [1.0, 2.0, 0.0], 0.0, 4.0, 0.0, 1.0, 0.0).zeta, rel=1e-3)


@pytest.mark.parametrize("kw", [{"mu_red": 0.0}, {"w_c_rps": 0.0}, {"a": 0.0}, {"b": 0.0}, {"tau_f_s": -1e-9},
                                {"mu_red": -1.0}])
def test_loop_shaping_gains_refuse_each_bad_argument(kw):
    args = {"mu_red": 2.0, "w_c_rps": 5.0, "a": 0.1, "b": 4.0, "tau_f_s": 0.022, **kw}
    with pytest.raises(ValueError, match=r"^mu_red, w_c, a, b must be > 0 and tau_f >= 0"):
        tuning.loop_shaping_gains(**args)


def test_loop_shaping_gains_accept_small_positive_arguments_and_no_filter():
    tuning.loop_shaping_gains(1e-6, 1e-3, 1e-3, 0.5, 0.0)
    assert tuning.loop_shaping_gains(2.0) == tuning.loop_shaping_gains(2.0, 5.0, 0.1, 4.0, 0.022)  # the defaults
