"""Rigid-body quadrotor plant whose vertical axis is the paper's identified model.

Vertical dynamics (NED, z and v_z positive down)::

    T_cmd(t)  = curve(thrust_norm(t - delay)) * max_thrust_n * (V / V_full)^n   motors + battery sag
    F(s)      = (1 + s/z0) * f / (s + f) * 1 / (tau_m s + 1) * T_cmd(s)        thrust response
    m v_z'    = m g - GE(h) F cos(roll) cos(pitch) - c v_z                      Newton, linear drag

with ``curve(u) = (1 - k) u + k u^2``, ``GE(h) = 1 / (1 - (R / 4 h)^2)`` the ground effect at
height ``h`` (Cheeseman & Bennett; ``R / 4 h`` capped at 0.5) and ``tau_m`` an extra motor lag.
With the defaults (``k = 0``, ``n = 2``, ``R = 0``, ``tau_m = 0``) these reduce to the identified
model; :class:`swarmctl.sim.truth.Truth` sets them to make the plant differ from it.

with ``m = mass_kg + payload_kg``. The constants come from the identified transfer function
(paper eq. for G_vz(s))::

    G_vz(s) = e^{-0.02 s} (b1 s + b0) / (s^2 + a1 s + a0) = e^{-0.02 s} (b1 s + b0) / ((s + p) (s + f))

factored so that the slow pole ``p`` is drag (``c = p * m_nom``), the fast pole ``f`` the
thrust response, the zero ``z0 = b0 / b1`` its lead, and ``m_nom = f / b0`` the airframe
mass. Linearized at hover with no payload, dF_z -> v_z is then exactly G_vz(s). A payload
lowers the gain and the drag pole (1/m and c/m) and adds weight the controller must carry.

Horizontal motion follows from the tilted thrust vector; the attitude follows its
setpoint with a first-order lag (a stand-in for PX4's attitude loop). The ground is the
plane z = 0 (NED): the vehicle rests on it while the thrust cannot lift its weight.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from swarmctl.model import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM
from swarmctl.sim.battery import Battery

GRAVITY_MPS2 = 9.80665
AIR_DENSITY_KGPM3 = 1.225



@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of one simulated quadrotor.

    Attributes
    ----------
    mass_kg : float
        Airframe mass including battery [kg].
    payload_kg : float
        Added mass [kg] the controllers do not know about.
    drag_n_per_mps : float
        Linear drag coefficient c [N s/m] (same on all axes).
    motor_tau_s : float
        Time constant 1/f of the thrust response [s].
    lead_zero_rps : float
        Zero z0 of the thrust response [rad/s] (from the identified numerator).
    delay_s : float
        Input delay: computation + communication [s].
    max_thrust_n : float
        Total thrust at normalized thrust 1 and a full battery [N].
    attitude_tau_s : float
        Time constant of the attitude response to its setpoint [s].
    rotor_area_m2 : float
        Total rotor disk area [m^2] (momentum theory, for the battery current).
    propulsion_efficiency : float
        Electrical-to-ideal-induced power efficiency (0..1].
    motor_lag_s : float
        Time constant ``tau_m`` of an extra first-order lag on the thrust [s]; 0 = none.
    thrust_curve : float
        ``k`` of the thrust curve ``(1 - k) u + k u^2`` in the normalized command ``u`` [1], < 1.
    voltage_exponent : float
        ``n``: available thrust scales as ``(V / V_full)^n`` [1].
    ground_effect_radius_m : float
        Rotor radius ``R`` of the ground-effect law [m]; 0 = no ground effect.
    """

    mass_kg: float = 0.4614
    payload_kg: float = 0.0
    drag_n_per_mps: float = 0.1036
    motor_tau_s: float = 0.07243
    lead_zero_rps: float = 93.79
    delay_s: float = PAPER_VZ_DELAY_S
    max_thrust_n: float = 9.050
    attitude_tau_s: float = 0.08
    rotor_area_m2: float = 0.05
    propulsion_efficiency: float = 0.55
    motor_lag_s: float = 0.0
    thrust_curve: float = 0.0
    voltage_exponent: float = 2.0
    ground_effect_radius_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "motor_tau_s", "lead_zero_rps", "max_thrust_n", "attitude_tau_s",
                     "rotor_area_m2", "propulsion_efficiency"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PlantParams.{name} must be a finite number > 0, got {value!r}")
        for name in ("payload_kg", "drag_n_per_mps", "delay_s", "motor_lag_s", "voltage_exponent",
                     "ground_effect_radius_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PlantParams.{name} must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.thrust_curve) and -1.0 <= self.thrust_curve < 1.0):
            raise ValueError(f"PlantParams.thrust_curve must be in [-1, 1), got {self.thrust_curve!r}")

    def thrust_fraction(self, thrust_norm: float) -> float:
        """Fraction of the maximum thrust a normalized command ``thrust_norm`` [0..1] gives."""
        k = self.thrust_curve
        return (1.0 - k) * thrust_norm + k * thrust_norm * thrust_norm

    def thrust_command_for(self, fraction: float) -> float:
        """Inverse of :meth:`thrust_fraction`: the normalized command giving ``fraction`` of max thrust."""
        k = self.thrust_curve
        if abs(k) < 1e-12:
            return fraction
        return (-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * fraction)) / (2.0 * k)

    def ground_effect(self, height_m: float) -> float:
        """Thrust multiplier at ``height_m`` [m] above the ground (Cheeseman & Bennett, capped)."""
        if self.ground_effect_radius_m <= 0.0:
            return 1.0
        ratio = min(0.5, self.ground_effect_radius_m / (4.0 * max(height_m, 1e-6)))
        return 1.0 / (1.0 - ratio * ratio)

    @property
    def total_mass_kg(self) -> float:
        """Airframe plus payload [kg]."""
        return self.mass_kg + self.payload_kg

    @classmethod
    def from_model(cls, num=PAPER_VZ_NUM, den=PAPER_VZ_DEN, delay_s: float = PAPER_VZ_DELAY_S,
                   hover_thrust_norm: float = 0.5, **overrides) -> PlantParams:
        """Physical parameters that reproduce an identified G_vz(s) at hover.

        Parameters
        ----------
        num : sequence of 2 floats
            Numerator (b1, b0) of G_vz(s), F_z [N] -> v_z [m/s].
        den : sequence of 3 floats
            Denominator (1, a1, a0), two real stable poles.
        delay_s : float
            Input delay [s].
        hover_thrust_norm : float
            Normalized thrust that holds the airframe (no payload) at full battery; fixes
            ``max_thrust_n``.
        **overrides
            Any other field (e.g. ``payload_kg``).
        """
        b1, b0 = (float(v) for v in num)
        one, a1, a0 = (float(v) for v in den)
        if one != 1.0:
            b1, b0, a1, a0 = b1 / one, b0 / one, a1 / one, a0 / one
        poles = np.roots([1.0, a1, a0])
        if np.any(np.abs(poles.imag) > 1e-9) or np.any(poles.real >= 0):
            raise ValueError(f"G_vz denominator needs two real stable poles, got {poles}")
        fast, slow = sorted(-poles.real, reverse=True)
        mass_kg = fast / b0
        params = dict(
            mass_kg=float(mass_kg),
            drag_n_per_mps=float(slow * mass_kg),
            motor_tau_s=float(1.0 / fast),
            lead_zero_rps=b0 / b1 if b1 > 0 else 1e6,
            delay_s=float(delay_s),
            max_thrust_n=float(mass_kg * GRAVITY_MPS2 / hover_thrust_norm),
        )
        params.update(overrides)
        return cls(**params)

    def with_spread(self, rng: np.random.Generator, spread: float) -> PlantParams:
        """A copy with drag, thrust response and maximum thrust scaled by 1 + U(-spread, spread)."""
        if spread <= 0:
            return self
        k = 1.0 + rng.uniform(-spread, spread, size=3)
        return replace(self, drag_n_per_mps=self.drag_n_per_mps * k[0],
                       motor_tau_s=self.motor_tau_s * k[1], max_thrust_n=self.max_thrust_n * k[2])


