"""The agent core: one drone's control tick and every mode decision, as synchronous code.

No I/O, no asyncio, no clock of its own: :meth:`AgentCore.tick` takes the time, the vehicle's
latest telemetry (anything with :class:`swarmctl.vehicle_state.VehicleState`'s attributes) and
the swarm's latest states and statuses (a :class:`PeerView`), and leaves its outputs in the
core: the setpoint (``thrust``, ``roll_deg``, ``pitch_deg``), the state it publishes (returned,
a :class:`~swarmctl.bus.schema.StateMsg`), the mode (its :class:`~swarmctl.modes.ModeMachine`,
which changes only along :data:`swarmctl.modes.TRANSITIONS` and reports every change with its
reason) and the log row (:meth:`AgentCore.log_row`). What a role changes is its policy
(:mod:`swarmctl.agent.policies`). Everything is built before the first tick (:func:`make_core`).

The same core flies every backend: the asyncio shell (:mod:`swarmctl.agent.shell`) around it for
the mock PX4, PX4 SITL and real vehicles in real time, and the fast simulator
(:mod:`swarmctl.sim.fastsim`) in simulated time -- as Crazyswarm2's software-in-the-loop runs the
firmware's own controllers.

Units: SI, NED (``z`` and ``v_z`` positive down; ``u`` is ``dF_z`` [N], the deviation from the
nominal hover force).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np

from swarmctl.agent.policies import (
    EnduranceLimits,
    EndurancePolicy,
    ExcitePolicy,
    FollowerPolicy,
    LeaderPolicy,
    PidFollowerPolicy,
    SoloPolicy,
)
from swarmctl.agent.stack import ControllerParams, Controllers, build_controllers
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, StateMsg
from swarmctl.config import FailsafeConfig, NetworkConfig, SwarmConfig
from swarmctl.control.dmrac import ReferenceModel
from swarmctl.control.followers import start_follower_law
from swarmctl.control.horizontal import PositionHold, tilt_cosine
from swarmctl.control.reference import PRBS, Repeated, SquareWave
from swarmctl.failsafe import disarmed_reason, land_reason, released_reason, sync_mean_square
from swarmctl.graph import SwarmGraph
from swarmctl.modes import FLYING_MODES, AgentMode, Event, ModeMachine

__all__ = ["AgentCore", "CommandSlot", "FlightPlan", "PeerView", "Reference", "follower_policy", "make_core",
           "make_policy", "make_reference"]

#: Stopping commands, least to most severe: a pending command is replaced only by one at least as severe.
_SEVERITY = (CommandAction.HOLD, CommandAction.LAND, CommandAction.ABORT, CommandAction.KILL)

#: Modes in which a drone's state names the chain it follows (``StateMsg.path``).
_PATH_MODES = (AgentMode.READY, AgentMode.PROFILE)

#: After a re-attachment the law's in-neighbour state moves from the follower's own to the new
#: in-neighbour's with this time constant [s]: a bumpless reference, not a step of the error.
BLEND_TAU_S = 0.3

#: A follower whose in-neighbour is further into the profile than this when it starts its law
#: joins a flight in progress [s]: it blends into it from its hover (as at a re-attachment).
JOIN_LATE_S = 0.5

#: Settled at the start altitude: within these of it [m] and of v_z = 0 [m/s] ...
SETTLE_Z_M, SETTLE_VZ_MPS = 0.15, 0.15
#: ... for longer than this [s]: ``ready``.
SETTLE_S = 1.0


class Reference(Protocol):
    """A v_z reference profile (:mod:`swarmctl.control.reference`)."""

    def value(self, t_s: float) -> float:
        """The reference [m/s] at ``t_s`` [s] from the profile start."""
        ...


class PeerView(Protocol):
    """What the core reads of the swarm (the bus's latest-value slots, or the fast simulator's)."""

    def latest(self, drone: str):
        """``(StateMsg, age since received [s])`` of ``drone``'s latest state, or None."""

    def status_of(self, drone: str):
        """``drone``'s retained status (``mode``, ``online``, ``reason``), or None."""

    @property
    def connected(self) -> bool:
        """This drone's own connection to the bus is up."""


class CommandSlot:
    """The ground station's (or Ctrl-C's) latest command to one agent, until a tick or a
    supervisor takes it: a stop (hold, land, abort, kill; a pending one is replaced only by one at
    least as severe), a resume and an attach (each superseded by any later stop)."""

    __slots__ = ("action", "attach", "resume", "why")

    def __init__(self) -> None:
        self.action: CommandAction | None = None
        self.why = ""
        self.resume: str | None = None  # a resume waiting for the next tick: who sent it
        self.attach: tuple[str, str] | None = None  # an attach waiting for the next tick: (neighbour, who)

    def stop(self, action: CommandAction, why: str) -> None:
        """A stop: pending unless a more severe one is."""
        if self.action is None or _SEVERITY.index(action) >= _SEVERITY.index(self.action):
            self.action, self.why = action, why
        self.resume = self.attach = None  # a resume or attach sent before this stop is superseded by it

    def take(self) -> tuple[CommandAction, str] | None:
        """The pending stop, now handled (None if there is none)."""
        if self.action is None:
            return None
        got, self.action = (self.action, self.why), None
        return got


