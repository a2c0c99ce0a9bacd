"""One drone's agent: lifecycle and the control tick.

Lifecycle (every transition logged with a reason)::

    connect -> preflight -> arm -> climb -> ready -> profile -> land -> landed
                                     \\-> hold (failsafe or command) -> land
    any state -> kill (ground command) / failed (link error: PX4's own failsafe takes over)
    any flying state -> released (PX4 left offboard: pilot or PX4 failsafe; the agent stops commanding)

* Every drone climbs to the start altitude with the altitude cascade (altitude P -> v_z PID).
* The leader waits until every follower reports ``ready`` on the bus, then flies the
  reference profile with its v_z PID and broadcasts its state x = [v_z, a_z], its control
  and the reference.
* A follower switches to its DMRAC law (eq. 6a when it hears the leader, eq. 10 when it
  hears a follower) when its in-neighbour is in ``profile``; the adaptive bias is reset so
  the switch is bumpless. When the in-neighbour's message is older than
  ``failsafe.neighbour_stale_s`` (since received, or since sent by its stamp:
  ``failsafe.neighbour_age``) it holds v_z = 0 with its local PID, resumes when fresh data
  returns, and lands when it stays stale for ``failsafe.neighbour_lost_s``.
* When the in-neighbour lands, so does the follower.

The tick is the only hot path: it reads latest-value slots (link telemetry, bus), runs pure
controllers and publishes one message; the loop then sends its setpoint and only after that
appends its log row. It runs every period (``tick_on: clock``) or when its input arrives
(``tick_on: data``, :mod:`swarmctl.tick_trigger`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, StateMsg
from swarmctl.config import SwarmConfig
from swarmctl.control.dmrac import FollowerFollowerLaw, LeaderFollowerLaw, ReferenceModel
from swarmctl.control.estimator import VerticalStateEstimator
from swarmctl.control.followers import FOLLOWER_LAWS, adaptive_config, make_follower_law, start_follower_law
from swarmctl.control.horizontal import PositionHold, tilt_cosine
from swarmctl.control.pid import PID, AltitudeCascade, PIDGains
from swarmctl.control.reference import PRBS, SquareWave
from swarmctl.control.thrust import ThrustMap
from swarmctl.failsafe import (
    LAND_RETRY_S,
    disarmed_reason,
    land_reason,
    land_retry_wanted,
    landing_taken_over_reason,
    released_reason,
    sync_lost_reason,
    sync_mean_square,
)
from swarmctl.flight_log import FlightLog
from swarmctl.graph import SwarmGraph
from swarmctl.heap import freeze_before_flight
from swarmctl.link.drone_link import DroneLink, LinkError
from swarmctl.model import nominal_companion_model
from swarmctl.modes import FLYING_MODES, AgentMode
from swarmctl.preflight import FAILSAFE_PARAMS, param_mismatches, same_param_value, unlisted_failsafe_params
from swarmctl.security.join import member_bus
from swarmctl.tick_trigger import DataTickTrigger

log = logging.getLogger(__name__)

#: Stopping commands, least to most severe: a pending command is replaced only by one at least as severe.
_SEVERITY = (CommandAction.HOLD, CommandAction.LAND, CommandAction.ABORT, CommandAction.KILL)

#: In-neighbour modes that end a follower's flight: it lands.
NEIGHBOUR_DOWN_MODES = frozenset({AgentMode.LAND, AgentMode.LANDED, AgentMode.FAILED, AgentMode.KILL,
                                  AgentMode.KILLED, AgentMode.RELEASED})

#: Period of the watch (status, state and a log row) while PX4 lands or flies the vehicle [s].
DESCENT_PERIOD_S = 0.1

#: Times the kill command is sent before the agent gives up (MAVSDK resends each one itself until its
#: command timeout): a kill lost on a lossy link is the operator's last resort lost.
KILL_ATTEMPTS = 3

#: Columns of every tick log; a drone flying an adaptive law appends one column per adaptive
#: parameter (:func:`log_columns`). Rows go on at 10 Hz while PX4 lands the vehicle (mode ``land``,
#: ``released``), until the ``landed`` row after touchdown and disarm; the agent commands nothing
#: then, so its control columns are empty. ``nb_age_s`` is the in-neighbour state's age since it
#: was received (the receiver's clock); ``nb_delay_s`` its age since it was sent (the receiver's
#: wall clock minus the sender's stamp: the relay's delay plus ``nb_age_s``, offset by the two
#: clocks' difference on different machines).
LOG_COLUMNS = [
    "t_s", "mode", "z_m", "vz_mps", "az_mps2", "r_mps", "vz_ref_mps", "nb_vz_mps", "nb_az_mps2", "nb_u_n",
    "nb_age_s", "sync_err_mps", "u_n", "thrust_norm", "gain_norm", "battery_v", "battery_remaining",
    "battery_current_a", "px4_mode", "armed", "tick_dt_s", "xm_vz_mps", "mocap_age_s",
    "north_m", "east_m", "roll_sp_deg", "pitch_sp_deg", "exc_n", "nb_delay_s",
]

#: Prefix of the adaptive-parameter columns, e.g. ``theta_k_x_vz`` (docs/control.md names them).
GAIN_COLUMN_PREFIX = "theta_"


def gain_names(law_kind: str) -> tuple[str, ...]:
    """Adaptive parameters of a law (``eq6a`` and ``mrac``: :class:`LeaderFollowerLaw`, ``eq10``:
    :class:`FollowerFollowerLaw`; the PID laws have none)."""
    if law_kind in ("eq6a", "mrac"):
        return LeaderFollowerLaw.names
    if law_kind == "eq10":
        return FollowerFollowerLaw.names
    return ()


def log_columns(law_kind: str) -> list[str]:
    """The tick-log header of a drone flying ``law_kind``: :data:`LOG_COLUMNS`, then one
    ``theta_<name>`` column per adaptive parameter."""
    return [*LOG_COLUMNS, *(GAIN_COLUMN_PREFIX + n for n in gain_names(law_kind))]


@dataclass(frozen=True)
class AgentResult:
    """How an agent's flight ended.

    Attributes
    ----------
    drone_id : str
    mode : str
        Final mode (landed, killed or failed).
    reason : str
        Why it ended there.
    landed : bool
        The vehicle reported on ground and disarmed at the end.
    ticks : int
        Control ticks run.
    log_path : str
        The tick log.
    """

    drone_id: str
    mode: str
    reason: str
    landed: bool
    ticks: int
    log_path: str


@dataclass(frozen=True)
class EnduranceLimits:
    """When an endurance flight (paper Experiment 4) ends.

    Attributes
    ----------
    critical_remaining : float
        Land when the remaining charge is at or below this fraction (PX4's BAT_CRIT_THR).
    tracking_error_mps : float
        Tracking fails when |v_z - v_z of the reference model| stays above this [m/s] ...
    tracking_time_s : float
        ... for this long [s].
    max_duration_s : float
        Safety cap on the profile time [s].
    """

    critical_remaining: float = 0.07
    tracking_error_mps: float = 0.3
    tracking_time_s: float = 3.0
    max_duration_s: float = 3600.0


def make_reference(cfg: SwarmConfig, endless: bool = False):
    """The v_z reference of the profile (NED; it starts by climbing: negative v_z first)."""
    p = cfg.profile
    duration = math.inf if endless else p.duration_s
    if p.kind == "prbs":
        return PRBS(amplitude=p.amplitude_mps, clock_period_s=p.period_s, duration_s=duration)
    if p.kind == "steps":  # one up-step then one down-step of the amplitude
        return SquareWave(amplitude_mps=-p.amplitude_mps, period_s=p.duration_s, duration_s=duration)
    return SquareWave(amplitude_mps=-p.amplitude_mps, period_s=p.period_s, duration_s=duration)


class Agent:
    """The agent of one drone.

    Parameters
    ----------
    cfg : SwarmConfig
        The swarm.
    drone_id : str
        Which drone this agent flies.
    broker_url : str
        MQTT broker of the swarm.
    run_dir : Path
        Folder for ``<drone>.csv`` and ``<drone>.events.jsonl``.
    solo : {None, 'pid', 'mrac', 'excite'}
        Fly alone, ignoring the graph: 'pid' is the leader's cascade, 'mrac' the eq. 6a law
        against a reference model integrated on board (the paper's Experiments 1 and 4),
        'excite' the identification flight: altitude hold with ``excitation`` added to its
        force (mode ``excite``).
    endurance : EnduranceLimits or None
        Repeat the profile until the battery is critical or tracking fails.
    dry_run : bool
        Connect, check health and PX4 parameters (verify only, nothing is set), then stop
        without arming (mode ``checked``).
    excitation : object with ``value(t_s) -> float`` and ``duration_s``, optional
        ``solo='excite'``: the force [N] (NED dF_z) added to the altitude hold.
    wait_for_go : bool
        The common start: once healthy, wait disarmed in mode ``standby`` for a ``go`` (a
        ground-station command on the bus, or :meth:`go` in-process) instead of arming at once;
        any other command or Ctrl-C while waiting ends the agent without arming.
    go_timeout_s : float or None
        Longest wait for the go [s] (None: no limit); then the agent fails without arming.
    link : DroneLink-like, optional
        The vehicle (default: a :class:`DroneLink` to the drone's ``url``). Anything with its
        ``state`` (a :class:`~swarmctl.vehicle_state.VehicleState`) and its coroutines flies: the
        tick's tests give a fake.
    bus : PeerBus-like, optional
        The swarm's bus (default: this drone's member :class:`~swarmctl.bus.peer_bus.PeerBus` on
        ``broker_url``); the tick's tests give a fake.
    clock : callable, optional
        The monotonic clock [s] that stamps mode changes (default ``time.monotonic``, the clock of
        the tick's ``now``); the tick's tests give their simulated time.
    wall_clock : callable, optional
        The wall clock [s] that stamps the states it sends and the log rows, and against which the
        in-neighbour's stamps are judged (default ``time.time``); the tick's tests give theirs.
    """

    def __init__(self, cfg: SwarmConfig, drone_id: str, broker_url: str, run_dir: Path,
                 solo: str | None = None, endurance: EnduranceLimits | None = None, dry_run: bool = False,
                 excitation=None, wait_for_go: bool = False, go_timeout_s: float | None = None,
                 link=None, bus=None, clock=time.monotonic, wall_clock=time.time) -> None:
        self.cfg = cfg
        self.wait_for_go = wait_for_go
        self.go_timeout_s = go_timeout_s
        self._go = asyncio.Event()
        self.drone = cfg.drone(drone_id)
        self.graph = SwarmGraph.from_config(cfg)
        self.solo = solo
        self.endurance = endurance
        self.dry_run = dry_run
        self.excitation = excitation
        if (solo == "excite") != (excitation is not None):
            raise ValueError("solo='excite' needs an excitation, and only it")
        self.exc_n = 0.0
        self.tick_row: list = []  # the last tick's log row, in LOG_COLUMNS order
        self.is_leader = self.drone.role == "leader" and solo is None
        if solo is not None:
            self.neighbour, self.law_kind, self.followers = None, solo, []
        else:
            self.neighbour = None if self.is_leader else self.graph.in_neighbours(drone_id)[0]
            self.law_kind = self.graph.law(drone_id)
            self.followers = [d.id for d in cfg.drones if d.role == "follower"] if self.is_leader else []
        watch = [self.neighbour] if self.neighbour else []
        # keys/TLS of cfg.security; the leader needs its followers' modes only (their status)
        self.bus = bus if bus is not None else member_bus(cfg, broker_url, drone_id, watch, role=self.drone.role,
                                                          status_only=self.followers)
        self.link = link if link is not None else DroneLink(drone_id, self.drone.url, self.drone.system_id)
        self.flog = FlightLog(Path(run_dir) / f"{drone_id}.csv", log_columns(self.law_kind))
        self._n_gains = len(gain_names(self.law_kind))
        self.mocap = None  # DroneMocap when mocap.source is natnet (poses to PX4; z, v_z to the tick)
        if cfg.mocap.source == "natnet":
            from swarmctl.mocap.bridge import DroneMocap

            self.mocap = DroneMocap(cfg.mocap, drone_id, self.drone.rigid_body)
        self.dt_s = 1.0 / cfg.loop_rate_hz
        self.mode = AgentMode.INIT
        self.reason = ""
        self._clock = clock
        self._wall_clock = wall_clock
        self._mode_since = clock()  # when the current mode began [s, monotonic]
        self.ticks = 0
        self.seq = 0
        self.u_n = 0.0
        self.thrust = 0.0
        self.r_mps = 0.0
        self.sync_err_mps = math.nan
        self.reference = make_reference(cfg, endless=endurance is not None)
        d = cfg.control.dmrac
        self.ref_model = ReferenceModel(np.array(d.a_m), np.array(d.b_m))
        self.x_m = np.zeros(2)
        self._track_bad_since: float | None = None
        self.profile_t0: float | None = None
        self.z_hold_m = 0.0
        self.yaw_hold_deg = 0.0  # heading at arming, held for the whole flight [deg]
        pc = cfg.control.position
        self.position_hold = PositionHold(pc.kp_1ps2, pc.kd_1ps, pc.ki_1ps3, math.radians(pc.max_tilt_deg)) \
            if pc.enabled else None
        self.hold_ne_m = tuple(self.drone.hold_ned_m) if self.drone.hold_ned_m is not None else None
        self.roll_deg = 0.0
        self.pitch_deg = 0.0
        self.estimator = VerticalStateEstimator(cutoff_hz=5.0)
        self._last_pv_t = 0.0
        self._ready_since: float | None = None
        self._stale_since: float | None = None
        self._wake: asyncio.Future | None = None  # tick_on data: resolved when the tick's input arrives
        self._trigger = DataTickTrigger(self.dt_s)  # tick_on data: when the next tick runs
        self._last_nb_msg = None  # the in-neighbour message the last tick read
        self._law_started = False
        self._sync_ms = 0.0  # running mean square of the v_z error to the in-neighbour in the law [m^2/s^2]
        self._nb_hover_u_n: float | None = None  # in-neighbour's control while it hovered (ready) [N]
        self._pending_cmd: CommandAction | None = None
        self._pending_why = ""
        self._resume_why: str | None = None  # a resume command waiting for the next tick (its sender)
        self._held_from: tuple[str, float] | None = None  # commanded hold: (mode it interrupted, monotonic start)
        self._handed_over = False  # setpoints stopped for PX4 or a pilot (_watch_released): never taken back
        self._px4_seen = ("", "")  # (PX4 mode, STATUSTEXT) last put in the retained status
        self._stop = asyncio.Event()
        self.law = None
        self.cascade: AltitudeCascade | None = None
        self.thrust_map: ThrustMap | None = None

    # ------------------------------------------------------------------ transitions

    def set_mode(self, mode: AgentMode, reason: str) -> None:
        """Change mode, log why, and tell the bus."""
        mode = AgentMode(mode)
        if mode == self.mode:
            return
        log.info("%s: %s -> %s (%s)", self.drone.id, self.mode, mode, reason)
        self.flog.event("mode", drone=self.drone.id, old=self.mode, new=mode, reason=reason)
        self.mode, self.reason = mode, reason
        self._mode_since = self._clock()
        self.bus.update_status(mode=mode, reason=reason, **self._vehicle_status())

    def _vehicle_status(self) -> dict:
        """Armed flag, battery, PX4 mode and latest STATUSTEXT for the retained status (the bus
        publishes bad values as null)."""
        st = self.link.state
        return {"armed": st.armed, "battery_v": st.battery_v, "battery_pct": st.battery_remaining * 100.0,
                "px4_mode": st.flight_mode, "statustext": st.last_status_text}

    def request_stop(self, action: CommandAction = CommandAction.LAND, why: str = "Ctrl-C") -> None:
        """Ask the agent to land (or hold, or kill) at its next tick (Ctrl-C, ground command)."""
        if self._pending_cmd is None or _SEVERITY.index(action) >= _SEVERITY.index(self._pending_cmd):
            self._pending_cmd = action
            self._pending_why = why
        self._resume_why = None  # a resume sent before this stop is superseded by it
        self._stop.set()

    def go(self, why: str = "in-process") -> None:
        """The common start: an agent waiting in ``standby`` arms and flies; ignored (and logged) in
        any other mode, so a late or repeated go changes nothing."""
        if self.mode != AgentMode.STANDBY or self._go.is_set():
            self.flog.event("go", ignored=f"in mode {self.mode}", note=why)
            return
        self.flog.event("go", note=why)
        self._go.set()

    def _on_command(self, cmd) -> None:
        self.flog.event("command", action=str(cmd.action), sender=cmd.sender, target=cmd.target)
        if cmd.action is CommandAction.GO:
            self.go(f"from {cmd.sender}")
        elif cmd.action is CommandAction.RESUME:
            self._resume_why = f"from {cmd.sender}"
        else:
            self.request_stop(cmd.action, f"from {cmd.sender}")

    # ------------------------------------------------------------------ lifecycle

    async def run(self) -> AgentResult:
        """Fly the whole lifecycle; always ends landed, killed or failed (never raises LinkError)."""
        self.bus.on_command = self._on_command
        await self.bus.start()
        try:
            await self._preflight()
            if self.mode != AgentMode.CHECKED:
                await self._fly()
        except LinkError as err:
            self.set_mode(AgentMode.FAILED, str(err))
        except asyncio.CancelledError:
            self.reason = "cancelled"
            raise
        except Exception as err:  # a bug: the log says so before the landing :meth:`_finish` starts
            self.set_mode(AgentMode.FAILED, f"agent error: {err!r}")
            raise
        finally:
            with contextlib.suppress(Exception):
                await asyncio.shield(self._finish())
        landed = self.link.state.landed_state == "ON_GROUND" and not self.link.state.armed
        return AgentResult(self.drone.id, self.mode, self.reason, landed, self.ticks, str(self.flog.path))

    async def _preflight(self) -> None:
        fs = self.cfg.failsafe
        self.set_mode(AgentMode.CONNECT, f"connecting to {self.drone.url} (system id {self.drone.system_id})")
        await self.link.connect(fs.connect_timeout_s)
        if not await self.bus.wait_connected(fs.connect_timeout_s):
            raise LinkError(f"{self.drone.id}: MQTT broker {self.bus.address} not reachable")
        await self._check_px4_params()
        if self.mocap is not None:  # before health: a mocap-only PX4 needs vision to get a position
            m = self.cfg.mocap
            first = await self.mocap.start(self.link, fs.connect_timeout_s)
            self.flog.event("mocap", what="started", body=self.drone.rigid_body, server=f"{m.server}:{m.command_port}",
                            z_m=first.z_m, forward_rate_hz=m.forward_rate_hz, use_for_control=m.use_for_control)
        self.set_mode(AgentMode.PREFLIGHT, "waiting for PX4 to be armable with a valid local position")
        await self.link.wait_healthy(fs.connect_timeout_s)
        await self._record_autopilot_version()
        data_driven = self.cfg.tick_on == "data"  # then the stream is the tick's clock: at the loop rate
        position_hz = self.cfg.loop_rate_hz if data_driven else max(50.0, self.cfg.loop_rate_hz)
        await self.link.set_rates(position_hz=position_hz, battery_hz=10.0)
        tc = self.cfg.control.thrust
        hover = tc.hover_thrust
        if hover is None:
            hover = await self.link.read_param_float("MPC_THR_HOVER")
            self.flog.event("param", name="MPC_THR_HOVER", value=hover)
        v_ref = self.link.state.battery_v if tc.voltage_compensation else None
        if v_ref is not None and not (math.isfinite(v_ref) and v_ref > 0):
            v_ref = None
        self.thrust_map = ThrustMap(tc.mass_nominal_kg, hover, tc.thrust_min, tc.thrust_max, v_full_v=v_ref)
        u_lo, u_hi = self.thrust_map.dfz_limits(v_ref)
        g = self.cfg.leader_gains()
        lc = self.cfg.control.leader
        self.cascade = AltitudeCascade(PID(PIDGains(g.kp, g.ki, g.kd, g.tau_f_s), u_min=u_lo, u_max=u_hi),
                                       kz_per_s=lc.altitude_kp_1ps, vz_limit_mps=lc.vz_limit_mps)
        if self.law_kind in FOLLOWER_LAWS:
            self.law = make_follower_law(self.law_kind, adaptive_config(self.cfg, u_lo, u_hi), u_lo, u_hi,
                                         nominal=nominal_companion_model(*self.cfg.nominal_model()),
                                         theta0=self.cfg.control.dmrac.theta0)
        st = self.link.state
        if math.isfinite(st.battery_remaining) and st.battery_remaining < self.cfg.failsafe.battery_land_remaining:
            raise LinkError(f"{self.drone.id}: battery at {st.battery_remaining:.0%}, below "
                            f"failsafe.battery_land_remaining: not arming")
        if self._stop.is_set():
            raise LinkError(f"{self.drone.id}: stop requested before takeoff")
        if self.dry_run:
            self.set_mode(AgentMode.CHECKED, f"dry run: connected, healthy, PX4 parameters as required, hover thrust "
                          f"{hover:.3f}, battery {st.battery_v:.2f} V; not arming")
            return
        if self.wait_for_go:
            await self._standby(f"healthy, MPC_THR_HOVER={hover:.3f}, battery {st.battery_v:.2f} V")
        frozen = freeze_before_flight()  # full GC passes out of the flight (swarmctl.heap)
        log.debug("%s: %d objects frozen out of the garbage collector", self.drone.id, frozen)
        st = self.link.state
        self.set_mode(AgentMode.ARM, f"healthy, MPC_THR_HOVER={hover:.3f}, battery {st.battery_v:.2f} V")
        self.z_hold_m = -self.cfg.profile.start_altitude_m
        self.yaw_hold_deg = self.link.state.yaw_deg if math.isfinite(self.link.state.yaw_deg) else 0.0
        if self.hold_ne_m is None:  # hold where it takes off
            self.hold_ne_m = (self.link.state.north_m, self.link.state.east_m)
        # Offboard first, then arm (PX4's own recommendation): PX4 checks arming for the mode it is in,
        # and its default Hold needs a global position that an indoor, mocap-positioned vehicle lacks.
        await self.link.start_offboard(self.thrust_map.thrust_min, yaw_deg=self.yaw_hold_deg)
        await self.link.arm(timeout_s=fs.connect_timeout_s)
        self.set_mode(AgentMode.CLIMB, f"offboard: climbing to {self.cfg.profile.start_altitude_m:g} m")

    async def _standby(self, why: str) -> None:
        """Healthy and disarmed: wait for the go (the retained status says ``standby`` and is
        refreshed every second), then check health and battery again.

        Raises
        ------
        LinkError
            A stop (command, Ctrl-C) or ``go_timeout_s`` came first, or the vehicle is no longer fit
            to fly when the go comes; nothing was armed.
        """
        self.set_mode(AgentMode.STANDBY, f"{why}: waiting for the go")
        deadline = math.inf if self.go_timeout_s is None else time.monotonic() + self.go_timeout_s
        while not self._go.is_set():
            if self._stop.is_set():
                raise LinkError(f"{self.drone.id}: stop requested before takeoff "
                                f"({self._pending_cmd.value if self._pending_cmd else 'stop'} {self._pending_why})")
            if time.monotonic() > deadline:
                raise LinkError(f"{self.drone.id}: no go within {self.go_timeout_s:g} s: not arming")
            self.bus.update_status(**self._vehicle_status())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._go.wait(), 1.0)
        await self.link.wait_healthy(self.cfg.failsafe.connect_timeout_s)
        st = self.link.state
        if math.isfinite(st.battery_remaining) and st.battery_remaining < self.cfg.failsafe.battery_land_remaining:
            raise LinkError(f"{self.drone.id}: battery at {st.battery_remaining:.0%}, below "
                            f"failsafe.battery_land_remaining: not arming")

    async def _record_autopilot_version(self) -> None:
        """The vehicle's software (AUTOPILOT_VERSION) into the event log, for the run's record."""
        try:
            version = await self.link.read_version()
        except LinkError as err:
            self.flog.event("autopilot", error=str(err))
            return
        self.flog.event("autopilot", **dataclasses.asdict(version))

    async def _download_ulog(self) -> None:
        """After touchdown: the vehicle's newest PX4 log into ``<run>/px4/<drone>.ulg`` (``ulog.download``),
        bounded by ``ulog.timeout_s``; the outcome goes to the event log, never into the flight's result."""
        dest = self.flog.path.parent / "px4" / f"{self.drone.id}.ulg"
        dest.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        try:
            got = await self.link.download_latest_log(str(dest), self.cfg.ulog.timeout_s)
        except LinkError as err:
            self.flog.event("ulog", error=str(err))
            return
        self.flog.event("ulog", **dataclasses.asdict(got), seconds=round(time.monotonic() - t0, 1))

    async def _check_px4_params(self) -> None:
        """Set (policy ``set``, not in a dry run) and verify the config's ``px4_params``; log the
        failsafe-relevant ones it does not list. LinkError naming the parameter when one differs."""
        required = self.cfg.px4_params
        setting = self.cfg.px4_param_policy == "set" and not self.dry_run
        actual: dict[str, float] = {}
        for name, want in required.items():
            try:
                value = await self.link.read_param(name)
                if setting and not same_param_value(value, want):
                    await self.link.write_param(name, want)
                    self.flog.event("param", name=name, old=value, new=want, action="set")
                    value = await self.link.read_param(name)
            except LinkError as err:
                self.flog.event("param", name=name, error=str(err))
                continue
            actual[name] = value
        for name in unlisted_failsafe_params(required):
            try:
                value = await self.link.read_param(name)
            except LinkError:
                continue
            self.flog.event("param", name=name, value=value, note=f"not in px4_params: {FAILSAFE_PARAMS[name]}")
        bad = param_mismatches(required, actual)
        if bad:
            raise LinkError(f"{self.drone.id}: {'; '.join(bad)}: not arming")
        if required:
            self.flog.event("param", verified=dict(actual), policy=self.cfg.px4_param_policy)

    async def _fly(self) -> None:
        data_driven = self.cfg.tick_on == "data"
        if data_driven:  # wake the loop when the tick's input arrives (cfg.tick_on)
            if self.neighbour is not None:
                self.bus.on_state = lambda drone, _msg: self._input_arrived() if drone == self.neighbour else None
            elif self.mocap is not None and self.cfg.mocap.use_for_control:
                self.mocap.bridge.on_pose = lambda _drone: self._input_arrived()
            else:
                self.link.on_position = self._input_arrived
        next_t = time.monotonic()
        last_t = next_t
        while self.mode in FLYING_MODES:
            now = time.monotonic()
            self._tick(now, now - last_t)
            last_t = now
            await self.link.set_attitude(self.roll_deg, self.pitch_deg, self.yaw_hold_deg, self.thrust)
            self.flog.row(self.tick_row)
            if data_driven:
                await self._wait_for_input(now)
                continue
            next_t += self.dt_s
            delay = next_t - time.monotonic()
            if delay < -self.dt_s:  # fell behind by more than a tick: do not try to catch up
                next_t = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))
        if self.mode == AgentMode.LAND:
            await self._land()
        elif self.mode == AgentMode.RELEASED:
            await self._watch_released()

    def _input_arrived(self) -> None:
        """A new input of the tick (``tick_on: data``): wake :meth:`_wait_for_input`."""
        if self._wake is not None and not self._wake.done():
            self._wake.set_result(None)

    def _input_is_new(self) -> bool:
        """Whether the tick's input changed since the last tick read it."""
        if self.neighbour is not None:
            nb = self.bus.latest(self.neighbour)
            return nb is not None and nb[0] is not self._last_nb_msg
        if self.mocap is not None and self.cfg.mocap.use_for_control:
            return self.mocap.bridge.vertical(self.drone.id).received_s != self._last_pv_t
        return self.link.state.pv_time_s != self._last_pv_t

    async def _wait_for_input(self, tick_t: float) -> None:
        """Until the next tick of ``tick_on: data`` after the tick at ``tick_t`` [s, monotonic]
        (:class:`~swarmctl.tick_trigger.DataTickTrigger`)."""
        loop = asyncio.get_running_loop()
        while (wake_s := self._trigger.next_wake(time.monotonic(), tick_t, self._input_is_new())) is not None:
            self._wake = loop.create_future()
            timer = loop.call_at(loop.time() + (wake_s - time.monotonic()), self._input_arrived)
            try:
                await self._wake
            finally:
                timer.cancel()
                self._wake = None

    # ------------------------------------------------------------------ the tick

    def _tick(self, now: float, tick_dt_s: float) -> None:
        st = self.link.state
        fs = self.cfg.failsafe
        self.ticks += 1
        mocap = self.mocap.control_sample(now) if self.mocap is not None else None
        if mocap is not None:  # mocap.use_for_control: z and v_z (NED) from mocap, not PX4's estimate
            st = replace(st, z_m=mocap.z_m, vz_mps=mocap.vz_mps)
        sample_t = mocap.received_s if mocap is not None else st.pv_time_s
        if sample_t != self._last_pv_t:  # new sample: update the [v_z, a_z] estimate
            dt = sample_t - self._last_pv_t if self._last_pv_t else self.dt_s
            self.estimator.update(st.vz_mps, min(max(dt, 0.2 * self.dt_s), 5 * self.dt_s))
            self._last_pv_t = sample_t
        x = self.estimator.state
        nb = self.bus.latest(self.neighbour) if self.neighbour else None
        nb_msg, nb_rx_age = (nb if nb is not None else (None, math.inf))
        nb_age = self._neighbour_age(nb)  # what the failsafes judge
        self._last_nb_msg = nb_msg
        if nb_msg is not None and nb_msg.mode == AgentMode.READY:
            self._nb_hover_u_n = nb_msg.u_n

        self._check_failsafes(now, st, fs, nb_msg, nb_age)
        dt = self.dt_s  # tick_on data: the interval the input set, within [0.5, 2] periods
        if self.cfg.tick_on == "data" and tick_dt_s > 0.0:
            dt = min(max(tick_dt_s, 0.5 * self.dt_s), 2.0 * self.dt_s)
        vz_ref = math.nan
        if self.mode == AgentMode.CLIMB or self.mode == AgentMode.READY:
            self.u_n = self.cascade.step_altitude(self.z_hold_m, st.z_m, x[0], dt)
            vz_ref = self.cascade.last_vz_ref_mps
            self._maybe_ready(now, st)
        elif self.mode == AgentMode.HOLD:
            self.u_n = self.cascade.step_velocity(0.0, x[0], dt)
            vz_ref = self.r_mps = 0.0  # broadcast r = 0: a follower's feed-forward must not track a frozen step
        elif self.mode == AgentMode.EXCITE:  # identification: altitude hold + excitation on the force
            t = now - self.profile_t0
            if t >= self.excitation.duration_s:
                self.set_mode(AgentMode.LAND, f"excitation done after {t:.1f} s")
            self.exc_n = self.excitation.value(t)
            self.u_n = self.cascade.step_altitude(self.z_hold_m, st.z_m, x[0], dt) + self.exc_n
            vz_ref = self.cascade.last_vz_ref_mps
        elif self.mode == AgentMode.PROFILE and self.neighbour is None:  # the leader, or a solo drone
            t = now - self.profile_t0
            if self.endurance is None and t >= self.cfg.profile.duration_s:
                self.set_mode(AgentMode.LAND, f"profile done after {t:.1f} s")
            self.r_mps = self.reference.value(t)
            self.x_m = self.ref_model.step(self.x_m, self.r_mps, dt)
            if self.law_kind == "mrac":
                self.u_n = self.law.step(x, self.x_m, self.r_mps, dt)
            else:
                self.u_n = self.cascade.step_velocity(self.r_mps, x[0], dt)
            vz_ref = self.r_mps
            if self.endurance is not None:
                self._check_endurance(now, t, x, st)
        elif self.mode == AgentMode.PROFILE:
            self.r_mps = nb_msg.r_mps
            if self.law_kind == "eq6a":
                self.u_n = self.law.step(x, np.array(nb_msg.x), nb_msg.r_mps, dt)
            else:
                self.u_n = self.law.step(x, np.array(nb_msg.x), nb_msg.u_n, dt)
        if nb_msg is not None:
            self.sync_err_mps = x[0] - nb_msg.x[0]
            if self.mode == AgentMode.PROFILE:  # a follower flying its law (the leader hears nobody)
                self._sync_ms = sync_mean_square(self._sync_ms, self.sync_err_mps, dt, fs.sync_window_s)
        self._hold_position(st, dt)
        v_now = st.battery_v if math.isfinite(st.battery_v) else None
        tilt = tilt_cosine(math.radians(self.roll_deg), math.radians(self.pitch_deg))
        thrust = self.thrust_map.to_thrust_norm(self.u_n, v_now, tilt)
        self.thrust = thrust if math.isfinite(thrust) else self.thrust_map.to_thrust_norm(0.0, v_now)
        gain_norm = self.law.gain_norm if self.law is not None else 0.0
        self._publish_state(st, x, gain_norm)
        px4_seen = (st.flight_mode, st.last_status_text)
        if self.ticks % max(1, round(self.cfg.loop_rate_hz)) == 0 or px4_seen != self._px4_seen:
            self._px4_seen = px4_seen  # the retained status: once a second, and at once on PX4 news
            self.bus.update_status(**self._vehicle_status())
        wall_s = self._wall_clock()
        self.tick_row = [  # written by the loop once the setpoint is out (formatting: ~15 us)
            wall_s, self.mode, st.z_m, st.vz_mps, float(x[1]), self.r_mps, vz_ref,
            nb_msg.x[0] if nb_msg else math.nan, nb_msg.x[1] if nb_msg else math.nan,
            nb_msg.u_n if nb_msg else math.nan, nb_rx_age if nb_msg else math.nan, self.sync_err_mps,
            float(self.u_n), float(self.thrust), float(gain_norm), st.battery_v, st.battery_remaining,
            st.battery_current_a, st.flight_mode, int(st.armed), tick_dt_s,
            float(self.x_m[0]) if self.profile_t0 is not None and self.neighbour is None else math.nan,
            self.mocap.age_s(now) if self.mocap is not None else math.nan,
            st.north_m, st.east_m, self.roll_deg, self.pitch_deg, self.exc_n,
            wall_s - nb_msg.t_s if nb_msg else math.nan, *self._gain_values(),
        ]

    def _gain_values(self) -> list[float]:
        """The adaptive parameters, in the order of the ``theta_*`` columns (nan before the law exists)."""
        if self.law is None:
            return [math.nan] * self._n_gains
        return [float(v) for v in self.law.theta]

    def _log_descent_row(self, dt_s: float) -> None:
        """One tick-log row while PX4 flies the vehicle down (``land``, ``released``) and the final
        ``landed`` one: the vehicle's telemetry; the agent commands nothing, so u, thrust, the
        reference and the neighbour columns are empty."""
        st = self.link.state
        nan = math.nan
        self.flog.row([
            self._wall_clock(), self.mode, st.z_m, st.vz_mps, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
            float(self.law.gain_norm) if self.law is not None else nan, st.battery_v, st.battery_remaining,
            st.battery_current_a, st.flight_mode, int(st.armed), dt_s, nan,
            self.mocap.age_s(time.monotonic()) if self.mocap is not None else nan,
            st.north_m, st.east_m, nan, nan, nan, nan, *self._gain_values(),
        ])

    def _hold_position(self, st, dt_s: float) -> None:
        """Roll and pitch [deg] of the horizontal position hold (level when it is off or before
        the drone leaves the ground: an integrator must not wind up on the floor)."""
        if self.position_hold is None or self.hold_ne_m is None or self.mode not in FLYING_MODES \
                or -st.z_m < 0.2:
            self.roll_deg = self.pitch_deg = 0.0
            return
        roll, pitch = self.position_hold.step(self.hold_ne_m, (st.north_m, st.east_m), (st.vn_mps, st.ve_mps),
                                              math.radians(self.yaw_hold_deg), dt_s)
        self.roll_deg, self.pitch_deg = math.degrees(roll), math.degrees(pitch)

    def _critical_battery(self, st) -> str | None:
        """Why an endurance flight lands on its battery (its own limit, in every flying mode), or None."""
        lim = self.endurance
        if math.isfinite(st.battery_remaining) and st.battery_remaining <= lim.critical_remaining:
            return (f"critical battery: {st.battery_remaining:.1%} <= {lim.critical_remaining:.0%} "
                    f"at {st.battery_v:.2f} V")
        return None

    def _check_endurance(self, now: float, t: float, x, st) -> None:
        lim = self.endurance
        if why := self._critical_battery(st):
            self.set_mode(AgentMode.LAND, f"{why} after {t:.1f} s")
        elif t > lim.max_duration_s:
            self.set_mode(AgentMode.LAND, f"endurance cap of {lim.max_duration_s:g} s reached")
        elif abs(x[0] - self.x_m[0]) > lim.tracking_error_mps:
            self._track_bad_since = self._track_bad_since or now
            if now - self._track_bad_since > lim.tracking_time_s:
                self.set_mode(AgentMode.LAND, f"tracking failed: |v_z error| > {lim.tracking_error_mps:g} m/s for "
                              f"{lim.tracking_time_s:g} s after {t:.1f} s")
        else:
            self._track_bad_since = None

    def _publish_state(self, st, x, gain_norm: float) -> None:
        """Broadcast the state the laws compare on (x = [v_z, a_z]), u, r and the mode."""
        self.seq += 1
        self.bus.publish_state(StateMsg(
            SCHEMA_VERSION, self.drone.id, self.seq, self._wall_clock(), (float(x[0]), float(x[1])),
            float(st.z_m) if math.isfinite(st.z_m) else 0.0, float(self.u_n), float(self.r_mps), self.mode,
            battery_v=float(st.battery_v) if math.isfinite(st.battery_v) else None,
            thrust_norm=float(self.thrust),
            sync_err=float(self.sync_err_mps) if math.isfinite(self.sync_err_mps) else None,
            gain_norm=float(gain_norm)))

    def _publish_descent(self) -> None:
        """While PX4 lands or holds the vehicle: its telemetry at 10 Hz, so the ground station sees it."""
        st = self.link.state
        self.bus.update_status(**self._vehicle_status())
        if math.isfinite(st.vz_mps):
            self.u_n, self.r_mps, self.sync_err_mps = 0.0, 0.0, math.nan
            self._publish_state(st, (st.vz_mps, 0.0), self.law.gain_norm if self.law is not None else 0.0)

    def _maybe_ready(self, now: float, st) -> None:
        near = abs(st.z_m - self.z_hold_m) < 0.15 and abs(st.vz_mps) < 0.15
        if self.mode == AgentMode.CLIMB:
            self._ready_since = (self._ready_since or now) if near else None
            if self._ready_since is not None and now - self._ready_since > 1.0:
                self.set_mode(AgentMode.READY, f"at {-st.z_m:.2f} m, waiting for the profile")
            return
        if self.solo == "excite":
            self.profile_t0 = now
            self.set_mode(AgentMode.EXCITE, f"injecting the excitation on F_z for {self.excitation.duration_s:g} s")
        elif self.solo is not None:
            self.profile_t0 = now
            self.x_m = self.estimator.state.copy()
            if self.law_kind == "mrac":  # bumpless: the law starts from the hover force of the PID
                self.law.reset_bias(self.u_n, self.estimator.state, 0.0)
            self.set_mode(AgentMode.PROFILE, f"flying alone ({self.solo})")
        elif self.is_leader:
            modes = {f: (s.mode if (s := self.bus.status_of(f)) else "unknown") for f in self.followers}
            waited = now - self._ready_since
            if all(m in (AgentMode.READY, AgentMode.PROFILE, AgentMode.HOLD) for m in modes.values()) or waited > 30.0:
                why = "all followers ready" if waited <= 30.0 else f"followers not ready after 30 s: {modes}"
                self.profile_t0 = now
                self.set_mode(AgentMode.PROFILE, why)
        else:
            nb = self.bus.latest(self.neighbour)
            if nb is not None and nb[0].mode == AgentMode.PROFILE \
                    and self._neighbour_age(nb) < self.cfg.failsafe.neighbour_stale_s:
                self._enter_law(nb[0], "in-neighbour started the profile")

    def _neighbour_age(self, latest) -> float:
        """The age [s] the failsafes judge of the in-neighbour's latest state (``bus.latest``: the
        state and its age since received; ``None``: never heard, inf). With ``failsafe.neighbour_age:
        sent`` it is the larger of that and the time since the sender stamped it, so that a relay
        that lags shows (a broker short of CPU delivered states seconds old, each fresh on receipt)."""
        if latest is None:
            return math.inf
        msg, received_age_s = latest
        if self.cfg.failsafe.neighbour_age == "received":
            return received_age_s
        return max(received_age_s, self._wall_clock() - msg.t_s)

    def _enter_law(self, nb_msg, why: str) -> None:
        """Switch to the DMRAC law. The first time, its bias is set so that the law's output at the
        hover it is leaving (reference 0; for eq. 10 no error and the neighbour's control while it
        hovered) equals the hover control of the local PID: a bumpless switch that keeps the law's
        feed-forward on r / u_1 (the neighbour's first profile samples already carry its step). On a resume
        after a stale-neighbour hold the learned parameters are kept as they are."""
        if not self._law_started:  # eq. 10: the neighbour's control while it hovered, not its first profile sample
            u1 = self._nb_hover_u_n if self._nb_hover_u_n is not None else nb_msg.u_n
            start_follower_law(self.law, self.u_n, self.estimator.state, u1)
            self._law_started = True
        self._sync_ms = 0.0  # judged from the law's (re)start: a hold's v_z = 0 is not the law's error
        self.set_mode(AgentMode.PROFILE, why)

    def _check_failsafes(self, now: float, st, fs, nb_msg, nb_age: float) -> None:
        if self._pending_cmd is not None:
            cmd, self._pending_cmd = self._pending_cmd, None
            mode = {CommandAction.KILL: AgentMode.KILL, CommandAction.HOLD: AgentMode.HOLD}.get(cmd, AgentMode.LAND)
            if mode == AgentMode.HOLD and self.mode in FLYING_MODES:
                if self._held_from is None:  # a failsafe hold only ever interrupts the profile
                    self._held_from = (AgentMode.PROFILE if self.mode == AgentMode.HOLD else self.mode, now)
                if self.mode == AgentMode.PROFILE:
                    self._velocity_pid_takes_over()
            self.set_mode(mode, f"{cmd.value} command ({self._pending_why})")
            return
        if self._resume_why is not None:
            why, self._resume_why = self._resume_why, None
            self._resume(now, nb_msg, nb_age, f"resume command ({why})")
        if self.mode not in FLYING_MODES:
            return
        if self.mocap is not None and self._check_mocap(now):
            return
        grace_over = self.ticks > 2 * self.cfg.loop_rate_hz  # 2 s
        released = released_reason(st, now) if grace_over else None
        reason = land_reason(st, now, fs, in_profile=self.mode in (AgentMode.PROFILE, AgentMode.EXCITE),
                             check_battery=self.endurance is None)
        if reason is None and self.endurance is not None and self.mode != AgentMode.PROFILE:
            reason = self._critical_battery(st)  # a hold in an endurance flight (its profile checks it)
        if reason is None and grace_over:
            reason = disarmed_reason(st, now)
        if released is not None:
            self.set_mode(AgentMode.RELEASED, released)
        elif reason is not None:
            self.set_mode(AgentMode.LAND, reason)
        elif self.mode == AgentMode.CLIMB and now - self._mode_since > fs.climb_timeout_s:
            self.set_mode(AgentMode.LAND, f"climb did not settle at {self.cfg.profile.start_altitude_m:g} m within "
                          f"failsafe.climb_timeout_s = {fs.climb_timeout_s:g} s (at {-st.z_m:.2f} m, "
                          f"v_z {st.vz_mps:+.2f} m/s, thrust {self.thrust:.2f})")
        elif self.neighbour is not None and self.mode in (AgentMode.READY, AgentMode.PROFILE, AgentMode.HOLD):
            self._check_neighbour(now, nb_msg, nb_age, fs)
            if self.mode == AgentMode.PROFILE and (lost := sync_lost_reason(self._sync_ms, fs, self.neighbour)):
                self.set_mode(AgentMode.LAND, lost)

    def _velocity_pid_takes_over(self) -> None:
        """A hold interrupts the profile: the v_z PID (reference 0) takes over from the law.

        Its integrator keeps the hover force it held at the end of ``ready`` (the PID does not run
        while the law flies) and its derivative is primed: the PID answers as to a step of its
        reference from the present v_z to 0 and the vehicle stops within ~0.5 s, as the leader
        does at a square-wave step. A bumpless start (the integrator set so that the output stays
        the law's) leaves the PI's slow closed-loop pole near ``ki / kp`` (~0.5 rad/s) to remove
        the difference: the "hold" kept drifting, 0.19 m/s 1 s after leaving 0.3 m/s. The law's
        output mid-transient is no better a start. The leader's PID law is this PID already: its
        reference just steps."""
        if self.law is not None:
            pid = self.cascade.inner
            pid.reset(pid.state.integral)

    def _check_mocap(self, now: float) -> bool:
        """Mocap dropout watchdog: a warning once per dropout, land when lost; True when it landed."""
        for ev in self.mocap.check(now):
            why = self.mocap.describe(ev)
            self.flog.event("mocap", what=ev.kind, body=self.drone.rigid_body, age_s=round(ev.age_s, 3),
                            dropouts=ev.dropouts, message=why)
            if ev.kind == "lost":
                self.set_mode(AgentMode.LAND, why)
                return True
            log.warning("%s: %s", self.drone.id, why)
        return False

    def _check_neighbour(self, now: float, nb_msg, nb_age: float, fs) -> None:
        """The in-neighbour's failures, in every phase that waits on it (ready, profile, hold): landing
        or gone -> land; stale or offline (its last will counts at once) -> hold v_z = 0 (in ``ready``
        the altitude hold already holds), land after ``neighbour_lost_s``. A neighbour never heard
        is stale from the first check on."""
        status = self.bus.status_of(self.neighbour)
        offline = status is not None and not status.online
        if nb_msg is not None and nb_msg.mode in NEIGHBOUR_DOWN_MODES:
            self.set_mode(AgentMode.LAND, f"in-neighbour {self.neighbour} is {nb_msg.mode}")
        elif offline or nb_age > fs.neighbour_stale_s:
            self._stale_since = self._stale_since or now
            if now - self._stale_since > fs.neighbour_lost_s:
                self.set_mode(AgentMode.LAND,
                              f"in-neighbour {self.neighbour} silent for {now - self._stale_since:.1f} s")
            elif self.mode == AgentMode.PROFILE:
                self._velocity_pid_takes_over()
                why = (f"offline ({status.reason})" if offline else
                       f"stale ({nb_age:.2f} s > {fs.neighbour_stale_s:g} s)")
                self.set_mode(AgentMode.HOLD, f"in-neighbour {self.neighbour} {why}: holding v_z = 0")
        else:
            self._stale_since = None
            if self.mode == AgentMode.HOLD and self._held_from is None and self.reason.startswith("in-neighbour") \
                    and nb_msg.mode == AgentMode.PROFILE:
                self._enter_law(nb_msg, f"in-neighbour {self.neighbour} fresh again")

    def _resume(self, now: float, nb_msg, nb_age: float, why: str) -> None:
        """A ``resume`` command ends a *commanded* hold (a failsafe hold is not the operator's to end):
        a hold that interrupted the climb climbs again to the start altitude; the leader (or a solo
        drone) continues its profile where it paused (its clock is shifted by the hold); a follower
        re-enters its law, keeping what it learned, if its in-neighbour is fresh (else it stays)."""
        if self.mode != AgentMode.HOLD or self._held_from is None:
            self.flog.event("refused", action="resume", reason=f"no commanded hold (mode {self.mode})")
            return
        before, since = self._held_from
        if before not in (AgentMode.CLIMB, AgentMode.READY) and self.neighbour is not None:
            if nb_msg is None or nb_age > self.cfg.failsafe.neighbour_stale_s:
                self.flog.event("refused", action="resume", reason=f"in-neighbour {self.neighbour} is silent")
                return
            self._held_from = None
            self._enter_law(nb_msg, why)
            return
        self._held_from = None
        if before in (AgentMode.CLIMB, AgentMode.READY):
            self._ready_since = None
            self.set_mode(AgentMode.CLIMB, why)
        else:
            self.profile_t0 += now - since
            self.set_mode(before, why)

    # ------------------------------------------------------------------ ending

    async def _land(self, timeout_s: float = 60.0) -> None:
        """PX4's landing (AUTO.LAND), followed until the vehicle is on the ground and disarmed. A
        ``kill`` command on the way ends it in mode ``kill`` (:meth:`_finish` cuts the motors): the
        operator's last resort must work while PX4 lands too (a vehicle descending onto something,
        or drifting on a bad estimate after a mocap loss). A pilot who takes over on the way (PX4
        leaves LAND) gets the vehicle: the agent watches as in ``released``. A land command PX4
        refuses (no local position, or no acknowledgement) must not leave the vehicle flying the
        last setpoint, which MAVSDK would re-send for as long as it runs: the agent stops the
        setpoints, PX4's offboard-loss failsafe takes the vehicle (``released``), and the landing is
        asked for again every ``LAND_RETRY_S`` (:meth:`_watch_released`)."""
        land_sent_s = self._clock()
        sent = asyncio.ensure_future(self.link.land())
        try:  # a kill must not wait for PX4's answer (MAVSDK's timeout and retries: seconds)
            while not sent.done():
                if self._kill_while_landing():
                    return
                self._publish_descent()
                self._log_descent_row(DESCENT_PERIOD_S)
                await asyncio.wait({sent}, timeout=DESCENT_PERIOD_S)
        finally:
            if not sent.done():
                sent.cancel()
        try:
            sent.result()
        except LinkError as err:
            self.set_mode(AgentMode.RELEASED, f"PX4 refused to land ({err}): setpoints stopped, PX4's "
                          f"offboard-loss failsafe has the vehicle; land asked again every {LAND_RETRY_S:g} s")
            await self._watch_released(land_refused=True)
            return
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.link.state
            self._publish_descent()
            self._log_descent_row(DESCENT_PERIOD_S)
            if st.landed_state == "ON_GROUND" and not st.armed:
                self.set_mode(AgentMode.LANDED, f"on ground and disarmed ({self.reason})")
                self._log_descent_row(DESCENT_PERIOD_S)
                return
            if self._kill_while_landing():
                return
            if self._pending_cmd is not None:  # a land, a hold, Ctrl-C again: PX4 lands it already
                self.flog.event("command", action=self._pending_cmd.value,
                                note=f"({self._pending_why}) while PX4 lands: nothing to do")
                self._pending_cmd = None  # left pending, the watch would send it over a pilot who takes over
            if st.armed and (why := landing_taken_over_reason(st, self._clock(), land_sent_s)):
                self.set_mode(AgentMode.RELEASED, why)
                await self._watch_released()
                return
            await asyncio.sleep(DESCENT_PERIOD_S)
        self.set_mode(AgentMode.FAILED, f"not landed {timeout_s:g} s after the land command")
        self._log_descent_row(DESCENT_PERIOD_S)

    def _kill_while_landing(self) -> bool:
        """A pending kill ends the landing in mode ``kill`` (:meth:`_finish` cuts the motors)."""
        if self._pending_cmd is not CommandAction.KILL:
            return False
        self._pending_cmd = None
        self.set_mode(AgentMode.KILL, f"kill command ({self._pending_why}) while landing")
        return True

    async def _watch_released(self, timeout_s: float = 600.0, land_refused: bool = False) -> None:
        """PX4 (or the pilot) has the vehicle: send nothing, wait until it is down and disarmed.

        A ground ``land`` or Ctrl-C still lands it (PX4 AUTO.LAND), a ``kill`` still cuts the motors:
        the operator's stop always works, whoever flies the vehicle. ``land_refused``: PX4 refused
        the agent's land command. A land command (the operator's, or the refused one) PX4 refuses
        is sent again every ``LAND_RETRY_S`` (on the agent's clock) while
        :func:`~swarmctl.failsafe.land_retry_wanted` says so; none holds up a kill."""
        self.link.release_offboard()
        self._handed_over = True
        deadline = time.monotonic() + timeout_s
        asking, landing = land_refused, False  # PX4 is being asked to land / has accepted
        send_now = False  # the operator's land goes out once whatever the vehicle's mode
        attempt: asyncio.Future | None = None  # a land command sent, not answered yet
        next_try_s = self._clock() + LAND_RETRY_S
        refusals = int(land_refused)
        try:
            while time.monotonic() < deadline:
                st = self.link.state
                self._publish_descent()
                self._log_descent_row(DESCENT_PERIOD_S)
                if st.landed_state == "ON_GROUND" and not st.armed:
                    self.set_mode(AgentMode.LANDED, f"on ground and disarmed under PX4's control ({self.reason})")
                    self._log_descent_row(DESCENT_PERIOD_S)
                    return
                if self._pending_cmd is CommandAction.KILL:
                    self.set_mode(AgentMode.KILL, f"kill command ({self._pending_why})")
                    return
                if self._pending_cmd is not None:
                    self.flog.event("command", action="land", note=f"{self._pending_cmd.value} command "
                                    f"({self._pending_why}) while released")
                    self._pending_cmd = None
                    if not landing and not asking:
                        asking = send_now = True
                if asking and attempt is not None and attempt.done():
                    err, attempt = attempt.exception(), None
                    if err is None:
                        asking, landing = False, True
                        self.flog.event("command", action="land", note=f"accepted after {refusals} refusal(s)")
                    else:
                        refusals += 1
                        self.flog.event("error", message=f"land refused ({refusals} times): {err}")
                if asking and attempt is None:
                    if not send_now and not land_retry_wanted(st):
                        asking = False
                        self.flog.event("command", action="land",
                                        note=f"asked no more: the vehicle reports {st.flight_mode}")
                    elif send_now or self._clock() >= next_try_s:
                        send_now, next_try_s = False, self._clock() + LAND_RETRY_S
                        attempt = asyncio.ensure_future(self.link.land())
                await asyncio.sleep(DESCENT_PERIOD_S)
        finally:
            if attempt is not None and not attempt.done():
                attempt.cancel()
        self.set_mode(AgentMode.FAILED, f"still flying {timeout_s:g} s after PX4 took over")

    async def _kill(self) -> str:
        """Cut the motors; returns what is known of them for the log.

        The kill command is sent up to ``KILL_ATTEMPTS`` times, until PX4 acknowledges it or its
        telemetry reports the vehicle disarmed (the acknowledgement lost, not the command). The log
        must never say the motors are off when PX4 did not confirm it. A kill never confirmed must
        not leave the vehicle flying the last setpoint (MAVSDK re-sends it): the setpoints stop, so
        PX4's offboard-loss failsafe takes the vehicle, and PX4 is asked to land."""
        err: LinkError | None = None
        for attempt in range(1, KILL_ATTEMPTS + 1):
            try:
                await self.link.kill()
                return "motors cut by kill command" + (f" (attempt {attempt})" if attempt > 1 else "")
            except LinkError as e:
                err = e
                self.flog.event("error", message=f"kill attempt {attempt} of {KILL_ATTEMPTS} not confirmed: {e}")
            if not self.link.state.armed:
                return f"motors off: PX4 reports disarmed, the kill's acknowledgement was lost ({err})"
        self.link.release_offboard()
        try:
            await self.link.land()
            then = "setpoints stopped, land accepted"
        except LinkError as e:
            then = f"setpoints stopped (PX4's offboard-loss failsafe), land refused too: {e}"
        return (f"kill command not confirmed by PX4 after {KILL_ATTEMPTS} attempts, "
                f"the motors may still run ({err}); {then}")

    async def _finish(self) -> None:
        armed_left = (self.link.state.armed and self.mode not in (AgentMode.KILLED, AgentMode.RELEASED)
                      and not self._handed_over)  # one handed over is PX4's or the pilot's (timed-out watch)
        if self.mode != AgentMode.KILL and (self.mode in FLYING_MODES or self.mode == AgentMode.LAND or armed_left):
            if self.mode != AgentMode.LAND:
                self.set_mode(AgentMode.LAND, self.reason or "agent stopping")
            await self._land()
        if self.mode == AgentMode.KILL:  # commanded in flight, while landing, or while released
            self.set_mode(AgentMode.KILLED, await self._kill())
        self.bus.update_status(mode=self.mode, reason=self.reason, **self._vehicle_status())
        if self.cfg.ulog.download and self.ticks and self.mode == AgentMode.LANDED:
            await self._download_ulog()
        await asyncio.sleep(0.1)
        if self.mocap is not None:
            await self.mocap.close()
        await self.link.close()
        await self.bus.close(reason=self.reason)
        self.flog.event("bus", **dataclasses.asdict(self.bus.counters))  # what was sent, superseded, dropped
        self.flog.close()