#: PX4 SITL's SIH quadrotor as measured on it (v1.16): ``a_z = 19.7 u_f - 0.97 v_z - 9.68`` at 1 kg,
#: ``u_f`` the thrust through SIH_T_TAU's 50 ms lag and ~20 ms of delay; it truly hovers at 0.4904
#: (20.0 N of thrust at 1), no zero in its response (docs/results.md, "PX4 SITL").
SIH_AIRFRAME = dict(mass_kg=1.0, drag_n_per_mps=0.97, motor_tau_s=0.05, lead_zero_rps=1e6, delay_s=0.02,
                    max_thrust_n=GRAVITY_MPS2 / 0.4904)


def airframe(name: str) -> PlantParams:
    """A simulated airframe by name: ``'paper'`` the paper's identified G_vz (0.461 kg), ``'sih'``
    PX4 SITL's SIH quadrotor (:data:`SIH_AIRFRAME`)."""
    if name == "paper":
        return PlantParams.from_model()
    if name == "sih":
        return PlantParams(**SIH_AIRFRAME)
    raise ValueError(f"unknown airframe {name!r}: 'paper' or 'sih'")


def thrust_scale(battery: Battery | None, exponent: float = 2.0) -> float:
    """Fraction of ``max_thrust_n`` the motors deliver at the battery's present voltage, ``(V/V_full)^n``."""
    if battery is None:
        return 1.0
    return (battery.voltage_v / battery.params.full_voltage_v) ** exponent