@dataclass(frozen=True)
class FlightPlan:
    """What the drone is asked to fly.

    Attributes
    ----------
    reference : Reference
        ``v_z`` reference of the profile [m/s] (``value(t_s)``, ``t_s`` from the profile start).
    duration_s : float
        Profile length [s] (ignored by an endurance flight, which repeats it).
    start_altitude_m : float
        Altitude above home of the climb and hold [m].
    loop_rate_hz : float
        Control rate [Hz].
    tick_on : {'clock', 'data'}
        ``data``: the laws integrate over the interval the input set (within 0.5-2 periods).
    endless : bool
        Repeat the profile until the role ends the flight (an endurance flight).
    """

    reference: Reference
    duration_s: float
    start_altitude_m: float
    loop_rate_hz: float
    tick_on: str = "clock"
    endless: bool = False


def make_reference(cfg: SwarmConfig, endless: bool = False):
    """The v_z reference of the profile (NED; it starts by climbing: negative v_z first)."""
    p = cfg.profile
    duration = math.inf if endless else p.duration_s
    if p.kind == "prbs":  # a finite sequence: an endless flight repeats it
        prbs = PRBS(amplitude=p.amplitude_mps, clock_period_s=p.period_s, duration_s=p.duration_s)
        return Repeated(prbs, p.duration_s) if endless else prbs
    if p.kind == "steps":  # one up-step then one down-step of the amplitude
        return SquareWave(amplitude_mps=-p.amplitude_mps, period_s=p.duration_s, duration_s=duration)
    return SquareWave(amplitude_mps=-p.amplitude_mps, period_s=p.period_s, duration_s=duration)


def make_policy(cfg: SwarmConfig, drone_id: str, solo: str | None = None, endurance: EnduranceLimits | None = None,
                excitation=None):
    """The policy of ``drone_id``'s role: alone (``solo`` ``'pid'`` / ``'mrac'``, with ``endurance``
    an endurance flight; ``'excite'`` with its ``excitation``), or its role in the graph."""
    if (solo == "excite") != (excitation is not None):
        raise ValueError("solo='excite' needs an excitation, and only it")
    if solo == "excite":
        return ExcitePolicy(excitation)
    policy: SoloPolicy | LeaderPolicy
    if solo is not None:
        policy = SoloPolicy(solo)
    elif cfg.drone(drone_id).role == "leader":
        policy = LeaderPolicy([d for d in cfg.starters if cfg.drone(d).role == "follower"])  # not the late ones
    else:
        return follower_policy(SwarmGraph.from_config(cfg), drone_id, cfg.network, cfg.control.follower_law)
    return EndurancePolicy(policy, endurance) if endurance is not None else policy


def follower_policy(graph: SwarmGraph, drone_id: str, network: NetworkConfig, follower_law: str):
    """The policy of follower ``drone_id`` of ``graph``: its law (``follower_law`` ``'pid'``: the
    PID follower), its ranked candidates (only its configured in-neighbour when
    ``network.reattach`` is off) and whether it is the leader's successor. The agent and the fast
    simulator both build their followers with it."""
    neighbour, *rest = network.candidates(graph, drone_id)
    successor = network.reattach and network.successor == drone_id
    if follower_law == "pid":
        return PidFollowerPolicy(neighbour, rest, successor, network.dwell_s)
    return FollowerPolicy(graph.law(drone_id), neighbour, rest, successor, network.dwell_s)


def _no_event(kind: str, **fields) -> None:
    return None


