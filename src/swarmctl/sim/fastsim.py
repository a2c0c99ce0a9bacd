"""Fast simulator: a whole drone graph flying the agents' own core, in simulated time.

Every drone is an :class:`swarmctl.agent.core.AgentCore` -- the tick, the mode decisions, the
failsafes and the controller stack (:func:`swarmctl.agent.stack.build_controllers`) a real agent
flies -- stepped on a simulated clock against its airframe under its
:class:`swarmctl.sim.truth.Truth` (:class:`swarmctl.sim.plant.Plant`), as Crazyswarm2's
software-in-the-loop runs the firmware's own controllers. No network, no sleeping, no MAVLink:
each tick, every drone in topological order of the communication graph reads its ``v_z`` through
its vehicle's estimator model (:class:`swarmctl.sim.truth.VzSensor`), its core ticks on it and on
its in-neighbour's latest state, the state it publishes goes into its out-neighbours' queue
(read ``delay_ticks`` ticks later; 0: the same tick, the neighbour runs later in topological
order), and its plant advances one loop period under the core's thrust.

The flight is the agents': every drone takes off from the ground (``takeoff``; or starts hovering
at the start altitude), climbs with the altitude cascade, is ``ready`` once settled; the leader
starts the profile when every follower is ready, each follower when its in-neighbour's state says
it flies the profile (the bumpless switch of :func:`swarmctl.control.followers.start_follower_law`).
Nothing the agent cannot know reaches it: the thrust map is built from the nominal mass and the
``MPC_THR_HOVER`` the vehicle reports (never its true maximum thrust or its payload), its voltage
compensation is referred to the voltage measured before the takeoff. A drone whose core leaves the
flying modes (the profile done, a failsafe: the altitude floor, a tracking failure, lost
synchronization, an in-neighbour that landed, critical battery) is handed to PX4's landing and no
longer simulated: its rows end there, and :attr:`SimResult.ended` says when and why.

Units: SI, NED (``z`` and ``v_z`` positive down; ``u`` is ``dF_z`` [N], deviation from the
nominal hover force).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from swarmctl.agent.core import AgentCore, CommandSlot, FlightPlan, follower_policy
from swarmctl.agent.policies import (
    EnduranceLimits,
    EndurancePolicy,
    LeaderPolicy,
    SoloPolicy,
)
from swarmctl.agent.stack import ControllerParams, build_controllers
from swarmctl.config import FailsafeConfig, NetworkConfig
from swarmctl.graph import SwarmGraph
from swarmctl.modes import FLYING_MODES, AgentMode, Event, ModeMachine
from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import Plant, PlantParams
from swarmctl.sim.truth import Truth, VzSensor

__all__ = [
    "ControllerParams",
    "EnduranceLimits",
    "Fault",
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
    start_s : float
        A follower only: when its agent starts [s] (0: with the others). Later, it joins a flight
        in progress: the leader does not wait for it, it climbs (or hovers), settles and enters
        its law behind its in-neighbour.
    """

    id: str
    role: str
    neighbour_id: str | None = None
    plant_params: PlantParams = field(default_factory=PlantParams)
    truth: Truth = field(default_factory=Truth)
    seed: int = 0
    solo_law: str | None = None
    start_s: float = 0.0


@dataclass(frozen=True)
class Fault:
    """A drone lost in simulated time.

    Attributes
    ----------
    drone : str
        Whose.
    start_s : float
        From when [s, simulation time].
    end_s : float
        Until when [s] (``'link'`` only; inf: for good).
    kind : {'link', 'agent'}
        ``'link'``: its states reach nobody and it hears nobody (its last states age), it flies on;
        ``'agent'``: its agent dies (``kill -9``): no more states, PX4 lands it, it leaves the
        simulation (:attr:`SimResult.ended` says so).
    """

    drone: str
    start_s: float
    end_s: float = math.inf
    kind: str = "link"

    def __post_init__(self) -> None:
        if self.kind not in ("link", "agent"):
            raise ValueError(f"fault kind must be 'link' or 'agent', got {self.kind!r}")
        if not self.end_s > self.start_s >= 0.0:
            raise ValueError(f"a fault needs 0 <= start_s < end_s, got {self.start_s!r}, {self.end_s!r}")


