"""Reference signals: values, duration, determinism, band limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmctl.control.reference import PRBS, Constant, Multisine, SquareWave, Steps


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


# ----------------------------------------------------------------------------- activity window
@pytest.mark.parametrize("ref", [
    Constant(0.3, 2.0), SquareWave(0.3, 1.0, 2.0), Steps(((0.0, 0.3),), 2.0),
    PRBS(0.3, 0.1, 2.0, seed=1), Multisine(0.3, 1.0, (1,), 2.0),
], ids=lambda r: type(r).__name__)
def test_every_reference_is_active_on_zero_to_duration_only(ref):
    assert ref.value(0.0) != 0.0  # t = 0 is inside
    assert ref.value(math.nextafter(2.0, 0.0)) != 0.0  # and so is the last float before duration_s
    for t in (math.nextafter(0.0, -1.0), -1.0, 2.0, 3.0, math.nan, math.inf, -math.inf):
        assert ref.value(t) == 0.0, t


def test_constant_defaults_to_zero_forever():
    assert Constant().value(1e9) == 0.0 and Constant(0.5).value(1e9) == 0.5


# ----------------------------------------------------------------------------- square wave, steps, PRBS
def test_square_wave_switches_exactly_at_half_period():
    sq = SquareWave(amplitude_mps=0.5, period_s=4.0)  # no offset, forever
    assert sq.value(math.nextafter(2.0, 0.0)) == 0.5
    assert sq.value(2.0) == -0.5
    assert sq.value(math.nextafter(4.0, 0.0)) == -0.5
    assert sq.value(4.0) == 0.5 and sq.value(1e6) == 0.5


@pytest.mark.parametrize("period", [-1.0, math.inf, math.nan])
def test_square_wave_refuses_a_bad_period(period):
    with pytest.raises(ValueError, match=r"SquareWave\.period_s must be finite and > 0"):
        SquareWave(0.5, period)


def test_steps_take_a_breakpoint_at_its_time_and_convert_points():
    st = Steps(((1, 2), (3, 4)))
    assert st.points == ((1.0, 2.0), (3.0, 4.0)) and all(type(v) is float for p in st.points for v in p)
    assert [st.value(t) for t in (math.nextafter(1.0, 0.0), 1.0, math.nextafter(3.0, 0.0), 3.0, 1e9)] == [
        0.0, 2.0, 2.0, 4.0, 4.0]
    with pytest.raises(ValueError, match=r"^Steps\.points must be sorted by time$"):
        Steps(((2.0, 1.0), (1.0, 0.0)))
    assert Steps(((1.0, 1.0), (1.0, 2.0))).value(1.0) == 2.0  # equal times: the last one wins


def test_prbs_slots_are_exact_on_the_clock_grid():
    p = PRBS(amplitude=1.0, clock_period_s=0.1, duration_s=5.0, offset=0.25)
    for k in range(50):  # k * 0.1 in floating point (0.30000000000000004, 2.9999999999999996 / 0.1 ...)
        assert p.value(k * 0.1) == p.value(k * 0.1 + 0.05), k
    assert {p.value(k * 0.1 + 0.05) for k in range(50)} == {1.25, -0.75}
    assert PRBS(1.0, 0.1, 5.0).value(0.33) == PRBS(1.0, 0.1, 5.0, seed=0).value(0.33)


def test_prbs_last_slot_holds_to_the_end():
    p = PRBS(amplitude=1.0, clock_period_s=1.0, duration_s=3.0, seed=3)
    assert p.value(math.nextafter(3.0, 0.0)) in (1.0, -1.0)


@pytest.mark.parametrize(("clock", "duration", "match"), [
    (0.0, 1.0, "clock_period_s must be > 0"), (math.inf, 1.0, "clock_period_s must be > 0"),
    (math.nan, 1.0, "clock_period_s"), (0.1, 0.0, "duration_s must be finite and > 0"),
    (0.1, math.inf, "duration_s must be finite"), (0.1, math.nan, "duration_s"),
])
def test_prbs_refuses_bad_timing(clock, duration, match):
    with pytest.raises(ValueError, match=rf"PRBS\.{match}"):
        PRBS(1.0, clock, duration)


# ----------------------------------------------------------------------------- multisine
def test_multisine_one_harmonic_is_a_cosine_of_the_amplitude():
    m = Multisine(amplitude=0.4, period_s=2.0, harmonics=(1,), duration_s=10.0, offset=0.1)
    # phi_1 = -pi * 1 * 0 / 1 = 0: value = offset + A cos(pi t); peak 1
    for t in (0.0, 0.25, 0.5, 1.0, 1.5, 3.7):
        assert m.value(t) == pytest.approx(0.1 + 0.4 * math.cos(math.pi * t), abs=1e-12), t
    assert m.frequencies_rps == pytest.approx([math.pi])


def test_multisine_two_harmonics_by_hand():
    # K = 2: phases 0 and -pi * 2 * 1 / 2 = -pi, so sum = cos(x) - cos(2x), x = w0 t; its peak
    # |sum| = 2 at x = pi (t = P/2, on the 81-point grid) -> value = offset + A (cos x - cos 2x) / 2
    m = Multisine(amplitude=1.0, period_s=4.0, harmonics=(1, 2), duration_s=100.0, offset=-0.5)
    w0 = 2 * math.pi / 4.0
    for t in (0.0, 0.3, 1.0, 2.0, 4.0 / 6, 3.1, 9.0):
        x = w0 * t
        assert m.value(t) == pytest.approx(-0.5 + (math.cos(x) - math.cos(2 * x)) / 2, abs=1e-12), t
    assert m.value(2.0) == pytest.approx(-1.5, abs=1e-12)  # the peak: offset - A
    assert m.frequencies_rps == pytest.approx([w0, 2 * w0])


def test_multisine_phases_follow_the_harmonic_index_not_its_number():
    # harmonics (2, 5): still K = 2 and phases (0, -pi): sum = cos(2x) - cos(5x), peak 2 at x = pi
    m = Multisine(amplitude=0.2, period_s=1.0, harmonics=[2, 5.0], duration_s=5.0)
    assert m.harmonics == (2, 5) and all(type(k) is int for k in m.harmonics)
    for t in (0.0, 0.1, 0.5, 0.77):
        x = 2 * math.pi * t
        assert m.value(t) == pytest.approx(0.2 * (math.cos(2 * x) - math.cos(5 * x)) / 2, abs=1e-12), t
    assert m.frequencies_rps == pytest.approx([4 * math.pi, 10 * math.pi])


def test_multisine_three_schroeder_phases_and_peak_bound():
    m = Multisine(amplitude=1.0, period_s=1.0, harmonics=(1, 2, 3), duration_s=3.0)
    phases = [0.0, -math.pi * 2 / 3, -math.pi * 6 / 3]  # -pi i (i - 1) / K, K = 3
    t = np.linspace(0.0, 1.0, 20001)
    raw = sum(np.cos(2 * math.pi * k * t + p) for k, p in zip((1, 2, 3), phases, strict=True))
    peak = np.max(np.abs(raw))
    values = np.array([m.value(x) for x in t[::50]])
    assert values == pytest.approx(raw[::50] / peak, rel=2e-3, abs=2e-3)
    assert np.max(np.abs(values)) == pytest.approx(1.0, abs=2e-3)
    assert m.value(0.3) == pytest.approx(m.value(1.3), abs=1e-12) == pytest.approx(m.value(2.3), abs=1e-12)


@pytest.mark.parametrize(("period", "harmonics", "match"), [
    (0.0, (1,), "period_s must be finite and > 0"), (-1.0, (1,), "period_s"), (math.inf, (1,), "period_s"),
    (math.nan, (1,), "period_s"), (1.0, (), "harmonics must be distinct integers >= 1"),
    (1.0, (0, 1), "harmonics"), (1.0, (1, 2, 1), "harmonics"), (1.0, (-1,), "harmonics"),
])
def test_multisine_refuses_bad_design(period, harmonics, match):
    with pytest.raises(ValueError, match=rf"^Multisine\.{match}"):
        Multisine(1.0, period, harmonics, 1.0)
    Multisine(1.0, 1.0, (1, 2), 1.0)  # the smallest valid design next to it


def test_prbs_is_the_seeded_generator_s_bits_slot_by_slot():
    # the documented sequence: bit k of numpy.random.default_rng(seed).integers(0, 2) -> +-amplitude
    p = PRBS(amplitude=0.5, clock_period_s=1.0, duration_s=3.0, seed=0, offset=0.1)
    bits = np.random.default_rng(0).integers(0, 2, size=4)  # ceil(3 / 1) + 1 slots
    expected = [0.1 + (0.5 if b else -0.5) for b in bits]
    assert [p.value(k + 0.5) for k in range(3)] == pytest.approx(expected[:3], abs=1e-15)
    assert [p.value(float(k)) for k in range(3)] == pytest.approx(expected[:3], abs=1e-15)  # on the grid
    # just before the end, k = floor(3 - 1e-16 + 1e-9) = 3: the extra slot, not the previous one
    assert p.value(math.nextafter(3.0, 0.0)) == pytest.approx(expected[3], abs=1e-15)
    assert expected[3] != expected[2]


def test_periods_and_durations_below_one_second_are_valid():
    assert SquareWave(1.0, 0.5).value(0.3) == -1.0
    assert PRBS(1.0, 0.1, 0.5).value(0.45) in (1.0, -1.0)
