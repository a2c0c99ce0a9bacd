"""The vehicle as the agent sees it: a frozen snapshot of one vehicle's telemetry (domain type).

It knows nothing of MAVSDK: :class:`swarmctl.link.drone_link.DroneLink` fills it from the
telemetry streams, the failsafe rules (:mod:`swarmctl.failsafe`) and the agent read it, and tests
build it directly. Frame: PX4's local NED (z and v_z positive down), SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["VehicleState"]


@dataclass(frozen=True)
class VehicleState:
    """Latest telemetry of one vehicle (PX4 local frame, NED).

    Attributes
    ----------
    pv_time_s : float
        Receive time (``time.monotonic``) of the latest position/velocity [s]; 0 = none yet.
    z_m : float
        Down position relative to home [m] (negative above home).
    vz_mps : float
        Down velocity [m/s].
    north_m, east_m : float
        Horizontal position [m].
    vn_mps, ve_mps : float
        Horizontal velocity, north and east [m/s].
    roll_deg, pitch_deg, yaw_deg : float
        Attitude [deg].
    battery_v : float
        Battery voltage [V] (nan until known).
    battery_remaining : float
        Remaining charge [0..1] (nan until known).
    battery_current_a : float
        Battery current [A] (nan until known).
    flight_mode : str
        PX4 flight mode as MAVSDK names it (OFFBOARD, HOLD, LAND, ...).
    offboard_seen_s : float
        Receive time (``time.monotonic``) of the latest report of OFFBOARD [s]; 0 = never. Every
        HEARTBEAT with the vehicle's system id lands in ``flight_mode``, forged ones too; the
        vehicle's own keep reporting OFFBOARD at 1 Hz while it is in offboard.
    land_seen_s : float
        Receive time (``time.monotonic``) of the latest report of LAND (PX4's AUTO.LAND) [s]; 0 =
        never. As ``offboard_seen_s``: what a pilot's takeover during the landing is judged by.
    armed : bool
        Motors armed.
    armed_seen_s : float
        Receive time (``time.monotonic``) of the latest report of armed motors [s]; 0 = never. Like
        the flight mode, ``armed`` follows every HEARTBEAT with the vehicle's system id, forged ones too.
    landed_state : str
        ON_GROUND, IN_AIR, TAKING_OFF, LANDING or UNKNOWN.
    healthy : bool
        Ready for offboard: PX4's local position is valid and the IMU is calibrated. Not MAVSDK's
        ``health_all_ok``, which also needs a global (GPS) position that an indoor,
        mocap-positioned vehicle never has; nor ``is_armable``, which PX4 reports for its current
        mode (Hold needs GPS) while the agent arms in Offboard.
    health : str
        The failing health items, e.g. ``"local position"`` ("" when healthy).
    last_status_text : str
        Latest STATUSTEXT from the vehicle.
    """

    pv_time_s: float = 0.0
    z_m: float = math.nan
    vz_mps: float = math.nan
    north_m: float = math.nan
    east_m: float = math.nan
    vn_mps: float = math.nan
    ve_mps: float = math.nan
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    yaw_deg: float = math.nan
    battery_v: float = math.nan
    battery_remaining: float = math.nan
    battery_current_a: float = math.nan
    flight_mode: str = "UNKNOWN"
    offboard_seen_s: float = 0.0
    land_seen_s: float = 0.0
    armed: bool = False
    armed_seen_s: float = 0.0
    landed_state: str = "UNKNOWN"
    healthy: bool = False
    health: str = "no health report yet"
    last_status_text: str = ""

    @property
    def altitude_m(self) -> float:
        """Height above home [m] (= -z)."""
        return -self.z_m
