"""Reference signals: values, duration, determinism, band limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmctl.control.reference import PRBS, Constant, SquareWave, Steps


def test_square_wave_levels_period_and_duration():
    sq = SquareWave(amplitude_mps=0.5, period_s=4.0, duration_s=10.0, offset=0.1)
    assert sq.value(0.0) == pytest.approx(0.6)
    assert sq.value(1.99) == pytest.approx(0.6)
    assert sq.value(2.0) == pytest.approx(-0.4)
    assert sq.value(4.5) == pytest.approx(0.6)
    assert sq.value(10.0) == 0.0
    assert sq.value(-0.1) == 0.0
    assert sq.value(math.nan) == 0.0
    with pytest.raises(ValueError):
        SquareWave(0.5, 0.0)


def test_square_wave_zero_mean_over_periods():
    sq = SquareWave(1.0, 2.0, duration_s=20.0)
    t = np.arange(0.0, 20.0, 0.01)
    assert np.mean([sq.value(x) for x in t]) == pytest.approx(0.0, abs=1e-9)


def test_steps():
    st = Steps(((1.0, 0.3), (2.5, -0.2)), duration_s=5.0)
    assert [st.value(t) for t in (0.0, 1.0, 2.0, 2.5, 4.9, 5.0)] == [0.0, 0.3, 0.3, -0.2, -0.2, 0.0]
    with pytest.raises(ValueError):
        Steps(((2.0, 1.0), (1.0, 0.0)))


def test_constant():
    assert Constant(0.2, 3.0).value(1.0) == 0.2
    assert Constant(0.2, 3.0).value(3.0) == 0.0


def test_prbs_seeded_binary_and_clocked():
    a = PRBS(amplitude=0.4, clock_period_s=0.1, duration_s=30.0, seed=7)
    b = PRBS(amplitude=0.4, clock_period_s=0.1, duration_s=30.0, seed=7)
    c = PRBS(amplitude=0.4, clock_period_s=0.1, duration_s=30.0, seed=8)
    t = np.arange(0.0, 30.0, 0.01)
    va = np.array([a.value(x) for x in t])
    assert np.array_equal(va, [b.value(x) for x in t])
    assert not np.array_equal(va, [c.value(x) for x in t])
    assert set(np.round(va, 12)) == {-0.4, 0.4}
    switches = np.nonzero(np.diff(va))[0] + 1
    # switches only on the clock grid (within float rounding of the sample times)
    k = t[switches] / 0.1
    assert np.allclose(k, np.round(k), atol=1e-6)
    assert abs(np.mean(va)) < 0.1
    assert a.value(30.0) == 0.0
    # band limit: most power below 1/(2 clock) = 5 Hz
    spec = np.abs(np.fft.rfft(va - va.mean())) ** 2
    f = np.fft.rfftfreq(len(va), 0.01)
    assert spec[f < 5.0].sum() > 0.75 * spec.sum()
