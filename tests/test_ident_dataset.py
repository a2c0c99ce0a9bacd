"""Uniform resampling (input held, output interpolated), gaps, splits."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.ident.dataset import LogSeries, longest_segment, resample, sample_period_s, split


def series(t, u, y, exc=None):
    t = np.asarray(t, dtype=float)
    return LogSeries("log.csv", t, np.asarray(u, float), t, np.asarray(y, float),
                     None if exc is None else np.asarray(exc, float))


def test_jittered_ticks_map_to_their_own_grid_sample():
    rng = np.random.default_rng(0)
    n = 500
    t = np.arange(n) * 0.02 + rng.uniform(-0.004, 0.004, n)  # +-4 ms of stamp jitter
    t[0] = 0.0
    u = np.arange(n, dtype=float)
    data = resample(series(t, u, 2 * u, exc=-u))
    assert data.dt_s == pytest.approx(0.02)
    assert np.array_equal(data.u_n, u[:data.n_samples])  # no sample shifted by the jitter
    assert np.array_equal(data.exc_n, -u[:data.n_samples])
    assert "resampled to 50 Hz" in data.notes[-1]


def test_sample_period_ignores_jitter_and_dropped_ticks():
    rng = np.random.default_rng(1)
    t = np.arange(3000) * 0.02 + rng.uniform(-0.005, 0.005, 3000)
    t = np.delete(t, rng.choice(np.arange(1, 2999), size=60, replace=False))  # 2 % of the ticks lost
    assert sample_period_s(t) == pytest.approx(0.02, rel=1e-3)
    assert (t.size - 1) / (t[-1] - t[0]) == pytest.approx(49.0, abs=0.1)  # what the mean rate says


def test_input_is_held_output_interpolated_when_upsampling():
    data = resample(series([0.0, 0.1, 0.2], [1.0, 2.0, 3.0], [0.0, 1.0, 2.0]), rate_hz=20.0)
    assert data.u_n.tolist() == [1.0, 1.0, 2.0, 2.0, 3.0]
    assert data.vz_mps == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])


def test_longest_gap_free_stretch_is_kept():
    t = np.concatenate([np.arange(0, 2, 0.02), np.arange(5, 9, 0.02)])
    assert longest_segment(t, 0.5) == slice(100, 300)
    data = resample(series(t, np.ones(t.size), np.ones(t.size)))
    assert data.t_s[0] == pytest.approx(5.0) and any("gaps" in note for note in data.notes)


def test_split_holds_out_the_end():
    data = resample(series(np.arange(100) * 0.02, np.arange(100.0), np.zeros(100)))
    est, val = split(data, 0.3)
    assert (est.n_samples, val.n_samples) == (70, 30)
    assert val.u_n[0] == 70.0 and "held out" in val.source
    with pytest.raises(ValueError):
        split(data, 1.0)


def test_non_increasing_time_is_refused():
    with pytest.raises(ValueError, match="increase"):
        resample(series([0.0, 0.02, 0.02], [0, 0, 0], [0, 0, 0]))
