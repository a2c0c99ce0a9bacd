"""Judging a SITL flight on ground truth (pure): hand-built trajectories with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.sitl.assess import assess_drone


def truth_of(t, alt, vd, north=None, east=None):
    n = np.zeros_like(t) if north is None else north
    e = np.zeros_like(t) if east is None else east
    return {"t_s": t, "north_m": n, "east_m": e, "down_m": -alt, "vd_mps": vd}


def square(t, t0, period, amp):
    """The profile's altitude: climb at amp for half a period, descend for the other half."""
    phase = ((t - t0) % period) / period
    tri = np.where(phase < 0.5, phase, 1.0 - phase) * period * amp
    return np.where(t < t0, 0.0, tri)


def test_a_drone_that_returns_to_its_start_altitude_every_period_has_no_drift():
    t = np.arange(0.0, 40.0, 0.01)
    alt = 1.5 + square(t, 10.0, 4.0, 0.3)
    g = assess_drone(truth_of(t, alt, np.gradient(-alt, t)), 10.0, 34.0, 4.0, 0.0)
    assert len(g["altitude_drift_m"]) == 6
    assert g["max_abs_altitude_drift_m"] == pytest.approx(0.0, abs=1e-3)


def test_a_biased_velocity_shows_as_drift_growing_period_by_period():
    t = np.arange(0.0, 40.0, 0.01)
    bias = 0.02  # m/s down: the failure of a v_z loop on a biased estimate
    alt = 1.5 + square(t, 10.0, 4.0, 0.3) - bias * np.clip(t - 10.0, 0.0, None)
    g = assess_drone(truth_of(t, alt, np.gradient(-alt, t)), 10.0, 34.0, 4.0, 0.0)
    np.testing.assert_allclose(g["altitude_drift_m"], -bias * 4.0 * np.arange(1, 7), atol=2e-3)
    assert g["max_abs_altitude_drift_m"] == pytest.approx(0.48, abs=3e-3)


def test_horizontal_drift_is_measured_from_the_take_off_point_while_airborne():
    t = np.arange(0.0, 30.0, 0.01)
    alt = np.where(t < 2.0, 0.0, 1.5)
    north = 5.0 + np.where(t < 2.0, 0.0, 0.1 * np.sin(t))  # the take-off point is at north 5
    east = np.where(t < 2.0, 0.0, 0.2 * np.cos(t))
    east[t > 29.0] = 9.0  # after landing (alt 0): not counted
    alt[t > 29.0] = 0.0
    east[(t > 25.5) & (t <= 29.0)] = 0.5  # PX4 lands it after the profile (ends at 25 s): reported apart
    g = assess_drone(truth_of(t, alt, np.zeros_like(t), north, east), 5.0, 25.0, 4.0, 1.0)
    assert g["horizontal_drift_m"] == pytest.approx(0.2, abs=2e-3)  # max of hypot(0.1 sin t, 0.2 cos t)
    assert g["horizontal_drift_with_landing_m"] == pytest.approx(0.5, abs=0.02)


def test_true_sync_error_against_the_neighbour_per_half():
    t = np.arange(0.0, 40.0, 0.01)
    vd_leader = np.where((t > 10) & (((t - 10) % 4) < 2), -0.3, 0.3)
    lag = 10  # 0.1 s late, and 0.05 m/s off in the second half only
    vd_f = np.roll(vd_leader, lag) + np.where(t > 22.0, 0.05, 0.0)
    leader = truth_of(t, np.full_like(t, 1.5), vd_leader)
    g = assess_drone(truth_of(t, np.full_like(t, 1.5), vd_f), 10.0, 34.0, 4.0, 0.0, neighbour_truth=leader)
    assert g["true_sync_rms_first_half_mps"] < g["true_sync_rms_second_half_mps"]
    err = (vd_f - vd_leader)[(t >= 10.0) & (t < 34.0)]
    assert g["true_sync_rms_mps"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=0.02)
