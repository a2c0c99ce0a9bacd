"""What the mock reports as its state estimate (pure code; stands in for PX4's EKF2).

Without mocap the estimate is the plant's true state plus optional white noise (PX4 with
GPS/baro in SIH); its ``v_z`` also lags the true one (EKF2's filtering and fusion delay) and
carries its own noise (:class:`swarmctl.sim.truth.VzSensor`, set by the vehicle's truth).
When external vision arrives (VISION_POSITION_ESTIMATE or ODOMETRY from MAVSDK's mocap
plugin) it becomes the position source: the reported position is the last mocap position
propagated with the true velocity, so it follows the mocap frame exactly (an offset or a
wrong axis convention in the client's mocap shows up, as on a real vehicle). If mocap stops
for longer than ``mocap_timeout_s`` the estimator falls back to its internal source and says
so (a STATUSTEXT and the SYS_STATUS vision-position health bit).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from swarmctl.sim.truth import VzSensor

#: SYS_STATUS sensor bit for vision position (MAV_SYS_STATUS_SENSOR_VISION_POSITION).
SENSOR_VISION_POSITION = 0x80


@dataclass(frozen=True)
class EstimatorOptions:
    """Noise and timeouts of the estimate.

    Attributes
    ----------
    position_noise_m : float
        Standard deviation of white noise on every position axis [m] (0 = none).
    velocity_noise_mps : float
        Standard deviation of white noise on every velocity axis [m/s].
    attitude_noise_rad : float
        Standard deviation of white noise on roll, pitch, yaw [rad].
    seed : int or None
        Seed of the noise generator (None = nondeterministic).
    mocap_timeout_s : float
        Age of the last mocap sample after which it is no longer fused [s].
    vz_lag_s : float
        Time constant of the first-order lag of the reported ``v_z`` behind the true one [s].
    vz_noise_mps : float
        Standard deviation of white noise on the reported ``v_z`` only [m/s].
    """

    position_noise_m: float = 0.0
    velocity_noise_mps: float = 0.0
    attitude_noise_rad: float = 0.0
    seed: int | None = None
    mocap_timeout_s: float = 0.5
    vz_lag_s: float = 0.0
    vz_noise_mps: float = 0.0


@dataclass(frozen=True)
class Estimate:
    """State estimate at one instant.

    Attributes
    ----------
    time_s : float
        Simulated time [s].
    position_ned_m, velocity_ned_mps : tuple of 3 floats
        NED [m, m/s].
    attitude_rad : tuple of 3 floats
        Roll, pitch, yaw [rad].
    source : str
        ``"internal"`` or ``"mocap"``.
    """

    time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]
    source: str


class Estimator:
    """Produces :class:`Estimate` from the plant truth and mocap samples.

    Parameters
    ----------
    options : EstimatorOptions
        Noise and timeouts.

    Attributes
    ----------
    mocap_active : bool
        A recent mocap sample is being fused.
    mocap_ever : bool
        At least one mocap sample arrived (then the vision sensor counts as present).
    mocap_samples : int
        Number of mocap samples received.
    """

    def __init__(self, options: EstimatorOptions | None = None) -> None:
        self.options = options or EstimatorOptions()
        self._rng = random.Random(self.options.seed)
        self._vz = VzSensor(self.options.vz_lag_s, self.options.vz_noise_mps, self.options.seed)
        self._vz_t_s: float | None = None
        self.mocap_active = False
        self.mocap_ever = False
        self.mocap_samples = 0
        self._mocap_t_s = -math.inf
        self._mocap_pos = (0.0, 0.0, 0.0)
        self._mocap_truth = (0.0, 0.0, 0.0)

    def note_mocap(self, t_s: float, position_ned_m, truth_ned_m) -> bool:
        """A mocap position arrived at ``t_s``.

        Parameters
        ----------
        t_s : float
            Simulated receive time [s].
        position_ned_m : sequence of 3 floats
            Position in the mocap's NED frame [m]; non-finite samples are ignored.
        truth_ned_m : sequence of 3 floats
            The plant's true position at that instant [m] (to propagate the sample).

        Returns
        -------
        bool
            True when fusion (re)started with this sample.
        """
        pos = tuple(float(v) for v in position_ned_m)
        if not all(math.isfinite(v) for v in pos):
            return False
        self._mocap_t_s = t_s
        self._mocap_pos = pos
        self._mocap_truth = tuple(float(v) for v in truth_ned_m)
        self.mocap_samples += 1
        self.mocap_ever = True
        started = not self.mocap_active
        self.mocap_active = True
        return started

    def check_timeout(self, t_s: float) -> bool:
        """Update fusion state; True when mocap fusion just stopped."""
        if self.mocap_active and t_s - self._mocap_t_s > self.options.mocap_timeout_s:
            self.mocap_active = False
            return True
        return False

    def estimate(self, t_s: float, truth_position_ned_m, truth_velocity_ned_mps,
                 truth_attitude_rad) -> Estimate:
        """The estimate at ``t_s`` from the true state (sequences of 3 floats, SI, NED)."""
        o = self.options
        tp = [float(v) for v in truth_position_ned_m]
        if self.mocap_active:
            pos = [m + (p - q) for m, p, q in zip(self._mocap_pos, tp, self._mocap_truth,
                                                  strict=True)]
            source = "mocap"
        else:
            pos = tp
            source = "internal"
        vel = [float(v) for v in truth_velocity_ned_mps]
        vel[2] = self._vz.measure(vel[2], t_s - self._vz_t_s if self._vz_t_s is not None else 0.0)
        self._vz_t_s = t_s
        att = [float(v) for v in truth_attitude_rad]
        gauss = self._rng.gauss
        if o.position_noise_m > 0:
            pos = [v + gauss(0.0, o.position_noise_m) for v in pos]
        if o.velocity_noise_mps > 0:
            vel = [v + gauss(0.0, o.velocity_noise_mps) for v in vel]
        if o.attitude_noise_rad > 0:
            att = [v + gauss(0.0, o.attitude_noise_rad) for v in att]
        return Estimate(t_s, (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]),
                        (att[0], att[1], att[2]), source)
