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


def test_one_backward_euler_step_by_hand():
    est = VerticalStateEstimator(cutoff_hz=5.0)
    tau = 1.0 / (2.0 * math.pi * 5.0)
    assert est.tau_s == pytest.approx(tau, rel=1e-15)
    est.reset(0.1, 0.5)
    vz, az = est.update(0.3, 0.01)
    # a_k = (tau a_{k-1} + (v_k - v_{k-1})) / (tau + dt)
    assert vz == 0.3
    assert az == pytest.approx((tau * 0.5 + 0.2) / (tau + 0.01), rel=1e-12)
    vz, az2 = est.update(0.25, 0.02)
    assert az2 == pytest.approx((tau * az - 0.05) / (tau + 0.02), rel=1e-12)
    np.testing.assert_array_equal(est.state, [0.25, az2])


def test_defaults_and_reset_to_rest():
    est = VerticalStateEstimator()
    assert est.cutoff_hz == 5.0 and est.vz_cutoff_hz is None
    np.testing.assert_array_equal(est.state, [0.0, 0.0])
    assert est.state.shape == (2,) and est.rejected_count == 0
    est.update(0.7, 0.01)
    est.reset()  # back to hover: both zero, and the previous sample is 0 (not unknown)
    np.testing.assert_array_equal(est.state, [0.0, 0.0])
    _, az = est.update(0.1, 0.01)
    assert az == pytest.approx(0.1 / (est.tau_s + 0.01), rel=1e-12)


def test_first_sample_without_reset_has_no_derivative_and_no_lowpass():
    est = VerticalStateEstimator(cutoff_hz=5.0, vz_cutoff_hz=1.0)
    np.testing.assert_array_equal(est.update(2.0, 0.01), [2.0, 0.0])  # nothing to differentiate or filter yet
    tau_v = 1.0 / (2.0 * math.pi * 1.0)
    vz, az = est.update(3.0, 0.01)
    assert vz == pytest.approx((tau_v * 2.0 + 0.01 * 3.0) / (tau_v + 0.01), rel=1e-12)
    assert az == pytest.approx((vz - 2.0) / (est.tau_s + 0.01), rel=1e-12)


def test_vz_lowpass_step_by_hand():
    est = VerticalStateEstimator(cutoff_hz=5.0, vz_cutoff_hz=2.0)
    est.reset(0.0)
    tau_v = 1.0 / (4.0 * math.pi)
    vz, az = est.update(1.0, 0.02)
    assert vz == pytest.approx(0.02 / (tau_v + 0.02), rel=1e-12)
    assert az == pytest.approx(vz / (est.tau_s + 0.02), rel=1e-12)  # differentiates the filtered v_z


@pytest.mark.parametrize(("vz", "dt"), [(-math.inf, 0.01), (0.1, -0.01), (0.1, math.inf), (0.1, -math.inf)])
def test_bad_samples_are_counted_and_change_nothing(vz, dt):
    est = VerticalStateEstimator()
    est.reset(0.2, 0.1)
    np.testing.assert_array_equal(est.update(vz, dt), [0.2, 0.1])
    assert est.rejected_count == 1
    _, az = est.update(0.2, 0.01)  # the previous sample is still 0.2: no jump in a_z
    assert az == pytest.approx(est.tau_s * 0.1 / (est.tau_s + 0.01), rel=1e-12)


@pytest.mark.parametrize("kw", [{"cutoff_hz": math.inf}, {"cutoff_hz": math.nan}, {"cutoff_hz": -1.0},
                                {"vz_cutoff_hz": 0.0}, {"vz_cutoff_hz": -2.0}, {"vz_cutoff_hz": math.nan}])
def test_bad_cutoffs_are_refused(kw):
    (name, value), = kw.items()
    with pytest.raises(ValueError, match=rf"^{name} must be (finite and )?> 0, got {value!r}$"):
        VerticalStateEstimator(**kw)
    VerticalStateEstimator(cutoff_hz=1e-3, vz_cutoff_hz=1e-3)  # small but valid
