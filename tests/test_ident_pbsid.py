"""PBSID_opt on closed-loop data from known systems, and the open-loop N4SID bias on the same data.

The loop: the paper's G_vz(s) (second order + zero + 20 ms delay) at 50 Hz, closed by the paper's
PID on the measured v_z (white noise 0.025 m/s), a PRBS of 0.5 N over the paper's 0-10 rad/s
band added to the PID output; 300 s to fit, a separate 60 s run to validate.  The numbers asserted
here are the ones in docs/identification.md ("Closed-loop bias").
"""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, SIH, closed_loop
from swarmctl.ident.conversion import d2c
from swarmctl.ident.delay import shift
from swarmctl.ident.excitation import design_prbs
from swarmctl.ident.n4sid import n4sid
from swarmctl.ident.pbsid import pbsid_opt, select_order
from swarmctl.ident.validation import validate

DT = 0.02


def centered_shifted(rec, delay_s):
    u, y = rec.u_n - rec.u_n.mean(), rec.vz_mps - rec.vz_mps.mean()
    return shift(u, y, round(delay_s / DT))


def errors_pct(model, num, den):
    """Relative errors [%] of the continuous poles (sorted) and of the DC gain."""
    cont = d2c(model)
    got = np.sort(cont.poles().real)
    true = np.sort(np.roots(den).real)
    return (got / true - 1.0) * 100.0, (cont.dc_gain()[0, 0] / (num[-1] / den[-1]) - 1.0) * 100.0


@pytest.fixture(scope="module")
def paper_runs():
    num, den, delay, gains = PAPER
    est = closed_loop(num, den, delay, gains, design_prbs(0.5, 300.0, seed=3), 300.0, 0.025, seed=3)
    val = closed_loop(num, den, delay, gains, design_prbs(0.5, 60.0, seed=103), 60.0, 0.025, seed=103)
    return centered_shifted(est, delay), centered_shifted(val, delay)


def test_pbsid_opt_identifies_the_paper_plant_in_closed_loop(paper_runs):
    num, den, _, _ = PAPER
    (u, y), (uv, yv) = paper_runs
    fit = pbsid_opt(u, y, DT, past=30, future=30)
    assert fit.order == fit.suggested_order == 2  # from the singular values
    pole_err, dc_err = errors_pct(fit.model, num, den)
    vaf = validate(fit.model, uv, yv[:, 0]).vaf_pct
    print(f"\npaper plant: poles {np.round(np.sort(d2c(fit.model).poles().real), 4)} rad/s "
          f"(errors {np.round(pole_err, 2)} %), DC gain error {dc_err:+.2f} %, validation VAF {vaf:.2f} %")
    assert np.all(np.abs(pole_err) < 5.0), pole_err
    assert abs(dc_err) < 5.0, dc_err
    assert vaf >= 95.0


def test_n4sid_is_biased_on_the_same_closed_loop_data(paper_runs):
    """Open-loop N4SID: fast pole and DC gain off by more than 20 % (PBSID_opt: < 5 %)."""
    num, den, _, _ = PAPER
    (u, y), (uv, yv) = paper_runs
    pb_poles, pb_dc = errors_pct(pbsid_opt(u, y, DT, past=30, order=2).model, num, den)
    fit = n4sid(u, y, DT, horizon=30, order=2)
    n4_poles, n4_dc = errors_pct(fit.model, num, den)
    print(f"\nPBSID_opt: pole errors {np.round(pb_poles, 2)} %, DC gain error {pb_dc:+.2f} %")
    print(f"N4SID:     pole errors {np.round(n4_poles, 2)} %, DC gain error {n4_dc:+.2f} %, "
          f"VAF {validate(fit.model, uv, yv[:, 0]).vaf_pct:.2f} %")
    assert n4_dc > 20.0, n4_dc
    assert np.max(np.abs(n4_poles)) > 20.0, n4_poles
    assert abs(n4_dc) > 4 * abs(pb_dc) and np.max(np.abs(n4_poles)) > 4 * np.max(np.abs(pb_poles))
    # the bias is in the model, not visible in the time-domain fit: VAF stays high
    assert validate(fit.model, uv, yv[:, 0]).vaf_pct > 90.0


def test_pbsid_opt_identifies_an_sih_like_plant():
    """1/((s+1)(0.05 s+1)) e^{-0.04 s}: the fast pole needs excitation past it (band 30 rad/s)."""
    num, den, delay, gains = SIH
    est = closed_loop(num, den, delay, gains, design_prbs(1.0, 120.0, band_rps=30.0, seed=5), 120.0, 0.01, 5)
    val = closed_loop(num, den, delay, gains, design_prbs(1.0, 60.0, band_rps=30.0, seed=6), 60.0, 0.01, 6)
    (u, y), (uv, yv) = centered_shifted(est, delay), centered_shifted(val, delay)
    fit = pbsid_opt(u, y, DT)
    assert fit.order == 2
    pole_err, dc_err = errors_pct(fit.model, num, den)
    vaf = validate(fit.model, uv, yv[:, 0]).vaf_pct
    n4_poles, n4_dc = errors_pct(n4sid(u, y, DT, order=2).model, num, den)
    print(f"\nSIH-like plant: PBSID_opt pole errors {np.round(pole_err, 2)} %, DC {dc_err:+.2f} %, VAF {vaf:.2f} %;"
          f" N4SID pole errors {np.round(n4_poles, 2)} %, DC {n4_dc:+.2f} %")
    assert np.all(np.abs(pole_err) < 5.0) and abs(dc_err) < 5.0, (pole_err, dc_err)
    assert vaf >= 95.0


def test_noise_free_open_loop_data_give_the_exact_model():
    rng = np.random.default_rng(0)
    a = np.array([[0.9, 0.2], [0.0, 0.5]])
    b, c = np.array([1.0, 0.5]), np.array([1.0, -1.0])
    u = rng.standard_normal(2000)
    x, y = np.zeros(2), np.empty(2000)
    for k in range(2000):
        y[k] = c @ x
        x = a @ x + b * u[k]
    fit = pbsid_opt(u, y, 1.0, past=10)
    assert fit.order == 2
    assert np.sort(np.linalg.eigvals(fit.model.a).real) == pytest.approx([0.5, 0.9], abs=1e-8)
    assert fit.singular_values[2] < 1e-8 * fit.singular_values[0]


@pytest.mark.parametrize(("sv", "order"), [
    ([1.0, 0.2, 0.01, 0.009, 0.008, 0.007], 2),   # the drop after the second
    ([1.0, 0.1, 0.09, 0.01, 0.009, 0.008], 3),    # the last drop counts, not the largest
    ([1.0, 0.8, 0.7, 0.6, 0.5, 0.4], 1),          # no drop: the largest ratio
])
def test_select_order_takes_the_last_drop(sv, order):
    assert select_order(sv, max_order=4) == order


def test_bad_arguments_are_refused():
    u = np.zeros(100)
    with pytest.raises(ValueError, match="f <= p"):
        pbsid_opt(u, u, 0.02, past=10, future=20)
    with pytest.raises(ValueError, match="too few"):
        pbsid_opt(u, u, 0.02, past=30)
    with pytest.raises(ValueError, match="same length"):
        pbsid_opt(u, u[:50], 0.02, past=5)
