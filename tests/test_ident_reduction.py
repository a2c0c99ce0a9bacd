"""Balanced residualization keeps the DC gain and the dominant dynamics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from swarmctl.ident.conversion import ContinuousModel, freqresp, transfer_function
from swarmctl.ident.reduction import balanced_residualization, hankel_singular_values


def paper_with_fast_lag() -> ContinuousModel:
    """The paper's G_vz times a 5 ms first-order lag (3 states)."""
    num, den = [0.319, 29.92], np.polymul([1.0, 14.03, 3.099], [0.005, 1.0])
    a, b, c, d = signal.tf2ss(num, den)
    return ContinuousModel(a, b, c, d, delay_s=0.02, method="zoh")


def test_reduction_to_two_states_matches_dc_and_the_band():
    full = paper_with_fast_lag()
    red = balanced_residualization(full, 2)
    assert red.order == 2 and red.delay_s == 0.02
    assert red.dc_gain()[0, 0] == pytest.approx(full.dc_gain()[0, 0], rel=1e-9)
    w = np.geomspace(0.1, 20.0, 50)
    assert np.max(np.abs(freqresp(red, w) / freqresp(full, w) - 1.0)) < 0.03
    _, den = transfer_function(red)
    assert len(den) == 3 and "balanced residualization 3 -> 2" in red.method


def test_hankel_singular_values_are_descending_and_positive():
    hsv = hankel_singular_values(paper_with_fast_lag())
    assert np.all(np.diff(hsv) <= 0) and hsv[-1] > 0


def test_unstable_model_and_bad_order_are_refused():
    unstable = ContinuousModel(np.array([[1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="stable"):
        balanced_residualization(unstable, 1)
    with pytest.raises(ValueError, match=r"1\.\.3"):
        balanced_residualization(paper_with_fast_lag(), 4)
