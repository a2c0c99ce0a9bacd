"""The mock's own position/velocity controller and the per-mode guidance (pure code).

PX4 flies AUTO modes (hold, land, takeoff, return) and offboard position/velocity
setpoints with its multicopter position controller; the mock imitates it with a cascade:

    velocity_sp = kp_pos (position_sp - position) + velocity_ff        (per axis, NED)
    accel_sp    = kp_vel (velocity_sp - velocity) + ki_vel ∫ e_v dt + accel_ff
    thrust vector a_T = accel_sp - g e_down, tilt limited to MPC_TILTMAX_AIR
    thrust_norm = MPC_THR_HOVER |a_T| / g   (the vertical integrator absorbs battery sag
                                             and payload, like PX4's hover-thrust estimator)

and converts the thrust direction into a roll/pitch setpoint for the plant's attitude
loop. Everything is scalar Python (no numpy): it runs at the physics rate for every
vehicle of a fleet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmctl.sim.px4_modes import FlightMode, RtlPhase

GRAVITY_MPS2 = 9.80665
NAN = math.nan


@dataclass(frozen=True)
class TrajectorySetpoint:
    """What the position controller should track; NaN components are unused.

    Attributes
    ----------
    x_m, y_m, z_m : float
        Position setpoint, NED [m] (z positive down).
    vx_mps, vy_mps, vz_mps : float
        Velocity setpoint or feed-forward, NED [m/s].
    ax_mps2, ay_mps2, az_mps2 : float
        Acceleration feed-forward, NED [m/s^2].
    yaw_rad : float
        Heading [rad]; NaN keeps the current heading.
    idle : bool
        On the ground: spin at idle (zero thrust) instead of tracking.
    """

    x_m: float = NAN
    y_m: float = NAN
    z_m: float = NAN
    vx_mps: float = NAN
    vy_mps: float = NAN
    vz_mps: float = NAN
    ax_mps2: float = NAN
    ay_mps2: float = NAN
    az_mps2: float = NAN
    yaw_rad: float = NAN
    idle: bool = False


@dataclass(frozen=True)
class AttitudeThrust:
    """Output of the controller: the command the plant takes.

    Attributes
    ----------
    thrust_norm : float
        Collective thrust [0..1].
    roll_rad, pitch_rad, yaw_rad : float
        Attitude setpoint (ZYX, FRD relative to NED) [rad].
    """

    thrust_norm: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class ControllerGains:
    """Gains and limits of :class:`PositionController`.

    Attributes
    ----------
    kp_pos_xy, kp_pos_z : float
        Position → velocity gains [1/s].
    kp_vel_xy, kp_vel_z : float
        Velocity → acceleration gains [1/s].
    ki_vel_z : float
        Vertical velocity integral gain [1/s^2].
    integral_limit_mps2 : float
        Clamp of the vertical integral term [m/s^2].
    max_accel_xy_mps2 : float
        Horizontal acceleration limit [m/s^2].
    """

    kp_pos_xy: float = 0.95
    kp_pos_z: float = 1.0
    kp_vel_xy: float = 1.8
    kp_vel_z: float = 4.0
    ki_vel_z: float = 2.0
    integral_limit_mps2: float = 6.0
    max_accel_xy_mps2: float = 5.0


@dataclass(frozen=True)
class ControllerLimits:
    """Limits taken from PX4 parameters.

    Attributes
    ----------
    hover_thrust_norm : float
        MPC_THR_HOVER [0..1].
    max_speed_xy_mps : float
        MPC_XY_VEL_MAX [m/s].
    max_speed_up_mps, max_speed_down_mps : float
        MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN [m/s] (magnitudes).
    max_tilt_rad : float
        MPC_TILTMAX_AIR [rad].
    """

    hover_thrust_norm: float = 0.5
    max_speed_xy_mps: float = 12.0
    max_speed_up_mps: float = 3.0
    max_speed_down_mps: float = 1.5
    max_tilt_rad: float = math.radians(45.0)

    @classmethod
    def from_params(cls, params) -> ControllerLimits:
        """Limits from a PX4 parameter mapping."""
        return cls(
            hover_thrust_norm=float(params["MPC_THR_HOVER"]),
            max_speed_xy_mps=float(params["MPC_XY_VEL_MAX"]),
            max_speed_up_mps=float(params["MPC_Z_VEL_MAX_UP"]),
            max_speed_down_mps=float(params["MPC_Z_VEL_MAX_DN"]),
            max_tilt_rad=math.radians(float(params["MPC_TILTMAX_AIR"])),
        )


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class PositionController:
    """Cascaded P-position / PI-velocity controller with thrust-vector output.

    Parameters
    ----------
    gains : ControllerGains
        Gains (defaults give a ~1 s position response).
    """

    def __init__(self, gains: ControllerGains | None = None) -> None:
        self.gains = gains or ControllerGains()
        self._integral_z_mps2 = 0.0

    def reset(self) -> None:
        """Forget the integral (on arming)."""
        self._integral_z_mps2 = 0.0

    def update(self, dt_s: float, sp: TrajectorySetpoint, position_ned_m, velocity_ned_mps,
               yaw_rad: float, limits: ControllerLimits) -> AttitudeThrust:
        """One control step.

        Parameters
        ----------
        dt_s : float
            Step [s].
        sp : TrajectorySetpoint
            Setpoint.
        position_ned_m, velocity_ned_mps : sequence of 3 floats
            Estimated state, NED [m, m/s].
        yaw_rad : float
            Current heading [rad].
        limits : ControllerLimits
            Speed, tilt and hover-thrust limits.

        Returns
        -------
        AttitudeThrust
            Thrust and attitude setpoint.
        """
        yaw_sp = yaw_rad if math.isnan(sp.yaw_rad) else sp.yaw_rad
        if sp.idle:
            self._integral_z_mps2 = 0.0
            return AttitudeThrust(0.0, 0.0, 0.0, yaw_sp)
        g = self.gains
        px, py, pz = (float(v) for v in position_ned_m)
        vx, vy, vz = (float(v) for v in velocity_ned_mps)

        def vel_cmd(p_sp: float, v_sp: float, p: float, kp: float) -> float:
            v_ff = 0.0 if math.isnan(v_sp) else v_sp
            if math.isnan(p_sp):
                return v_ff
            return kp * (p_sp - p) + v_ff

        cvx = vel_cmd(sp.x_m, sp.vx_mps, px, g.kp_pos_xy)
        cvy = vel_cmd(sp.y_m, sp.vy_mps, py, g.kp_pos_xy)
        cvz = vel_cmd(sp.z_m, sp.vz_mps, pz, g.kp_pos_z)
        speed_xy = math.hypot(cvx, cvy)
        if speed_xy > limits.max_speed_xy_mps > 0:
            k = limits.max_speed_xy_mps / speed_xy
            cvx, cvy = cvx * k, cvy * k
        cvz = _clip(cvz, -limits.max_speed_up_mps, limits.max_speed_down_mps)

        ax = g.kp_vel_xy * (cvx - vx) + (0.0 if math.isnan(sp.ax_mps2) else sp.ax_mps2)
        ay = g.kp_vel_xy * (cvy - vy) + (0.0 if math.isnan(sp.ay_mps2) else sp.ay_mps2)
        ez = cvz - vz
        self._integral_z_mps2 = _clip(self._integral_z_mps2 + g.ki_vel_z * ez * dt_s,
                                      -g.integral_limit_mps2, g.integral_limit_mps2)
        az = (g.kp_vel_z * ez + self._integral_z_mps2
              + (0.0 if math.isnan(sp.az_mps2) else sp.az_mps2))
        acc_xy = math.hypot(ax, ay)
        if acc_xy > g.max_accel_xy_mps2:
            k = g.max_accel_xy_mps2 / acc_xy
            ax, ay = ax * k, ay * k

        # Thrust vector (specific force the rotors must produce), NED.
        tz = min(az - GRAVITY_MPS2, -0.1 * GRAVITY_MPS2)  # always some upward thrust
        tx, ty = ax, ay
        max_xy = -tz * math.tan(limits.max_tilt_rad)
        txy = math.hypot(tx, ty)
        if txy > max_xy:
            k = max_xy / txy
            tx, ty = tx * k, ty * k
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        thrust = _clip(limits.hover_thrust_norm * norm / GRAVITY_MPS2, 0.0, 1.0)
        # Body z axis (down) = -t/|t|; express it in the heading frame and solve ZYX angles.
        bx, by, bz = -tx / norm, -ty / norm, -tz / norm
        cy, sy = math.cos(yaw_sp), math.sin(yaw_sp)
        hx = cy * bx + sy * by
        hy = -sy * bx + cy * by
        roll = math.asin(_clip(-hy, -1.0, 1.0))
        pitch = math.atan2(hx, bz)
        return AttitudeThrust(thrust, roll, pitch, yaw_sp)


def auto_setpoint(mode: FlightMode, rtl_phase: RtlPhase, landed: bool, hold_ned_m,
                  home_ned_m, params) -> TrajectorySetpoint:
    """Setpoint PX4 would fly in an AUTO mode.

    Parameters
    ----------
    mode : FlightMode
        AUTO_LOITER, AUTO_LAND, AUTO_TAKEOFF or AUTO_RTL (any other mode is held like LOITER).
    rtl_phase : RtlPhase
        Phase when ``mode`` is AUTO_RTL.
    landed : bool
        Land-detector output: a landed vehicle idles (except in TAKEOFF).
    hold_ned_m : sequence of 3 floats
        Position captured when the mode was entered, NED [m].
    home_ned_m : sequence of 3 floats
        Home position, NED [m].
    params : mapping
        PX4 parameters (MPC_LAND_SPEED, MIS_TAKEOFF_ALT, RTL_RETURN_ALT, MPC_TKO_SPEED).

    Returns
    -------
    TrajectorySetpoint
    """
    hx, hy, hz = (float(v) for v in hold_ned_m)
    if mode is FlightMode.AUTO_TAKEOFF:
        z_target = float(home_ned_m[2]) - float(params["MIS_TAKEOFF_ALT"])
        return TrajectorySetpoint(x_m=hx, y_m=hy, z_m=z_target)
    if landed:
        return TrajectorySetpoint(idle=True)
    land_speed = float(params["MPC_LAND_SPEED"])
    if mode is FlightMode.AUTO_LAND:
        return TrajectorySetpoint(x_m=hx, y_m=hy, vz_mps=land_speed)
    if mode is FlightMode.AUTO_RTL:
        z_rtl = min(hz, float(home_ned_m[2]) - float(params["RTL_RETURN_ALT"]))
        if rtl_phase is RtlPhase.CLIMB:
            return TrajectorySetpoint(x_m=hx, y_m=hy, z_m=z_rtl)
        if rtl_phase is RtlPhase.RETURN:
            return TrajectorySetpoint(x_m=float(home_ned_m[0]), y_m=float(home_ned_m[1]), z_m=z_rtl)
        return TrajectorySetpoint(x_m=float(home_ned_m[0]), y_m=float(home_ned_m[1]),
                                  vz_mps=land_speed)
    return TrajectorySetpoint(x_m=hx, y_m=hy, z_m=hz)
