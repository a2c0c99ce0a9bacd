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