@dataclass(frozen=True)
class SimResult:
    """Time series of one simulation (drone axis first, then time).

    Attributes
    ----------
    ids : tuple of str
        Drone ids, order of the first axis.
    t : ndarray, shape (N,)
        Time of each tick since the takeoff (or the start of the hover) [s].
    r : ndarray, shape (N,)
        Reference the leader flew [m/s] (0 before its profile and in a hold).
    z, vz, az : ndarray, shape (D, N)
        True position z [m] (NED, negative above ground) and velocity [m/s], estimated
        acceleration [m/s^2]; nan once the drone's flight has ended.
    vz_measured : ndarray, shape (D, N)
        ``v_z`` the controllers saw (estimator lag and noise) [m/s].
    u : ndarray, shape (D, N)
        Controller output ``dF_z`` [N].
    thrust_norm : ndarray, shape (D, N)
        Normalized thrust sent to the plant.
    in_profile : ndarray of bool, shape (D, N)
        The drone is in mode ``profile`` (the leader's reference, a follower's law).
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
        Drones whose flight ended (their core left the flying modes): time [s] and why.
    rejected : dict of str to int
        Rejected-input counts per drone.
    profile_start_s : float
        Time the leader (or the first solo drone) started the profile [s]; nan if none did.
    modes : dict of str to list of (float, str, str)
        Every drone's mode changes: time [s], new mode, reason.
    neighbour_index : ndarray of int, shape (D, N)
        Row of the drone each drone followed at each tick (-1: none, the leader, or ended): the
        live graph; ``sync_error_neighbour`` is taken against it.
    links : dict of str to list of (float, str, str or None, str)
        Every re-attachment and succession: time [s], ``'attach'`` or ``'lead'``, the new
        in-neighbour (None: it leads), reason.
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
    modes: dict = field(default_factory=dict)
    neighbour_index: np.ndarray | None = None
    links: dict = field(default_factory=dict)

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
        if not (d.start_s >= 0.0 and math.isfinite(d.start_s)) or (d.start_s and d.role != "follower"):
            raise ValueError(f"drone {d.id!r}: start_s must be finite and >= 0, and only a follower's late")
    graph = SwarmGraph({d.id: d.role for d in drones},
                       tuple((d.neighbour_id, d.id) for d in drones if d.role == "follower"))
    problems = graph.problems()
    if problems:
        raise ValueError("; ".join(f"{key}: {why}" for key, why in problems))
    return [by_id[n] for n in graph.topological_order()], graph


class _Vehicle:
    """A simulated vehicle's telemetry as the core reads it (the attributes of
    :class:`swarmctl.vehicle_state.VehicleState`), refreshed in place every tick: armed, in
    offboard, level, no horizontal motion."""

    def __init__(self) -> None:
        self.pv_time_s = 0.0
        self.z_m = 0.0
        self.vz_mps = 0.0
        self.north_m = self.east_m = self.vn_mps = self.ve_mps = 0.0
        self.roll_deg = self.pitch_deg = self.yaw_deg = 0.0
        self.battery_v = self.battery_remaining = self.battery_current_a = math.nan
        self.flight_mode = "OFFBOARD"
        self.offboard_seen_s = self.armed_seen_s = self.land_seen_s = 0.0
        self.armed = True
        self.landed_state = "IN_AIR"
        self.healthy = True
        self.health = ""
        self.last_status_text = ""


class _Status:
    """A drone's retained status as the bus would give it: its mode now, online."""

    __slots__ = ("_machine",)
    online = True

    def __init__(self, machine: ModeMachine) -> None:
        self._machine = machine

    @property
    def mode(self) -> AgentMode:
        return self._machine.mode

    @property
    def reason(self) -> str:
        return self._machine.reason


class _Peers:
    """The swarm's bus in simulated time (a :class:`swarmctl.agent.core.PeerView`): every state a
    drone publishes at tick ``k`` is delivered at tick ``k + delay_ticks``; a drone's status is its
    mode now."""

    def __init__(self, delay_ticks: int, dt_s: float) -> None:
        self.delay = delay_ticks
        self.dt_s = dt_s
        self.k = 0
        self.queues: dict[str, deque] = {}
        self.statuses: dict[str, _Status] = {}
        self.cut: set[str] = set()  # drones whose link is down: what they publish reaches nobody
        self.connected = True  # the view of a drone without link faults

    def publish(self, drone: str, msg) -> None:
        if drone not in self.cut:
            self.queues[drone].append((msg, self.k))

    def latest(self, drone: str):
        q = self.queues[drone]
        due = self.k - self.delay
        while len(q) > 1 and q[1][1] <= due:
            q.popleft()
        if not q or q[0][1] > due:
            return None
        msg, k = q[0]
        return msg, (due - k) * self.dt_s

    def status_of(self, drone: str):
        return self.statuses.get(drone)


