"""Tuning recipe vs an independent computation of the paper's formulas (eqs. 19, 20, 28)."""

from __future__ import annotations

import cmath
import dataclasses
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


@pytest.mark.parametrize("k", [2.0, 0.05])  # 0.05: a slow loop, its crossover well below 1 rad/s
def test_margins_of_known_loop(k):
    """Integrator with delay, L = k e^{-tau s}/s: w_gc = k, PM = 90 - k tau [deg], GM = pi/(2 k tau)."""
    tau = 0.1
    m = loop_margins([1.0], [1.0, 0.0], tau, kp=k, ki=0.0, kd=0.0, tau_f_s=0.0)
    assert m.w_gain_crossover_rps == pytest.approx(k, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * tau), abs=1e-4)
    assert m.w_phase_crossover_rps == pytest.approx(math.pi / (2 * tau), rel=1e-6)
    assert m.gain_margin == pytest.approx(math.pi / (2 * tau) / k, rel=1e-6)
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(math.pi / (2 * tau * k)), rel=1e-6)
    # the extra delay that closes the phase margin: PM / w_gc = pi / (2 k) - tau
    assert m.delay_margin_s == pytest.approx(math.pi / (2 * k) - tau, rel=1e-6)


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


# ---------------------------------------------------------------- what the mutation run found untested
def test_unknown_design_method_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match=r"^method must be one of paper, crossover, got 'pid'$"):
        design_pid(NUM, DEN, DELAY, method="pid")


def test_explicit_match_frequencies_and_filter_are_used_not_the_defaults():
    """w1, w2 given apart from 2 w_c and a filter other than the default 22 ms: the reduction is
    matched at those frequencies and eq. 28 uses that filter, with either method."""
    res = design_pid(NUM, DEN, DELAY, w1=8.0, w2=12.0, tau_f=0.01)
    assert (res.mu_red, res.tau_red) == reduce_model(NUM, DEN, DELAY, 8.0, 12.0)
    assert res.tau_f == 0.01
    assert res.design == {"w1": 8.0, "w2": 12.0, "w_c": 5.0, "a": 0.1, "b": 4.0, "tau_f": 0.01, "method": "paper"}
    assert (res.kp, res.ki, res.kd) == pytest.approx(
        tuple(loop_shaping_gains(res.mu_red, 5.0, 0.1, 4.0, 0.01)[k] for k in ("kp", "ki", "kd")), rel=1e-12)
    # eq. 28 by hand: tau1 = 2 s, tau2 = 0.05 s, mu = w_c / tau1 = 2.5
    assert (res.tau1_s, res.tau2_s, res.mu) == pytest.approx((2.0, 0.05, 2.5), rel=1e-12)
    assert res.ki == pytest.approx(2.5 / res.mu_red, rel=1e-12)
    assert res.kp == pytest.approx((2.0 + 0.05 - 0.01) * res.ki, rel=1e-12)
    # the crossover method with the same filter: still |R G(j w_c)| = 1 with that filter
    cross = design_pid(NUM, DEN, DELAY, tau_f=0.01, method="crossover")
    assert cross.design["method"] == "crossover"
    g = np.polyval(NUM, 5j) / np.polyval(DEN, 5j) * np.exp(-5j * DELAY)
    assert abs(pid_freqresp(cross.kp, cross.ki, cross.kd, 0.01, 5.0) * g) == pytest.approx(1.0, rel=1e-12)
    assert cross.kp == pytest.approx((2.0 + 0.05 - 0.01) * cross.ki, rel=1e-12)


def test_crossover_design_reports_the_open_loop_gain_of_its_reduction():
    """mu = ki mu_red (the documented open-loop gain), so paper and crossover designs compare."""
    res = design_pid(NUM, DEN, DELAY, method="crossover")
    assert res.mu == pytest.approx(res.ki * res.mu_red, rel=1e-12)
    assert res.mu == pytest.approx(2.5 * 0.8407, abs=2e-3)  # paper mu 2.5, ki 16 % lower
    assert math.isnan(design_pid([1.0], [1.0, 100.0], 0.0, method="crossover").mu)  # no reduction


def test_check_design_refuses_a_loop_that_never_reaches_unit_gain():
    res = design_pid(SIH_NUM, SIH_DEN, SIH_DELAY)
    gains = {k: 1e-6 * getattr(res, k) for k in ("kp", "ki", "kd")}
    weak = dataclasses.replace(res, **gains, margins=loop_margins(SIH_NUM, SIH_DEN, SIH_DELAY, **gains,
                                                                  tau_f_s=res.tau_f))
    assert check_design(SIH_NUM, SIH_DEN, SIH_DELAY, weak) == [
        "no gain crossover: |R G| never crosses 1, the phase margin is undefined"]


