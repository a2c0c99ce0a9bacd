"""Vehicle failsafes of an agent: which telemetry makes a flying drone land, and why.

Pure: the decision is a function of the latest telemetry, the time and the configured
thresholds, so every rule is unit-tested without a vehicle. The agent calls
:func:`land_reason` every tick while it flies and lands the drone (PX4 AUTO.LAND) with the
returned reason. Failures of the *peers* (a stale or landing in-neighbour) are decided in the
agent, because they have a hold state in between; the table of all failures and their states
is in docs/architecture.md.
"""

from __future__ import annotations

import math

from swarmctl.config import FailsafeConfig
from swarmctl.link.drone_link import VehicleState


def land_reason(state: VehicleState, now_s: float, limits: FailsafeConfig, *, in_profile: bool,
                check_offboard: bool, check_battery: bool = True) -> str | None:
    """The reason a flying drone must land now, or None.

    Parameters
    ----------
    state : VehicleState
        Latest telemetry (NED).
    now_s : float
        Now, on the clock of ``state.pv_time_s`` (``time.monotonic``) [s].
    limits : FailsafeConfig
        Thresholds.
    in_profile : bool
        The profile is running (the lower altitude bound only applies then).
    check_offboard : bool
        PX4 should be in OFFBOARD by now (after a grace period from the offboard start).
    check_battery : bool
        Apply ``battery_land_remaining`` (the endurance mode has its own battery limit).
    """
    age_s = now_s - state.pv_time_s
    if not age_s <= limits.telemetry_timeout_s:  # also catches NaN
        return f"own telemetry {age_s:.1f} s old (> {limits.telemetry_timeout_s:g} s)"
    if check_offboard and state.flight_mode not in ("OFFBOARD", "UNKNOWN"):
        return f"PX4 left offboard on its own (now {state.flight_mode})"
    if not math.isfinite(state.z_m) or not math.isfinite(state.vz_mps):
        return f"non-finite position/velocity from PX4 (z {state.z_m}, v_z {state.vz_mps})"
    altitude_m = -state.z_m
    if altitude_m > limits.max_altitude_m:
        return f"altitude {altitude_m:.2f} m above failsafe.max_altitude_m ({limits.max_altitude_m:g} m)"
    if in_profile and altitude_m < limits.min_altitude_m:
        return f"altitude {altitude_m:.2f} m below failsafe.min_altitude_m ({limits.min_altitude_m:g} m)"
    if abs(state.vz_mps) > limits.max_abs_vz_mps:
        return f"|v_z| {abs(state.vz_mps):.2f} m/s above failsafe.max_abs_vz_mps ({limits.max_abs_vz_mps:g} m/s)"
    if (check_battery and math.isfinite(state.battery_remaining)
            and state.battery_remaining < limits.battery_land_remaining):
        return (f"battery {state.battery_remaining:.0%} below failsafe.battery_land_remaining "
                f"({limits.battery_land_remaining:.0%})")
    return None
