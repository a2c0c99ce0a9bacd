"""What a mocap pose becomes on its way to PX4 (pure): covariance, timestamp, pacing, message.

PX4 fuses external vision from VISION_POSITION_ESTIMATE (MAVSDK ``Mocap.set_vision_position_
estimate``): NED position [m], Z-Y-X Euler angles [rad], a 6x6 pose covariance given as its
upper-right triangle of 21 values, row-major (x, y, z, roll, pitch, yaw), a timestamp and a
reset counter. MAVSDK 4.1 rejects an empty covariance (INVALID_REQUEST_DATA): we always send
the 21 values built from the configured standard deviations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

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