def test_a_phase_margin_exactly_at_the_minimum_may_fly():
    res = design_pid(SIH_NUM, SIH_DEN, SIH_DELAY)
    pm = res.margins.phase_margin_deg
    assert check_design(SIH_NUM, SIH_DEN, SIH_DELAY, res, min_phase_margin_deg=pm) == []
    assert len(check_design(SIH_NUM, SIH_DEN, SIH_DELAY, res, min_phase_margin_deg=math.nextafter(pm, 90.0))) == 1


def test_an_unstable_design_names_its_most_unstable_pole():
    res = design_pid(SIH_NUM, SIH_DEN, 0.35)
    poles = closed_loop_poles(SIH_NUM, SIH_DEN, 0.35, res.kp, res.ki, res.kd, res.tau_f)
    worst = poles[np.argmax(poles.real)]
    assert worst.real > 0 and poles[0].real < 0  # the first pole listed is not the one to name
    problems = check_design(SIH_NUM, SIH_DEN, 0.35, res)
    assert problems[-1] == f"closed loop unstable: pole {worst:.3g} rad/s (delay as Pade-6)"
    assert f"{worst:.3g}" == "0.384+4.71j"


def test_step_prediction_default_band_is_ten_percent():
    t = np.linspace(0.0, 1.0, 11)
    y = np.array([0.0, 0.5, 0.85, 1.15, 1.05, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert step_prediction(t, y) == pytest.approx((15.0, 0.4))  # last outside 10 % at t = 0.3


def test_step_prediction_counts_the_band_edge_as_settled():
    """|y - 1| == band is inside, as in report.step_metrics (0.25 and 0.75 are exact in binary)."""
    t = np.linspace(0.0, 1.0, 11)
    y = np.array([0.0, 0.5, 0.75, 1.25, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert step_prediction(t, y, band=0.25) == (25.0, 0.2)  # t = 0.2 (y = 0.5) is the last outside


def test_step_prediction_of_a_response_that_never_settles_is_the_horizon():
    t = np.linspace(0.0, 1.0, 11)
    assert step_prediction(t, 1.0 - np.exp(-t), band=0.1) == (0.0, 1.0)  # still 37 % short at the end


def test_reduce_model_defaults_are_the_papers_match_frequencies():
    assert reduce_model(NUM, DEN, DELAY) == reduce_model(NUM, DEN, DELAY, 10.0, 10.0)


def test_a_pure_integrator_with_delay_reduces_to_itself():
    """mu e^{-tau s}/s is its own reduction: tau 0 is allowed (phase exactly -90 deg), not refused."""
    assert reduce_model([2.0], [1.0, 0.0], 0.0, 10.0, 10.0) == (2.0, 0.0)
    mu_red, tau_red = reduce_model([2.0], [1.0, 0.0], 0.05, 10.0, 10.0)
    assert (mu_red, tau_red) == pytest.approx((2.0, 0.05), rel=1e-12)


def test_a_plant_without_integrator_equivalent_is_refused_with_its_phase():
    with pytest.raises(ValueError, match=r"^phase of G at w2=10.0 rad/s is -5.7 deg > -90 deg: "
                                         r"an integrator-plus-delay model cannot match it$"):
        reduce_model([1.0], [1.0, 100.0], 0.0, 10.0, 10.0)


def test_reduction_continues_the_phase_through_slow_poles_and_resonances():
    """The phase at w2 is continued from low frequency through more than -360 deg: an integrator, a
    double pole at 0.2 rad/s (already below -180 deg at w2 / 10) and two lightly damped modes at 3 and
    3.3 rad/s (each turns 180 deg within a few per cent of its frequency).  Independent: the phase as
    the sum of each factor's continuous phase."""
    zeta = 0.01
    factors = [[1.0, 0.0], [1.0, 0.2], [1.0, 0.2], [1.0, 2 * zeta * 3.0, 9.0], [1.0, 2 * zeta * 3.3, 3.3**2]]
    den = np.array([1.0])
    for f in factors:
        den = np.polymul(den, f)
    w = 10.0
    phase = (-math.pi / 2 - 2 * math.atan2(w, 0.2) - math.atan2(2 * zeta * 3.0 * w, 9.0 - w**2)
             - math.atan2(2 * zeta * 3.3 * w, 3.3**2 - w**2))
    assert math.degrees(phase) == pytest.approx(-626.9, abs=0.1)
    mu_red, tau_red = reduce_model([1.0], den, 0.01, w, w)
    assert tau_red == pytest.approx((-math.pi / 2 - phase) / w + 0.01, rel=1e-9)
    assert mu_red == pytest.approx(w / abs(np.polyval(den, 1j * w)), rel=1e-12)


def test_a_resonance_above_crossover_that_reaches_unit_gain_sets_the_phase_margin():
    """A lightly damped mode at 50 rad/s (zeta 0.005) on the SIH model lifts |L| above 1 between
    ~47.96 and ~51.74 rad/s, a 8 % band: those are gain crossovers too, and the smallest margin,
    the first of them (negative), is the one reported and refused; not the 75 deg at 5.6 rad/s."""
    wr, zeta = 50.0, 0.005
    num, den = [20.0 * wr**2], np.polymul(SIH_DEN, [1.0, 2 * zeta * wr, wr**2])
    res = design_pid(SIH_NUM, SIH_DEN, SIH_DELAY)
    m = loop_margins(num, den, SIH_DELAY, res.kp, res.ki, res.kd, res.tau_f)

    def loop(w):
        return pid_freqresp(res.kp, res.ki, res.kd, res.tau_f, w) * np.polyval(num, 1j * w) / np.polyval(
            den, 1j * w) * np.exp(-1j * w * SIH_DELAY)

    assert m.w_gain_crossover_rps == pytest.approx(47.957, abs=2e-3)
    assert abs(loop(m.w_gain_crossover_rps)) == pytest.approx(1.0, rel=1e-9)
    expected_pm = (math.degrees(cmath.phase(loop(m.w_gain_crossover_rps))) + 360.0) % 360.0 - 180.0
    assert m.phase_margin_deg == pytest.approx(expected_pm, abs=1e-6)
    assert m.phase_margin_deg == pytest.approx(-72.69, abs=0.01)
    problems = check_design(num, den, SIH_DELAY, dataclasses.replace(res, margins=m))
    assert problems[0].startswith("phase margin -72.7 deg is below the minimum 45 deg (crossover 48 rad/s)")


def test_a_loop_without_gain_crossover_has_no_delay_margin_limit():
    m = loop_margins(SIH_NUM, SIH_DEN, SIH_DELAY, kp=1e-6, ki=1e-6, kd=0.0, tau_f_s=0.0)
    assert m.phase_margin_deg == math.inf and math.isnan(m.w_gain_crossover_rps)
    assert m.delay_margin_s == math.inf
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(m.gain_margin), rel=1e-12) and m.gain_margin > 1e5


def test_a_phase_margin_past_minus_180_is_wrapped_and_the_gain_margin_shows_the_instability():
    """L = 60 e^{-0.1 s}/s: 90 - 343.8 = -253.8 deg wraps to +106.2 deg (the [-180, 180) convention of
    python-control's stability_margins); the gain margin, pi/(2 * 60 * 0.1) = 0.26 < 1, is the tell."""
    m = loop_margins([1.0], [1.0, 0.0], 0.1, kp=60.0, ki=0.0, kd=0.0, tau_f_s=0.0)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(6.0) + 360.0, abs=1e-4)
    assert m.gain_margin == pytest.approx(math.pi / 12.0, rel=1e-6)


def test_freqresp_delay_is_a_phase_lag():
    """e^{-tau s} at s = j w: unit magnitude, phase -w tau (what `swarmctl tune`'s Bode plot draws)."""
    g = tuning.freqresp([2.0], [1.0, 1.0], 0.1, [0.5, 2.0])
    np.testing.assert_allclose(g, 2.0 / (1.0 + 1j * np.array([0.5, 2.0])) * np.exp(-1j * np.array([0.05, 0.2])),
                               rtol=1e-12)
    assert cmath.phase(complex(tuning.freqresp([1.0], [1.0], 0.1, 2.0))) == pytest.approx(-0.2, rel=1e-12)


def test_paper_design_reference_model_is_the_documented_one():
    """docs/control.md: the paper design's closed loop fits wn = 10.16 rad/s, zeta = 0.77, rms 0.02."""
    res = design_pid(NUM, DEN, DELAY)
    fit = fit_reference_model(NUM, DEN, DELAY, res.kp, res.ki, res.kd, res.tau_f)
    assert (fit.wn_rps, fit.zeta, fit.rms_fit_error) == pytest.approx((10.16, 0.77, 0.0198), abs=5e-3)


def test_reference_model_fit_error_is_over_the_window_asked_for():
    """rms_fit_error is the RMS difference of the two unit step responses on [0, horizon_s]."""
    res = design_pid(NUM, DEN, DELAY)
    fit = fit_reference_model(NUM, DEN, DELAY, res.kp, res.ki, res.kd, res.tau_f, horizon_s=1.0)
    t, y = closed_loop_step(NUM, DEN, DELAY, res.kp, res.ki, res.kd, res.tau_f, horizon_s=1.0)
    model = ct.step_response(ct.tf([fit.wn_rps**2], [1.0, 2 * fit.zeta * fit.wn_rps, fit.wn_rps**2]), T=t)
    assert fit.rms_fit_error == pytest.approx(float(np.sqrt(np.mean((model.outputs.ravel() - y) ** 2))), rel=1e-9)
    assert fit.rms_fit_error > 0.022  # the first second, the transient, fits worse than 4 s (0.0198)


def test_reference_model_fit_of_a_slow_exact_second_order_loop():
    # P = 0.64 on 1 / (s (s + 0.8)): closed loop 0.64 / (s^2 + 0.8 s + 0.64): wn = 0.8, zeta = 0.5
    fit = tuning.fit_reference_model([1.0], [1.0, 0.8, 0.0], 0.0, 0.64, 0.0, 0.0, 0.0)
    assert (fit.wn_rps, fit.zeta) == pytest.approx((0.8, 0.5), rel=1e-6)


def test_reference_model_fit_caps_the_damping_at_three():
    # P = 1 on 1 / (s (s + 10)): closed loop 1 / (s^2 + 10 s + 1), zeta 5: fitted at the bound, 3
    fit = tuning.fit_reference_model([1.0], [1.0, 10.0, 0.0], 0.0, 1.0, 0.0, 0.0, 0.0)
    assert fit.zeta == pytest.approx(3.0, abs=1e-9)
    assert fit.rms_fit_error > 1e-3  # not the exact model any more


def test_a_structural_mode_past_the_first_phase_crossover_sets_the_gain_margin():
    """A mode at 120 rad/s (zeta 0.02) on the SIH model: the phase crosses -180 deg at 26 rad/s
    (|L| 0.2) and, through the delay, -540 deg at the mode, where |L| peaks at 0.4: the gain margin
    is 2.5 there, not 5 at the first crossing.  Independent: every sign change of Im L with Re L < 0
    on a dense grid."""
    wr, zeta = 120.0, 0.02
    num, den = [20.0 * wr**2], np.polymul(SIH_DEN, [1.0, 2 * zeta * wr, wr**2])
    res = design_pid(SIH_NUM, SIH_DEN, SIH_DELAY)
    m = loop_margins(num, den, SIH_DELAY, res.kp, res.ki, res.kd, res.tau_f)

    def loop(wv):
        return pid_freqresp(res.kp, res.ki, res.kd, res.tau_f, wv) * tuning.freqresp(num, den, SIH_DELAY, wv)

    w = np.geomspace(1.0, 1e3, 100_001)
    lw = loop(w)
    i = np.nonzero((np.diff(np.sign(lw.imag)) != 0) & (lw.real[:-1] < 0))[0]
    w_cross = w[i] - lw.imag[i] * (w[i + 1] - w[i]) / (lw.imag[i + 1] - lw.imag[i])  # Im L = 0, linearly
    gains = 1.0 / np.abs(loop(w_cross))
    assert m.gain_margin == pytest.approx(gains.min(), rel=1e-6)
    assert m.w_phase_crossover_rps == pytest.approx(w_cross[np.argmin(gains)], rel=1e-6)
    assert (m.gain_margin, m.w_phase_crossover_rps) == pytest.approx((2.528, 120.62), abs=1e-2)
    assert gains[0] > 5.0 and w_cross[0] == pytest.approx(26.1, abs=0.5)  # the first crossing, -180 deg


def test_closed_loop_step_models_the_delay_as_pade_3():
    """P = 2 on e^{-0.1 s}/s with the (3, 3) Pade approximant written out:
    e^{-x} ~ (1 - x/2 + x^2/10 - x^3/120) / (1 + x/2 + x^2/10 + x^3/120), x = 0.1 s."""
    from scipy import signal

    tau = 0.1
    pn = np.array([-tau**3 / 120, tau**2 / 10, -tau / 2, 1.0])
    pd = np.array([tau**3 / 120, tau**2 / 10, tau / 2, 1.0])
    t, y = tuning.closed_loop_step([1.0], [1.0, 0.0], tau, 2.0, 0.0, 0.0, 0.0, horizon_s=3.0, n_points=301)
    _, expected = signal.step((2.0 * pn, np.polyadd(np.polymul([1.0, 0.0], pd), 2.0 * pn)), T=t)
    np.testing.assert_allclose(y, expected, atol=1e-9)
