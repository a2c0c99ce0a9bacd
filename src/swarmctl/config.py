"""Swarm configuration: one YAML file describes a flight.

The YAML is loaded into frozen dataclasses. The dataclasses *are* the schema: every field
carries its unit and, where it has one, its allowed range in ``metadata``; the loader walks
them, so an unknown key, a wrong type, a missing field or an out-of-range value is reported
with the file, the key path and what was expected, e.g.::

    configs/three_chain.yaml: drones[1].sim.mass_kg: expected a number >= 0.05, got -1

Graph rules (paper Assumption 1) are checked by :mod:`swarmctl.graph` and reported the same way.

Every bad input ends in :class:`ConfigError` (exit 2 from the CLI), never another exception: the
file is read as bytes and must be UTF-8; YAML is parsed with duplicate keys refused and its
nesting depth and size (aliases expanded) bounded; strings must not hold control characters;
numbers are converted without overflow (integers fit 64 bits); and any exception a validator
still raises is reported as a problem of the file rather than a traceback.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from swarmctl.broker_url import parse_broker_url, redact_url
from swarmctl.dropout_spec import Dropout
from swarmctl.graph import SwarmGraph
from swarmctl.model import PAPER_VZ_DEN, PAPER_VZ_NUM, nominal_companion_model

#: Folder of the configs shipped with swarmctl, inside the package (``src/swarmctl/configs``; in a
#: checkout ``configs/`` at the top is a symlink to it), so a wheel, pipx or an editable install has them.
SHIPPED_CONFIGS = Path(__file__).resolve().parent / "configs"

#: Folder of the shipped models and gains (``swarmctl tune`` files), the fallback of every model or
#: gains path a config names.
SHIPPED_MODELS = SHIPPED_CONFIGS / "models"

_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_CONTROL_RE = re.compile(r"[\x00-\x1f\x7f]")
_MAVSDK_URL_RE = re.compile(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial)://\S+$")
_PORT_URL_RE = re.compile(r"^(?:udpin|udpout|udp|tcpin|tcpout|tcp)://[^:/]*:(\d+)$")

#: Largest number of YAML values (mappings, lists and scalars, aliases expanded) a config may hold.
MAX_YAML_VALUES = 100_000

#: Deepest nesting of YAML mappings and lists a config may have (the shipped ones need 5).
MAX_YAML_DEPTH = 64

# libyaml's parser when PyYAML has it (~10x faster than the pure-Python one)
_YAML_BASE = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_EDGE_RE = re.compile(r"^\s*([^\s>-][^\s>]*?)\s*->\s*(\S+)\s*$")


class ConfigError(ValueError):
    """A configuration problem; ``str()`` gives one line per problem: ``FILE: key.path: reason``."""

    def __init__(self, problems: list[tuple[str, str]], path: Path | str | None = None) -> None:
        self.path = str(path) if path is not None else "<config>"
        self.problems = problems
        super().__init__("\n".join(f"{self.path}: {key}: {why}" if key else f"{self.path}: {why}"
                                   for key, why in problems))


def _f(default=dataclasses.MISSING, unit: str = "", lo: float | None = None, hi: float | None = None,
       lo_open: bool = False, doc: str = "", **kw):
    """A dataclass field carrying unit, range and doc for the loader."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc}
    if isinstance(default, (list, dict)):
        return field(default_factory=functools.partial(copy.copy, default), metadata=meta, **kw)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):  # frozen: one instance shared
        return field(default_factory=functools.partial(_same, default), metadata=meta, **kw)
    return field(default=default, metadata=meta, **kw)


def _same(value):
    return value


# --------------------------------------------------------------------------- dataclasses (schema)

@dataclass(frozen=True)
class TruthConfig:
    """How a simulated vehicle differs from the nominal model (:class:`swarmctl.sim.truth.Truth`).

    A named preset, any of whose figures can be replaced; a figure left out (null) is the preset's.

    Attributes
    ----------
    preset : {'nominal', 'lab'}
        'nominal': the plant is the identified model (only the hover thrust is still unknown to
        the agent); 'lab': the paper's lab (PX4 SITL's measured motor lag, estimator lag and noise).
    extra_delay_s : float or None
        Input delay added to the identified 0.02 s [s].
    motor_lag_s : float or None
        Extra first-order lag on the thrust [s].
    thrust_gain : float or None
        True over nominal maximum thrust [1].
    thrust_curve : float or None
        k of the thrust curve (1 - k) u + k u^2 [1].
    voltage_exponent : float or None
        n of the available thrust (V / V_full)^n [1] (the agents compensate n = 2).
    ground_effect_radius_m : float or None
        Rotor radius of the ground-effect law [m] (0: none).
    vz_noise_mps : float or None
        White noise on the reported v_z [m/s].
    vz_lag_s : float or None
        First-order lag of the reported v_z [s].
    mpc_thr_hover : float or None
        MPC_THR_HOVER the vehicle reports [1] (never its true hover thrust).
    """

    preset: Literal["nominal", "lab"] = _f("nominal")
    extra_delay_s: float | None = _f(None, "s", 0.0, 1.0)
    motor_lag_s: float | None = _f(None, "s", 0.0, 1.0)
    thrust_gain: float | None = _f(None, "1", 0.1, 10.0)
    thrust_curve: float | None = _f(None, "1", 0.0, 0.9)
    voltage_exponent: float | None = _f(None, "1", 0.0, 4.0)
    ground_effect_radius_m: float | None = _f(None, "m", 0.0, 1.0)
    vz_noise_mps: float | None = _f(None, "m/s", 0.0, 1.0)
    vz_lag_s: float | None = _f(None, "s", 0.0, 1.0)
    mpc_thr_hover: float | None = _f(None, "1", 0.05, 0.95)


@dataclass(frozen=True)
class SimDroneConfig:
    """Mock-vehicle properties of a drone (used with ``backend: mock``).

    Attributes
    ----------
    airframe : {'paper', 'sih'}
        The simulated airframe: 'paper' the paper's identified G_vz (0.461 kg), 'sih' PX4 SITL's SIH
        quadrotor (1 kg, drag 0.97 N s/m, 50 ms motor time constant, 20 N of thrust: notes measured
        on SIH), so that the mock flies what SITL flies.
    mass_kg : float or None
        Airframe mass [kg]; None = the airframe's (0.461 kg, SIH 1 kg).
    motor_tau_s : float or None
        Time constant of the thrust response [s]; None = the airframe's (SIH_T_TAU 0.05 on 'sih').
    payload_kg : float
        Added mass the controllers are not told about [kg].
    spread : float
        Relative random spread of drag, thrust response and max thrust (0.1 = +-10 %).
    seed : int
        Seed of the spread and of the sensor noise.
    battery_cells : int
        Cells in series.
    battery_capacity_ah : float
        Capacity [A h]; set it small for short endurance tests.
    battery_soc : float
        Initial state of charge [0..1].
    com_of_loss_t_s : float
        PX4 COM_OF_LOSS_T: offboard setpoint timeout [s].
    offboard_loss_action : {'hold', 'land'}
        What the mock does when offboard is lost (PX4 COM_OBL_RC_ACT); ``land`` by default, so the
        vehicle of a killed agent lands instead of hovering armed.
    noise_vz_mps : float
        Standard deviation of white noise on every velocity axis of the estimate [m/s] (on top of
        the truth's v_z noise).
    truth : TruthConfig
        How the vehicle differs from the nominal model the controllers were designed on.
    """

    airframe: Literal["paper", "sih"] = _f("paper")
    mass_kg: float | None = _f(None, "kg", 0.05, 20.0)
    motor_tau_s: float | None = _f(None, "s", 0.0, 1.0, lo_open=True)
    payload_kg: float = _f(0.0, "kg", 0.0, 10.0)
    spread: float = _f(0.0, "1", 0.0, 0.5)
    seed: int = _f(0, "1", 0)
    battery_cells: int = _f(3, "1", 1, 12)
    battery_capacity_ah: float = _f(0.85, "A h", 0.0, 100.0, lo_open=True)
    battery_soc: float = _f(1.0, "1", 0.0, 1.0)
    com_of_loss_t_s: float = _f(1.0, "s", 0.0, 60.0, lo_open=True)
    offboard_loss_action: Literal["hold", "land"] = _f("land")
    noise_vz_mps: float = _f(0.0, "m/s", 0.0, 1.0)
    truth: TruthConfig = _f(TruthConfig())