def motor_current_a(params: PlantParams, thrust_n: float, voltage_v: float) -> float:
    """Motor current [A] for a total thrust [N] by momentum theory at voltage [V]."""
    if thrust_n <= 0 or voltage_v <= 0:
        return 0.0
    ideal_w = thrust_n ** 1.5 / math.sqrt(2.0 * AIR_DENSITY_KGPM3 * params.rotor_area_m2)
    return ideal_w / params.propulsion_efficiency / voltage_v


class Plant:
    """One quadrotor integrated in simulated time.

    Parameters
    ----------
    params : PlantParams
        Physical parameters.
    battery : Battery or None
        Battery to discharge; None means an ideal supply at full voltage.
    position_ned_m : sequence of 3 floats
        Initial position [m], NED; z = 0 is the ground.
    max_substep_s : float
        Longest internal integration step [s].

    Attributes
    ----------
    time_s : float
        Simulated time [s].
    position_ned_m, velocity_ned_mps, acceleration_ned_mps2 : ndarray, shape (3,)
        Kinematic state, NED [m, m/s, m/s^2].
    attitude_rad : ndarray, shape (3,)
        Roll, pitch, yaw [rad] (ZYX, body FRD relative to NED).
    thrust_n : float
        Thrust the rotors deliver now [N].
    on_ground : bool
        Resting on the ground plane.
    """

    def __init__(self, params: PlantParams, battery: Battery | None = None,
                 position_ned_m=(0.0, 0.0, 0.0), max_substep_s: float = 0.002) -> None:
        self.params = params
        self.battery = battery
        self.max_substep_s = max_substep_s
        self.time_s = 0.0
        self.position_ned_m = np.array(position_ned_m, dtype=float)
        self.velocity_ned_mps = np.zeros(3)
        self.acceleration_ned_mps2 = np.zeros(3)
        self.attitude_rad = np.zeros(3)
        self.thrust_n = 0.0
        self._lag_n = 0.0  # state w of f/(s+f)
        self._motor_n = 0.0  # state of the extra motor lag 1/(tau_m s + 1)
        self._pending: deque[tuple[float, float]] = deque()  # (apply_at_s, thrust_cmd_n)
        self._delayed_cmd_n = 0.0
        self._vertical_cache: tuple[float, ...] | None = None
        self.on_ground = self.position_ned_m[2] >= 0.0
        if self.on_ground:
            self.position_ned_m[2] = 0.0

    @classmethod
    def hovering(cls, params: PlantParams, altitude_m: float, battery: Battery | None = None,
                 **kwargs) -> Plant:
        """A plant in steady hover at ``altitude_m`` [m] above ground, thrust already settled."""
        plant = cls(params, battery, position_ned_m=(0.0, 0.0, -abs(altitude_m)), **kwargs)
        weight_n = params.total_mass_kg * GRAVITY_MPS2
        if battery is not None:  # settle the sag that the hover current causes
            for _ in range(20):
                current = motor_current_a(params, weight_n, battery.voltage_v)
                battery.voltage_v = (battery.open_circuit_voltage_v()
                                     - (current + battery.params.avionics_current_a)
                                     * battery.params.internal_resistance_ohm)
        plant._lag_n = plant._delayed_cmd_n = plant._motor_n = weight_n / params.ground_effect(abs(altitude_m))
        plant.thrust_n = weight_n
        plant.on_ground = False
        return plant

    def hover_thrust_norm(self) -> float:
        """Normalized thrust that holds the present total mass at the present voltage and height (inf: none can)."""
        p = self.params
        available_n = p.max_thrust_n * thrust_scale(self.battery, p.voltage_exponent) * p.ground_effect(
            -self.position_ned_m[2])
        fraction = p.total_mass_kg * GRAVITY_MPS2 / available_n if available_n > 0 else math.inf
        return p.thrust_command_for(fraction) if fraction <= 1.0 else math.inf

    def step(self, dt_s: float, thrust_norm: float, roll_rad: float = 0.0, pitch_rad: float = 0.0,
             yaw_rad: float = 0.0, armed: bool = True) -> None:
        """Advance the plant by ``dt_s`` seconds under a constant command.

        Parameters
        ----------
        dt_s : float
            Step length [s] (substepped internally at ``max_substep_s``).
        thrust_norm : float
            Normalized collective thrust [0..1]; non-finite values count as 0.
        roll_rad, pitch_rad, yaw_rad : float
            Attitude setpoint [rad] (ZYX, FRD relative to NED).
        armed : bool
            Disarmed motors produce no thrust.
        """
        if dt_s <= 0:
            return
        if not math.isfinite(thrust_norm):
            thrust_norm = 0.0
        thrust_norm = min(max(thrust_norm, 0.0), 1.0) if armed else 0.0
        level = roll_rad == 0.0 and pitch_rad == 0.0 and yaw_rad == 0.0
        if level:
            setpoint = (0.0, 0.0, 0.0)
        else:
            setpoint = (float(roll_rad), float(pitch_rad), float(yaw_rad))
            if not all(math.isfinite(v) for v in setpoint):
                setpoint = tuple(float(v) for v in self.attitude_rad)
        c = self._vertical_cache
        if not (c is not None and c[0] == dt_s and c[1] is self.params and c[2] == self.max_substep_s
                and c[3] is self.battery):
            c = self._vertical_constants(dt_s)
        n, h = c[4], c[5]
        if level and armed and not self.on_ground:
            vel, att = self.velocity_ned_mps.tolist(), self.attitude_rad.tolist()
            if vel[0] == 0.0 and vel[1] == 0.0 and att == [0.0, 0.0, 0.0]:
                n = self._substeps_vertical(c, thrust_norm)
        for _ in range(n):
            self._substep(h, thrust_norm, setpoint, armed)

    def _vertical_constants(self, dt_s: float) -> tuple:
        """Constants of the steps of ``dt_s`` [s] (cached for the last one): the key ``(dt_s, params,
        max_substep_s, battery)``, the substep count and length [s], and the values :meth:`_substep`
        computes from the parameters each substep, computed the same way."""
        p = self.params
        n = max(1, math.ceil(dt_s / self.max_substep_s - 1e-9))
        h = dt_s / n
        f = 1.0 / p.motor_tau_s
        motor_decay = math.exp(-h / p.motor_lag_s) if p.motor_lag_s > 0.0 else -1.0
        m = p.total_mass_kg
        full_v = self.battery.params.full_voltage_v if self.battery is not None else 1.0
        k = p.thrust_curve
        self._vertical_cache = (dt_s, p, self.max_substep_s, self.battery, n, h, math.exp(-f * h),
                                f / p.lead_zero_rps, motor_decay, m, m * GRAVITY_MPS2, full_v, p.voltage_exponent,
                                p.delay_s, p.drag_n_per_mps, p.ground_effect_radius_m,
                                math.sqrt(2.0 * AIR_DENSITY_KGPM3 * p.rotor_area_m2), p.propulsion_efficiency,
                                1.0 - k, k, p.max_thrust_n)
        return self._vertical_cache

    def _substeps_vertical(self, constants: tuple, thrust_norm: float) -> int:
        """The substeps of one step (``constants`` from :meth:`_vertical_constants`) for a level,
        armed, airborne vehicle without horizontal motion (the fast simulator's case): the
        arithmetic of :meth:`_substep` without the attitude and horizontal terms (exactly zero
        there), the state in local variables.

        Returns the number of substeps left to :meth:`_substep` (after a touchdown), else 0.
        """
        (_, _, _, battery, n, h, lag_decay, lead, motor_decay, m, mg, full_v, exponent, delay_s, c, radius_m,
         induced_den, efficiency, one_minus_k, k, max_thrust_n) = constants
        cmd_full_n = (one_minus_k * thrust_norm + k * thrust_norm * thrust_norm) * max_thrust_n  # thrust_fraction
        pending = self._pending
        pos, vel = self.position_ned_m, self.velocity_ned_mps
        z, vz = float(pos[2]), float(vel[2])
        time_s, lag_n, motor_n, delayed_n = self.time_s, self._lag_n, self._motor_n, self._delayed_cmd_n
        thrust_n = az = self.thrust_n
        done = 0
        while done < n:
            done += 1
            cmd_n = cmd_full_n * ((battery.voltage_v / full_v) ** exponent if battery is not None else 1.0)
            pending.append((time_s + delay_s, cmd_n))
            while pending and pending[0][0] <= time_s + 1e-12:
                delayed_n = pending.popleft()[1]
            u = delayed_n
            if motor_decay >= 0.0:
                motor_n = u = u + (motor_n - u) * motor_decay
            lag_n = u + (lag_n - u) * lag_decay
            thrust_n = max(0.0, lag_n + lead * (u - lag_n))
            if radius_m > 0.0:
                ratio = min(0.5, radius_m / (4.0 * max(-z, 1e-6)))
                thrust_n *= 1.0 / (1.0 - ratio * ratio)
            az = (-thrust_n + mg - c * vz) / m
            vz += az * h
            z += vz * h
            if battery is not None:  # motor_current_a inlined
                v = battery.voltage_v
                battery.step(h, 0.0 if thrust_n <= 0 or v <= 0 else thrust_n ** 1.5 / induced_den / efficiency / v)
            time_s += h
            if z >= 0.0:  # touchdown: the rest is the general substep's
                z = vz = 0.0
                self.velocity_ned_mps[:] = 0.0
                self.on_ground = True
                break
        acc = self.acceleration_ned_mps2
        acc[0] = acc[1] = 0.0
        acc[2] = az
        pos[2], vel[2] = z, vz
        self.time_s, self._lag_n, self._motor_n, self._delayed_cmd_n = time_s, lag_n, motor_n, delayed_n
        self.thrust_n = thrust_n
        return n - done

    def _substep(self, h: float, thrust_norm: float, att_sp: tuple[float, float, float], armed: bool) -> None:
        # scalar math on purpose: this runs 500 times per simulated second per vehicle
        p = self.params
        cmd_n = p.thrust_fraction(thrust_norm) * p.max_thrust_n * thrust_scale(self.battery, p.voltage_exponent)
        self._pending.append((self.time_s + p.delay_s, cmd_n))
        while self._pending and self._pending[0][0] <= self.time_s + 1e-12:
            self._delayed_cmd_n = self._pending.popleft()[1]
        u = self._delayed_cmd_n if armed else 0.0
        if not armed:
            self._lag_n = self._motor_n = 0.0
        if p.motor_lag_s > 0.0:
            self._motor_n = u = u + (self._motor_n - u) * math.exp(-h / p.motor_lag_s)
        f = 1.0 / p.motor_tau_s
        lag_new = u + (self._lag_n - u) * math.exp(-f * h)
        thrust_n = max(0.0, lag_new + (f / p.lead_zero_rps) * (u - lag_new))
        self._lag_n = lag_new
        if p.ground_effect_radius_m > 0.0:
            thrust_n *= p.ground_effect(-self.position_ned_m[2])
        self.thrust_n = thrust_n

        att = self.attitude_rad
        if not self.on_ground or armed:
            k = 1.0 - math.exp(-h / p.attitude_tau_s)
            att[0] += (att_sp[0] - att[0]) * k
            att[1] += (att_sp[1] - att[1]) * k
            att[2] += (att_sp[2] - att[2]) * k
        m = p.total_mass_kg
        cr, sr = math.cos(att[0]), math.sin(att[0])
        cp, sp = math.cos(att[1]), math.sin(att[1])
        cy, sy = math.cos(att[2]), math.sin(att[2])
        # thrust acts along body -z (FRD): minus the third column of R(NED <- FRD)
        bx, by, bz = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
        vel, pos = self.velocity_ned_mps, self.position_ned_m
        c = p.drag_n_per_mps
        ax = (-thrust_n * bx - c * vel[0]) / m
        ay = (-thrust_n * by - c * vel[1]) / m
        az = (-thrust_n * bz + m * GRAVITY_MPS2 - c * vel[2]) / m
        acc = self.acceleration_ned_mps2
        if self.on_ground and az >= 0.0:  # weight not lifted: the ground pushes back
            acc[:] = 0.0
            vel[:] = 0.0
        else:
            self.on_ground = False
            acc[0], acc[1], acc[2] = ax, ay, az
            vel[0] += ax * h
            vel[1] += ay * h
            vel[2] += az * h
            pos[0] += vel[0] * h
            pos[1] += vel[1] * h
            pos[2] += vel[2] * h
            if pos[2] >= 0.0:  # touchdown
                pos[2] = 0.0
                vel[:] = 0.0
                self.on_ground = True
        if self.battery is not None:
            self.battery.step(h, motor_current_a(p, thrust_n, self.battery.voltage_v))
        self.time_s += h
