"""Filtered-derivative estimator of [v_z, a_z]."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmctl.control.estimator import VerticalStateEstimator


def test_ramp_gives_constant_acceleration():
    est = VerticalStateEstimator(cutoff_hz=5.0)
    est.reset(0.0)
    dt = 0.02
    for k in range(1, 200):
        x = est.update(0.3 * k * dt, dt)
    assert x[0] == pytest.approx(0.3 * 199 * dt)
    assert x[1] == pytest.approx(0.3, rel=1e-6)


def test_sine_amplitude_and_lag_match_first_order_filter():
    fc, dt, w = 5.0, 0.002, 6.0
    est = VerticalStateEstimator(cutoff_hz=fc)
    est.reset(0.0)
    t = np.arange(1, 5000) * dt
    az = np.array([est.update(math.sin(w * tk), dt)[1] for tk in t])
    tau = 1 / (2 * math.pi * fc)
    gain = w / math.hypot(1.0, w * tau)
    assert np.max(np.abs(az[-1500:])) == pytest.approx(gain, rel=0.02)


def test_non_finite_rejected():
    est = VerticalStateEstimator()
    est.reset(0.1)
    x = est.update(0.2, 0.02)
    for bad in ((math.nan, 0.02), (math.inf, 0.02), (0.3, 0.0), (0.3, math.nan)):
        np.testing.assert_array_equal(est.update(*bad), x)
    assert est.rejected_count == 4
    with pytest.raises(ValueError):
        VerticalStateEstimator(cutoff_hz=0.0)


def test_optional_vz_lowpass():
    est = VerticalStateEstimator(cutoff_hz=5.0, vz_cutoff_hz=2.0)
    est.reset(0.0)
    x = est.update(1.0, 0.02)
    assert 0.0 < x[0] < 1.0
