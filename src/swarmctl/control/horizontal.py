"""Horizontal position hold through the attitude setpoint, while the vertical laws fly (pure).

The vertical laws own the vertical force ``F_z``; the attitude setpoint (roll, pitch, yaw,
thrust) that carries it to PX4 also tilts the thrust vector. A level setpoint does not keep a
real quadrotor in place: trim, an attitude-estimate offset of a few tenths of a degree, wind or
prop wash make it drift (PX4 SITL's SIH quadrotor drifted 0.8-2.6 m in 25 s with roll = pitch =
0). :class:`PositionHold` closes a PID loop on north/east (NED) and turns the commanded
horizontal acceleration into small roll and pitch angles::

    a_n = kp (n_ref - n) - kd v_n + ki int(n_ref - n) dt        (same for east)
    a_fwd =  cos(yaw) a_n + sin(yaw) a_e,   a_right = -sin(yaw) a_n + cos(yaw) a_e
    pitch = atan(-a_fwd / g),   roll = atan(a_right cos(pitch) / g)

(nose-up pitch accelerates backwards, right-wing-down roll to the right), the tilt limited to
``max_tilt_rad``. To keep the laws' vertical force, the thrust is divided by
``cos(roll) cos(pitch)`` (:func:`tilt_cosine`, used by :class:`swarmctl.control.thrust.ThrustMap`).
Units: metres, m/s, radians, NED; yaw measured from north towards east.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmctl.control.thrust import GRAVITY_MPS2

__all__ = ["PositionHold", "tilt_cosine"]


def tilt_cosine(roll_rad: float, pitch_rad: float) -> float:
    """``cos(roll) cos(pitch)``: the share of the thrust that acts vertically."""
    return math.cos(roll_rad) * math.cos(pitch_rad)


@dataclass
class PositionHold:
    """North/east PID -> roll/pitch [rad].

    Parameters
    ----------
    kp_1ps2 : float
        Acceleration per metre of error [1/s^2].
    kd_1ps : float
        Acceleration per m/s of velocity [1/s] (damping on the measured velocity, no kick).
    ki_1ps3 : float
        Acceleration per metre-second of integrated error [1/s^3].
    max_tilt_rad : float
        Largest |roll| and |pitch| [rad].

    Attributes
    ----------
    integral_ne_mps2 : list of 2 float
        Integral terms (already times ``ki``) [m/s^2], limited to half the tilt authority.
    rejected_count : int
        Steps with a non-finite input (the output is then level).
    """

    kp_1ps2: float = 2.0
    kd_1ps: float = 2.4
    ki_1ps3: float = 0.6
    max_tilt_rad: float = math.radians(8.0)

    def __post_init__(self) -> None:
        for name in ("kp_1ps2", "kd_1ps", "ki_1ps3"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PositionHold.{name} must be finite and >= 0, got {v!r}")
        if not 0.0 < self.max_tilt_rad < math.pi / 4:
            raise ValueError(f"max_tilt_rad must be in (0, pi/4), got {self.max_tilt_rad!r}")
        self.integral_ne_mps2 = [0.0, 0.0]
        self.rejected_count = 0

    @property
    def max_accel_mps2(self) -> float:
        """Horizontal acceleration at the tilt limit [m/s^2]."""
        return GRAVITY_MPS2 * math.tan(self.max_tilt_rad)

    def reset(self) -> None:
        """Forget the integral (a new hold point)."""
        self.integral_ne_mps2 = [0.0, 0.0]

    def step(self, target_ne_m, position_ne_m, velocity_ne_mps, yaw_rad: float, dt_s: float) -> tuple[float, float]:
        """One sample: ``(roll_rad, pitch_rad)`` that push the vehicle towards ``target_ne_m``.

        Parameters
        ----------
        target_ne_m, position_ne_m : sequence of 2 float
            Hold point and position, north and east [m].
        velocity_ne_mps : sequence of 2 float
            North and east velocity [m/s].
        yaw_rad : float
            Heading [rad] (0 = north, positive towards east).
        dt_s : float
            Sample time [s].
        """
        values = (*target_ne_m, *position_ne_m, *velocity_ne_mps, yaw_rad, dt_s)
        if not all(math.isfinite(v) for v in values) or dt_s <= 0.0:
            self.rejected_count += 1
            return 0.0, 0.0
        limit = 0.5 * self.max_accel_mps2
        accel = []
        for k in range(2):
            err = target_ne_m[k] - position_ne_m[k]
            i_new = min(max(self.integral_ne_mps2[k] + self.ki_1ps3 * err * dt_s, -limit), limit)
            self.integral_ne_mps2[k] = i_new
            accel.append(self.kp_1ps2 * err - self.kd_1ps * velocity_ne_mps[k] + i_new)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        a_fwd = c * accel[0] + s * accel[1]
        a_right = -s * accel[0] + c * accel[1]
        lim = self.max_tilt_rad
        pitch = min(max(math.atan(-a_fwd / GRAVITY_MPS2), -lim), lim)
        roll = min(max(math.atan(a_right * math.cos(pitch) / GRAVITY_MPS2), -lim), lim)
        return roll, pitch