class AgentCore:
    """One drone's tick and mode decisions (module docstring).

    Parameters
    ----------
    drone_id : str
    policy : LeaderPolicy, FollowerPolicy, SoloPolicy, EndurancePolicy or ExcitePolicy
        The role (:func:`make_policy`).
    controllers : Controllers
        The stack (:func:`swarmctl.agent.stack.build_controllers`).
    plan : FlightPlan
    failsafe : FailsafeConfig
        Thresholds.
    reference_model : ReferenceModel
        The on-board reference model a solo drone (and the leader's log) integrates.
    machine : ModeMachine
        The agent's mode (the shell's, from its start; in ``climb`` when the core first ticks).
    peers : PeerView
        The in-neighbour's latest state and the swarm's statuses.
    commands : CommandSlot
        Where the ground station's commands wait for the next tick.
    position_hold : PositionHold, optional
        The horizontal hold (roll/pitch); None: level.
    hold_ne_m : (float, float), optional
        North/east to hold [m] (the take-off point).

    Attributes
    ----------
    thrust, roll_deg, pitch_deg : float
        The setpoint of the last tick (normalized thrust, attitude [deg]).
    u_n, r_mps, vz_ref, sync_err_mps, exc_n : float
        Control [N], reference flown [m/s], the v_z the loop asked for [m/s] (nan when none), the
        v_z error to the in-neighbour [m/s], the identification flight's excitation [N].
    """

    def __init__(self, drone_id: str, policy, controllers: Controllers, plan: FlightPlan, failsafe: FailsafeConfig,
                 reference_model: ReferenceModel, machine: ModeMachine, peers: PeerView, commands: CommandSlot,
                 position_hold: PositionHold | None = None, hold_ne_m: tuple[float, float] | None = None) -> None:
        self.drone_id = drone_id
        self.policy = policy
        self.neighbour = policy.neighbour  # the in-neighbour it follows now (None: it leads)
        self.law_kind = policy.law_kind
        self.thrust_map = controllers.thrust_map
        self.cascade = controllers.cascade
        self.estimator = controllers.estimator
        self.law = controllers.law
        self.plan = plan
        self.failsafe = failsafe
        self.ref_model = reference_model
        self.machine = machine
        self.peers = peers
        self.commands = commands
        self.position_hold = position_hold
        self.hold_ne_m = hold_ne_m
        self.dt_s = 1.0 / plan.loop_rate_hz
        self._data_driven = plan.tick_on == "data"
        self._age_received = failsafe.neighbour_age == "received"  # else the sender's stamp counts too
        self._grace_ticks = 2 * plan.loop_rate_hz  # 2 s: PX4's first reports may lag the arming
        self.z_hold_m = -abs(plan.start_altitude_m)
        self.ticks = 0
        self.seq = 0
        self.u_n = 0.0
        self.thrust = 0.0
        self.roll_deg = 0.0
        self.pitch_deg = 0.0
        self.r_mps = 0.0
        self.vz_ref = math.nan
        self.exc_n = 0.0
        self.sync_err_mps = math.nan
        self.sync_ms = 0.0  # running mean square of the v_z error to the in-neighbour in the law [m^2/s^2]
        self.x = (0.0, 0.0)  # the tick's [v_z, a_z] estimate [m/s, m/s^2]
        self.x_m = np.zeros(2)  # the on-board reference model's state (solo drones; the leader's log)
        self.yaw_hold_deg = 0.0  # heading held for the whole flight [deg] (the shell sets it at arming)
        self.on_event = _no_event  # on_event(kind, **fields): what the shell writes to the event log
        self._check_battery = not isinstance(policy, EndurancePolicy)  # an endurance flight has its own limit
        self.vehicle = None  # the tick's telemetry
        self.nb_msg: StateMsg | None = None  # the in-neighbour state the last tick read
        self.nb_rx_age_s = math.inf  # its age since received [s]
        self.nb_age_s = math.inf  # the age the failsafes judge [s]
        self.profile_t0: float | None = None
        self.ready_since_s: float | None = None
        self.stale_since_s: float | None = None
        self.hold_cause: str | None = None  # 'neighbour' (a stale in-neighbour) or 'command'
        self.hold_z_m: float | None = None  # the altitude a hold holds: where it began [m, NED]
        self.bus_lost_since_s: float | None = None  # since when its own bus connection is down [s]
        self._held_from: tuple[AgentMode, float] | None = None  # a commanded hold: (mode it interrupted, start)
        self._law_started = False
        self._nb_hover_u_n: float | None = None  # in-neighbour's control while it hovered (ready) [N]
        self._last_sample_t = 0.0
        self._land_request: str | None = None
        self.now_s = self.wall_s = 0.0  # the tick's monotonic and wall-clock time [s]
        self.attached_s = -math.inf  # when it last changed its in-neighbour [s]
        self.path: tuple[str, ...] | None = None  # the chain its last state followed (StateMsg.path)
        self._blend: tuple[float, ...] | None = None  # after a re-attachment: (t0, dv_z, da_z, du, dr)

    # ------------------------------------------------------------------ small reads

    @property
    def mode(self) -> AgentMode:
        """The current mode."""
        return self.machine.mode

    @property
    def reason(self) -> str:
        """Why the agent is in its mode."""
        return self.machine.reason

    @property
    def gain_norm(self) -> float:
        """Norm of the adaptive parameters (0 without a law)."""
        return self.law.gain_norm if self.law is not None else 0.0

    def request_land(self, reason: str) -> None:
        """A failure the shell detected (mocap lost): land at the next tick, after the commands."""
        self._land_request = self._land_request or reason

    # ------------------------------------------------------------------ the tick

    def tick(self, now_s: float, wall_s: float, st, sample_t_s: float, tick_dt_s: float) -> StateMsg:
        """One control tick.

        Parameters
        ----------
        now_s : float
            Monotonic time [s] (the clock of ``st``'s stamps and of the machine).
        wall_s : float
            Wall-clock time [s] (stamps the state sent; the in-neighbour's stamps are judged on it).
        st : VehicleState-like
            Latest telemetry (NED), with ``z_m`` / ``vz_mps`` from mocap when it is used for control.
        sample_t_s : float
            Receive time of ``st``'s vertical sample [s]: a new one updates the ``[v_z, a_z]`` estimate.
        tick_dt_s : float
            Time since the previous tick [s] (``tick_on: data``: the laws' step).

        Returns
        -------
        StateMsg
            The state to publish: ``x = [v_z, a_z]``, ``u``, ``r`` and the mode.
        """
        self.ticks += 1
        self.vehicle = st
        self.now_s, self.wall_s = now_s, wall_s
        dt_nom = self.dt_s
        if sample_t_s != self._last_sample_t:  # new sample: update the [v_z, a_z] estimate
            dt = sample_t_s - self._last_sample_t if self._last_sample_t else dt_nom
            self.estimator.feed(st.vz_mps, min(max(dt, 0.2 * dt_nom), 5.0 * dt_nom))
            self._last_sample_t = sample_t_s
        est = self.estimator
        x = self.x = (est.vz_mps, est.az_mps2)
        nb_msg = None
        if self.neighbour is not None:
            latest = self.peers.latest(self.neighbour)
            if latest is not None:
                nb_msg, rx_age = latest
                self.nb_rx_age_s = rx_age
                self.nb_age_s = rx_age if self._age_received else max(rx_age, wall_s - nb_msg.t_s)
                if nb_msg.mode == AgentMode.READY:
                    self._nb_hover_u_n = nb_msg.u_n
            else:
                self.nb_rx_age_s = self.nb_age_s = math.inf
        self.nb_msg = nb_msg
        self._check_failsafes(now_s, st, nb_msg)
        nb_msg = self.nb_msg  # another in-neighbour's, if the check re-attached
        dt = dt_nom
        if self._data_driven and tick_dt_s > 0.0:  # the interval the input set, within [0.5, 2] periods
            dt = min(max(tick_dt_s, 0.5 * dt_nom), 2.0 * dt_nom)
        self.vz_ref = math.nan
        mode = self.machine.mode
        if mode != AgentMode.HOLD:
            self.hold_z_m = None
        if mode == AgentMode.CLIMB or mode == AgentMode.READY:
            self.u_n = self.cascade.step_altitude(self.z_hold_m, st.z_m, x[0], dt)
            self.vz_ref = self.cascade.last_vz_ref_mps
            self._maybe_ready(now_s, st)
        elif mode == AgentMode.HOLD:  # the altitude where the hold began (its stop overshoots, then returns)
            if self.hold_z_m is None or not math.isfinite(self.hold_z_m):  # its first tick (or no altitude yet)
                self.hold_z_m = float(st.z_m)
                self.cascade.last_vz_ref_mps = 0.0  # what a non-finite altitude holds: v_z = 0
            self.u_n = self.cascade.step_altitude(self.hold_z_m, st.z_m, x[0], dt)
            self.vz_ref = self.cascade.last_vz_ref_mps
            self.r_mps = 0.0  # broadcast r = 0: a follower's feed-forward must not track a frozen step
        elif mode == AgentMode.PROFILE or mode == AgentMode.EXCITE:
            self.u_n = self.policy.fly(self, now_s, x, nb_msg if self._blend is None else self._blended(now_s, nb_msg),
                                       dt)
        if nb_msg is not None:
            self.sync_err_mps = x[0] - nb_msg.x[0]
            if self.machine.mode == AgentMode.PROFILE:  # a follower flying its law (the leader hears nobody)
                self.sync_ms = sync_mean_square(self.sync_ms, self.sync_err_mps, dt, self.failsafe.sync_window_s)
        self._hold_position(st, dt)
        v_now = st.battery_v if math.isfinite(st.battery_v) else None
        tilt = tilt_cosine(math.radians(self.roll_deg), math.radians(self.pitch_deg)) \
            if self.roll_deg or self.pitch_deg else 1.0
        thrust = self.thrust_map.to_thrust_norm(self.u_n, v_now, tilt)
        self.thrust = thrust if math.isfinite(thrust) else self.thrust_map.to_thrust_norm(0.0, v_now)
        self.seq += 1
        mode = self.machine.mode
        profile_t = None
        if self.neighbour is None:
            path: tuple[str, ...] | None = (self.drone_id,) if mode in _PATH_MODES else None
            if self.profile_t0 is not None:
                profile_t = now_s - self.profile_t0
        else:
            path = None
            if nb_msg is not None:
                profile_t = nb_msg.profile_t_s
                if (mode in _PATH_MODES and nb_msg.path is not None and self.nb_age_s <= self.failsafe.neighbour_stale_s
                        and self.drone_id not in nb_msg.path):
                    path = (*nb_msg.path, self.drone_id)
        self.path = path
        return StateMsg(SCHEMA_VERSION, self.drone_id, self.seq, wall_s, x,
                        float(st.z_m) if math.isfinite(st.z_m) else 0.0, float(self.u_n), float(self.r_mps),
                        mode, battery_v=float(st.battery_v) if math.isfinite(st.battery_v) else None,
                        thrust_norm=float(self.thrust),
                        sync_err=float(self.sync_err_mps) if math.isfinite(self.sync_err_mps) else None,
                        gain_norm=float(self.gain_norm), path=path, profile_t_s=profile_t)

    def descent_state(self, wall_s: float, st) -> StateMsg:
        """The state published while PX4 lands or holds the vehicle: its telemetry, no control
        (``u`` and ``r`` 0)."""
        self.u_n, self.r_mps, self.sync_err_mps = 0.0, 0.0, math.nan
        self.seq += 1
        return StateMsg(SCHEMA_VERSION, self.drone_id, self.seq, wall_s, (float(st.vz_mps), 0.0),
                        float(st.z_m) if math.isfinite(st.z_m) else 0.0, 0.0, 0.0, self.machine.mode,
                        battery_v=float(st.battery_v) if math.isfinite(st.battery_v) else None,
                        thrust_norm=float(self.thrust), gain_norm=float(self.gain_norm))

    def log_row(self, wall_s: float, st, tick_dt_s: float, mocap_age_s: float = math.nan) -> list:
        """The last tick's row of the tick log (:data:`swarmctl.log_schema.LOG_COLUMNS`, then the
        adaptive parameters)."""
        nb, x = self.nb_msg, self.x
        return [
            wall_s, self.machine.mode, st.z_m, st.vz_mps, x[1], self.r_mps, self.vz_ref,
            nb.x[0] if nb else math.nan, nb.x[1] if nb else math.nan, nb.u_n if nb else math.nan,
            self.nb_rx_age_s if nb else math.nan, self.sync_err_mps, float(self.u_n), float(self.thrust),
            float(self.gain_norm), st.battery_v, st.battery_remaining, st.battery_current_a, st.flight_mode,
            int(st.armed), tick_dt_s,
            float(self.x_m[0]) if self.profile_t0 is not None and self.neighbour is None else math.nan,
            mocap_age_s, st.north_m, st.east_m, self.roll_deg, self.pitch_deg, self.exc_n,
            wall_s - nb.t_s if nb else math.nan,
            self.law.effectiveness_value if self.law is not None else math.nan, *self.gain_values(),
        ]

    def gain_values(self) -> list[float]:
        """The adaptive parameters, in the order of the ``theta_*`` columns (none without a law)."""
        return self.law.theta.tolist() if self.law is not None else []

    # ------------------------------------------------------------------ what the policies call

    def profile_reference(self, now_s: float, dt_s: float) -> float:
        """The leader's (or a solo drone's) reference at ``now_s`` (ends the profile at its
        duration, unless the flight is endless), with the on-board reference model advanced."""
        assert self.profile_t0 is not None, "the profile has started"
        t = now_s - self.profile_t0
        if not self.plan.endless and t >= self.plan.duration_s:
            self.machine.fire(Event.DONE, f"profile done after {t:.1f} s")
        r = self.r_mps = self.plan.reference.value(t)
        self.x_m = self.ref_model.step(self.x_m, r, dt_s)
        self.vz_ref = r
        return r

    def start_profile(self, now_s: float, why: str) -> None:
        """The leader's or a solo drone's profile starts now."""
        self.profile_t0 = now_s
        self.machine.fire(Event.START_PROFILE, why)

    def enter_law(self, nb_msg: StateMsg, why: str) -> None:
        """Switch to the DMRAC law. The first time, its bias is set so that the law's output at the
        hover it is leaving (reference 0; for eq. 10 no error and the neighbour's control while it
        hovered) equals the hover control of the local PID: a bumpless switch that keeps the law's
        feed-forward on r / u_1 (the neighbour's first profile samples already carry its step). On a
        resume after a hold the learned parameters are kept as they are."""
        if not self._law_started and self.law is not None:  # (a PID follower goes on with its PID)
            # eq. 10: the neighbour's control while it hovered, not its first profile sample
            u1 = self._nb_hover_u_n if self._nb_hover_u_n is not None else nb_msg.u_n
            start_follower_law(self.law, self.u_n, self.estimator.state, u1)
            if nb_msg.profile_t_s is not None and nb_msg.profile_t_s > JOIN_LATE_S:
                self._start_blend(self.now_s, nb_msg, u1, 0.0)  # joining a flight in progress: from its hover
        self._law_started = True
        self.sync_ms = 0.0  # judged from the law's (re)start: a hold's v_z = 0 is not the law's error
        self.hold_cause = None
        event = Event.START_PROFILE if self.machine.mode == AgentMode.READY else \
            (Event.NEIGHBOUR_FRESH if self._held_from is None else Event.RESUME_COMMAND)
        self.machine.fire(event, why, to=AgentMode.PROFILE)

    def velocity_pid_takes_over(self) -> None:
        """A hold interrupts the profile: the v_z PID (reference 0) takes over from the law.

        Its integrator keeps the hover force it held at the end of ``ready`` (the PID does not run
        while the law flies) and its derivative is primed: the PID answers as to a step of its
        reference from the present v_z to 0 and the vehicle stops within ~0.5 s, as the leader does
        at a square-wave step. A bumpless start (the integrator set so that the output stays the
        law's) leaves the PI's slow closed-loop pole near ``ki / kp`` (~0.5 rad/s) to remove the
        difference: the "hold" kept drifting, 0.19 m/s 1 s after leaving 0.3 m/s. The law's output
        mid-transient is no better a start. The leader's PID law is this PID already: its
        reference just steps."""
        if self.law is not None:
            pid = self.cascade.inner
            pid.reset(pid.state.integral)

    def candidate(self, drone: str):
        """``(state, age [s])`` of ``drone`` if this follower may follow it now, else None: fresh
        (the age the failsafes judge), online, flying the profile (or, while this drone waits in
        ``ready``, waiting too), on a chain from the leader that does not pass through this drone."""
        latest = self.peers.latest(drone)
        if latest is None:
            return None
        msg, rx_age = latest
        age = rx_age if self._age_received else max(rx_age, self.wall_s - msg.t_s)
        if age > self.failsafe.neighbour_stale_s or msg.path is None or self.drone_id in msg.path:
            return None
        if msg.mode != AgentMode.PROFILE and not (msg.mode == AgentMode.READY and self.machine.mode == AgentMode.READY):
            return None
        status = self.peers.status_of(drone)
        if status is not None and not status.online:
            return None
        return msg, age

    def attach(self, drone: str, msg: StateMsg, age_s: float, now_s: float, why: str) -> None:
        """Follow ``drone`` from this tick on: its state is the law's input, reached through a
        blend (:meth:`_blended`) so that neither the law's output nor its adaptation sees a step;
        the learned parameters are kept; the synchronization is judged from here; a hold on the
        lost in-neighbour ends."""
        old, last = self.neighbour, self.nb_msg
        self.neighbour = drone
        self.nb_msg, self.nb_rx_age_s, self.nb_age_s = msg, age_s, age_s
        self.stale_since_s = None
        self.attached_s = now_s
        if msg.mode == AgentMode.READY:
            self._nb_hover_u_n = msg.u_n
        elif self.machine.mode == AgentMode.READY:
            self._nb_hover_u_n = None  # eq. 10 then starts on the new in-neighbour's own control
        mode = self.machine.mode
        if self._law_started and last is not None:  # the law's inputs move from the last ones to the new
            self._start_blend(now_s, msg, last.u_n, last.r_mps)
        self.sync_ms = 0.0
        self.on_event("attach", previous=old, neighbour=drone, reason=why)
        if mode == AgentMode.HOLD and self.hold_cause != "neighbour":
            return  # a commanded hold stays the operator's
        self.hold_cause = None
        self.machine.fire(Event.REATTACHED, why, to=AgentMode.READY if mode == AgentMode.READY else AgentMode.PROFILE)

    def _start_blend(self, now_s: float, msg: StateMsg, u_from_n: float, r_from_mps: float) -> None:
        """From ``now_s`` the law sees ``msg``'s sender through :meth:`_blended`: its state offset
        to this drone's own, its ``u`` and ``r`` to ``u_from_n`` and ``r_from_mps``."""
        own = self.estimator.state
        self._blend = (now_s, float(own[0]) - msg.x[0], float(own[1]) - msg.x[1], u_from_n - msg.u_n,
                       r_from_mps - msg.r_mps)

    def _blended(self, now_s: float, nb_msg: StateMsg | None) -> StateMsg | None:
        """The in-neighbour's state as the law sees it just after a re-attachment: its ``x`` offset
        by the follower's own state minus the new in-neighbour's at the switch (the error starts
        at 0), its ``u`` and ``r`` by the last in-neighbour's minus the new one's (the feed-forward
        starts where it was), the offsets decaying with :data:`BLEND_TAU_S` (ended below 1 %)."""
        assert self._blend is not None
        t0, dv, da, du, dr = self._blend
        w = math.exp(-(now_s - t0) / BLEND_TAU_S)
        if w < 0.01 or nb_msg is None:
            self._blend = None
            return nb_msg
        return msgspec.structs.replace(nb_msg, x=(nb_msg.x[0] + w * dv, nb_msg.x[1] + w * da),
                                       u_n=nb_msg.u_n + w * du, r_mps=nb_msg.r_mps + w * dr)

    def take_lead(self, policy, now_s: float, profile_t_s: float, why: str) -> None:
        """The leader is lost and this drone is its successor: it leads from this tick on with
        ``policy`` (the leader's PID on the reference profile, continued at ``profile_t_s`` [s]);
        its followers find it through its state's path."""
        if self.machine.mode == AgentMode.PROFILE:
            self.velocity_pid_takes_over()
        old = self.neighbour
        self.policy = policy
        self.neighbour = None
        self.nb_msg = None
        self.stale_since_s = None
        self.hold_cause = None
        self.attached_s = now_s
        self.profile_t0 = now_s - profile_t_s
        self.x_m = self.estimator.state.copy()
        self.on_event("lead", previous=old, profile_t_s=round(profile_t_s, 3), reason=why)
        self.machine.fire(Event.TAKE_LEAD, why)

    # ------------------------------------------------------------------ decisions

    def _check_failsafes(self, now_s: float, st, nb_msg) -> None:
        machine = self.machine
        commands = self.commands
        taken = commands.take()
        if taken is not None:
            cmd, why = taken
            if cmd is CommandAction.HOLD:
                if self._held_from is None:  # a failsafe hold only ever interrupts the profile
                    self._held_from = (AgentMode.PROFILE if machine.mode == AgentMode.HOLD else machine.mode, now_s)
                if machine.mode == AgentMode.PROFILE:
                    self.velocity_pid_takes_over()
                self.hold_cause = "command"
                machine.fire(Event.HOLD_COMMAND, f"{cmd.value} command ({why})")
            elif cmd is CommandAction.KILL:
                machine.fire(Event.KILL_COMMAND, f"{cmd.value} command ({why})")
            else:
                machine.fire(Event.LAND_COMMAND, f"{cmd.value} command ({why})")
            return
        if commands.resume is not None:
            why, commands.resume = commands.resume, None
            self._resume(now_s, f"resume command ({why})")
        if commands.attach is not None:
            (drone, why), commands.attach = commands.attach, None
            self._attach_command(drone, now_s, f"attach command ({why})")
        if machine.mode not in FLYING_MODES:
            return
        if self.peers.connected:
            self.bus_lost_since_s = None
        elif self.bus_lost_since_s is None:
            self.bus_lost_since_s = now_s
        elif now_s - self.bus_lost_since_s > self.failsafe.bus_lost_s:
            machine.fire(Event.FAILSAFE, f"bus connection lost for {now_s - self.bus_lost_since_s:.1f} s (failsafe."
                         f"bus_lost_s = {self.failsafe.bus_lost_s:g} s): a ground land or kill cannot reach it")
            return
        if self._land_request is not None:
            machine.fire(Event.FAILSAFE, self._land_request)
            return
        fs = self.failsafe
        grace_over = self.ticks > self._grace_ticks
        released = released_reason(st, now_s) if grace_over else None
        reason = land_reason(st, now_s, fs, in_profile=machine.mode in (AgentMode.PROFILE, AgentMode.EXCITE),
                             check_battery=self._check_battery, hold_ne_m=self.hold_ne_m)
        if reason is None and grace_over:
            reason = disarmed_reason(st, now_s)
        if released is not None:
            machine.fire(Event.RELEASED, released)
        elif reason is not None:
            machine.fire(Event.FAILSAFE, reason)
        elif machine.mode == AgentMode.CLIMB and now_s - machine.since_s > fs.climb_timeout_s:
            machine.fire(Event.FAILSAFE, f"climb did not settle at {self.plan.start_altitude_m:g} m within "
                         f"failsafe.climb_timeout_s = {fs.climb_timeout_s:g} s (at {-st.z_m:.2f} m, "
                         f"v_z {st.vz_mps:+.2f} m/s, thrust {self.thrust:.2f})")
        else:
            self.policy.check(self, now_s, st, nb_msg, self.nb_age_s)

    def _maybe_ready(self, now_s: float, st) -> None:
        near = abs(st.z_m - self.z_hold_m) < SETTLE_Z_M and abs(st.vz_mps) < SETTLE_VZ_MPS
        if self.machine.mode == AgentMode.CLIMB:
            self.ready_since_s = (self.ready_since_s or now_s) if near else None
            if self.ready_since_s is not None and now_s - self.ready_since_s > SETTLE_S:
                self.machine.fire(Event.SETTLED, f"at {-st.z_m:.2f} m, waiting for the profile")
            return
        self.policy.start(self, now_s)

    def _resume(self, now_s: float, why: str) -> None:
        """A ``resume`` command ends a *commanded* hold (a failsafe hold is not the operator's to end):
        a hold that interrupted the climb climbs again to the start altitude; the leader (or a solo
        drone) continues its profile where it paused (its clock is shifted by the hold); a follower
        re-enters its law, keeping what it learned, if its in-neighbour is fresh (else it stays)."""
        if self.machine.mode != AgentMode.HOLD or self._held_from is None:
            self.on_event("refused", action="resume", reason=f"no commanded hold (mode {self.machine.mode})")
            return
        before, since = self._held_from
        if before not in (AgentMode.CLIMB, AgentMode.READY) and self.neighbour is not None:
            if self.nb_msg is None or self.nb_age_s > self.failsafe.neighbour_stale_s:
                self.on_event("refused", action="resume", reason=f"in-neighbour {self.neighbour} is silent")
                return
            self.enter_law(self.nb_msg, why)
            self._held_from = None
            return
        self._held_from = None
        self.hold_cause = None
        if before in (AgentMode.CLIMB, AgentMode.READY):
            self.ready_since_s = None
            self.machine.fire(Event.RESUME_COMMAND, why, to=AgentMode.CLIMB)
        else:
            assert self.profile_t0 is not None, "a hold of the profile comes after its start"
            self.profile_t0 += now_s - since
            self.machine.fire(Event.RESUME_COMMAND, why, to=before)

    def _attach_command(self, drone: str, now_s: float, why: str) -> None:
        """An ``attach`` command: follow ``drone`` from now on, first among the candidates, if it
        is one of them and valid now (:meth:`candidate`); else refused (event ``refused``)."""
        ranked = getattr(self.policy, "candidates", ())
        mode = self.machine.mode
        got = None
        if not ranked:
            refusal: str | None = "not a follower"
        elif drone not in ranked:
            refusal = f"{drone} is not among its candidates ({', '.join(ranked)}): add it to network.fallbacks"
        elif mode not in (AgentMode.READY, AgentMode.PROFILE, AgentMode.HOLD):
            refusal = f"in mode {mode}"
        elif drone != self.neighbour and (got := self.candidate(drone)) is None:
            refusal = f"{drone} is not valid now (stale, offline, not in the profile, or its chain passes through here)"
        else:
            refusal = None
        if refusal is not None:
            self.on_event("refused", action="attach", neighbour=drone, reason=refusal)
            return
        self.policy.prefer(drone)
        if got is not None:
            msg, age_s = got
            self.attach(drone, msg, age_s, now_s, f"{why}: following {drone}")

    def _hold_position(self, st, dt_s: float) -> None:
        """Roll and pitch [deg] of the horizontal position hold (level when it is off or before
        the drone leaves the ground: an integrator must not wind up on the floor)."""
        if self.position_hold is None or self.hold_ne_m is None or self.machine.mode not in FLYING_MODES \
                or -st.z_m < 0.2:
            self.roll_deg = self.pitch_deg = 0.0
            return
        roll, pitch = self.position_hold.step(self.hold_ne_m, (st.north_m, st.east_m), (st.vn_mps, st.ve_mps),
                                              math.radians(self.yaw_hold_deg), dt_s)
        self.roll_deg, self.pitch_deg = math.degrees(roll), math.degrees(pitch)


