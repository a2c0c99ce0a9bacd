"""Fast simulator: a whole drone graph with its controllers, in simulated time.

No network, no sleeping, no MAVLink: every tick each drone (in topological order of the
communication graph) measures its ``v_z`` from :class:`swarmctl.sim.plant.Plant`, runs the same
controller objects the real agents run (:class:`VerticalStateEstimator`, :class:`PID`,
:class:`LeaderFollowerLaw`, :class:`FollowerFollowerLaw`, :class:`ThrustMap`), publishes
``(x, u, r)`` to its out-neighbours, and its plant advances one loop period under the normalized
thrust.  A message published at tick ``k`` is read by the neighbour at tick ``k + delay_ticks``
(``delay_ticks = 0``: same tick, the neighbour runs later in topological order).

Units: SI, NED (``z`` and ``v_z`` positive down; ``u`` is ``dF_z`` [N], deviation from the
nominal hover force).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from swarmctl.control.dmrac import (
    AdaptiveConfig,
    FollowerFollowerLaw,
    LeaderFollowerLaw,
    follower_follower_matching_gains,
    leader_follower_matching_gains,
)
from swarmctl.control.estimator import VerticalStateEstimator
from swarmctl.control.pid import PID, PIDGains
from swarmctl.control.thrust import GRAVITY_MPS2, ThrustMap
from swarmctl.graph import SwarmGraph
from swarmctl.model import nominal_companion_model
from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import Plant, PlantParams

__all__ = [
    "ControllerParams",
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
        Physics of this airframe (payload, spread...).
    """

    id: str
    role: str
    neighbour_id: str | None = None
    plant_params: PlantParams = field(default_factory=PlantParams)


@dataclass(frozen=True)
class ControllerParams:
    """Controller settings shared by the swarm.

    Attributes
    ----------
    pid : PIDGains
        Leader's v_z PID (from :func:`swarmctl.control.tuning.design_pid`).
    adaptive : AdaptiveConfig
        Followers' DMRAC configuration.
    estimator_cutoff_hz : float
        Cutoff of the ``a_z`` filtered derivative [Hz].
    theta0 : {'nominal', 'zeros'}
        Followers' initial parameters: matching gains of the nominal model, or zeros.
    bumpless : bool
        If True, at t=0 each controller's integrator/bias is set so its output equals the force
        deviation that holds its actual (payload-included) hover -- what a real switch from PX4
        hover to offboard does.  If False the controllers start from nominal hover (``u = 0``),
        so an unknown payload shows up as a disturbance.
    thrust_min, thrust_max : float
        Normalized thrust limits; the controllers' ``dF_z`` limits follow from them.
    """

    pid: PIDGains
    adaptive: AdaptiveConfig
    estimator_cutoff_hz: float = 5.0
    theta0: str = "nominal"
    bumpless: bool = False
    thrust_min: float = 0.05
    thrust_max: float = 0.95


@dataclass(frozen=True)
class SimResult:
    """Time series of one simulation (drone axis first, then time).

    Attributes
    ----------
    ids : tuple of str
        Drone ids, order of the first axis.
    t : ndarray, shape (N,)
        Time of each tick [s].
    r : ndarray, shape (N,)
        Reference [m/s].
    z, vz, az : ndarray, shape (D, N)
        Plant position z [m] (NED, negative above ground), velocity [m/s], estimated acceleration [m/s^2] (NED).
    u : ndarray, shape (D, N)
        Controller output ``dF_z`` [N].
    thrust_norm : ndarray, shape (D, N)
        Normalized thrust sent to the plant.
    gain_norm : ndarray, shape (D, N)
        Norm of the adaptive parameters (0 for the leader).
    gains : dict of str to ndarray, shape (N, k)
        Adaptive parameter histories of the followers.
    sync_error_neighbour, sync_error_leader : ndarray, shape (D, N)
        ``v_z`` minus the in-neighbour's / the leader's ``v_z`` at the same tick [m/s].
    rejected : dict of str to int
        Rejected-input counts per drone.
    """

    ids: tuple[str, ...]
    t: np.ndarray
    r: np.ndarray
    z: np.ndarray
    vz: np.ndarray
    az: np.ndarray
    u: np.ndarray
    thrust_norm: np.ndarray
    gain_norm: np.ndarray
    gains: dict
    sync_error_neighbour: np.ndarray
    sync_error_leader: np.ndarray
    rejected: dict

    def index(self, drone_id: str) -> int:
        """Row of ``drone_id`` in the (D, N) arrays."""
        return self.ids.index(drone_id)


