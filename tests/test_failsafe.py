"""swarmctl.failsafe: every vehicle failure has a landing with a reason; a healthy state has none."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from swarmctl.config import FailsafeConfig
from swarmctl.failsafe import RELEASE_CONFIRM_S, land_reason, released_reason
from swarmctl.link.drone_link import VehicleState

LIMITS = FailsafeConfig()
NOW = 100.0
HEALTHY = VehicleState(pv_time_s=NOW - 0.02, z_m=-1.5, vz_mps=0.3, battery_v=11.8, battery_remaining=0.6,
                       flight_mode="OFFBOARD", armed=True, landed_state="IN_AIR", healthy=True)


def reason(state, **kw):
    opts = {"in_profile": True, **kw}
    return land_reason(state, NOW, LIMITS, **opts)


def test_healthy_state_flies_on():
    assert reason(HEALTHY) is None


@pytest.mark.parametrize(("change", "words"), [
    ({"pv_time_s": NOW - 1.5}, "own telemetry 1.5 s old"),
    ({"pv_time_s": 0.0}, "own telemetry"),
    ({"z_m": math.nan}, "non-finite position"),
    ({"vz_mps": math.inf}, "non-finite position"),
    ({"z_m": -10.5}, "above failsafe.max_altitude_m"),
    ({"z_m": -0.1}, "below failsafe.min_altitude_m"),
    ({"vz_mps": -3.5}, "|v_z| 3.50 m/s above failsafe.max_abs_vz_mps"),
    ({"battery_remaining": 0.05}, "battery 5% below failsafe.battery_land_remaining"),
])
def test_each_failure_lands_with_its_reason(change, words):
    assert words in reason(replace(HEALTHY, **change))


def test_low_altitude_only_matters_during_the_profile():
    low = replace(HEALTHY, z_m=-0.1)
    assert reason(low, in_profile=False) is None


def test_leaving_offboard_releases_the_vehicle_to_px4_once_confirmed():
    hold = replace(HEALTHY, flight_mode="HOLD", offboard_seen_s=10.0 - RELEASE_CONFIRM_S)
    assert released_reason(replace(HEALTHY, offboard_seen_s=10.0), 10.0) is None
    assert released_reason(replace(HEALTHY, flight_mode="UNKNOWN"), 10.0) is None
    why = released_reason(hold, 10.0)
    assert "PX4 left offboard on its own (now HOLD, no OFFBOARD report for 1.5 s)" in why and "pilot" in why
    assert reason(hold) is None  # not a landing: PX4 decides


def test_forged_heartbeats_do_not_release_a_vehicle_that_still_reports_offboard():
    """A forged HEARTBEAT (any client may send one with the vehicle's system id) sets the mode until the
    vehicle's own next one; a flood of them keeps it set almost all the time. What counts is how long
    ago the vehicle last reported OFFBOARD."""
    posctl = replace(HEALTHY, flight_mode="POSCTL", offboard_seen_s=10.0)
    assert released_reason(posctl, 10.0) is None
    assert released_reason(posctl, 10.0 + RELEASE_CONFIRM_S - 1e-3) is None
    assert released_reason(posctl, 10.0 + RELEASE_CONFIRM_S) is not None
    assert RELEASE_CONFIRM_S > 1.0  # PX4's HEARTBEAT period: its own next heartbeat decides


def test_endurance_mode_skips_the_general_battery_limit():
    assert reason(replace(HEALTHY, battery_remaining=0.05), check_battery=False) is None


def test_unknown_battery_is_not_a_failure():
    assert reason(replace(HEALTHY, battery_remaining=math.nan)) is None


def test_a_vehicle_disarmed_under_a_flying_agent_lands_it_once_confirmed():
    """Issue 14 (20 drones, overloaded machine): a leader's vehicle disarmed during the climb and its
    agent kept climbing it for minutes. Disarmed counts once no report of armed motors came for
    RELEASE_CONFIRM_S (HEARTBEATs can be forged, as for the mode)."""
    from swarmctl.failsafe import disarmed_reason

    armed = replace(HEALTHY, armed=True, armed_seen_s=10.0)
    assert disarmed_reason(armed, 50.0) is None  # armed now: whatever the stamp
    assert disarmed_reason(replace(armed, armed=False), 10.0 + RELEASE_CONFIRM_S / 2) is None  # one forgery
    why = disarmed_reason(replace(armed, armed=False), 10.0 + RELEASE_CONFIRM_S)
    assert "disarmed (no report of armed motors for 1.5 s)" in why
    assert disarmed_reason(replace(HEALTHY, armed=False, armed_seen_s=0.0), 50.0) is None  # never armed yet