class _CutView:
    """One drone's view of :class:`_Peers`: while its own link is down it hears nothing new (the
    states it had age)."""

    __slots__ = ("_frozen", "_peers", "_reader")

    def __init__(self, peers: _Peers, reader: str) -> None:
        self._peers = peers
        self._reader = reader
        self._frozen: dict[str, tuple] | None = None  # at the cut: drone -> (state, tick received)

    def latest(self, drone: str):
        peers = self._peers
        if self._reader not in peers.cut:
            self._frozen = None
            return peers.latest(drone)
        if self._frozen is None:
            self._frozen = {}
        if drone not in self._frozen:
            got = peers.latest(drone)
            self._frozen[drone] = (got[0], peers.k - round(got[1] / peers.dt_s)) if got is not None else None
        held = self._frozen[drone]
        return None if held is None else (held[0], (peers.k - held[1]) * peers.dt_s)

    def status_of(self, drone: str):
        return self._peers.status_of(drone)

    @property
    def connected(self) -> bool:
        """Its link is up (a ``'link'`` fault: the broker out of its reach)."""
        return self._reader not in self._peers.cut


def _policy(d: SimDrone, graph: SwarmGraph, followers: list[str], endurance: EnduranceLimits | None,
            follower_law: str, network: NetworkConfig):
    if d.role == "follower":
        return follower_policy(graph, d.id, network, follower_law)
    policy = LeaderPolicy(followers) if d.solo_law is None else SoloPolicy(d.solo_law)
    return EndurancePolicy(policy, endurance) if endurance is not None and d.solo_law is not None else policy


class _Drone:
    """One simulated drone: its core (and mode machine), its vehicle's sensor and plant."""

    def __init__(self, d: SimDrone, policy, ctrl: ControllerParams, plan: FlightPlan, failsafe: FailsafeConfig,
                 peers, clock, battery: BatteryParams | None, substep_s: float, takeoff: bool) -> None:
        self.id = d.id
        self.battery = Battery(battery) if battery is not None else None
        params = d.truth.apply(d.plant_params)
        self.plant = (Plant(params, battery=self.battery, max_substep_s=substep_s) if takeoff else
                      Plant.hovering(params, plan.start_altitude_m, battery=self.battery, max_substep_s=substep_s))
        self.sensor = VzSensor(d.truth.vz_lag_s, d.truth.vz_noise_mps, seed=d.seed)
        # what the agent measures before arming: the pack at rest (avionics load only)
        v0 = (self.battery.open_circuit_voltage_v() - battery.avionics_current_a * battery.internal_resistance_ohm
              if self.battery is not None else None)
        self.modes: list[tuple[float, str, str]] = []
        self.machine = ModeMachine(clock, on_change=lambda _o, new, _e, why: self.modes.append((clock(), new, why)))
        for event in (Event.START, Event.CONNECTED, Event.ARMING):
            self.machine.fire(event, "fast simulator")
        self.machine.fire(Event.ARMED, "fast simulator: " + ("taking off" if takeoff else "hovering at the start"))
        controllers = build_controllers(ctrl, policy.law_kind, d.truth.mpc_thr_hover, v0, 1.0 / plan.loop_rate_hz)
        self.core = AgentCore(d.id, policy, controllers, plan, failsafe, ctrl.adaptive.reference_model,
                              self.machine, peers, CommandSlot())
        self.links: list[tuple[float, str, str | None, str]] = []
        self.core.on_event = self._event
        self._clock = clock
        self.vehicle = _Vehicle()

    def _event(self, kind: str, **fields) -> None:
        if kind in ("attach", "lead"):
            self.links.append((self._clock(), kind, fields.get("neighbour"), fields.get("reason", "")))