@dataclass(frozen=True)
class DroneConfig:
    """One drone of the swarm.

    Attributes
    ----------
    id : str
        Name used in topics and logs ([A-Za-z0-9_-], at most 32 characters).
    role : {'leader', 'follower'}
        The leader flies the PID; followers fly the DMRAC.
    url : str
        MAVSDK connection URL, e.g. ``udpin://0.0.0.0:14541`` (PX4 SITL instance i sends to 14540+i).
    system_id : int
        MAVLink system id of the vehicle (unique in the swarm).
    mocap_body : str
        Motion-capture rigid-body name (defaults to ``id``).
    sim : SimDroneConfig
        Properties of the mock vehicle (``backend: mock``).
    hold_ned_m : list of 2 float or None
        North, east [m] (PX4 local frame) the position hold keeps; None = where it took off.
    px4_params : dict of str to float
        This vehicle's own PX4 parameters, merged over the swarm's ``px4_params`` (a lab's airframes
        differ; on SITL, SIH's ``SIH_MASS``, ``SIH_T_MAX``, ``SIH_T_TAU`` make a heterogeneous swarm).
    """

    id: str = _f()
    role: Literal["leader", "follower"] = _f()
    url: str = _f()
    system_id: int = _f(unit="1", lo=1, hi=254)
    mocap_body: str = _f("")
    sim: SimDroneConfig = _f(SimDroneConfig())
    hold_ned_m: list | None = _f(None, "m")
    px4_params: dict = _f({})

    @property
    def udp_port(self) -> int | None:
        """UDP port of a ``udpin://``/``udpout://`` URL, else None."""
        m = re.match(r"^udp(?:in|out)?://[^:/]*:(\d+)$", self.url)
        return int(m.group(1)) if m else None

    @property
    def rigid_body(self) -> str:
        """Motion-capture rigid-body name."""
        return self.mocap_body or self.id


@dataclass(frozen=True)
class PidGains:
    """v_z PID gains R(s) = kp + ki/s + kd s/(tau_f s + 1) (paper eq. "PID"), F_z [N] per v_z [m/s].

    Attributes
    ----------
    kp : float
        Proportional gain [N s/m].
    ki : float
        Integral gain [N/m].
    kd : float
        Derivative gain [N s^2/m].
    tau_f_s : float
        Derivative filter time constant [s].
    """

    kp: float = _f(unit="N s/m", lo=0.0)
    ki: float = _f(unit="N/m", lo=0.0)
    kd: float = _f(unit="N s^2/m", lo=0.0)
    tau_f_s: float = _f(unit="s", lo=0.0, lo_open=True, hi=10.0)


@dataclass(frozen=True)
class LeaderControlConfig:
    """Leader cascade: altitude P -> v_z PID -> dF_z.

    Attributes
    ----------
    gains : str or PidGains
        Path of a gains YAML written by ``swarmctl tune`` (found as :meth:`SwarmConfig.find_file`
        says: next to the config first, then among the shipped models), or inline gains.
    altitude_kp_1ps : float
        Altitude loop gain [1/s] (v_z reference per metre of altitude error).
    vz_limit_mps : float
        Largest |v_z| the altitude loop asks for [m/s].
    """

    gains: str | PidGains = _f("models/paper_vz_gains.yaml")
    altitude_kp_1ps: float = _f(1.5, "1/s", 0.0, 20.0, lo_open=True)
    vz_limit_mps: float = _f(1.0, "m/s", 0.0, 5.0, lo_open=True)


@dataclass(frozen=True)
class TransferFunction:
    """A continuous transfer function F_z [N] -> v_z [m/s] (NED), coefficients highest power first.

    Attributes
    ----------
    num : list of float
        Numerator coefficients.
    den : list of float
        Denominator coefficients (second order for a nominal model: three of them).
    """

    num: list = _f(unit="1")
    den: list = _f(unit="1")


@dataclass(frozen=True)
class DmracConfig:
    """Follower DMRAC (paper eqs. 2, 6a, 8, 10, 11) on the state x = [v_z, a_z] (NED).

    Attributes
    ----------
    a_m : list of list of float, shape (2, 2)
        Reference model state matrix A_m (Hurwitz) [1/s, 1/s^2].
    b_m : list of float, shape (2,)
        Reference model input vector B_m.
    q : list of list of float, shape (2, 2)
        Lyapunov weight Q (symmetric positive definite) of eq. 8.
    gamma : float
        Adaptation gain gamma > 0 of every adaptive parameter but those on a_z.
    gamma_az : float
        Adaptation gain of the parameters that multiply a_z (k_x_az, k_21_az, k_m2_az): the a_z
        estimate is a filtered derivative, noisy, and fast adaptation on it destabilizes the
        sampled loop (see docs/control.md).
    bias : bool
        Adapt a constant term that learns the unknown hover-thrust offset (payload).
    drift_guard : {'none', 'sigma', 'e_mod', 'projection', 'dead_zone'}
        Robust modification of the adaptive law against parameter drift (unmodelled delay, lag,
        noise), about the nominal matching gains and the hover bias; 'none' reproduces the
        paper's laws. The default, 'projection', was chosen by measurement (docs/control.md).
    sigma : float
        sigma-modification leakage [1/s] (drift_guard: sigma).
    e_mod : float
        e-modification gain [1] (drift_guard: e_mod).
    theta_max : float
        Radius of the projection ellipsoid (theta - theta_ref)^T Gamma^-1 (theta - theta_ref) <= theta_max^2
        on the feedback and feed-forward gains, theta_ref the nominal matching gains (drift_guard:
        projection); the bias is kept in [u_min_n, u_max_n].
    dead_zone : float
        No adaptation while |B_m^T P e| is below this (drift_guard: dead_zone).
    u_min_n, u_max_n : float
        Saturation of the follower output dF_z [N] (NED: negative = more thrust).
    nominal_model : str or TransferFunction
        The airframe the followers' initial gains are matched to: a model YAML (``swarmctl tune``
        format; found as :meth:`SwarmConfig.find_file` says), or inline ``{num, den}``; "" = the
        paper's identified G_vz.
    theta0 : {'nominal', 'zeros'}
        The parameters a follower starts its law with: the matching gains of ``nominal_model``
        (eq. 2 solved on it), or zeros, which only adaptation can leave (a follower that learns from
        nothing; the test that the adaptation works in flight). The drift guards' prior is the
        matching gains either way; with drift_guard: projection, zero must lie inside the ellipsoid
        (20.9 from the paper's model's gains at gamma 0.05, 6.90 at gamma 0.5: checked at load).
    adaptation : {'composite', 'gradient'}
        'gradient': the paper's adaptive law alone (with the drift guard); 'composite': the same law
        about gains scheduled on the follower's control effectiveness, estimated in flight from how
        its v_z answers its force (:mod:`swarmctl.control.effectiveness`; chosen by measurement,
        docs/control.md).
    effectiveness_memory_s : float
        Memory (forgetting time constant) of the effectiveness estimate [s] (adaptation: composite).
    effectiveness_delay_s : float
        Delay of the force as the agent sees it, in the estimate's nominal prediction [s]: the
        nominal model's delay plus the loop's (adaptation: composite).
    effectiveness_min, effectiveness_max : float
        Range of the effectiveness estimate [1] (adaptation: composite).
    """

    a_m: list = _f([[0.0, 1.0], [-100.0, -16.0]], "[[-, 1/s], [1/s^2, 1/s]]")
    b_m: list = _f([0.0, 100.0], "1/s^2")
    q: list = _f([[100.0, 0.0], [0.0, 1.0]], "1")
    gamma: float = _f(0.05, "1", 0.0, 1000.0, lo_open=True)
    gamma_az: float = _f(0.001, "1", 0.0, 1000.0)
    bias: bool = _f(True)
    drift_guard: Literal["none", "sigma", "e_mod", "projection", "dead_zone"] = _f("projection")
    sigma: float = _f(0.0, "1/s", 0.0, 100.0)
    e_mod: float = _f(1.0, "1", 0.0, 100.0)
    theta_max: float = _f(7.0, "1", 0.0, 1e6, lo_open=True)
    dead_zone: float = _f(0.0, "1", 0.0, 1e3)
    u_min_n: float = _f(-4.0, "N", -100.0, 0.0)
    u_max_n: float = _f(4.0, "N", 0.0, 100.0)
    nominal_model: str | TransferFunction = _f("")
    theta0: Literal["nominal", "zeros"] = _f("nominal")
    adaptation: Literal["composite", "gradient"] = _f("composite")
    effectiveness_memory_s: float = _f(10.0, "s", 0.0, 3600.0, lo_open=True)
    effectiveness_delay_s: float = _f(0.04, "s", 0.0, 1.0)
    effectiveness_min: float = _f(0.3, "1", 0.0, 1.0, lo_open=True)
    effectiveness_max: float = _f(3.0, "1", 1.0, 100.0)