def _topological(drones: list[SimDrone]) -> list[SimDrone]:
    """Drones ordered so every in-neighbour comes first; the graph checked by :mod:`swarmctl.graph`."""
    by_id = {d.id: d for d in drones}
    if len(by_id) != len(drones):
        raise ValueError("drone ids must be unique")
    for d in drones:
        if d.role not in ("leader", "follower"):
            raise ValueError(f"drone {d.id!r}: role must be 'leader' or 'follower'")
    graph = SwarmGraph({d.id: d.role for d in drones},
                       tuple((d.neighbour_id, d.id) for d in drones if d.role == "follower"))
    problems = graph.problems()
    if problems:
        raise ValueError("; ".join(f"{key}: {why}" for key, why in problems))
    return [by_id[n] for n in graph.topological_order()]


class _Agent:
    """Controller side of one drone (what a real agent holds), plus its simulated plant."""

    def __init__(self, drone: SimDrone, ctrl: ControllerParams,
                 by_id: dict[str, SimDrone], altitude_m: float, battery: bool,
                 substep_s: float) -> None:
        self.drone = drone
        p = drone.plant_params
        self.battery = Battery(BatteryParams()) if battery else None
        self.plant = Plant.hovering(p, altitude_m, battery=self.battery,
                                    max_substep_s=substep_s)
        v_full = self.battery.params.full_voltage_v if self.battery else None
        self.thrust_map = ThrustMap(p.mass_kg, p.mass_kg * GRAVITY_MPS2 / p.max_thrust_n,
                                    ctrl.thrust_min, ctrl.thrust_max, v_full_v=v_full)
        self.estimator = VerticalStateEstimator(cutoff_hz=ctrl.estimator_cutoff_hz)
        self.estimator.reset(0.0, 0.0)
        u_lo, u_hi = self.thrust_map.dfz_limits(self._voltage())
        a_nom, b_nom = nominal_companion_model()
        self.pid: PID | None = None
        self.law: LeaderFollowerLaw | FollowerFollowerLaw | None = None
        adaptive = ctrl.adaptive
        if math.isinf(adaptive.u_min_n) and math.isinf(adaptive.u_max_n):
            adaptive = replace(adaptive, u_min_n=u_lo, u_max_n=u_hi)
        if drone.role == "leader":
            self.pid = PID(ctrl.pid, u_min=u_lo, u_max=u_hi)
        elif by_id[drone.neighbour_id].role == "leader":
            th = leader_follower_matching_gains(adaptive, a_nom, b_nom) if ctrl.theta0 == "nominal" \
                else None
            self.law = LeaderFollowerLaw(adaptive, theta0=th)
        else:
            th = follower_follower_matching_gains(adaptive, a_nom, b_nom, a_nom, b_nom) \
                if ctrl.theta0 == "nominal" else None
            self.law = FollowerFollowerLaw(adaptive, theta0=th)
        if ctrl.bumpless:
            u0 = -p.payload_kg * GRAVITY_MPS2  # dF_z holding the real mass at hover
            if self.pid is not None:
                self.pid.reset(u0, 0.0, 0.0)
            elif isinstance(self.law, LeaderFollowerLaw):
                self.law.reset_bias(u0, np.zeros(2), 0.0)
            else:
                self.law.reset_bias(u0, np.zeros(2), np.zeros(2), 0.0)

    def _voltage(self) -> float | None:
        return self.battery.voltage_v if self.battery is not None else None

    def tick(self, r: float, msg, dt_s: float) -> tuple[np.ndarray, float, float]:
        x = self.estimator.update(float(self.plant.velocity_ned_mps[2]), dt_s)
        if self.pid is not None:
            u = self.pid.step(r, x[0], dt_s)
        elif isinstance(self.law, LeaderFollowerLaw):
            x_n, _u_n, r_n = msg
            u = self.law.step(x, x_n, r_n, dt_s)
        else:
            x_n, u_n, _r_n = msg
            u = self.law.step(x, x_n, u_n, dt_s)
        thrust = self.thrust_map.to_thrust_norm(u, self._voltage())
        return x, u, thrust


