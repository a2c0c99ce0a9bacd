"""What a mocap pose becomes on its way to PX4 (pure): covariance, timestamp, pacing, message.

PX4 fuses external vision from VISION_POSITION_ESTIMATE (MAVSDK ``Mocap.set_vision_position_
estimate``): NED position [m], Z-Y-X Euler angles [rad], a 6x6 pose covariance given as its
upper-right triangle of 21 values, row-major (x, y, z, roll, pitch, yaw), a timestamp and a
reset counter. MAVSDK 4.1 rejects an empty covariance (INVALID_REQUEST_DATA): we always send
the 21 values built from the configured standard deviations.

Or from ODOMETRY with ``estimator_type`` VISION (:func:`odometry_message`, sent raw through
MAVSDK's MavlinkDirect plugin): pose and NED velocity, so EKF2 can fuse the velocity too
(``EKF2_EV_CTRL`` bit 2). MAVSDK's own ``Mocap.set_odometry`` cannot be used: it sends
estimator type MOCAP, which PX4 v1.16 routes to a topic EKF2 never reads.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

#: MAVLink MAV_FRAME_LOCAL_NED (pose and velocity frames of the ODOMETRY sent).
MAV_FRAME_LOCAL_NED = 1
#: MAVLink MAV_ESTIMATOR_TYPE_VISION (what EKF2 fuses as external vision).
MAV_ESTIMATOR_TYPE_VISION = 2

#: Indices of the diagonal (x, y, z, roll, pitch, yaw) in the 21-value upper triangle.
COVARIANCE_DIAGONAL = (0, 6, 11, 15, 18, 20)


def pose_covariance(position_std_m: float, attitude_std_rad: float) -> list[float]:
    """Upper-right triangle (21 values, row-major) of a diagonal 6x6 pose covariance.

    Parameters
    ----------
    position_std_m : float
        Standard deviation of each position axis [m].
    attitude_std_rad : float
        Standard deviation of roll, pitch and yaw [rad].

    Returns
    -------
    list of float, length 21
        Variances [m^2] at indices 0, 6, 11 and [rad^2] at 15, 18, 20; zeros elsewhere.
    """
    cov = [0.0] * 21
    for k, i in enumerate(COVARIANCE_DIAGONAL):
        cov[i] = (position_std_m if k < 3 else attitude_std_rad) ** 2
    return cov


def time_usec(received_s: float) -> int:
    """The VISION_POSITION_ESTIMATE timestamp of a sample received at ``received_s`` [s]:
    microseconds of the agent's monotonic clock (PX4 without TIMESYNC stamps on arrival)."""
    return max(0, round(received_s * 1e6))


class ForwardSchedule:
    """Paces forwarding at ``rate_hz`` from a faster, irregular stream of new samples.

    A sample is forwarded when it is at or after the next due time; due times advance by
    exactly one period, so a 120 Hz stream decimated to 50 Hz averages 50 Hz. After a gap
    longer than a period (dropout) the schedule restarts at the next sample.

    Parameters
    ----------
    rate_hz : float
        Forwarding rate [Hz] (> 0).
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self._due_s = -math.inf

    def due(self, t_s: float) -> bool:
        """True (and the schedule advances) when a sample at ``t_s`` [s] should be forwarded."""
        if t_s < self._due_s:
            return False
        self._due_s = self._due_s + self.period_s
        if self._due_s <= t_s:  # first sample, or behind by more than a period: restart
            self._due_s = t_s + self.period_s
        return True


def vision_position_estimate(position_ned_m: Sequence[float], euler_rad: Sequence[float], stamp_usec: int,
                             covariance: Sequence[float], reset_counter: int) -> VisionPositionEstimate:
    """The MAVSDK message for one pose.

    Parameters
    ----------
    position_ned_m : sequence of 3 floats
        North, east, down [m].
    euler_rad : sequence of 3 floats
        Roll, pitch, yaw (Z-Y-X) of body FRD in NED [rad].
    stamp_usec : int
        Sample time [us] (:func:`time_usec`).
    covariance : sequence of 21 floats
        :func:`pose_covariance`.
    reset_counter : int
        Incremented when the pose stream restarts after a dropout (0..255).
    """
    n, e, d = (float(v) for v in position_ned_m)
    roll, pitch, yaw = (float(v) for v in euler_rad)
    return VisionPositionEstimate(int(stamp_usec), PositionBody(n, e, d), AngleBody(roll, pitch, yaw),
                                  Covariance([float(c) for c in covariance]), int(reset_counter) & 0xFF)


def odometry_message(position_ned_m: Sequence[float], quaternion_wxyz: Sequence[float],
                     velocity_ned_mps: Sequence[float], stamp_usec: int, covariance: Sequence[float],
                     velocity_std_mps: float, reset_counter: int) -> MavlinkMessage:
    """ODOMETRY (estimator type VISION, pose and velocity in MAV_FRAME_LOCAL_NED) for MavlinkDirect.

    Parameters
    ----------
    position_ned_m : sequence of 3 floats
        North, east, down [m].
    quaternion_wxyz : sequence of 4 floats
        Attitude of body FRD in NED, w first.
    velocity_ned_mps : sequence of 3 floats
        Velocity north, east, down [m/s].
    stamp_usec : int
        Sample time [us].
    covariance : sequence of 21 floats
        Pose covariance (:func:`pose_covariance`).
    velocity_std_mps : float
        Velocity standard deviation put in the twist covariance [m/s].
    reset_counter : int
        As for VISION_POSITION_ESTIMATE.
    """
    vel_cov = [0.0] * 21
    for i in COVARIANCE_DIAGONAL[:3]:
        vel_cov[i] = velocity_std_mps ** 2
    for i in COVARIANCE_DIAGONAL[3:]:
        vel_cov[i] = 1.0  # angular rates not measured: large variance
    fields = {"time_usec": int(stamp_usec), "frame_id": MAV_FRAME_LOCAL_NED, "child_frame_id": MAV_FRAME_LOCAL_NED,
              "x": float(position_ned_m[0]), "y": float(position_ned_m[1]), "z": float(position_ned_m[2]),
              "q": [float(v) for v in quaternion_wxyz],
              "vx": float(velocity_ned_mps[0]), "vy": float(velocity_ned_mps[1]), "vz": float(velocity_ned_mps[2]),
              "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0,
              "pose_covariance": [float(c) for c in covariance], "velocity_covariance": vel_cov,
              "reset_counter": int(reset_counter) & 0xFF, "estimator_type": MAV_ESTIMATOR_TYPE_VISION, "quality": 100}
    return MavlinkMessage("ODOMETRY", 0, 0, 0, 0, json.dumps(fields))