@dataclass(frozen=True)
class ThrustConfig:
    """Mapping of dF_z [N] to PX4 normalized thrust.

    Attributes
    ----------
    mass_nominal_kg : float
        Mass the controllers assume [kg] (the identified model's, 0.461 kg).
    hover_thrust : float or None
        Normalized hover thrust; None = read MPC_THR_HOVER from the vehicle at connect.
    thrust_min, thrust_max : float
        Hard limits of the normalized thrust sent to PX4.
    voltage_compensation : bool
        Scale thrust by (V_full / V)^2 as the battery sags.
    """

    mass_nominal_kg: float = _f(0.4614, "kg", 0.05, 20.0)
    hover_thrust: float | None = _f(None, "1", 0.05, 0.95)
    thrust_min: float = _f(0.05, "1", 0.0, 1.0)
    thrust_max: float = _f(0.9, "1", 0.0, 1.0, lo_open=True)
    voltage_compensation: bool = _f(True)


@dataclass(frozen=True)
class PositionHoldConfig:
    """Horizontal position hold while the vertical laws fly (north/east PID -> roll/pitch).

    Attributes
    ----------
    enabled : bool
        Hold north/east at the take-off point (or ``drones[i].hold_ned_m``); off: level attitude.
    kp_1ps2 : float
        Acceleration per metre of position error [1/s^2].
    kd_1ps : float
        Acceleration per m/s of velocity [1/s].
    ki_1ps3 : float
        Acceleration per metre-second of integrated error [1/s^3] (removes trim offsets).
    max_tilt_deg : float
        Largest roll / pitch commanded [deg].
    """

    enabled: bool = _f(True)
    kp_1ps2: float = _f(2.0, "1/s^2", 0.0, 20.0)
    kd_1ps: float = _f(2.4, "1/s", 0.0, 20.0)
    ki_1ps3: float = _f(0.6, "1/s^3", 0.0, 10.0)
    max_tilt_deg: float = _f(8.0, "deg", 0.0, 30.0, lo_open=True)


@dataclass(frozen=True)
class ControlConfig:
    """Controller parameters of the swarm.

    Attributes
    ----------
    leader : LeaderControlConfig
        Leader cascade (also the local hold/climb loop of every drone).
    dmrac : DmracConfig
        Follower adaptive law.
    thrust : ThrustConfig
        Force-to-thrust mapping.
    position : PositionHoldConfig
        Horizontal position hold.
    follower_law : {'dmrac', 'frozen', 'pid'}
        What the followers fly: 'dmrac' the adaptive law; the baselines beside it: 'frozen' the same
        law with its adaptation off (the gains it starts with, the bias of the bumpless switch),
        'pid' the leader's v_z PID tracking the in-neighbour's broadcast v_z (no adaptation, no model).
    """

    leader: LeaderControlConfig = _f(LeaderControlConfig())
    dmrac: DmracConfig = _f(DmracConfig())
    thrust: ThrustConfig = _f(ThrustConfig())
    position: PositionHoldConfig = _f(PositionHoldConfig())
    follower_law: Literal["dmrac", "frozen", "pid"] = _f("dmrac")