def simulate(drones: list[SimDrone], controller: ControllerParams, reference,
             loop_rate_hz: float = 50.0, duration_s: float = 60.0, delay_ticks: int = 0,
             delay_s: float | None = None, altitude_m: float = 10.0,
             battery: bool = False, plant_substep_s: float = 0.01) -> SimResult:
    """Simulate the swarm.

    Parameters
    ----------
    drones : list of SimDrone
        One leader, followers forming a tree rooted at it.
    controller : ControllerParams
        Controller settings.
    reference : object with ``value(t_s) -> float``
        ``v_z`` reference [m/s] tracked by the leader (see :mod:`swarmctl.control.reference`).
    loop_rate_hz : float
        Control (and message) rate [Hz].
    duration_s : float
        Simulated time [s].
    delay_ticks : int
        Communication delay in loop periods.
    delay_s : float, optional
        Communication delay [s]; rounded to whole ticks (overrides ``delay_ticks``).
    altitude_m : float
        Initial hover altitude above ground [m] (no takeoff).
    battery : bool
        Simulate battery sag (and enable ``V^2`` thrust compensation in the thrust map).
    plant_substep_s : float
        Longest integration step of the plant [s] (the 20 ms plant delay is resolved at this
        granularity; 0.01 s = two substeps per 50 Hz tick).

    Returns
    -------
    SimResult
    """
    if not (loop_rate_hz > 0 and duration_s > 0):
        raise ValueError("loop_rate_hz and duration_s must be > 0")
    dt = 1.0 / loop_rate_hz
    if delay_s is not None:
        delay_ticks = round(delay_s / dt)
    if delay_ticks < 0:
        raise ValueError("delay must be >= 0")
    order = _topological(list(drones))
    by_id = {d.id: d for d in order}
    leader = next(d for d in order if d.role == "leader")
    ids = tuple(d.id for d in drones)
    row = {d: i for i, d in enumerate(ids)}
    agents = {d.id: _Agent(d, controller, by_id, altitude_m, battery, plant_substep_s)
              for d in order}
    n = round(duration_s * loop_rate_hz)
    nd = len(ids)
    t = np.arange(n) * dt
    out = {k: np.zeros((nd, n)) for k in ("z", "vz", "az", "u", "thrust_norm", "gain_norm")}
    gains = {d.id: np.zeros((n, len(agents[d.id].law.names))) for d in order
             if agents[d.id].law is not None}
    r_hist = np.zeros(n)
    zero_msg = (np.zeros(2), 0.0, 0.0)
    # outboxes: deque of messages, newest last; length delay_ticks + 1
    boxes = {d.id: deque([zero_msg] * (delay_ticks + 1), maxlen=delay_ticks + 1) for d in order}
    for k in range(n):
        r = float(reference.value(t[k]))
        r_hist[k] = r
        for d in order:
            ag = agents[d.id]
            i = row[d.id]
            out["z"][i, k] = ag.plant.position_ned_m[2]
            out["vz"][i, k] = ag.plant.velocity_ned_mps[2]
            msg = boxes[d.neighbour_id][0] if d.neighbour_id is not None else None
            x, u, thrust = ag.tick(r, msg, dt)
            boxes[d.id].append((x, u, r))
            out["az"][i, k] = x[1]
            out["u"][i, k] = u
            out["thrust_norm"][i, k] = thrust
            if ag.law is not None:
                gains[d.id][k] = ag.law.theta
                out["gain_norm"][i, k] = ag.law.gain_norm
        for d in order:
            agents[d.id].plant.step(dt, out["thrust_norm"][row[d.id], k])
    vz = out["vz"]
    lead_row = row[leader.id]
    err_n = np.zeros_like(vz)
    for d in order:
        if d.neighbour_id is not None:
            err_n[row[d.id]] = vz[row[d.id]] - vz[row[d.neighbour_id]]
    err_l = vz - vz[lead_row]
    rejected = {d.id: (agents[d.id].pid.rejected_count if agents[d.id].pid is not None
                       else agents[d.id].law.rejected_count) for d in order}
    return SimResult(ids=ids, t=t, r=r_hist, z=out["z"], vz=vz, az=out["az"], u=out["u"],
                     thrust_norm=out["thrust_norm"], gain_norm=out["gain_norm"], gains=gains,
                     sync_error_neighbour=err_n, sync_error_leader=err_l, rejected=rejected)
