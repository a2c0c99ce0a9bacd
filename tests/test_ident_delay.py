"""The delay scan finds the plant's whole-sample delay in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, SIH, closed_loop
from swarmctl.ident.delay import estimate_delay, scan_candidates, shift
from swarmctl.ident.excitation import design_prbs


@pytest.mark.parametrize(("plant", "band", "amplitude", "noise", "expected"), [
    (PAPER, 10.0, 0.5, 0.02, 1),  # 0.02 s at 50 Hz
    (SIH, 30.0, 1.0, 0.01, 2),    # 0.04 s
    (SIH, 10.0, 0.5, 0.02, 2),    # the fast pole outside the band: still found
])
def test_scan_finds_the_delay(plant, band, amplitude, noise, expected):
    num, den, delay, gains = plant
    rec = closed_loop(num, den, delay, gains, design_prbs(amplitude, 120.0, band_rps=band, seed=1), 120.0, noise, 1)
    est = estimate_delay(rec.u_n - rec.u_n.mean(), rec.vz_mps - rec.vz_mps.mean(), 0.02, max_delay_s=0.1)
    assert est.delay_samples == expected
    assert est.delay_s == pytest.approx(expected * 0.02)
    assert est.candidates.tolist() == [0, 1, 2, 3, 4, 5]
    assert np.argmin(est.prediction_error) == expected


def test_shift_pairs_u_k_minus_d_with_y_k():
    u, y = np.arange(10.0), np.arange(10.0) * 10
    us, ys = shift(u, y, 3)
    assert us[:, 0].tolist() == list(range(7)) and ys[:, 0].tolist() == [30.0 + 10 * i for i in range(7)]
    with pytest.raises(ValueError):
        shift(u, y, 10)


def test_negative_shift_pairs_u_k_plus_d_with_y_k():
    u, y = np.arange(10.0), np.arange(10.0) * 10
    us, ys = shift(u, y, -2)
    assert us[:, 0].tolist() == list(range(2, 10)) and ys[:, 0].tolist() == [10.0 * i for i in range(8)]
    with pytest.raises(ValueError):
        shift(u, y, -10)


def test_scan_candidates_round_the_advance_up_and_the_delay_down():
    assert scan_candidates(0.02, 0.1).tolist() == [0, 1, 2, 3, 4, 5]
    assert scan_candidates(0.02, 0.05, max_advance_s=0.02).tolist() == [-1, 0, 1, 2]
    assert scan_candidates(0.02, 0.0, max_advance_s=0.004).tolist() == [-1, 0]  # any lateness: one sample
    assert scan_candidates(0.02, 0.0, max_advance_s=0.021).tolist() == [-2, -1, 0]


def test_an_input_stamped_one_sample_late_is_found_as_an_advance():
    """A plant without delay, its input logged one sample after it began to act: y_k already
    answers the input stamped t_k, which no causal model holds.  Without advances the scan can
    only say 0; with them it finds -1 (and the record is then the plant's own)."""
    num, den, _, gains = SIH
    rec = closed_loop(num, den, 0.0, gains, design_prbs(1.0, 60.0, band_rps=30.0, seed=4), 60.0, 0.01, 4)
    u_logged = np.concatenate([[0.0], rec.u_n[:-1]])  # stamped t_k, acting since t_{k-1}
    u, y = u_logged - u_logged.mean(), rec.vz_mps - rec.vz_mps.mean()
    late = estimate_delay(u, y, 0.02, max_delay_s=0.06, max_advance_s=0.02)
    assert late.candidates.tolist() == [-1, 0, 1, 2, 3]
    assert late.delay_samples == -1 and late.delay_s == pytest.approx(-0.02)
    assert "negative: input advanced" in late.method
    assert np.argmin(late.prediction_error) == 0
    assert estimate_delay(u, y, 0.02, max_delay_s=0.06).candidates.tolist() == [0, 1, 2, 3]