def simulate(drones: list[SimDrone], controller: ControllerParams, reference,
             loop_rate_hz: float = 50.0, duration_s: float = 60.0, delay_ticks: int = 0,
             delay_s: float | None = None, altitude_m: float = 5.0,
             battery: BatteryParams | None = None, plant_substep_s: float = 0.01,
             takeoff: bool = False, endurance: EnduranceLimits | None = None,
             failsafe: FailsafeConfig | None = None, max_wait_s: float = 60.0,
             network: NetworkConfig | None = None, faults=()) -> SimResult:
    """Simulate the swarm: every drone's agent core, from its climb to the end of its flight.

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
        Profile length [s] (with ``endurance`` the cap of the flight).
    delay_ticks : int
        Communication delay in loop periods.
    delay_s : float, optional
        Communication delay [s]; rounded to whole ticks (overrides ``delay_ticks``).
    altitude_m : float
        Start altitude of the profile above ground [m].
    battery : BatteryParams, optional
        Every drone's pack (full at the start); None = an ideal supply.
    plant_substep_s : float
        Longest integration step of the plant [s] (0.01 s = two substeps per 50 Hz tick).
    takeoff : bool
        Every drone starts on the ground and climbs to ``altitude_m`` as an agent does; False: it
        starts hovering there, its controllers still from their start (the PID's integrator at 0).
    endurance : EnduranceLimits, optional
        Solo drones fly an endurance flight: the profile repeated until critical battery, lost
        tracking or ``duration_s``.
    failsafe : FailsafeConfig, optional
        The agents' failsafe thresholds (the config's defaults when None).
    max_wait_s : float
        Longest time before the profile (climb, ready) that is simulated [s].
    network : NetworkConfig, optional
        Re-attachment and succession (the config's defaults when None: re-attachment on, the
        drones upstream as fallbacks, no successor).
    faults : sequence of Fault
        Drones and links lost during the flight.

    Returns
    -------
    SimResult
    """
    if not (loop_rate_hz > 0 and duration_s > 0 and max_wait_s > 0):
        raise ValueError("loop_rate_hz, duration_s and max_wait_s must be > 0")
    dt = 1.0 / loop_rate_hz
    if delay_s is not None:
        delay_ticks = round(delay_s / dt)
    if delay_ticks < 0:
        raise ValueError("delay must be >= 0")
    failsafe = failsafe if failsafe is not None else FailsafeConfig()
    network = network if network is not None else NetworkConfig()
    order, graph = _topological(list(drones))
    problems = graph.network_problems(network.fallbacks, network.successor)
    faults = tuple(faults)
    problems += [("faults", f"unknown drone {f.drone!r}") for f in faults if f.drone not in graph.roles]
    if problems:
        raise ValueError("; ".join(f"{key}: {why}" for key, why in problems))
    ids = tuple(d.id for d in drones)
    row = {d: i for i, d in enumerate(ids)}
    followers = [d.id for d in order if d.role == "follower" and not d.start_s]  # the leader waits for them
    now = [0.0]

    def clock() -> float:
        return now[0]

    plan = FlightPlan(reference, math.inf if endurance is not None else duration_s, altitude_m, loop_rate_hz,
                      endless=endurance is not None)
    if endurance is not None:
        endurance = EnduranceLimits(endurance.critical_remaining, endurance.tracking_error_mps,
                                    endurance.tracking_time_s, min(endurance.max_duration_s, duration_s))
    peers = _Peers(delay_ticks, dt)
    sims = {}
    for d in order:
        view = _CutView(peers, d.id) if any(f.kind == "link" for f in faults) else peers
        now[0] = d.start_s  # its mode machine starts when its agent does
        sims[d.id] = _Drone(d, _policy(d, graph, followers, endurance, controller.follower_law, network), controller,
                            plan, failsafe, view, clock, battery, plant_substep_s, takeoff)
        peers.queues[d.id] = deque()
        peers.statuses[d.id] = _Status(sims[d.id].machine)
    now[0] = 0.0
    late = {d.id: round(d.start_s * loop_rate_hz) for d in order if d.start_s}
    n = round((max_wait_s + duration_s + 2.0) * loop_rate_hz)
    nd = len(ids)
    names = ("z", "vz", "az", "vz_measured", "u", "thrust_norm", "xm_vz", "battery_v", "battery_current_a",
             "battery_remaining")
    out = {k: np.full((nd, n), np.nan) for k in names}
    in_profile = np.zeros((nd, n), dtype=bool)
    gains = {d: np.full((n, len(s.core.law.names)), np.nan) for d, s in sims.items() if s.core.law is not None}
    r_hist = np.zeros(n)
    nb_index = np.full((nd, n), -1, dtype=np.int32)
    lead = next(d.id for d in order if d.role == "leader")
    # per drone, in topological order: its simulation, its queue, its rows of the outputs (1-D views)
    lanes = [(sims[d.id], d.id, d.id == lead, in_profile[row[d.id]], gains.get(d.id), nb_index[row[d.id]],
              *(out[k][row[d.id]] for k in names)) for d in order]
    kills = sorted((f.start_s, f.drone) for f in faults if f.kind == "agent")
    cuts = [f for f in faults if f.kind == "link"]
    flying = FLYING_MODES
    profile = AgentMode.PROFILE
    ended: dict[str, tuple[float, str]] = {}
    profile_start = math.nan
    k_end = n
    for k in range(n):
        tk = k * dt
        now[0] = tk
        peers.k = k
        alive = 0
        while kills and kills[0][0] <= tk:
            _, killed = kills.pop(0)
            if killed not in ended:
                ended[killed] = (tk, "agent killed (fault)")
        if cuts:
            peers.cut = {f.drone for f in cuts if f.start_s <= tk < f.end_s}
        for (sim, drone_id, is_lead, prof_row, gain_rows, nb_row, z_row, vz_row, az_row, vzm_row, u_row, thrust_row,
             xm_row, bv_row, bi_row, br_row) in lanes:
            core = sim.core
            if drone_id in ended or (late and k < late.get(drone_id, 0)):
                continue
            plant = sim.plant
            veh = sim.vehicle
            z_true, vz_true = float(plant.position_ned_m[2]), float(plant.velocity_ned_mps[2])
            z_row[k] = z_true
            vz_row[k] = vz_true
            vz_meas = sim.sensor.measure(vz_true, dt)
            veh.pv_time_s = veh.offboard_seen_s = veh.armed_seen_s = tk
            veh.z_m = z_true
            veh.vz_mps = vz_meas
            b = sim.battery
            if b is not None:
                veh.battery_v, veh.battery_current_a, veh.battery_remaining = b.voltage_v, b.current_a, b.remaining
                bv_row[k], bi_row[k], br_row[k] = b.voltage_v, b.current_a, b.remaining
            veh.landed_state = "ON_GROUND" if plant.on_ground else "IN_AIR"
            peers.publish(drone_id, core.tick(tk, tk, veh, tk, dt))
            x = core.x
            az_row[k] = x[1]
            vzm_row[k] = vz_meas
            u_row[k] = core.u_n
            thrust_row[k] = core.thrust
            mode = core.machine.mode
            if mode == profile:
                prof_row[k] = True
                if core.neighbour is None:
                    xm_row[k] = core.x_m[0]
                    if profile_start != profile_start:  # nan: the first profile tick
                        profile_start = core.profile_t0
            if is_lead:
                r_hist[k] = core.r_mps
            if gain_rows is not None:
                gain_rows[k] = core.law.theta
            if core.neighbour is not None:
                nb_row[k] = row[core.neighbour]
            if mode not in flying:  # PX4 lands it from here: no longer simulated
                ended[drone_id] = (tk, core.machine.reason)
                continue
            alive += 1
            plant.step(dt, core.thrust)
        if not alive:
            k_end = k + 1
            break
    for d in order:
        if d.id not in ended:
            ended[d.id] = (k_end * dt, "simulation cut at its time limit")
    vz = out["vz"][:, :k_end]
    nb_index = nb_index[:, :k_end]
    cols = np.arange(vz.shape[1])
    err_n = np.where(nb_index >= 0, vz - vz[np.maximum(nb_index, 0), cols], np.nan)
    err_l = vz - vz[row[lead]]
    gain_norm = np.zeros((nd, n))
    for d_id, g in gains.items():  # the laws' gain_norm at every recorded tick: sqrt of the sum of squares
        gain_norm[row[d_id]] = np.sqrt(np.add.reduce(g * g, axis=1))
    rejected = {d.id: (sims[d.id].core.law.rejected_count if sims[d.id].core.law is not None
                       else sims[d.id].core.cascade.inner.rejected_count) for d in order}
    cut = slice(0, k_end)
    return SimResult(
        ids=ids, t=np.arange(k_end) * dt, r=r_hist[cut], z=out["z"][:, cut], vz=vz[:, cut], az=out["az"][:, cut],
        vz_measured=out["vz_measured"][:, cut], u=out["u"][:, cut], thrust_norm=out["thrust_norm"][:, cut],
        in_profile=in_profile[:, cut], xm_vz=out["xm_vz"][:, cut], gain_norm=gain_norm[:, cut],
        gains={k_: v[cut] for k_, v in gains.items()}, sync_error_neighbour=err_n[:, cut],
        sync_error_leader=err_l[:, cut], battery_v=out["battery_v"][:, cut],
        battery_current_a=out["battery_current_a"][:, cut], battery_remaining=out["battery_remaining"][:, cut],
        ended=ended, rejected=rejected, profile_start_s=profile_start,
        modes={d.id: sims[d.id].modes for d in order}, neighbour_index=nb_index,
        links={d.id: sims[d.id].links for d in order})
