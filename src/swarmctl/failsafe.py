"""Vehicle failsafes of an agent: which telemetry makes a flying drone land, and why.

Pure: the decision is a function of the latest telemetry, the time and the configured
thresholds, so every rule is unit-tested without a vehicle. The agent calls
:func:`released_reason` and :func:`land_reason` every tick while it flies: the first hands the
vehicle over to PX4 (no more commands), the second lands it (PX4 AUTO.LAND) with the reason;
:func:`landing_taken_over_reason` while PX4 lands it, :func:`land_retry_wanted` when PX4 refused to.
Failures of the *peers* (a stale or landing in-neighbour) are decided in the agent, because they
have a hold state in between; the table of all failures and their states is in
docs/architecture.md. A follower's lost synchronization (:func:`sync_mean_square`,
:func:`sync_lost_reason`) is judged here from a running mean the agent keeps.
"""

from __future__ import annotations

import math

from swarmctl.config import FailsafeConfig
from swarmctl.vehicle_state import VehicleState

#: How long a flight mode other than OFFBOARD must be reported before the agent lets go [s]:
#: more than one HEARTBEAT period (1 s), so one forged HEARTBEAT cannot release a drone.
RELEASE_CONFIRM_S = 1.5


def released_reason(state: VehicleState, now_s: float, confirm_s: float = RELEASE_CONFIRM_S) -> str | None:
    """Why PX4 is no longer taking the agent's setpoints, or None while it is in OFFBOARD.

    PX4 leaves offboard on its own for a reason: the pilot switched modes from the RC or the
    ground station, or one of PX4's failsafes (offboard loss, battery, geofence) took over. The
    agent must then not fight it with commands of its own: it stops commanding and watches.

    The flight mode comes from HEARTBEATs only (1 Hz), and MAVSDK merges every HEARTBEAT that
    carries the vehicle's system id, whoever sent it: one forged HEARTBEAT — or a flood of them —
    would otherwise release the drone for good. A mode other than OFFBOARD therefore counts only
    when no report of OFFBOARD arrived for ``confirm_s`` [s] (``state.offboard_seen_s``, stamped at
    every report, not sampled by the tick): longer than one heartbeat period, so a vehicle still in
    offboard keeps the drone whatever an attacker sends.

    UNKNOWN is another mode like any: in flight the vehicle has reported its mode already, so
    UNKNOWN is a report of a mode MAVSDK has no name for (PX4's precision landing, VTOL takeoff,
    flight termination, an external ROS 2 mode: MAVSDK's ``to_flight_mode_from_px4_mode``), which a
    pilot, a ground station or PX4 itself chose.
    """
    if state.flight_mode == "OFFBOARD":
        return None
    quiet_s = now_s - state.offboard_seen_s
    if quiet_s < confirm_s:
        return None
    return (f"PX4 left offboard on its own (now {_named(state.flight_mode)}, no OFFBOARD report for "
            f"{quiet_s:.1f} s): control left to PX4 and the pilot")


def _named(flight_mode: str) -> str:
    """A flight mode for the log: UNKNOWN says what it means."""
    return "UNKNOWN: a mode MAVSDK does not name" if flight_mode == "UNKNOWN" else flight_mode


def landing_taken_over_reason(state: VehicleState, now_s: float, land_sent_s: float,
                              confirm_s: float = RELEASE_CONFIRM_S) -> str | None:
    """Why PX4's landing no longer flies the vehicle (a pilot took over), or None while it lands.

    After the agent's land command PX4 reports LAND until the vehicle is down. A pilot who takes
    over on the way (an RC switch, a ground station's mode change) puts it in another mode; the
    agent must then stop following the landing (it sends nothing during it anyway) and watch the
    pilot's flight as in ``released``, where the operator's land and kill still work. As in
    :func:`released_reason`, another mode counts only once the vehicle has reported LAND since
    ``land_sent_s`` (the heartbeat just after the command may still say OFFBOARD) and then no
    report of LAND came for ``confirm_s`` [s]: forged HEARTBEATs do not end a landing. UNKNOWN is
    a mode like any (:func:`released_reason`).
    """
    if state.flight_mode == "LAND" or state.land_seen_s < land_sent_s:
        return None
    quiet_s = now_s - state.land_seen_s
    if quiet_s < confirm_s:
        return None
    return (f"PX4 left its landing (now {_named(state.flight_mode)}, no LAND report for {quiet_s:.1f} s): "
            "control left to the pilot")


#: How often a refused land command is sent again [s] (:func:`land_retry_wanted`).
LAND_RETRY_S = 1.0

#: The vehicle's modes in which a refused landing is asked for again: OFFBOARD (PX4 flies the last
#: setpoint until its offboard-loss failsafe, ``COM_OF_LOSS_T``), HOLD (where that failsafe leaves
#: a vehicle without RC). In any other mode someone chose how it flies: a pilot, or PX4's own
#: landing; UNKNOWN too, a mode MAVSDK has no name for (:func:`released_reason`).
LAND_RETRY_MODES = frozenset({"OFFBOARD", "HOLD"})


def land_retry_wanted(state: VehicleState) -> bool:
    """Whether to send a refused land command again, given the vehicle's latest report.

    PX4 refuses AUTO.LAND without a valid local position (its mode requirements), and a command
    can go unacknowledged on a lossy link while the setpoints still get through. The agent then
    stops streaming setpoints (MAVSDK would re-send the last one for as long as it runs, and PX4,
    still in OFFBOARD, would fly it) and asks again every :data:`LAND_RETRY_S` while the vehicle
    reports a mode of :data:`LAND_RETRY_MODES`; a pilot's mode ends the retries, as does PX4's
    LAND.
    """
    return state.flight_mode in LAND_RETRY_MODES