def make_core(cfg: SwarmConfig, drone_id: str, policy, hover_thrust: float, v_ref_v: float | None,
              machine: ModeMachine, peers: PeerView, commands: CommandSlot, endless: bool = False) -> AgentCore:
    """The core of ``drone_id`` in the swarm ``cfg``: its controller stack
    (:func:`~swarmctl.agent.stack.build_controllers` on the config's settings), its plan
    (``cfg.profile``), the failsafes and the position hold of ``cfg``.

    Parameters
    ----------
    cfg : SwarmConfig
    drone_id : str
    policy : object
        The role (:func:`make_policy`).
    hover_thrust : float
        ``MPC_THR_HOVER`` the vehicle reported (or ``control.thrust.hover_thrust``).
    v_ref_v : float or None
        Battery voltage measured before arming [V].
    machine : ModeMachine
    peers : PeerView
    commands : CommandSlot
    endless : bool
        An endurance flight: the profile repeated until the role ends it.
    """
    controllers = build_controllers(ControllerParams.from_config(cfg), policy.law_kind, hover_thrust, v_ref_v,
                                    1.0 / cfg.loop_rate_hz)
    plan = FlightPlan(make_reference(cfg, endless=endless), cfg.profile.duration_s, cfg.profile.start_altitude_m,
                      cfg.loop_rate_hz, cfg.tick_on, endless=endless)
    pc = cfg.control.position
    hold = PositionHold(pc.kp_1ps2, pc.kd_1ps, pc.ki_1ps3, math.radians(pc.max_tilt_deg)) if pc.enabled else None
    d = cfg.control.dmrac
    ref_model = ReferenceModel(np.asarray(d.a_m, dtype=float), np.asarray(d.b_m, dtype=float))
    return AgentCore(drone_id, policy, controllers, plan, cfg.failsafe, ref_model, machine, peers, commands,
                     position_hold=hold)
