"""swarmctl.failsafe: every vehicle failure has a landing with a reason; a healthy state has none."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from swarmctl.config import FailsafeConfig
from swarmctl.failsafe import (
    RELEASE_CONFIRM_S,
    land_reason,
    land_retry_wanted,
    landing_taken_over_reason,
    released_reason,
    sync_lost_reason,
    sync_mean_square,
)
from swarmctl.vehicle_state import VehicleState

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
    assert released_reason(replace(HEALTHY, flight_mode="UNKNOWN", offboard_seen_s=10.0), 10.0) is None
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


def test_a_pilots_mode_during_the_landing_counts_once_confirmed_and_only_after_px4_reported_land():
    """The landing was commanded at 10 s. Until PX4 reports LAND after that (its heartbeat just
    after the command may still say OFFBOARD, or a LAND report from an earlier landing), nothing
    counts; then another mode counts once no LAND report came for ``RELEASE_CONFIRM_S``, not a
    hair before (forged HEARTBEATs between the vehicle's own)."""
    landing = replace(HEALTHY, flight_mode="LAND", land_seen_s=10.5)
    assert landing_taken_over_reason(landing, 30.0, 10.0) is None  # PX4 lands, however long
    posctl = replace(landing, flight_mode="POSCTL")
    assert landing_taken_over_reason(posctl, 10.5 + RELEASE_CONFIRM_S, 10.0) is not None
    assert landing_taken_over_reason(posctl, math.nextafter(10.5 + RELEASE_CONFIRM_S, 0.0), 10.0) is None
    unnamed = replace(posctl, flight_mode="UNKNOWN")  # precision landing, termination, an external mode
    assert landing_taken_over_reason(unnamed, math.nextafter(10.5 + RELEASE_CONFIRM_S, 0.0), 10.0) is None
    assert landing_taken_over_reason(unnamed, 30.0, 10.0) == (
        "PX4 left its landing (now UNKNOWN: a mode MAVSDK does not name, no LAND report for 19.5 s): "
        "control left to the pilot")
    not_yet = replace(HEALTHY, flight_mode="OFFBOARD", land_seen_s=0.0)  # the command's mode change not reported yet
    assert landing_taken_over_reason(not_yet, 30.0, 10.0) is None
    assert landing_taken_over_reason(replace(posctl, land_seen_s=9.9), 30.0, 10.0) is None  # an earlier landing
    assert landing_taken_over_reason(replace(posctl, land_seen_s=10.0), 11.5, 10.0) is not None  # reported at once
    why = landing_taken_over_reason(posctl, 13.0, 10.0)
    assert why == "PX4 left its landing (now POSCTL, no LAND report for 2.5 s): control left to the pilot"


def test_endurance_mode_skips_the_general_battery_limit():
    assert reason(replace(HEALTHY, battery_remaining=0.05), check_battery=False) is None


def test_unknown_battery_is_not_a_failure():
    assert reason(replace(HEALTHY, battery_remaining=math.nan)) is None


# ----------------------------------------------------------------------------- boundaries, both directions
#
# Each rule at its threshold (still flying: every limit is inclusive) and one hair past it (lands), on both
# sides where the rule has two (NED: +v_z is a descent, -z is up). The limits are set away from their
# defaults, so a rule that reads the wrong field or a hard-coded number fails too.

EPS = 1e-6
ODD = replace(LIMITS, telemetry_timeout_s=0.7, min_altitude_m=0.8, max_altitude_m=4.0, max_abs_vz_mps=1.25,
              battery_land_remaining=0.25)


def odd_reason(state, **kw):
    return land_reason(state, NOW, ODD, **{"in_profile": True, **kw})


@pytest.mark.parametrize(("change", "words"), [
    ({"pv_time_s": NOW - 0.7 - 1e-4}, "own telemetry 0.7 s old (> 0.7 s)"),
    ({"z_m": -4.0 - EPS}, "altitude 4.00 m above failsafe.max_altitude_m (4 m)"),
    ({"z_m": -0.8 + EPS}, "altitude 0.80 m below failsafe.min_altitude_m (0.8 m)"),
    ({"vz_mps": 1.25 + EPS}, "|v_z| 1.25 m/s above failsafe.max_abs_vz_mps (1.25 m/s)"),  # fast descent
    ({"vz_mps": -1.25 - EPS}, "|v_z| 1.25 m/s above failsafe.max_abs_vz_mps (1.25 m/s)"),  # fast climb
    ({"battery_remaining": 0.25 - EPS}, "battery 25% below failsafe.battery_land_remaining (25%)"),
])
def test_just_past_each_limit_lands(change, words):
    assert odd_reason(replace(HEALTHY, **change)) == words


@pytest.mark.parametrize("change", [
    {"pv_time_s": NOW - 0.5},  # 0.5 s is exact in binary: age == 0.5 <= 0.7
    {"pv_time_s": NOW},  # fresh
    {"pv_time_s": NOW + 0.5},  # stamped ahead of now (clock granularity): fresh, not NaN
    {"z_m": -4.0},  # at the ceiling
    {"z_m": -0.8},  # at the floor
    {"vz_mps": 1.25},  # descending at the limit
    {"vz_mps": -1.25},  # climbing at the limit
    {"vz_mps": 0.0},
    {"battery_remaining": 0.25},  # at the threshold
])
def test_at_each_limit_flies_on(change):
    assert odd_reason(replace(HEALTHY, **change)) is None


def test_telemetry_age_exactly_at_the_timeout_flies_on():
    limits = replace(LIMITS, telemetry_timeout_s=0.5)
    assert land_reason(replace(HEALTHY, pv_time_s=NOW - 0.5), NOW, limits, in_profile=True) is None
    assert land_reason(replace(HEALTHY, pv_time_s=NOW - 0.5 - 1e-9), NOW, limits, in_profile=True) is not None
    assert land_reason(replace(HEALTHY, pv_time_s=math.nan), NOW, limits, in_profile=True) is not None  # NaN age


def test_a_fast_descent_lands_like_a_fast_climb():
    """+v_z is down in NED: the dangerous direction (a drone falling) must land as surely as a climb."""
    for vz in (3.0 + 1e-6, 5.0, 19.0):
        assert "above failsafe.max_abs_vz_mps" in reason(replace(HEALTHY, vz_mps=vz)), vz
        assert "above failsafe.max_abs_vz_mps" in reason(replace(HEALTHY, vz_mps=-vz)), -vz
    assert reason(replace(HEALTHY, vz_mps=3.0)) is None and reason(replace(HEALTHY, vz_mps=-3.0)) is None


def test_the_ceiling_applies_outside_the_profile_too():
    """Only the floor waits for the profile (the climb starts on the ground); too high is too high."""
    assert "above failsafe.max_altitude_m" in odd_reason(replace(HEALTHY, z_m=-4.0 - EPS), in_profile=False)
    assert odd_reason(replace(HEALTHY, z_m=-0.8 + EPS), in_profile=False) is None
    assert odd_reason(replace(HEALTHY, z_m=0.0), in_profile=False) is None  # on the ground, climbing


def test_the_first_failure_in_order_is_the_reason():
    """Old telemetry is reported before the (stale) values it carries; non-finite before the envelope."""
    bad = replace(HEALTHY, pv_time_s=NOW - 5.0, z_m=-50.0, vz_mps=9.0, battery_remaining=0.0)
    assert reason(bad).startswith("own telemetry")
    assert reason(replace(bad, pv_time_s=NOW, z_m=math.nan)).startswith("non-finite")
    assert reason(replace(bad, pv_time_s=NOW)).startswith("altitude 50.00 m above")
    assert reason(replace(bad, pv_time_s=NOW, z_m=-1.5)).startswith("|v_z| 9.00")
    assert reason(replace(bad, pv_time_s=NOW, z_m=-1.5, vz_mps=0.0)).startswith("battery 0%")


@pytest.mark.parametrize("confirm_s", [RELEASE_CONFIRM_S, 0.25, 4.0])
def test_release_exactly_at_the_confirmation_time_not_before(confirm_s):
    posctl = replace(HEALTHY, flight_mode="POSCTL", offboard_seen_s=50.0)
    assert released_reason(posctl, 50.0 + confirm_s - 1e-6, confirm_s) is None
    why = released_reason(posctl, 50.0 + confirm_s, confirm_s)
    assert why == (f"PX4 left offboard on its own (now POSCTL, no OFFBOARD report for {confirm_s:.1f} s): "
                   "control left to PX4 and the pilot")  # the operator reads who has the vehicle
    assert released_reason(posctl, 50.0 + confirm_s + 100.0, confirm_s) is not None


def test_a_mode_mavsdk_cannot_name_releases_like_any_other_once_confirmed():
    """MAVSDK reports UNKNOWN for PX4 modes it has no name for (precision landing, VTOL takeoff,
    termination, external ROS 2 modes): somebody else's choice. Before, UNKNOWN never released: the
    agent flew on in its own mind, and at the profile's end sent AUTO.LAND over whoever flew it."""
    unknown = replace(HEALTHY, flight_mode="UNKNOWN", offboard_seen_s=50.0)
    assert released_reason(unknown, math.nextafter(50.0 + RELEASE_CONFIRM_S, 0.0)) is None
    assert released_reason(unknown, 50.0 + RELEASE_CONFIRM_S) == (
        "PX4 left offboard on its own (now UNKNOWN: a mode MAVSDK does not name, no OFFBOARD report for "
        "1.5 s): control left to PX4 and the pilot")
    assert released_reason(replace(unknown, flight_mode="OFFBOARD"), 1e6) is None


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


def test_sync_mean_square_is_an_exponential_mean_by_hand():
    # weight dt / window = 0.02 / 2.0 = 0.01 a tick: after n ticks of a constant error e, e^2 (1 - 0.99^n)
    ms = 0.0
    for _ in range(100):
        ms = sync_mean_square(ms, 0.5, 0.02, 2.0)
    assert ms == pytest.approx(0.25 * (1.0 - 0.99 ** 100), rel=1e-12)
    # the sign does not matter
    assert sync_mean_square(0.3, -1.0, 0.02, 2.0) == pytest.approx(0.3 + (1.0 - 0.3) * 0.01, rel=1e-12)
    assert sync_mean_square(0.3, 1.0, 5.0, 2.0) == 1.0  # the weight is capped at 1: never past the sample
    for bad in (math.nan, math.inf, -math.inf):
        assert sync_mean_square(0.3, bad, 0.02, 2.0) == 0.3
    assert sync_mean_square(0.3, 1.0, 0.0, 2.0) == 0.3 and sync_mean_square(0.3, 1.0, -0.02, 2.0) == 0.3


def test_sync_lost_exactly_past_the_limit_not_at_it():
    limits = replace(LIMITS, sync_lost_rms_mps=0.75, sync_window_s=4.0)  # 0.75^2 = 0.5625, exact in binary
    assert sync_lost_reason(0.5625, limits, "f1") is None
    assert sync_lost_reason(0.0, limits, "f1") is None
    assert sync_lost_reason(math.nan, limits, "f1") is None  # never computed from an error: nothing to judge
    why = sync_lost_reason(math.nextafter(0.5625, 1.0), limits, "f1")
    assert why == ("sync lost: v_z error to in-neighbour f1 0.75 m/s RMS (over ~4 s) above "
                   "failsafe.sync_lost_rms_mps (0.75 m/s)")
    assert "1.00 m/s RMS" in sync_lost_reason(1.0, limits, "f1")


@pytest.mark.parametrize("mode, wanted", [
    ("OFFBOARD", True),  # PX4 still flies the last setpoint until COM_OF_LOSS_T
    ("HOLD", True),  # where the offboard-loss failsafe leaves a vehicle without RC
    ("UNKNOWN", False),  # a mode MAVSDK has no name for (an external mode...): somebody chose it
    ("LAND", False),  # PX4 lands it already
    ("POSCTL", False), ("ALTCTL", False), ("MANUAL", False), ("STABILIZED", False),  # a pilot flies
    ("RETURN_TO_LAUNCH", False), ("MISSION", False),  # someone chose PX4's own plan
])
def test_a_refused_landing_is_asked_again_only_where_no_one_else_chose_how_the_vehicle_flies(mode, wanted):
    assert land_retry_wanted(replace(HEALTHY, flight_mode=mode)) is wanted


def test_a_drone_past_its_geofence_lands_saying_how_far():
    """issue 33: farther than ``max_offset_m`` horizontally from its hold point (where it took off),
    a drone lands; at the limit it does not; a horizontal position PX4 does not have is not judged."""
    limits = FailsafeConfig(max_offset_m=0.5)
    base = dict(pv_time_s=10.0, z_m=-1.5, vz_mps=0.0, battery_remaining=0.9)
    at = VehicleState(**base, north_m=1.3, east_m=2.0)
    assert land_reason(at, 10.0, limits, in_profile=True, hold_ne_m=(1.0, 1.6)) is None  # 0.5 m: on the limit
    out = VehicleState(**base, north_m=1.0, east_m=2.11)
    assert land_reason(out, 10.0, limits, in_profile=False, hold_ne_m=(1.0, 1.6)) == (
        "0.51 m from its hold point (north +1.00, east +1.60 m): past failsafe.max_offset_m (0.5 m)")
    assert land_reason(out, 10.0, limits, in_profile=True) is None  # no hold point: not judged
    blind = VehicleState(**base, north_m=math.nan, east_m=math.nan)
    assert land_reason(blind, 10.0, limits, in_profile=True, hold_ne_m=(0.0, 0.0)) is None