def disarmed_reason(state: VehicleState, now_s: float, confirm_s: float = RELEASE_CONFIRM_S) -> str | None:
    """Why a drone the agent is flying has nothing to fly any more (its motors are off), or None.

    Seen with 20 drones on an overloaded machine: a leader's vehicle disarmed during the climb
    (on the ground, still in OFFBOARD) and its agent kept "climbing" it for minutes; ``swarmctl
    fly`` never ended. Armed comes from HEARTBEATs as the mode does, so, as in
    :func:`released_reason`, disarmed counts only when no report of armed motors arrived for
    ``confirm_s`` [s]: forged HEARTBEATs saying disarmed do not land a vehicle that still says armed.
    """
    if state.armed or state.armed_seen_s == 0.0:  # never seen armed: arming has its own timeout
        return None
    quiet_s = now_s - state.armed_seen_s
    if quiet_s < confirm_s:
        return None
    return f"the vehicle is disarmed (no report of armed motors for {quiet_s:.1f} s): nothing left to fly"


def land_reason(state: VehicleState, now_s: float, limits: FailsafeConfig, *, in_profile: bool,
                check_battery: bool = True, hold_ne_m: tuple[float, float] | None = None) -> str | None:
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
    check_battery : bool
        Apply ``battery_land_remaining`` (the endurance mode has its own battery limit).
    hold_ne_m : (float, float), optional
        The drone's hold point [m, north and east, its position frame]: where it took off, or its
        configured ``hold_ned_m``. Farther than ``max_offset_m`` from it horizontally, it lands
        (its geofence). None, or a non-finite horizontal position: not checked.
    """
    age_s = now_s - state.pv_time_s
    if not age_s <= limits.telemetry_timeout_s:  # also catches NaN
        return f"own telemetry {age_s:.1f} s old (> {limits.telemetry_timeout_s:g} s)"
    if not math.isfinite(state.z_m) or not math.isfinite(state.vz_mps):
        return f"non-finite position/velocity from PX4 (z {state.z_m}, v_z {state.vz_mps})"
    altitude_m = -state.z_m
    if altitude_m > limits.max_altitude_m:
        return f"altitude {altitude_m:.2f} m above failsafe.max_altitude_m ({limits.max_altitude_m:g} m)"
    if in_profile and altitude_m < limits.min_altitude_m:
        return f"altitude {altitude_m:.2f} m below failsafe.min_altitude_m ({limits.min_altitude_m:g} m)"
    if abs(state.vz_mps) > limits.max_abs_vz_mps:
        return f"|v_z| {abs(state.vz_mps):.2f} m/s above failsafe.max_abs_vz_mps ({limits.max_abs_vz_mps:g} m/s)"
    if hold_ne_m is not None and math.isfinite(state.north_m) and math.isfinite(state.east_m):
        off_m = math.hypot(state.north_m - hold_ne_m[0], state.east_m - hold_ne_m[1])
        if off_m > limits.max_offset_m:
            return (f"{off_m:.2f} m from its hold point (north {hold_ne_m[0]:+.2f}, east {hold_ne_m[1]:+.2f} m): "
                    f"past failsafe.max_offset_m ({limits.max_offset_m:g} m)")
    if (check_battery and math.isfinite(state.battery_remaining)
            and state.battery_remaining < limits.battery_land_remaining):
        return (f"battery {state.battery_remaining:.0%} below failsafe.battery_land_remaining "
                f"({limits.battery_land_remaining:.0%})")
    return None


def sync_mean_square(previous: float, error_mps: float, dt_s: float, window_s: float) -> float:
    """One tick of a follower's running mean square of its v_z error to its in-neighbour [m^2/s^2].

    An exponentially weighted mean with time constant ``window_s`` [s]: ``ms + (e^2 - ms) dt / window``
    (the weight capped at 1), O(1) per tick. A non-finite error or ``dt_s <= 0`` leaves it as it was.
    """
    if not (math.isfinite(error_mps) and dt_s > 0.0):
        return previous
    return previous + (error_mps * error_mps - previous) * min(dt_s / window_s, 1.0)


def sync_lost_reason(mean_square: float, limits: FailsafeConfig, neighbour: str) -> str | None:
    """Why a follower flying its law must land because it no longer follows ``neighbour``, or None.

    Measured in the fast simulator (``bench/bench_delay_tolerance.py``, docs/control.md): with extra
    delay in the loop (a radio, Wi-Fi, a starved computer) the followers' adaptive laws are the
    first to go -- at 75 ms on the ``lab`` truth they oscillate at up to 1.6 m/s with the thrust
    at a limit a quarter of the time, while no other rule fires. Their running RMS error (the
    square root of :func:`sync_mean_square`, 3-s window) then peaks at 0.56-1.5 m/s; in healthy
    flights it stays below 0.13 (the fast simulator up to 50 ms of delay on the ``lab`` truth), and
    a law learning from zero parameters peaks at 0.17-0.30 (0-25 ms; at most 0.24 in the suite's
    mock flights). Landing hands the vehicle to PX4's own controller, which the delay does not reach.
    """
    limit = limits.sync_lost_rms_mps
    if not mean_square > limit * limit:
        return None
    return (f"sync lost: v_z error to in-neighbour {neighbour} {math.sqrt(mean_square):.2f} m/s RMS "
            f"(over ~{limits.sync_window_s:g} s) above failsafe.sync_lost_rms_mps ({limit:g} m/s)")
