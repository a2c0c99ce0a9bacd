"""PRBS and multisine designed for a band: their spectra cover it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from swarmctl.control.reference import PRBS, Multisine
from swarmctl.ident.excitation import (
    PAPER_BAND_RPS,
    design_multisine,
    design_prbs,
    prbs_band_rps,
    prbs_clock_period_s,
)


def test_prbs_clock_for_the_paper_band():
    assert prbs_clock_period_s(PAPER_BAND_RPS) == pytest.approx(0.2783, abs=1e-4)
    assert prbs_band_rps(prbs_clock_period_s(7.0)) == pytest.approx(7.0)


def test_prbs_spectrum_is_within_3_db_over_the_band():
    prbs = design_prbs(0.5, 2000.0, band_rps=10.0, seed=4)
    assert isinstance(prbs, PRBS) and prbs.amplitude == 0.5
    t = np.arange(0.0, 2000.0, 0.01)
    x = np.array([prbs.value(v) for v in t])
    assert set(np.round(np.unique(x), 9)) == {-0.5, 0.5}
    f, pxx = signal.welch(x, fs=100.0, nperseg=4096)
    w = 2 * math.pi * f
    low = np.median(pxx[(w > 0.2) & (w < 1.0)])
    edge = np.median(pxx[(w > 9.0) & (w < 11.0)])
    assert 10 * np.log10(edge / low) == pytest.approx(-3.0, abs=1.0)


def test_multisine_peak_and_lines():
    ms = design_multisine(0.4, 60.0, band_rps=(0.5, 10.0), period_s=20.0)
    assert isinstance(ms, Multisine)
    w = ms.frequencies_rps
    assert w[0] >= 0.5 and w[-1] <= 10.0 and np.allclose(np.diff(w), 2 * math.pi / 20.0)
    t = np.arange(0.0, 60.0, 0.005)
    x = np.array([ms.value(v) for v in t])
    assert np.max(np.abs(x)) == pytest.approx(0.4, rel=0.01)
    spec = np.abs(np.fft.rfft(x[:12000]))  # 3 whole periods of 20 s at 200 Hz
    lines = np.nonzero(spec > 0.05 * spec.max())[0]
    assert set(lines) <= set(np.round(w / (2 * math.pi / 60.0)).astype(int))
    assert ms.value(-1.0) == 0.0 and ms.value(60.0) == 0.0


def test_bad_designs_are_refused():
    with pytest.raises(ValueError):
        design_prbs(0.0, 10.0)
    with pytest.raises(ValueError):
        prbs_clock_period_s(0.0)
    with pytest.raises(ValueError, match="no harmonic"):
        design_multisine(0.5, 10.0, band_rps=(0.1, 0.2), period_s=5.0)
    with pytest.raises(ValueError, match="harmonics"):
        Multisine(0.5, 10.0, (), 10.0)