@dataclass(frozen=True)
class ProfileConfig:
    """The reference profile on v_z.

    Attributes
    ----------
    kind : {'square', 'steps', 'prbs'}
        Signal shape.
    amplitude_mps : float
        Square-wave / PRBS amplitude [m/s] (NED v_z).
    period_s : float
        Square-wave period / PRBS clock period [s].
    duration_s : float
        Length of the profile [s].
    start_altitude_m : float
        Altitude above home where the profile starts [m].
    """

    kind: Literal["square", "steps", "prbs"] = _f("square")
    amplitude_mps: float = _f(0.3, "m/s", 0.0, 3.0)
    period_s: float = _f(4.0, "s", 0.0, 600.0, lo_open=True)
    duration_s: float = _f(30.0, "s", 0.0, 36000.0, lo_open=True)
    start_altitude_m: float = _f(1.5, "m", 0.3, 100.0)


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe thresholds.

    Attributes
    ----------
    neighbour_stale_s : float
        A follower whose in-neighbour's latest message is older holds its altitude [s].
    neighbour_age : {'sent', 'received'}
        What that age is counted from. 'sent' (default): the larger of the time since the state
        was received and the time since its sender stamped it, so that a relay that lags (a broker
        short of CPU) is seen too; a clock of the receiver that runs ahead of the sender's then
        causes holds, never the opposite. Needs the drones' clocks to agree within a fraction of
        ``neighbour_stale_s``: one machine (``swarmctl fly``), or NTP / chrony. 'received': since
        it was received only (clocks that cannot be trusted to agree).
    neighbour_lost_s : float
        ... and lands when it stays stale this long [s].
    telemetry_timeout_s : float
        Own-vehicle telemetry older than this lands the drone (via PX4) [s].
    min_altitude_m, max_altitude_m : float
        Altitude envelope [m]: above ``max_altitude_m`` (in every flying mode) or below
        ``min_altitude_m`` (during the profile) the drone lands (PX4 AUTO.LAND).
    max_abs_vz_mps : float
        |v_z| above this (climb or descent) is a tracking failure: the drone lands [m/s].
    battery_land_remaining : float
        Land when the remaining charge falls below this fraction.
    connect_timeout_s : float
        Time allowed to connect and become healthy [s].
    climb_timeout_s : float
        A drone still climbing this long after takeoff (not settled within 0.15 m and 0.15 m/s of
        the start altitude: a wrong hover thrust, a height estimate without a reference) lands [s].
    sync_lost_rms_mps : float
        A follower flying its law whose v_z error to its in-neighbour, as a running RMS over
        ``sync_window_s``, passes this has lost synchronization (its adaptive law oscillating with
        delay in the loop) and lands [m/s] (:func:`swarmctl.failsafe.sync_lost_reason`).
    sync_window_s : float
        Time constant of that running RMS [s].
    bus_lost_s : float
        A flying drone whose own connection to the broker has been down this long lands [s]: the
        leader included, which would otherwise fly on blind, out of reach of a ground land or kill
        (its followers hold on its stale states meanwhile).
    max_offset_m : float
        A flying drone farther than this horizontally from its hold point (where it took off, or
        its ``hold_ned_m``) lands [m]: its geofence, in its own position frame (mocap or PX4's
        estimate). Set it below half the spacing between drones.
    """

    neighbour_stale_s: float = _f(0.5, "s", 0.0, 60.0, lo_open=True)
    neighbour_age: Literal["sent", "received"] = _f("sent")
    neighbour_lost_s: float = _f(10.0, "s", 0.0, 600.0, lo_open=True)
    telemetry_timeout_s: float = _f(1.0, "s", 0.0, 60.0, lo_open=True)
    min_altitude_m: float = _f(0.3, "m", 0.0, 100.0)
    max_altitude_m: float = _f(10.0, "m", 0.5, 500.0)
    max_abs_vz_mps: float = _f(3.0, "m/s", 0.0, 20.0, lo_open=True)
    battery_land_remaining: float = _f(0.10, "1", 0.0, 1.0)
    connect_timeout_s: float = _f(30.0, "s", 0.0, 600.0, lo_open=True)
    climb_timeout_s: float = _f(30.0, "s", 0.0, 600.0, lo_open=True)
    sync_lost_rms_mps: float = _f(0.5, "m/s", 0.0, 10.0, lo_open=True)
    sync_window_s: float = _f(3.0, "s", 0.0, 60.0, lo_open=True)
    bus_lost_s: float = _f(5.0, "s", 0.0, 600.0, lo_open=True)
    max_offset_m: float = _f(1.0, "m", 0.0, 1000.0, lo_open=True)


@dataclass(frozen=True)
class NetworkConfig:
    """A graph that changes in flight (docs/architecture.md, "Time-varying networks").

    Attributes
    ----------
    reattach : bool
        A follower whose in-neighbour is lost (stale past ``failsafe.neighbour_stale_s``, its last
        will, landed or failed before the profile's end) follows the first valid drone of its
        candidates instead of holding and landing: one that flies the profile, fresh, whose chain
        reaches the leader without passing through the follower. false: hold, then land, as a
        fixed graph does.
    fallbacks : dict of str to list of str
        Per follower, the drones it may re-attach to, best first (its configured in-neighbour is
        always the first). A follower not listed: the drones upstream of its in-neighbour, nearest
        first, then ``successor``.
    successor : str
        A follower that hears the leader and takes the lead when the leader is lost: it flies the
        leader's PID on the reference profile from where the leader's last state said it was.
        Empty: nobody does, and the leader's followers hold, then land.
    dwell_s : float
        After a switch, a follower goes back to a better-ranked candidate only once that one has
        been valid for this long, and never sooner than this after its last switch [s]: a flapping
        link cannot make it chatter. (A lost in-neighbour is left at once.)
    late : dict of str to float
        Followers that join a flight in progress, each with when ``swarmctl fly`` starts its agent
        [s after the go]. Neither the common start nor the leader waits for them; once started, a
        late drone arms on its own go, climbs, settles and enters its law behind its in-neighbour,
        blending into it. A late drone is a leaf (nobody hears it). On companion computers: start
        its agent whenever (``swarmctl agent --id ID``), then ``swarmctl go --drone ID``.
    """

    reattach: bool = _f(True)
    fallbacks: dict = _f({})
    successor: str = _f("")
    dwell_s: float = _f(2.0, "s", 0.0, 600.0)
    late: dict = _f({})

    def candidates(self, graph: SwarmGraph, drone_id: str) -> tuple[str, ...]:
        """The in-neighbours ``drone_id`` of ``graph`` may follow, best first
        (:meth:`swarmctl.graph.SwarmGraph.candidates`); its configured one alone when ``reattach``
        is off."""
        ranked = graph.candidates(drone_id, self.fallbacks.get(drone_id), self.successor)
        return ranked if self.reattach else ranked[:1]


@dataclass(frozen=True)
class MocapEmulatorConfig:
    """The NatNet emulator that stands in for Motive in simulation (``backend: mock`` or ``sitl``):
    ``swarmctl sim`` streams every simulated vehicle's true pose (the mock's plant, SIH's
    HIL_STATE_QUATERNION) as its rigid body.

    Attributes
    ----------
    rate_hz : float
        Frame rate of the emulated stream [Hz] (Motive: 120 by default).
    noise_std_m : float
        Standard deviation of white noise on every streamed position axis [m].
    seed : int
        Seed of the noise.
    dropouts : list of str
        Scheduled tracking losses ``"BODY:START_S:END_S"`` on the stream clock (seconds since
        the emulator started; ``*`` as BODY stops the whole stream; an optional ``:missing``
        suffix leaves the body out of the frames instead of streaming it untracked).
    latency_s : float
        Age of every streamed pose [s]: a frame shows the truth this long before its time stamp
        (a lab's camera-to-client latency, typically 5-15 ms).
    """

    rate_hz: float = _f(120.0, "Hz", 1.0, 1000.0)
    noise_std_m: float = _f(0.0, "m", 0.0, 0.1)
    seed: int = _f(0, "1", 0)
    dropouts: list = _f([])
    latency_s: float = _f(0.0, "s", 0.0, 0.5)


@dataclass(frozen=True)
class MocapConfig:
    """Motion capture (OptiTrack Motive over NatNet): poses forwarded to PX4 and to the agents.

    Each drone's rigid body is ``DroneConfig.rigid_body`` (``mocap_body``, else its id).

    Attributes
    ----------
    source : {'none', 'natnet'}
        'natnet': every agent receives its rigid body from the NatNet server and forwards it to
        PX4 as VISION_POSITION_ESTIMATE; 'none': no motion capture.
    server : str
        Motive host address (in simulation the emulator binds it).
    command_port : int
        NatNet command port (Motive 1510).
    multicast : bool
        Receive frames from the multicast group instead of unicast.
    multicast_group : str
        Multicast group (Motive 239.255.42.99).
    data_port : int
        NatNet data port (Motive 1511), used with multicast.
    local_address : str
        Local interface address for the multicast membership and the command socket (0.0.0.0: default).
    up_axis : {'y', 'z'}
        Motive's streaming up axis (Motive default y).
    yaw_offset_deg : float
        Heading of Motive +X measured from North towards East [deg].
    forward_rate_hz : float
        Rate of the poses sent to PX4 [Hz] (at most the mocap frame rate).
    forward_as : {'vision_position', 'odometry'}
        What PX4 receives: VISION_POSITION_ESTIMATE (position and attitude), or ODOMETRY with
        estimator type VISION (also the mocap velocity: PX4's EKF2 then corrects its tilt from
        velocity errors, not only from position errors; fuse it with ``EKF2_EV_CTRL`` bit 2).
        Not MAVSDK's ``set_odometry``: it sends estimator type MOCAP, which PX4 v1.16 ignores.
    use_for_control : bool
        The agents take z and v_z (NED) from mocap instead of PX4's estimate.
    vz_cutoff_hz : float
        Cut-off of the first-order low-pass on the finite-difference v_z [Hz].
    dropout_warn_s : float
        A rigid body whose last valid pose is older than this raises a warning (once per dropout) [s].
    dropout_land_s : float
        ... and older than this lands that drone [s].
    position_std_m : float
        Position standard deviation put in the covariance sent to PX4 [m].
    attitude_std_rad : float
        Attitude standard deviation put in the covariance sent to PX4 [rad].
    velocity_std_mps : float
        Velocity standard deviation put in the ODOMETRY sent to PX4 (``forward_as: odometry``) [m/s].
    emulator : MocapEmulatorConfig
        The emulated Motive of a simulation backend (``mock`` or ``sitl``).
    """

    source: Literal["none", "natnet"] = _f("none")
    server: str = _f("127.0.0.1")
    command_port: int = _f(1510, "1", 1, 65535)
    multicast: bool = _f(False)
    multicast_group: str = _f("239.255.42.99")
    data_port: int = _f(1511, "1", 1, 65535)
    local_address: str = _f("0.0.0.0")
    up_axis: Literal["y", "z"] = _f("y")
    yaw_offset_deg: float = _f(0.0, "deg", -180.0, 180.0)
    forward_rate_hz: float = _f(50.0, "Hz", 1.0, 500.0)
    forward_as: Literal["vision_position", "odometry"] = _f("vision_position")
    use_for_control: bool = _f(True)
    vz_cutoff_hz: float = _f(10.0, "Hz", 0.5, 200.0)
    dropout_warn_s: float = _f(0.2, "s", 0.0, 10.0, lo_open=True)
    dropout_land_s: float = _f(1.0, "s", 0.0, 60.0, lo_open=True)
    position_std_m: float = _f(0.005, "m", 0.0, 1.0, lo_open=True)
    attitude_std_rad: float = _f(0.02, "rad", 0.0, 1.0, lo_open=True)
    velocity_std_mps: float = _f(0.05, "m/s", 0.0, 10.0, lo_open=True)
    emulator: MocapEmulatorConfig = _f(MocapEmulatorConfig())


@dataclass(frozen=True)
class SitlConfig:
    """PX4 SITL (``backend: sitl``): real PX4 firmware with the SIH quadrotor, one instance per drone.

    Drone ``i`` of the swarm is instance ``system_id - 1``: PX4 gives it MAV_SYS_ID ``i + 1`` and
    sends to UDP ``14540 + i``, so its ``url`` must be ``udpin://0.0.0.0:<14540 + system_id - 1>``.

    Attributes
    ----------
    start : bool
        swarmctl starts the instances (and stops them after the flight); false: they are
        already running (started by you, see sitl/README.md).
    px4_dir : str
        PX4-Autopilot checkout with ``build/px4_sitl_default`` ("" = ``$SWARMCTL_PX4_DIR``).
    model : str
        ``PX4_SIM_MODEL`` (``sihsim_quadx``: the SIH quadrotor).
    speed_factor : float
        ``PX4_SIM_SPEED_FACTOR`` (1 = real time; the agents' clock is the wall clock).
    truth_rate_hz : float
        Rate of the ground truth (HIL_STATE_QUATERNION) asked from each instance [Hz].
    boot_timeout_s : float
        Time allowed for every instance to boot and stream its truth [s].
    """

    start: bool = _f(True)
    px4_dir: str = _f("")
    model: str = _f("sihsim_quadx")
    speed_factor: float = _f(1.0, "1", 0.1, 10.0)
    truth_rate_hz: float = _f(100.0, "Hz", 1.0, 250.0)
    boot_timeout_s: float = _f(30.0, "s", 1.0, 600.0)


@dataclass(frozen=True)
class UlogConfig:
    """Each vehicle's own PX4 flight log (ULog) in the run folder.

    PX4 SITL's logs are in ``<run>/px4/inst<i>/log/`` already; a real vehicle keeps its log on
    its SD card, which the agent can fetch over MAVLink after touchdown and disarm.

    Attributes
    ----------
    download : bool
        After landing, fetch the vehicle's newest log (MAVSDK's LogFiles plugin) into
        ``<run>/px4/<drone>.ulg``. Off by default: over a 57600-baud telemetry radio a log takes
        minutes; over Wi-Fi or a companion computer's UART seconds.
    timeout_s : float
        Give up (and delete the partial file) after this long [s]; the flight's result and exit
        status do not depend on the download.
    """

    download: bool = _f(False)
    timeout_s: float = _f(120.0, "s", 1.0, 3600.0)


@dataclass(frozen=True)
class SecurityConfig:
    """Who may talk on the bus (docs/security.md).

    Attributes
    ----------
    message_auth : bool
        Seal every bus message (HMAC-SHA256 with the swarm key on states and statuses, an Ed25519
        ground-station signature on commands, per-boot epoch, sequence, timestamp) and drop every
        incoming one that is forged, replayed or stale. On by default; off only to measure its cost.
    secrets : str
        Folder of the swarm's keys and certificates (``swarmctl secure init``), relative to the
        config file; empty = ``$SWARMCTL_HOME/swarms/<swarm>`` (``~/.swarmctl``), which ``fly``
        fills on first use.
    freshness_s : float
        A message whose sender timestamp differs from the receiver's wall clock by more is dropped
        as stale [s]; the swarm's clocks must agree to well within it.
    tls : bool
        The secure bus: connect over TLS with this member's client certificate and password; the
        broker (mosquitto) enforces the ACL (a drone publishes only its own topics, only the ground
        station publishes commands). Without a broker URL, ``fly`` starts such a mosquitto itself.
    """

    message_auth: bool = _f(True)
    secrets: str = _f("")
    freshness_s: float = _f(3.0, "s", 0.05, 3600.0)
    tls: bool = _f(False)


@dataclass(frozen=True)
class SwarmConfig:
    """A whole flight.

    Attributes
    ----------
    swarm : str
        Swarm id (MQTT topic prefix ``swarm/<swarm>/``).
    backend : {'mock', 'sitl', 'hardware'}
        What flies: swarmctl's mock PX4 (one per drone, started by ``fly``), PX4 SITL
        (``sitl`` section) or real vehicles (never armed without a confirmation).
    broker : str
        MQTT broker URL (``mqtt://host:port``); empty = the embedded broker (``swarmctl fly``
        starts it in a process of its own).
    loop_rate_hz : float
        Control loop rate of every agent [Hz] (50 default, up to 250).
    tick_on : {'clock', 'data'}
        What starts a control tick: 'clock', a fixed period of ``1 / loop_rate_hz``; 'data', the
        tick's input arriving -- the leader's (or a solo drone's) new velocity sample, a follower's
        new in-neighbour state -- at most every 0.75 periods, and a tick anyway when nothing came
        for 1.5 periods (then every period), so the failsafes run as often as with the clock.
    drones : list of DroneConfig
        The drones.
    edges : list of str
        Communication graph edges ``"from -> to"`` (from is an in-neighbour of to).
    control : ControlConfig
        Controller parameters.
    profile : ProfileConfig
        Reference profile.
    failsafe : FailsafeConfig
        Failsafe thresholds.
    network : NetworkConfig
        Re-attachment and leader succession when drones are lost in flight.
    mocap : MocapConfig
        Motion capture (off by default).
    sitl : SitlConfig
        PX4 SITL instances (``backend: sitl``).
    px4_params : dict of str to float
        PX4 parameters every vehicle must have: set at preflight while disarmed (``px4_param_policy:
        set``) or only checked (``verify``), read back and compared; the flight refuses to arm,
        naming the parameter, when one differs.
    px4_param_policy : {'set', 'verify'}
        Set the parameters, or only verify them (a lab that tunes its vehicles by hand).
    security : SecurityConfig
        Message authentication and the secure bus.
    ulog : UlogConfig
        Downloading each vehicle's PX4 flight log into the run folder after landing.
    path : str
        The file it was loaded from (not a YAML key).
    """

    swarm: str = _f()
    drones: list = _f()
    edges: list = _f()
    backend: Literal["mock", "sitl", "hardware"] = _f("mock")
    broker: str = _f("")
    loop_rate_hz: float = _f(50.0, "Hz", 1.0, 250.0)
    tick_on: Literal["clock", "data"] = _f("clock")
    control: ControlConfig = _f(ControlConfig())
    profile: ProfileConfig = _f(ProfileConfig())
    failsafe: FailsafeConfig = _f(FailsafeConfig())
    network: NetworkConfig = _f(NetworkConfig())
    mocap: MocapConfig = _f(MocapConfig())
    sitl: SitlConfig = _f(SitlConfig())
    px4_params: dict = _f({})
    px4_param_policy: Literal["set", "verify"] = _f("set")
    security: SecurityConfig = _f(SecurityConfig())
    ulog: UlogConfig = _f(UlogConfig())
    path: str = field(default="", metadata={"internal": True})

    @property
    def sim(self) -> bool:
        """swarmctl's mock PX4 flies (``backend: mock``)."""
        return self.backend == "mock"

    @property
    def edge_pairs(self) -> list[tuple[str, str]]:
        """Edges as (from, to) pairs."""
        return [parse_edge(e) for e in self.edges]

    def candidates(self, drone_id: str, graph=None) -> tuple[str, ...]:
        """The in-neighbours ``drone_id`` may follow, best first (its configured one alone when
        ``network.reattach`` is off; :meth:`swarmctl.graph.SwarmGraph.candidates`)."""
        return self.network.candidates(graph if graph is not None else SwarmGraph.from_config(self), drone_id)

    @property
    def starters(self) -> list[str]:
        """The drones of the common start: every drone but the late ones (``network.late``)."""
        return [d.id for d in self.drones if d.id not in self.network.late]

    def drone(self, drone_id: str) -> DroneConfig:
        """The drone with this id (KeyError naming the known ids otherwise)."""
        for d in self.drones:
            if d.id == drone_id:
                return d
        raise KeyError(f"no drone {drone_id!r} in {self.path or 'the config'}; known: "
                       f"{', '.join(d.id for d in self.drones)}")

    def px4_params_of(self, drone_id: str) -> dict:
        """The PX4 parameters ``drone_id``'s vehicle must have: the swarm's ``px4_params`` with the
        drone's own merged over them."""
        return {**self.px4_params, **(self.drone(drone_id).px4_params or {})}

    @property
    def leader(self) -> DroneConfig:
        """The leader drone."""
        return next(d for d in self.drones if d.role == "leader")

    def find_file(self, name: str, key: str, what: str = "file") -> Path:
        """The file a config key names: an absolute path as it is; a relative one next to the config
        first, then among the shipped models (:data:`SHIPPED_CONFIGS` ``/ name``, then
        :data:`SHIPPED_MODELS` ``/ name``), so a shipped config copied anywhere still finds its
        model and gains (``models/paper_vz_gains.yaml`` and ``paper_vz_gains.yaml`` both name the
        shipped gains).

        Raises
        ------
        ConfigError
            No candidate exists; the message names the key and every place looked at.
        """
        p = Path(name)
        base = Path(self.path).parent if self.path else Path.cwd()
        candidates = [p] if p.is_absolute() else [base / p, SHIPPED_CONFIGS / p, SHIPPED_MODELS / p]
        for c in candidates:
            if c.is_file():
                return c
        if p.is_absolute():
            why = f"{what} {name!r} not found"
        else:
            why = f"{what} {name!r} not found next to the config ({candidates[0]}) nor among the shipped models"
        raise ConfigError([(key, f"{why} (write it with `swarmctl tune`)")],
                          path=self.path or "<config>")

    def nominal_model(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(num, den)`` of the followers' nominal airframe (``control.dmrac.nominal_model``, else
        the paper's G_vz), F_z [N] -> v_z [m/s]; the DMRAC laws start at its matching gains.

        Raises
        ------
        ConfigError
            The model file is missing or malformed, a coefficient is not a finite number, or the
            model is not of second order (the companion form of ``x = [v_z, a_z]`` needs two poles).
        """
        spec = self.control.dmrac.nominal_model
        key = "control.dmrac.nominal_model"
        if not spec:
            return PAPER_VZ_NUM, PAPER_VZ_DEN
        if isinstance(spec, TransferFunction):
            name = "inline model"
            num, den = spec.num, spec.den
            for part, coeffs in (("num", num), ("den", den)):
                if not coeffs or not all(_is_number(c) and math.isfinite(c) for c in coeffs):
                    raise ConfigError([(f"{key}.{part}", f"expected a non-empty list of finite numbers (highest "
                                                         f"power first), got {_short(coeffs)}")], path=self.path)
        else:
            # imported here: a model file's tuning methods come from control.tuning, which pulls in
            # SciPy (~0.4 s) that a config naming no model file must not pay (a downward import)
            from swarmctl.model_file import ModelFileError, load_model

            name = spec
            try:
                model = load_model(self.find_file(spec, key, "model file"))
            except ModelFileError as err:
                raise ConfigError([(key, str(err))], path=self.path) from None
            num, den = model["num"], model["den"]
        if len(den) != 3 or len(num) > 2:
            raise ConfigError([(key, f"{name}: expected a second-order model (den has 3 coefficients), got "
                                     f"num {list(num)}, den {list(den)}")], path=self.path)
        return tuple(float(c) for c in num), tuple(float(c) for c in den)

    def leader_gains(self) -> PidGains:
        """The leader's PID gains, reading the gains file (:meth:`find_file`) if the config names one."""
        g = self.control.leader.gains
        if isinstance(g, PidGains):
            return g
        key = "control.leader.gains"
        return load_gains(self.find_file(g, key, "gains file"), key=key, config_path=self.path)


def resolved_config(cfg: SwarmConfig) -> dict:
    """``cfg`` as a plain mapping that loads to the same flight from any folder: every default
    explicit, the leader's gains and the followers' nominal model inlined (read from the files the
    config names), a relative ``security.secrets`` made absolute.

    Raises
    ------
    ConfigError
        A gains or model file the config names cannot be read.
    """
    raw = dataclasses.asdict(cfg)
    raw.pop("path")
    raw["control"]["leader"]["gains"] = dataclasses.asdict(cfg.leader_gains())
    if cfg.control.dmrac.nominal_model:
        num, den = cfg.nominal_model()
        raw["control"]["dmrac"]["nominal_model"] = {"num": list(num), "den": list(den)}
    secrets = cfg.security.secrets
    if secrets and not Path(secrets).expanduser().is_absolute():
        base = Path(cfg.path).parent if cfg.path else Path.cwd()
        raw["security"]["secrets"] = str((base / Path(secrets).expanduser()).resolve())
    return raw


def parse_edge(edge: str) -> tuple[str, str]:
    """``"a -> b"`` -> ``("a", "b")``; ValueError if malformed."""
    m = _EDGE_RE.match(edge) if isinstance(edge, str) else None
    if not m:
        raise ValueError(f"expected an edge 'from -> to', got {edge!r}")
    return m.group(1), m.group(2)


# --------------------------------------------------------------------------- loader

def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string",
            list: "a list"}.get(tp, str(tp))


@functools.cache
def _schema(cls) -> tuple[dict, tuple]:
    """Type hints and user-facing fields of a config dataclass (resolving the hints of a class is
    most of a load's time: 7,500 ``get_type_hints`` calls for the config tests' 385 loads)."""
    return typing.get_type_hints(cls), tuple(f for f in dataclasses.fields(cls) if not f.metadata.get("internal"))


class _Loader:
    def __init__(self) -> None:
        self.problems: list[tuple[str, str]] = []

    def fail(self, key: str, why: str) -> None:
        self.problems.append((key, why))

    def build(self, cls, data: Any, path: str):
        hints, fields = _schema(cls)
        if not isinstance(data, dict):
            self.fail(path or "(top level)", f"expected a mapping of keys, got {type(data).__name__}")
            return None
        names = [f.name for f in fields]
        for key in data:
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else f"; known keys: {', '.join(names)}"
                self.fail(_join(path, key), f"unknown key{hint}")
        kwargs = {}
        for f in fields:
            key = _join(path, f.name)
            if f.name not in data:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    self.fail(key, f"missing required key ({_type_name(hints[f.name])}{_unit(f)})")
                continue
            value = self.value(hints[f.name], data[f.name], key, f)
            if value is not _BAD:
                kwargs[f.name] = value
        try:
            return cls(**kwargs)
        except TypeError:  # a required field already reported missing
            return None

    def value(self, tp, raw, key, f):
        origin = typing.get_origin(tp)
        if origin is Literal:
            choices = typing.get_args(tp)
            if raw not in choices:
                self.fail(key, f"expected one of {', '.join(repr(c) for c in choices)}, got {raw!r}")
                return _BAD
            return raw
        if origin is typing.Union or type(tp).__name__ == "UnionType":
            args = typing.get_args(tp)
            if raw is None and type(None) in args:
                return None
            for a in args:
                if a is type(None):
                    continue
                if a is str and isinstance(raw, str):
                    return self.value(str, raw, key, f)
                if dataclasses.is_dataclass(a) and isinstance(raw, dict):
                    return self.build(a, raw, key)
                if a is list and isinstance(raw, list):
                    return raw
                if a in (float, int) and _is_number(raw):
                    return self.value(a, raw, key, f)
            self.fail(key, f"expected {_type_name(tp)}{_unit(f)}, got {raw!r}")
            return _BAD
        if dataclasses.is_dataclass(tp):
            built = self.build(tp, raw if raw is not None else {}, key)
            return built if built is not None else _BAD
        if tp is bool:
            if not isinstance(raw, bool):
                self.fail(key, f"expected true or false, got {raw!r}")
                return _BAD
            return raw
        if tp is str:
            if not isinstance(raw, str):
                self.fail(key, f"expected a string, got {raw!r}")
                return _BAD
            if _CONTROL_RE.search(raw):
                self.fail(key, f"expected a string without control characters (NUL, newline, ...), got {raw!r}")
                return _BAD
            return raw
        if tp in (int, float):
            if not _is_number(raw) or (tp is int and isinstance(raw, float) and not raw.is_integer()):
                self.fail(key, f"expected {_type_name(tp)}{_unit(f)}, got {_short(raw)}")
                return _BAD
            try:  # int(inf), float(10**400) overflow
                v = int(raw) if tp is int else float(raw)
            except (OverflowError, ValueError):
                self.fail(key, f"expected a finite number{_unit(f)}, got {_short(raw)}")
                return _BAD
            lo, hi, lo_open = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("lo_open")
            if v != v or v in (float("inf"), float("-inf")):
                self.fail(key, f"expected a finite number{_unit(f)}, got {raw!r}")
                return _BAD
            if lo is not None and (v < lo or (lo_open and v == lo)):
                self.fail(key, f"expected a number {'>' if lo_open else '>='} {lo:g}{_unit(f)}, got {_short(raw)}")
                return _BAD
            if hi is not None and v > hi:
                self.fail(key, f"expected a number <= {hi:g}{_unit(f)}, got {_short(raw)}")
                return _BAD
            if tp is int and not -(2**63) <= v < 2**63:
                self.fail(key, f"expected an integer that fits 64 bits, got {_short(raw)}")
                return _BAD
            return v
        if tp is list:
            if not isinstance(raw, list):
                self.fail(key, f"expected a list, got {raw!r}")
                return _BAD
            return raw
        if tp is dict:
            if not isinstance(raw, dict):
                self.fail(key, f"expected a mapping, got {raw!r}")
                return _BAD
            return raw
        raise TypeError(f"unsupported schema type {tp}")  # pragma: no cover - schema bug


_BAD = object()

#: Top-level keys of earlier versions, and what replaced them.
_RENAMED = {"sim": "replaced by 'backend: mock | sitl | hardware' (sim: true is backend: mock)"}
_PX4_PARAM_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


def _is_number(raw) -> bool:
    return isinstance(raw, (int, float)) and not isinstance(raw, bool)


def _short(raw) -> str:
    """``repr`` of a value cut to 60 characters (a 10**400 literal must not flood the error)."""
    text = repr(raw) if not isinstance(raw, int) or abs(raw) < 10**40 else f"an integer of {len(str(abs(raw)))} digits"
    return text if len(text) <= 60 else text[:57] + "..."


def _unit(f) -> str:
    unit = f.metadata.get("unit") if f is not None else ""
    return f" [{unit}]" if unit and unit != "1" else ""


def _join(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _matrix(loader: _Loader, raw, shape: tuple[int, ...], key: str):
    import numpy as np

    try:
        arr = np.array(raw, dtype=float)
    except (TypeError, ValueError, OverflowError):
        loader.fail(key, f"expected a numeric array of shape {shape}, got {_short(raw)}")
        return None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        loader.fail(key, f"expected a finite numeric array of shape {shape}, got {_short(raw)}")
        return None
    return arr


def _check_swarm(loader: _Loader, raw: dict, cfg_kwargs: dict) -> None:
    """Cross-field checks: drones, ids, ports, edges, the DMRAC matrices."""
    import numpy as np

    drones_raw = raw.get("drones")
    drones: list[DroneConfig] = []
    if isinstance(drones_raw, list):
        if not drones_raw:
            loader.fail("drones", "expected at least one drone")
        for i, d in enumerate(drones_raw):
            built = loader.build(DroneConfig, d, f"drones[{i}]")
            if built is not None:
                drones.append(built)
    elif "drones" in raw:
        loader.fail("drones", f"expected a list of drones, got {drones_raw!r}")
    seen: dict[str, dict] = {"id": {}, "system_id": {}, "url": {}, "udp_port": {}}
    for i, d in enumerate(drones):
        if not _ID_RE.match(d.id):
            loader.fail(f"drones[{i}].id", f"expected 1-32 characters of [A-Za-z0-9_-], got {d.id!r}")
        if not _MAVSDK_URL_RE.match(d.url):
            loader.fail(f"drones[{i}].url", f"expected a MAVSDK URL such as udpin://0.0.0.0:14541, got {d.url!r}")
        elif d.url.startswith("udpin://:"):
            loader.fail(f"drones[{i}].url", f"MAVSDK 4 rejects {d.url!r}: write udpin://0.0.0.0:PORT")
        elif (m := _PORT_URL_RE.match(d.url)) and not 1 <= int(m.group(1)) <= 65535:
            loader.fail(f"drones[{i}].url", f"expected a port in 1..65535, got {m.group(1)} in {d.url!r}")
        for attr in seen:
            v = getattr(d, attr)
            if v is None:
                continue
            if v in seen[attr]:
                loader.fail(f"drones[{i}].{'url' if attr == 'udp_port' else attr}",
                            f"duplicate {attr.replace('_', ' ')} {v!r} (also drones[{seen[attr][v]}])")
            else:
                seen[attr][v] = i
    cfg_kwargs["drones"] = drones

    edges_raw = raw.get("edges")
    if isinstance(edges_raw, list):
        for i, e in enumerate(edges_raw):
            try:
                parse_edge(e)
            except ValueError as err:
                loader.fail(f"edges[{i}]", str(err))
    elif "edges" in raw:
        loader.fail("edges", f"expected a list of 'from -> to' strings, got {edges_raw!r}")

    control = cfg_kwargs.get("control")
    if isinstance(control, ControlConfig):
        dm = control.dmrac
        a_m = _matrix(loader, dm.a_m, (2, 2), "control.dmrac.a_m")
        _matrix(loader, dm.b_m, (2,), "control.dmrac.b_m")
        q = _matrix(loader, dm.q, (2, 2), "control.dmrac.q")
        if a_m is not None and np.any(np.linalg.eigvals(a_m).real >= 0):
            loader.fail("control.dmrac.a_m", f"expected a Hurwitz matrix (eigenvalues {np.linalg.eigvals(a_m)})")
        if q is not None and (not np.allclose(q, q.T) or np.any(np.linalg.eigvalsh(q) <= 0)):
            loader.fail("control.dmrac.q", "expected a symmetric positive definite matrix")
        if control.thrust.thrust_min >= control.thrust.thrust_max:
            loader.fail("control.thrust.thrust_min", "expected thrust_min < thrust_max")
    failsafe = cfg_kwargs.get("failsafe")
    if isinstance(failsafe, FailsafeConfig) and failsafe.neighbour_stale_s >= failsafe.neighbour_lost_s:
        loader.fail("failsafe.neighbour_stale_s",
                    f"expected less than failsafe.neighbour_lost_s ({failsafe.neighbour_lost_s:g} s), "
                    f"got {failsafe.neighbour_stale_s:g} s")
    broker = cfg_kwargs.get("broker")
    security = cfg_kwargs.get("security", SecurityConfig())
    if isinstance(broker, str) and broker:
        try:
            address = parse_broker_url(broker)
        except ValueError as err:
            loader.fail("broker", f"expected mqtt://host:port or mqtts://host:port, got {redact_url(broker)!r} "
                        f"({str(err).rpartition(': ')[2]})")
        else:
            if isinstance(security, SecurityConfig) and security.tls and not address.tls:
                loader.fail("broker", f"security.tls is true: expected an mqtts:// URL, got {redact_url(broker)!r}")
    profile = cfg_kwargs.get("profile")
    if isinstance(failsafe, FailsafeConfig) and isinstance(profile, ProfileConfig) and not (
            failsafe.min_altitude_m < profile.start_altitude_m < failsafe.max_altitude_m):
        loader.fail("profile.start_altitude_m",
                    f"expected between failsafe.min_altitude_m ({failsafe.min_altitude_m:g}) and "
                    f"failsafe.max_altitude_m ({failsafe.max_altitude_m:g}), got {profile.start_altitude_m:g}")

    mocap = cfg_kwargs.get("mocap")
    if isinstance(mocap, MocapConfig):
        _check_mocap(loader, mocap, drones)
    for i, d in enumerate(drones):
        if d.hold_ned_m is not None and not (len(d.hold_ned_m) == 2 and all(
                _is_number(v) and math.isfinite(v) for v in d.hold_ned_m)):
            loader.fail(f"drones[{i}].hold_ned_m", f"expected [north, east] in metres or null, got {d.hold_ned_m!r}")
    if cfg_kwargs.get("backend") == "sitl":
        _check_sitl(loader, drones)
    if cfg_kwargs.get("backend", "mock") == "mock":  # the mock vehicle speaks MAVLink over UDP only
        for i, d in enumerate(drones):
            if _MAVSDK_URL_RE.match(d.url) and not d.url.startswith(("udpin://", "udpout://")):
                loader.fail(f"drones[{i}].url", f"backend mock: the mock vehicle needs a udpin:// or udpout:// URL, "
                            f"got {d.url!r} (a serial or TCP link is for backend: hardware)")
    params = [("px4_params", cfg_kwargs.get("px4_params") or {})]
    params += [(f"drones[{i}].px4_params", d.px4_params or {}) for i, d in enumerate(drones)]
    for key, table in params:
        for name, value in table.items():
            if not isinstance(name, str) or not _PX4_PARAM_RE.match(name):
                loader.fail(f"{key}.{name}", "expected a PX4 parameter name (A-Z, 0-9, _; at most 16 characters)")
            elif not (_is_number(value) and math.isfinite(value)):
                loader.fail(f"{key}.{name}", f"expected a finite number, got {value!r}")


def _check_sitl(loader: _Loader, drones: list[DroneConfig]) -> None:
    """Each drone is SITL instance ``system_id - 1``, which sends to UDP 14540 + instance."""
    for i, d in enumerate(drones):
        instance = d.system_id - 1
        if instance > 9:
            loader.fail(f"drones[{i}].system_id", f"PX4 SITL numbers instances 0..9 (system ids 1..10), "
                        f"got {d.system_id}")
        elif d.udp_port != 14540 + instance:
            loader.fail(f"drones[{i}].url", f"SITL instance {instance} (system_id {d.system_id}) sends to UDP "
                        f"{14540 + instance}: expected udpin://0.0.0.0:{14540 + instance}, got {d.url!r}")


def _check_mocap(loader: _Loader, mocap: MocapConfig, drones: list[DroneConfig]) -> None:
    """Cross-field checks of the ``mocap`` section against the drones."""
    import ipaddress

    if mocap.dropout_warn_s >= mocap.dropout_land_s:
        loader.fail("mocap.dropout_warn_s", f"expected less than mocap.dropout_land_s ({mocap.dropout_land_s:g} s), "
                    f"got {mocap.dropout_warn_s:g} s")
    try:
        group_ok = ipaddress.IPv4Address(mocap.multicast_group).is_multicast
    except ValueError:
        group_ok = False
    if not group_ok:
        loader.fail("mocap.multicast_group",
                    f"expected an IPv4 multicast address (224.0.0.0-239.255.255.255), got {mocap.multicast_group!r}")
    if mocap.source == "natnet" and not mocap.server.strip():
        loader.fail("mocap.server", "expected the address of the Motive host (mocap.source is natnet)")
    bodies: dict[str, int] = {}
    for i, d in enumerate(drones):
        if d.rigid_body in bodies and mocap.source != "none":
            loader.fail(f"drones[{i}].mocap_body",
                        f"duplicate rigid body {d.rigid_body!r} (also drones[{bodies[d.rigid_body]}])")
        else:
            bodies.setdefault(d.rigid_body, i)
    for i, spec in enumerate(mocap.emulator.dropouts):
        key = f"mocap.emulator.dropouts[{i}]"
        try:
            dropout = Dropout.parse(spec)
        except ValueError as err:
            loader.fail(key, str(err))
            continue
        if dropout.body is not None and dropout.body not in bodies:
            loader.fail(key, f"no drone has rigid body {dropout.body!r} (rigid bodies: {', '.join(bodies)})")


def resolve_config_path(name: str | Path) -> Path:
    """A config path as given, or a bare name looked up among the shipped configs.

    ``three_chain.yaml`` (or ``three_chain``) that is not a file in the current folder is found in
    :data:`SHIPPED_CONFIGS`, inside the installed package.
    """
    return _resolve_shipped(name, SHIPPED_CONFIGS, "shipped configs")


def resolve_model_path(name: str | Path) -> Path:
    """A model or gains path as given, or a bare name (``paper_vz.yaml``, ``paper_vz``) looked up
    among the shipped models (:data:`SHIPPED_MODELS`)."""
    return _resolve_shipped(name, SHIPPED_MODELS, "shipped models")


def _resolve_shipped(name: str | Path, folder: Path, what: str) -> Path:
    if "\x00" in str(name):
        raise ConfigError([("", "expected a file name, got one with a NUL byte")], path=repr(str(name)))
    p = Path(name)
    if p.exists():
        return p
    if p.parent == Path("."):
        for candidate in (folder / p.name, folder / f"{p.name}.yaml"):
            if candidate.exists():
                return candidate
    shipped = ", ".join(sorted(x.name for x in folder.glob("*.yaml"))) if folder.exists() else ""
    raise ConfigError([("", f"no such file ({what}: {shipped})")], path=name)


def load_swarm(path: str | Path, check_graph: bool = True) -> SwarmConfig:
    """Load and validate a swarm config.

    Parameters
    ----------
    path : str or Path
        YAML file, or the bare name of a shipped config.
    check_graph : bool
        Also check the communication graph (paper Assumption 1).

    Raises
    ------
    ConfigError
        Every problem found, each naming the file, the key path and what was expected.
    """
    p = resolve_config_path(path)
    raw = read_yaml(p)
    try:
        return _validate(raw, p, check_graph)
    except ConfigError:
        raise
    except (ArithmeticError, LookupError, TypeError, ValueError, RecursionError, OSError) as err:
        # a validator that still raises must not become a traceback; the message says it is ours
        raise ConfigError([("", f"could not validate this file (internal error {type(err).__name__}: {err}); "
                                "please report it")], path=p) from None


def read_yaml(p: Path, key: str = "") -> Any:
    """Parse a YAML file strictly; every problem is a :class:`ConfigError` naming the file.

    The file must be UTF-8 text; duplicate mapping keys, nesting deeper than Python's recursion
    limit and more than :data:`MAX_YAML_VALUES` values (aliases expanded) are refused.
    """
    try:
        data = Path(p).read_bytes()
    except OSError as err:
        raise ConfigError([(key, f"cannot read: {err.strerror}")], path=p) from None
    except ValueError as err:  # NUL byte in the path
        raise ConfigError([(key, f"cannot read: {err}")], path=repr(str(p))) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        why = f"not UTF-8 text (byte {err.start} is {data[err.start]:#04x}); save the file as UTF-8"
        raise ConfigError([(key, why)], path=p) from None
    try:
        if _nesting(text) > MAX_YAML_DEPTH:  # before composing: libyaml's composer recurses in C
            raise ConfigError([(key, f"invalid YAML: nested deeper than {MAX_YAML_DEPTH} levels")], path=p)
        raw = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else key
        raise ConfigError([(where, f"invalid YAML: {getattr(err, 'problem', None) or err}")], path=p) from None
    except RecursionError:
        raise ConfigError([(key, "invalid YAML: nested too deeply")], path=p) from None
    if _count_values(raw, MAX_YAML_VALUES) > MAX_YAML_VALUES:
        raise ConfigError([(key, f"more than {MAX_YAML_VALUES} values (YAML aliases expanded): not a swarmctl file")],
                          path=p)
    return raw


def _nesting(text: str) -> int:
    """Deepest mapping/list nesting of a YAML text, from the parser's event stream (no recursion)."""
    depth = deepest = 0
    for event in yaml.parse(text, Loader=_YAML_BASE):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            deepest = max(deepest, depth)
            if deepest > MAX_YAML_DEPTH:
                break
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1
    return deepest


class _StrictLoader(_YAML_BASE):  # type: ignore[misc,valid-type]  # the C loader when PyYAML has it
    """PyYAML's safe loader that refuses a key repeated in one mapping (YAML 1.2 requires unique keys)."""

    def construct_mapping(self, node, deep=False):
        seen: dict[object, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(None, None, f"unhashable key {key!r}",
                                                        key_node.start_mark) from None
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {seen[key] + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _StrictLoader.construct_mapping)


def _count_values(raw: Any, limit: int) -> int:
    """Number of values in a parsed YAML document, counting stops just past ``limit`` (iterative)."""
    count, stack = 0, [raw]
    while stack and count <= limit:
        v = stack.pop()
        count += 1
        if isinstance(v, dict):
            stack.extend(v.keys())
            stack.extend(v.values())
        elif isinstance(v, list):
            stack.extend(v)
    return count


def _validate(raw: Any, p: Path, check_graph: bool) -> SwarmConfig:
    """The parsed document -> a checked :class:`SwarmConfig` (the body of :func:`load_swarm`)."""
    loader = _Loader()
    if not isinstance(raw, dict):
        raise ConfigError([("(top level)", "expected a mapping with swarm, drones, edges, ...")], path=p)
    fields = {f.name: f for f in dataclasses.fields(SwarmConfig)}
    hints = typing.get_type_hints(SwarmConfig)
    kwargs: dict[str, Any] = {}
    for key in raw:
        if key in _RENAMED:
            loader.fail(str(key), _RENAMED[key])
        elif key not in fields or fields[key].metadata.get("internal"):
            names = [n for n, f in fields.items() if not f.metadata.get("internal")]
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f"; known keys: {', '.join(names)}"
            loader.fail(str(key), f"unknown key{hint}")
    for name, f in fields.items():
        if f.metadata.get("internal") or name in ("drones", "edges"):
            continue
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                loader.fail(name, f"missing required key ({_type_name(hints[name])})")
            continue
        v = loader.value(hints[name], raw[name], name, f)
        if v is not _BAD:
            kwargs[name] = v
    for name in ("drones", "edges"):
        if name not in raw:
            loader.fail(name, "missing required key (a list)")
    _check_swarm(loader, raw, kwargs)
    if isinstance(kwargs.get("swarm"), str) and not _ID_RE.match(kwargs["swarm"]):
        loader.fail("swarm", f"expected 1-32 characters of [A-Za-z0-9_-], got {kwargs['swarm']!r}")
    if loader.problems:
        raise ConfigError(loader.problems, path=p)
    cfg = SwarmConfig(**kwargs, edges=list(raw["edges"]), path=str(p))
    if isinstance(cfg.control.leader.gains, str):
        cfg.leader_gains()  # fail now, naming the key, if the gains file is missing or bad
    cfg.nominal_model()  # likewise for the followers' nominal model
    _check_start_inside_projection(cfg)
    if check_graph:
        graph = SwarmGraph.from_config(cfg)
        problems = graph.problems()
        net = cfg.network
        problems = problems or graph.network_problems(net.fallbacks, net.successor, net.late)
        if problems:
            raise ConfigError(problems, path=p)
    return cfg


def _check_start_inside_projection(cfg: SwarmConfig) -> None:
    """``theta0: zeros`` with ``drift_guard: projection``: every follower law's start must lie inside
    the projection's ellipsoid about the nominal matching gains, or the projection would cut the
    learning short at once (:func:`swarmctl.control.followers.make_follower_law` refuses it too)."""
    dm = cfg.control.dmrac
    if dm.theta0 != "zeros" or dm.drift_guard != "projection":
        return
    # imported here, not at the top: the laws pull in SciPy (~1.3 s), which `swarmctl --help` and
    # every command that loads a config without this combination must not pay (a downward import)
    from swarmctl.control.followers import adaptive_config, make_follower_law

    roles = {d.id: d.role for d in cfg.drones}
    kinds = {"eq6a" if roles.get(parse_edge(e)[0]) == "leader" else "eq10" for e in cfg.edges}
    unguarded = dataclasses.replace(adaptive_config(cfg, dm.u_min_n, dm.u_max_n), guard="none")
    nominal = nominal_companion_model(*cfg.nominal_model())
    far = {k: make_follower_law(k, unguarded, dm.u_min_n, dm.u_max_n, nominal=nominal,
                                theta0="zeros").prior_distance() for k in kinds}
    kind = max(far, key=lambda k: far[k], default=None)
    if kind is not None and far[kind] > dm.theta_max:
        raise ConfigError([("control.dmrac.theta_max", (
            f"with theta0: zeros, the {kind} followers start {far[kind]:.4g} from the nominal matching gains in "
            f"the projection's metric (Gamma^-1), outside theta_max = {dm.theta_max:g}, where the projection "
            f"would cut their learning short: raise theta_max above {far[kind]:.4g}, or gamma"))], path=cfg.path)


def load_gains(path: Path, key: str = "gains", config_path: str | None = None) -> PidGains:
    """Read a gains YAML written by ``swarmctl tune`` (keys kp, ki, kd, tau_f_s; others ignored)."""
    where = config_path or str(path)
    if not Path(path).is_file():
        raise ConfigError([(key, f"gains file {str(path)!r} not found (write it with `swarmctl tune`)")],
                          path=where) from None
    try:
        raw = read_yaml(Path(path))
    except ConfigError as err:
        raise ConfigError([(key, f"gains file {str(path)!r}: {err}")], path=where) from None
    if not isinstance(raw, dict):
        raise ConfigError([(key, f"gains file {str(path)!r}: expected a mapping")], path=where)
    loader = _Loader()
    subset = {k: raw[k] for k in ("kp", "ki", "kd", "tau_f_s") if k in raw}
    gains = loader.build(PidGains, subset, f"{key} ({path})")
    if loader.problems:
        raise ConfigError(loader.problems, path=where)
    return gains
