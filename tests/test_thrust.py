"""Force -> normalized thrust mapping (NED) and its inverse."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.control.thrust import GRAVITY_MPS2, ThrustMap

TM = ThrustMap(mass_nominal_kg=0.4614, hover_thrust_norm=0.5, thrust_min=0.05, thrust_max=0.95)


def test_hover_and_signs():
    assert TM.to_thrust_norm(0.0) == pytest.approx(0.5)
    assert TM.max_thrust_n == pytest.approx(0.4614 * GRAVITY_MPS2 / 0.5)
    # NED: negative dF_z = more upward thrust
    assert TM.to_thrust_norm(-1.0) > 0.5 > TM.to_thrust_norm(1.0)
    assert TM.to_thrust_norm(-1.0) == pytest.approx(0.5 + 1.0 / TM.max_thrust_n)


def test_limits_and_non_finite():
    assert TM.to_thrust_norm(-100.0) == 0.95
    assert TM.to_thrust_norm(100.0) == 0.05
    assert TM.to_thrust_norm(math.nan) == pytest.approx(0.5)
    lo, hi = TM.dfz_limits()
    assert TM.to_thrust_norm(lo) == pytest.approx(0.95)
    assert TM.to_thrust_norm(hi) == pytest.approx(0.05)


def test_battery_compensation_v_squared():
    tm = ThrustMap(0.4614, 0.5, 0.0, 1.0, v_full_v=12.6)
    assert tm.to_thrust_norm(0.0, 12.6) == pytest.approx(0.5)
    assert tm.to_thrust_norm(0.0, 11.0) == pytest.approx(0.5 * (12.6 / 11.0) ** 2)
    assert tm.to_thrust_norm(0.0, None) == pytest.approx(0.5)


@settings(max_examples=30, deadline=None)
@given(dfz=st.floats(-3.0, 3.0), v=st.floats(10.0, 12.6))
def test_inverse_roundtrip(dfz, v):
    tm = ThrustMap(0.4614, 0.45, 0.0, 1.0, v_full_v=12.6)
    if not 0.0 < tm.to_thrust_norm(dfz, v) < 1.0:
        return  # clipped: not invertible
    assert tm.to_dfz(tm.to_thrust_norm(dfz, v), v) == pytest.approx(dfz, abs=1e-9)


def test_invalid():
    with pytest.raises(ValueError):
        ThrustMap(0.0, 0.5)
    with pytest.raises(ValueError):
        ThrustMap(0.5, 1.5)
    with pytest.raises(ValueError):
        ThrustMap(0.5, 0.5, thrust_min=0.9, thrust_max=0.5)


def test_tilt_divides_the_thrust_clipped_to_half():
    tm = ThrustMap(0.5, 0.4, thrust_min=0.0, thrust_max=1.0)
    assert tm.to_thrust_norm(0.0, tilt_cos=0.8) == pytest.approx(0.4 / 0.8, rel=1e-12)
    assert tm.to_thrust_norm(0.0, tilt_cos=0.5) == pytest.approx(0.8, rel=1e-12)  # the clip's end
    assert tm.to_thrust_norm(0.0, tilt_cos=0.3) == pytest.approx(0.8, rel=1e-12)  # at most twice
    assert tm.to_thrust_norm(0.0, tilt_cos=-1.0) == pytest.approx(0.8, rel=1e-12)
    assert tm.to_thrust_norm(0.0, tilt_cos=1.5) == pytest.approx(0.4, rel=1e-12)  # never less than level
    for bad in (math.nan, math.inf, -math.inf):
        assert tm.to_thrust_norm(0.0, tilt_cos=bad) == pytest.approx(0.4, rel=1e-12)
    # force, battery and tilt together: T / T_max * (V_full / V)^2 / tilt
    tm = ThrustMap(0.5, 0.4, 0.0, 1.0, v_full_v=12.0)
    expected = (0.5 * GRAVITY_MPS2 + 0.3) / (0.5 * GRAVITY_MPS2 / 0.4) * (12.0 / 11.0) ** 2 / 0.9
    assert tm.to_thrust_norm(-0.3, 11.0, 0.9) == pytest.approx(expected, rel=1e-12)


def test_battery_compensation_guards_and_default_off():
    tm = ThrustMap(0.5, 0.4, 0.0, 1.0, v_full_v=12.0, v_min_v=6.0)
    assert tm.to_dfz(0.4, 6.0) != tm.to_dfz(0.4, 6.5)  # v_min_v itself is used as measured
    assert tm.to_thrust_norm(0.0, 8.0) == pytest.approx(0.4 * (12.0 / 8.0) ** 2, rel=1e-12)
    assert tm.to_dfz(0.4, 3.0) == pytest.approx(tm.to_dfz(0.4, 6.0), rel=1e-12)  # below v_min: v_min
    assert tm.to_dfz(0.4, 6.0) == pytest.approx(0.5 * GRAVITY_MPS2 * (1 - 1 / 4.0), rel=1e-12)
    for bad in (math.nan, math.inf, None):
        assert tm.to_thrust_norm(0.0, bad) == pytest.approx(0.4, rel=1e-12)
    default_guard = ThrustMap(0.5, 0.4, 0.0, 1.0, v_full_v=1.0)  # v_min_v defaults to 1 V
    assert default_guard.to_dfz(0.4, 0.25) == pytest.approx(0.0, abs=1e-12)
    no_comp = ThrustMap(0.5, 0.4, 0.0, 1.0)  # v_full_v None: the voltage is ignored
    assert no_comp.to_thrust_norm(0.0, 6.0) == pytest.approx(0.4, rel=1e-12)
    assert no_comp.to_dfz(0.4, 6.0) == pytest.approx(0.0, abs=1e-12)


def test_default_limits_and_dfz_limits_by_hand():
    tm = ThrustMap(0.5, 0.5)
    assert (tm.thrust_min, tm.thrust_max) == (0.05, 0.95)
    hover = 0.5 * GRAVITY_MPS2
    assert tm.hover_force_n == pytest.approx(hover, rel=1e-15)
    lo, hi = tm.dfz_limits()
    assert lo == pytest.approx(hover - 0.95 * 2 * hover, rel=1e-12)  # most thrust: the most negative dF_z
    assert hi == pytest.approx(hover - 0.05 * 2 * hover, rel=1e-12)
    assert tm.to_thrust_norm(lo - 1e-9) == 0.95 and tm.to_thrust_norm(hi + 1e-9) == 0.05
    assert tm.to_thrust_norm(lo + 1e-3) < 0.95 and tm.to_thrust_norm(hi - 1e-3) > 0.05


@pytest.mark.parametrize(("args", "match"), [
    ((math.inf, 0.5), "mass_nominal_kg must be > 0, got inf"), ((math.nan, 0.5), "mass_nominal_kg"),
    ((-1.0, 0.5), "mass_nominal_kg"), ((0.5, 0.0), r"hover_thrust_norm must be in \(0, 1\], got 0\.0"),
    ((0.5, 1.0 + 1e-9), "hover_thrust_norm"), ((0.5, 0.5, -0.01, 0.9), "need 0 <= thrust_min < thrust_max <= 1"),
    ((0.5, 0.5, 0.5, 0.5), r"got 0\.5, 0\.5"), ((0.5, 0.5, 0.1, 1.01), "thrust_max <= 1"),
])
def test_invalid_maps_say_why(args, match):
    with pytest.raises(ValueError, match=match):
        ThrustMap(*args)


def test_the_ends_of_the_valid_ranges_are_accepted():
    tm = ThrustMap(1e-6, 1.0, thrust_min=0.0, thrust_max=1.0)
    assert tm.max_thrust_n == pytest.approx(1e-6 * GRAVITY_MPS2)
    ThrustMap(0.5, 0.5, 0.0, 1e-9)


def test_dfz_limits_follow_the_battery_voltage():
    tm = ThrustMap(0.5, 0.5, thrust_min=0.1, thrust_max=0.9, v_full_v=12.0)
    lo, hi = tm.dfz_limits(10.0)  # at 10 V a throttle gives (10/12)^2 of the thrust
    hover, k = 0.5 * GRAVITY_MPS2, (10.0 / 12.0) ** 2
    assert lo == pytest.approx(hover - 0.9 * 2 * hover * k, rel=1e-12)
    assert hi == pytest.approx(hover - 0.1 * 2 * hover * k, rel=1e-12)
    assert tm.to_thrust_norm(lo, 10.0) == pytest.approx(0.9) and tm.to_thrust_norm(hi, 10.0) == pytest.approx(0.1)
