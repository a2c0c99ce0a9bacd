"""Fast simulator: a whole drone graph with its controllers, in simulated time.

No network, no sleeping, no MAVLink: every tick each drone (in topological order of the
communication graph) reads its ``v_z`` through its vehicle's estimator model
(:class:`swarmctl.sim.truth.VzSensor`), runs the controller objects the real agents run
(:class:`VerticalStateEstimator`, the :class:`AltitudeCascade` with its v_z :class:`PID`, the
DMRAC laws built and started by :mod:`swarmctl.control.followers`, :class:`ThrustMap`),
publishes ``(x, u, r, in_profile)`` to its out-neighbours, and its plant -- the airframe under
its :class:`swarmctl.sim.truth.Truth` -- advances one loop period under the normalized thrust.
A message published at tick ``k`` is read by the neighbour at tick ``k + delay_ticks``
(``delay_ticks = 0``: same tick, the neighbour runs later in topological order).

Nothing the agent cannot know is given to the controllers: the thrust map is built, like the
agent's, from the nominal mass and the ``MPC_THR_HOVER`` the vehicle reports (never its true
maximum thrust or its payload), its voltage compensation is referred to the voltage measured at
the start, and the hover force is found by the PID in a hover phase before the profile, as in
flight (climb/ready -> profile). The profile then starts as in the agents: the leader (or a solo
drone) at ``hover_s``, each follower when the message it reads says its in-neighbour is in the
profile, with the bumpless switch of :func:`swarmctl.control.followers.start_follower_law`.

Units: SI, NED (``z`` and ``v_z`` positive down; ``u`` is ``dF_z`` [N], deviation from the
nominal hover force).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from swarmctl.control.dmrac import AdaptiveConfig, ReferenceModel
from swarmctl.control.estimator import VerticalStateEstimator
from swarmctl.control.followers import make_follower_law, start_follower_law
from swarmctl.control.pid import PID, AltitudeCascade, PIDGains
from swarmctl.control.thrust import ThrustMap
from swarmctl.graph import SwarmGraph
from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import Plant, PlantParams
from swarmctl.sim.truth import Truth, VzSensor

__all__ = [
    "ControllerParams",
    "EnduranceEnd",
    "SimDrone",
    "SimResult",
    "simulate",
]


@dataclass(frozen=True)
class SimDrone:
    """One drone of the simulated swarm.

    Attributes
    ----------
    id : str
        Unique name.
    role : {'leader', 'follower'}
        Exactly one leader.
    neighbour_id : str or None
        The in-neighbour it hears (None for the leader).
    plant_params : PlantParams
        The airframe: mass, payload, parameter spread (the identified model by default).
    truth : Truth
        How the vehicle differs from the nominal model (delay, lag, sensor, reported hover...).
    seed : int
        Seed of its sensor noise.
    solo_law : {None, 'pid', 'mrac'}
        For the leader only: ``'mrac'`` flies eq. 6a against an on-board reference model instead of
        the PID (the paper's Experiments 1 and 4); None or ``'pid'``: the PID.
    """

    id: str
    role: str
    neighbour_id: str | None = None
    plant_params: PlantParams = field(default_factory=PlantParams)
    truth: Truth = field(default_factory=Truth)
    seed: int = 0
    solo_law: str | None = None


@dataclass(frozen=True)
class ControllerParams:
    """Controller settings shared by the swarm (what the agents take from the config).

    Attributes
    ----------
    pid : PIDGains
        v_z PID (from :func:`swarmctl.control.tuning.design_pid`) of the leader and of every
        drone's hover.
    adaptive : AdaptiveConfig
        Followers' DMRAC configuration; its saturation is intersected with the thrust map's.
    estimator_cutoff_hz : float
        Cutoff of the ``a_z`` filtered derivative [Hz].
    theta0 : {'nominal', 'zeros'}
        Followers' initial parameters: matching gains of the nominal model, or zeros.
    nominal : (ndarray, ndarray) or None
        Companion form ``(A, B)`` of the followers' nominal airframe (the config's
        ``control.dmrac.nominal_model``); None: the paper's identified model.
    thrust_min, thrust_max : float
        Normalized thrust limits; the controllers' ``dF_z`` limits follow from them.
    mass_nominal_kg : float
        Mass the thrust map assumes [kg] (the identified model's).
    voltage_compensation : bool
        Scale the thrust by ``(V_0 / V)^2``, ``V_0`` the voltage measured at the start.
    altitude_kp_1ps : float
        Altitude P gain of the hover phase [1/s].
    vz_limit_mps : float
        Largest |v_z| the altitude loop asks for [m/s].
    """

    pid: PIDGains
    adaptive: AdaptiveConfig
    estimator_cutoff_hz: float = 5.0
    theta0: str = "nominal"
    nominal: tuple | None = None
    thrust_min: float = 0.05
    thrust_max: float = 0.95
    mass_nominal_kg: float = 0.4614
    voltage_compensation: bool = True
    altitude_kp_1ps: float = 1.5
    vz_limit_mps: float = 1.0


@dataclass(frozen=True)
class EnduranceEnd:
    """When a solo drone's endurance flight ends (paper Experiment 4): the criteria of
    :class:`swarmctl.agent.EnduranceLimits` (``swarmctl endurance``), without importing the agent.

    Attributes
    ----------
    critical_remaining : float
        Battery charge fraction at or below which the flight ends (PX4 BAT_CRIT_THR) [1].
    tracking_error_mps : float
        Tracking fails when |v_z - v_z of the on-board reference model| stays above this [m/s] ...
    tracking_time_s : float
        ... for this long [s].
    """

    critical_remaining: float = 0.07
    tracking_error_mps: float = 0.3
    tracking_time_s: float = 3.0


@dataclass(frozen=True)
class SimResult:
    """Time series of one simulation (drone axis first, then time).

    Attributes
    ----------
    ids : tuple of str
        Drone ids, order of the first axis.
    t : ndarray, shape (N,)
        Time of each tick since the start of the hover phase [s].
    r : ndarray, shape (N,)
        Reference [m/s] (0 during the hover phase).
    z, vz, az : ndarray, shape (D, N)
        True position z [m] (NED, negative above ground) and velocity [m/s], estimated
        acceleration [m/s^2].
    vz_measured : ndarray, shape (D, N)
        ``v_z`` the controllers saw (estimator lag and noise) [m/s].
    u : ndarray, shape (D, N)
        Controller output ``dF_z`` [N].
    thrust_norm : ndarray, shape (D, N)
        Normalized thrust sent to the plant.
    in_profile : ndarray of bool, shape (D, N)
        The drone flies the profile (its law); False while hovering and after it ended.
    xm_vz : ndarray, shape (D, N)
        ``v_z`` of the on-board reference model of a solo drone [m/s] (nan for the others).
    gain_norm : ndarray, shape (D, N)
        Norm of the adaptive parameters (0 for a PID).
    gains : dict of str to ndarray, shape (N, k)
        Adaptive parameter histories of the drones flying a DMRAC law.
    sync_error_neighbour, sync_error_leader : ndarray, shape (D, N)
        ``v_z`` minus the in-neighbour's / the leader's ``v_z`` at the same tick [m/s].
    battery_v, battery_current_a, battery_remaining : ndarray, shape (D, N)
        Terminal voltage [V], current [A], remaining charge [1]; nan without a battery.
    ended : dict of str to tuple (float, str)
        Drones whose endurance flight ended: time [s] and why.
    rejected : dict of str to int
        Rejected-input counts per drone.
    profile_start_s : float
        Time the leader started the profile [s] (the hover phase's length).
    """

    ids: tuple[str, ...]
    t: np.ndarray
    r: np.ndarray
    z: np.ndarray
    vz: np.ndarray
    az: np.ndarray
    vz_measured: np.ndarray
    u: np.ndarray
    thrust_norm: np.ndarray
    in_profile: np.ndarray
    xm_vz: np.ndarray
    gain_norm: np.ndarray
    gains: dict
    sync_error_neighbour: np.ndarray
    sync_error_leader: np.ndarray
    battery_v: np.ndarray
    battery_current_a: np.ndarray
    battery_remaining: np.ndarray
    ended: dict
    rejected: dict
    profile_start_s: float

    def index(self, drone_id: str) -> int:
        """Row of ``drone_id`` in the (D, N) arrays."""
        return self.ids.index(drone_id)


def _topological(drones: list[SimDrone]) -> tuple[list[SimDrone], SwarmGraph]:
    """Drones ordered so every in-neighbour comes first, and their graph (checked by :mod:`swarmctl.graph`)."""
    by_id = {d.id: d for d in drones}
    if len(by_id) != len(drones):
        raise ValueError("drone ids must be unique")
    for d in drones:
        if d.role not in ("leader", "follower"):
            raise ValueError(f"drone {d.id!r}: role must be 'leader' or 'follower'")
        if d.solo_law not in (None, "pid", "mrac") or (d.solo_law and d.role != "leader"):
            raise ValueError(f"drone {d.id!r}: solo_law must be None, 'pid' or 'mrac', and only for the leader")
    graph = SwarmGraph({d.id: d.role for d in drones},
                       tuple((d.neighbour_id, d.id) for d in drones if d.role == "follower"))
    problems = graph.problems()
    if problems:
        raise ValueError("; ".join(f"{key}: {why}" for key, why in problems))
    return [by_id[n] for n in graph.topological_order()], graph


class _Agent:
    """Controller side of one drone (what a real agent holds), its vehicle's sensor, and its plant."""

    def __init__(self, drone: SimDrone, kind: str, ctrl: ControllerParams, altitude_m: float,
                 battery: BatteryParams | None, substep_s: float) -> None:
        self.drone = drone
        self.kind = kind
        self.battery = Battery(battery) if battery is not None else None
        self.plant = Plant.hovering(drone.truth.apply(drone.plant_params), altitude_m, battery=self.battery,
                                    max_substep_s=substep_s)
        self.sensor = VzSensor(drone.truth.vz_lag_s, drone.truth.vz_noise_mps, seed=drone.seed)
        # what the agent measures before arming: the pack at rest (avionics load only)
        v0 = (self.battery.open_circuit_voltage_v() - battery.avionics_current_a * battery.internal_resistance_ohm
              if self.battery is not None else None)
        self.thrust_map = ThrustMap(ctrl.mass_nominal_kg, drone.truth.mpc_thr_hover, ctrl.thrust_min,
                                    ctrl.thrust_max, v_full_v=v0 if ctrl.voltage_compensation else None)
        self.estimator = VerticalStateEstimator(cutoff_hz=ctrl.estimator_cutoff_hz)
        self.estimator.reset(0.0, 0.0)
        u_lo, u_hi = self.thrust_map.dfz_limits(v0)
        self.cascade = AltitudeCascade(PID(ctrl.pid, u_min=u_lo, u_max=u_hi), kz_per_s=ctrl.altitude_kp_1ps,
                                       vz_limit_mps=ctrl.vz_limit_mps)
        self.law = (make_follower_law(kind, ctrl.adaptive, u_lo, u_hi, nominal=ctrl.nominal, theta0=ctrl.theta0)
                    if kind != "pid" else None)
        self.ref_model: ReferenceModel | None = ctrl.adaptive.reference_model if drone.neighbour_id is None else None
        self.x_m = np.zeros(2)
        self.z_hold_m = -abs(altitude_m)
        self.in_profile = False
        self.ended: tuple[float, str] | None = None
        self.u = 0.0
        self.u_hover = 0.0  # the last hover-phase control [N] (what the agent broadcasts in 'ready')
        self._track_bad_since: float | None = None

    def tick(self, r_profile: float | None, msg, nb_hover_u: float, dt_s: float):
        """One control tick; ``r_profile`` is the leader's reference (None while it hovers).

        Returns ``(x, vz_meas, r, thrust)``: the estimator's state, the measured ``v_z`` [m/s], the
        reference the drone flew [m/s] and the normalized thrust for the plant.
        """
        plant = self.plant
        vz_meas = self.sensor.measure(float(plant.velocity_ned_mps[2]), dt_s)
        x = self.estimator.update(vz_meas, dt_s)
        r = 0.0
        start = r_profile is not None if msg is None else msg[3]
        if start and not self.in_profile:
            self._start_profile(x, nb_hover_u)
        kind = self.kind
        if not self.in_profile:
            self.u = self.cascade.step_altitude(self.z_hold_m, float(plant.position_ned_m[2]), float(x[0]), dt_s)
            self.u_hover = self.u
        elif kind == "eq10":
            x_n, u_n, r, _ = msg
            self.u = self.law.step(x, x_n, u_n, dt_s)
        elif kind == "eq6a":
            x_n, _u_n, r, _ = msg
            self.u = self.law.step(x, x_n, r, dt_s)
        else:
            r = r_profile
            self.x_m = self.ref_model.step(self.x_m, r, dt_s)
            if kind == "pid":
                self.u = self.cascade.step_velocity(r, float(x[0]), dt_s)
            else:  # 'mrac'
                self.u = self.law.step(x, self.x_m, r, dt_s)
        battery = self.battery
        thrust = self.thrust_map.to_thrust_norm(self.u, battery.voltage_v if battery is not None else None)
        return x, vz_meas, r, thrust

    def _start_profile(self, x, nb_hover_u: float) -> None:
        self.in_profile = True
        self.x_m = x.copy()
        if self.law is not None:
            start_follower_law(self.law, self.u, x, nb_hover_u)

    def check_end(self, t: float, x, end: EnduranceEnd) -> None:
        """Endurance: battery critical or tracking lost (against the on-board reference model)."""
        b = self.battery
        if b is not None and b.remaining <= end.critical_remaining:
            self.ended = (t, f"critical battery: {b.remaining:.1%} at {b.voltage_v:.2f} V")
        elif abs(x[0] - self.x_m[0]) > end.tracking_error_mps:
            self._track_bad_since = t if self._track_bad_since is None else self._track_bad_since
            if t - self._track_bad_since > end.tracking_time_s:
                self.ended = (t, f"tracking failed: |v_z error| > {end.tracking_error_mps:g} m/s for "
                                 f"{end.tracking_time_s:g} s")
        else:
            self._track_bad_since = None


def simulate(drones: list[SimDrone], controller: ControllerParams, reference,
             loop_rate_hz: float = 50.0, duration_s: float = 60.0, delay_ticks: int = 0,
             delay_s: float | None = None, altitude_m: float = 10.0,
             battery: BatteryParams | None = None, plant_substep_s: float = 0.01,
             hover_s: float = 0.0, endurance: EnduranceEnd | None = None) -> SimResult:
    """Simulate the swarm.

    Parameters
    ----------
    drones : list of SimDrone
        One leader, followers forming a tree rooted at it.
    controller : ControllerParams
        Controller settings.
    reference : object with ``value(t_s) -> float``
        ``v_z`` reference [m/s] of the leader's profile, ``t_s`` from the profile start
        (see :mod:`swarmctl.control.reference`).
    loop_rate_hz : float
        Control (and message) rate [Hz].
    duration_s : float
        Profile length [s] (simulated time after the hover phase; with ``endurance`` the cap).
    delay_ticks : int
        Communication delay in loop periods.
    delay_s : float, optional
        Communication delay [s]; rounded to whole ticks (overrides ``delay_ticks``).
    altitude_m : float
        Hover altitude above ground [m] at the start (no takeoff).
    battery : BatteryParams, optional
        Every drone's pack (full at the start); None = an ideal supply.
    plant_substep_s : float
        Longest integration step of the plant [s] (0.01 s = two substeps per 50 Hz tick).
    hover_s : float
        Hover phase before the profile [s]: every drone holds its altitude with the cascade and
        its PID finds the hover force (0: the profile starts at once, from nominal hover ``u = 0``).
    endurance : EnduranceEnd, optional
        End each solo drone's flight at critical battery or lost tracking (the simulation stops
        when every drone has ended, or after ``duration_s`` of profile).

    Returns
    -------
    SimResult
    """
    if not (loop_rate_hz > 0 and duration_s > 0 and hover_s >= 0):
        raise ValueError("loop_rate_hz and duration_s must be > 0, hover_s >= 0")
    dt = 1.0 / loop_rate_hz
    if delay_s is not None:
        delay_ticks = round(delay_s / dt)
    if delay_ticks < 0:
        raise ValueError("delay must be >= 0")
    order, graph = _topological(list(drones))
    leader = next(d for d in order if d.role == "leader")
    kinds = {d.id: (d.solo_law or "pid") if d.role == "leader" else graph.law(d.id) for d in order}
    ids = tuple(d.id for d in drones)
    row = {d: i for i, d in enumerate(ids)}
    agents = {d.id: _Agent(d, kinds[d.id], controller, altitude_m, battery, plant_substep_s) for d in order}
    n_hover = round(hover_s * loop_rate_hz)
    n = n_hover + round(duration_s * loop_rate_hz)
    nd = len(ids)
    t = np.arange(n) * dt
    names = ("z", "vz", "az", "vz_measured", "u", "thrust_norm", "gain_norm", "xm_vz", "battery_v",
             "battery_current_a", "battery_remaining")
    out = {k: np.full((nd, n), np.nan) for k in names}
    out["gain_norm"][:] = 0.0
    in_profile = np.zeros((nd, n), dtype=bool)
    gains = {d.id: np.zeros((n, len(agents[d.id].law.names))) for d in order if agents[d.id].law is not None}
    r_hist = np.zeros(n)
    zero_msg = (np.zeros(2), 0.0, 0.0, False)
    boxes = {d.id: deque([zero_msg] * (delay_ticks + 1), maxlen=delay_ticks + 1) for d in order}
    hover_u = {d.id: 0.0 for d in order}  # each drone's last control while it hovered, as received
    solo = [agents[d.id] for d in order if d.neighbour_id is None]
    # per drone, in topological order: its agent, its box and its in-neighbour's, and its rows of
    # the outputs (1-D views: one index per write in the loop)
    lanes = []
    for d in order:
        i = row[d.id]
        rows = tuple(out[k][i] for k in names if k != "gain_norm")  # the norms: after the loop
        lanes.append((agents[d.id], d.neighbour_id, boxes[d.id],
                      boxes[d.neighbour_id] if d.neighbour_id is not None else None, d.id == leader.id,
                      in_profile[i], gains.get(d.id), *rows))
    k_end = n
    for k, tk in enumerate(t.tolist()):
        r_prof = float(reference.value(tk - n_hover * dt)) if k >= n_hover else None
        for (ag, nb_id, box, nb_box, is_leader, prof_row, gain_rows, z_row, vz_row, az_row, vzm_row, u_row,
             thrust_row, xm_row, bv_row, bi_row, br_row) in lanes:
            plant = ag.plant
            if ag.ended is not None:
                plant.step(dt, 0.0, armed=False)
                continue
            z_row[k] = plant.position_ned_m[2]
            vz_row[k] = plant.velocity_ned_mps[2]
            msg = nb_box[0] if nb_box is not None else None
            if msg is not None and not msg[3]:
                hover_u[nb_id] = msg[1]
            x, vz_meas, r, thrust = ag.tick(r_prof, msg, hover_u.get(nb_id, 0.0), dt)
            u = ag.u
            box.append((x, u, r, ag.in_profile))
            az_row[k] = x[1]
            vzm_row[k] = vz_meas
            u_row[k] = u
            thrust_row[k] = thrust
            if ag.in_profile:
                prof_row[k] = True
                if ag.ref_model is not None:
                    xm_row[k] = ag.x_m[0]
            if is_leader:
                r_hist[k] = r
            law = ag.law
            if law is not None:
                gain_rows[k] = law.theta  # the norms from these rows after the loop
            b = ag.battery
            if b is not None:
                bv_row[k] = b.voltage_v
                bi_row[k] = b.current_a
                br_row[k] = b.remaining
            if endurance is not None and ag.in_profile and ag.ref_model is not None:
                ag.check_end(tk, x, endurance)
            plant.step(dt, thrust)
        if endurance is not None and all(a.ended is not None for a in solo):
            k_end = k + 1
            break
    for d in order:  # the laws' gain_norm at every recorded tick: sqrt of the sum of squares
        if d.id in gains:
            g = gains[d.id]
            out["gain_norm"][row[d.id]] = np.sqrt(np.add.reduce(g * g, axis=1))
    vz = out["vz"]
    err_n = np.full_like(vz, np.nan)
    for d in order:
        if d.neighbour_id is not None:
            err_n[row[d.id]] = vz[row[d.id]] - vz[row[d.neighbour_id]]
    err_l = vz - vz[row[leader.id]]
    rejected = {d.id: (agents[d.id].law.rejected_count if agents[d.id].law is not None
                       else agents[d.id].cascade.inner.rejected_count) for d in order}
    cut = slice(0, k_end)
    return SimResult(
        ids=ids, t=t[cut], r=r_hist[cut], z=out["z"][:, cut], vz=vz[:, cut], az=out["az"][:, cut],
        vz_measured=out["vz_measured"][:, cut], u=out["u"][:, cut], thrust_norm=out["thrust_norm"][:, cut],
        in_profile=in_profile[:, cut], xm_vz=out["xm_vz"][:, cut], gain_norm=out["gain_norm"][:, cut],
        gains={k_: v[cut] for k_, v in gains.items()}, sync_error_neighbour=err_n[:, cut],
        sync_error_leader=err_l[:, cut], battery_v=out["battery_v"][:, cut],
        battery_current_a=out["battery_current_a"][:, cut], battery_remaining=out["battery_remaining"][:, cut],
        ended={d.id: agents[d.id].ended for d in order if agents[d.id].ended is not None},
        rejected=rejected, profile_start_s=n_hover * dt)
