"""The delay scan finds the plant's whole-sample delay in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, SIH, closed_loop
from swarmctl.ident.delay import estimate_delay, shift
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
