"""The whole identification of ``swarmctl identify`` on closed-loop data from known plants."""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, SIH, closed_loop
from swarmctl.ident.dataset import IdentData
from swarmctl.ident.excitation import design_prbs
from swarmctl.ident.pipeline import identify


@pytest.mark.parametrize(("plant", "band", "amplitude", "noise", "duration", "seed"), [
    (PAPER, 10.0, 0.5, 0.025, 300.0, 3),  # the records of test_ident_pbsid; its slow pole (0.22 rad/s) needs long
    (SIH, 30.0, 1.0, 0.01, 120.0, 11),    # records: over 20 seeds its error is 1.6 +- 3.2 % (docs/identification.md)
], ids=["paper", "sih"])
def test_order_delay_model_and_validation(plant, band, amplitude, noise, duration, seed):
    num, den, delay, gains = plant
    est = closed_loop(num, den, delay, gains, design_prbs(amplitude, duration, band_rps=band, seed=seed), duration,
                      noise, seed)
    val = closed_loop(num, den, delay, gains, design_prbs(amplitude, 60.0, band_rps=band, seed=seed + 100), 60.0,
                      noise, seed + 100)
    steps = []
    res = identify(est.data("est"), val.data("val"), progress=steps.append)
    assert res.fit.order == 2 and res.delay_s == pytest.approx(delay)
    assert res.validation_is_separate and res.validation_fit.vaf_pct >= 95.0
    assert np.sort(res.continuous.poles().real) == pytest.approx(np.sort(np.roots(den)), rel=0.05)
    assert res.continuous.dc_gain()[0, 0] == pytest.approx(num[-1] / den[-1], rel=0.05)
    assert res.den[0] == 1.0 and len(res.den) == 3 and len(res.num) <= 2
    assert res.frf.instrument == "excitation"
    assert any(s.startswith("delay: scanning") for s in steps)


def test_imposed_order_and_delay_and_held_out_validation():
    num, den, delay, gains = PAPER
    est = closed_loop(num, den, delay, gains, design_prbs(0.5, 90.0, seed=13), 90.0, 0.02, 13)
    res = identify(est.data("est"), order=3, delay_s=0.02, reduce_to=2, holdout=0.25)
    assert res.delay is None and res.delay_samples == 1 and res.fit.order == 3
    assert not res.validation_is_separate and "held out" in res.validation.source
    assert res.validation.n_samples == pytest.approx(0.25 * 4500, abs=1)
    assert res.continuous.order == 2 and "balanced residualization" in res.continuous.method
    assert res.validation_fit.vaf_pct >= 95.0


def test_constant_record_is_refused():
    num, den, delay, gains = PAPER
    data = closed_loop(num, den, delay, gains, design_prbs(0.5, 30.0, seed=1), 30.0, 0.02, 1).data("flat.csv")
    flat = IdentData("flat.csv", data.dt_s, data.t_s, np.zeros_like(data.u_n), data.vz_mps, None)
    with pytest.raises(ValueError, match="input u_n is constant"):
        identify(flat)


def test_mismatched_sample_periods_are_refused():
    num, den, delay, gains = PAPER
    est = closed_loop(num, den, delay, gains, design_prbs(0.5, 30.0, seed=1), 30.0, 0.02, 1)
    val = closed_loop(num, den, delay, gains, design_prbs(0.5, 30.0, seed=2), 30.0, 0.02, 2, dt_s=0.01)
    with pytest.raises(ValueError, match="resample both"):
        identify(est.data(), val.data())


def test_mock_airframe_excitation_gives_the_paper_gains():
    """The mock PX4's plant (the paper's airframe) excited as `swarmctl excite` does, 60 s + 60 s:
    the tuned gains come back within 2 % of the paper's (the must-show asks 10 %).  The delay found
    is 0 or 1 sample: the model's zero at 94 rad/s cancels about half of its 20 ms."""
    from ident_support import mock_excitation_flight
    from swarmctl.control.tuning import design_pid

    num, den, delay, _ = PAPER
    res = identify(mock_excitation_flight(60.0, seed=1), mock_excitation_flight(60.0, seed=2))
    assert res.fit.order == 2 and res.delay_samples in (0, 1)
    assert res.validation_fit.vaf_pct > 98.0
    paper, new = design_pid(num, den, delay), design_pid(res.num, res.den, res.delay_s)
    for k in ("kp", "ki", "kd"):
        assert getattr(new, k) == pytest.approx(getattr(paper, k), rel=0.02), k
    assert new.margins.phase_margin_deg == pytest.approx(paper.margins.phase_margin_deg, abs=2.0)


@pytest.fixture(scope="module")
def px4_logged(tmp_path_factory):
    """Two 90 s excitations of SIH's vertical axis (1/((s + 1)(0.05 s + 1)) m/s per N, no delay
    beyond 6 ms of link) as PX4's logger records them: thrust and noise-free truth stamped by the
    logger every 20 ms, each new thrust 0-20 ms after it began to act (the sender at 19.8 ms of
    simulated time, as a 50 Hz agent against SITL at 0.99x).  Written to ULogs and read back."""
    from ident_support import px4_logged_loop, write_sitl_ulog
    from swarmctl.ident.dataset import resample
    from swarmctl.ident.logs import read_ulog

    d = tmp_path_factory.mktemp("px4_logged")
    out = []
    for seed in (1, 101):
        rec = px4_logged_loop((20.0,), (1.0, 21.0, 20.0), SIH[3], design_prbs(1.18, 90.0, band_rps=20.0, seed=seed),
                              90.0, seed)
        out.append(resample(read_ulog(write_sitl_ulog(d / f"seed{seed}.ulg", rec, truth_offset_us=0))))
    return out


def test_a_ulog_input_stamped_late_is_advanced_and_the_plant_comes_back(px4_logged):
    """The ULog bias of docs/identification.md on a log with a known lateness.  The scan advances the
    input by one sample (reported, not put in the model), the order gets the one state the
    sub-sample lead left behind needs (a pole near 2/T = 100-200 rad/s), and drag pole, motor pole
    and DC gain come back within 5 % (over seeds 1-8: DC -1.7 to -7.1 %, drag pole +1.3 to +7.7 %,
    motor pole -0.3 to +2.9 %).  Without advances (the old scan) the DC gain is 25-35 % low and the
    drag pole 28-44 % fast on every seed, as on the real SITL ULogs."""
    est, val = px4_logged
    assert est.input_late_max_s == pytest.approx(0.02, abs=1e-9)
    res = identify(est, val)
    assert res.delay_samples == -1 and res.input_advance_s == pytest.approx(0.02) and res.delay_s == 0.0
    assert res.continuous.delay_s == 0.0
    assert res.fit.order == 3 and res.order_source == "singular values + 1 (input advanced)"
    fast, motor, drag = np.sort(res.continuous.poles().real)
    assert drag == pytest.approx(-1.0, rel=0.05) and motor == pytest.approx(-20.0, rel=0.05)
    assert -300.0 < fast < -80.0
    assert res.continuous.dc_gain()[0, 0] == pytest.approx(1.0, rel=0.05)
    assert res.validation_fit.vaf_pct >= 98.0

    old = identify(est, val, max_advance_s=0.0)
    assert old.delay_samples == 0 and old.input_advance_s == 0.0 and old.fit.order == 2
    assert old.continuous.dc_gain()[0, 0] < 0.8
    assert np.max(old.continuous.poles().real) < -1.25
