"""One drone's agent in real time: the asyncio shell around its core (:mod:`swarmctl.agent.core`).

The shell does the I/O the core must not: it connects the vehicle (:class:`DroneLink`) and the
bus (:class:`PeerBus`), checks and sets PX4's parameters, waits for health and the common start,
arms, then runs the core's tick on the loop's clock (``tick_on: clock``) or when its input
arrives (``tick_on: data``, :mod:`swarmctl.tick_trigger`), sends its setpoint, publishes its
state, writes its log row; and once the core hands the vehicle to PX4 it supervises the landing,
a pilot's takeover, a kill. Every mode change, its own and the core's, goes through one
:class:`~swarmctl.modes.ModeMachine` (the lifecycle of :data:`swarmctl.modes.TRANSITIONS`), which
logs it with its reason and tells the bus.

The tick is the only hot path: it reads latest-value slots (link telemetry, bus), runs the pure
core and publishes one message; the loop then sends its setpoint and only after that appends its
log row.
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

from swarmctl.agent.core import AgentCore, CommandSlot, make_core, make_policy
from swarmctl.agent.policies import EnduranceLimits
from swarmctl.bus.schema import CommandAction
from swarmctl.config import SwarmConfig
from swarmctl.failsafe import LAND_RETRY_S, land_retry_wanted, landing_taken_over_reason
from swarmctl.flight_log import FlightLog
from swarmctl.heap import freeze_before_flight
from swarmctl.link.drone_link import DroneLink, LinkError
from swarmctl.log_schema import gain_names, log_columns
from swarmctl.modes import FLYING_MODES, AgentMode, Event, ModeMachine
from swarmctl.preflight import FAILSAFE_PARAMS, param_mismatches, same_param_value, unlisted_failsafe_params
from swarmctl.security.join import member_bus
from swarmctl.tick_trigger import DataTickTrigger

log = logging.getLogger(__name__)

#: Period of the watch (status, state and a log row) while PX4 lands or flies the vehicle [s].
DESCENT_PERIOD_S = 0.1

#: A tick more than this many periods after the previous one is late (:class:`_LateTicks`).
LATE_TICK_PERIODS = 1.5
#: Late ticks are reported at most this often [s].
LATE_REPORT_S = 1.0

#: Times the kill command is sent before the agent gives up (MAVSDK resends each one itself until its
#: command timeout): a kill lost on a lossy link is the operator's last resort lost.
KILL_ATTEMPTS = 3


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


class _LateTicks:
    """Counts the ticks that come more than :data:`LATE_TICK_PERIODS` periods after the previous one;
    at most once every :data:`LATE_REPORT_S` the count, the worst interval and the period, for the log:
    a loop that runs late flies worse, and the log must say so (docs/performance.md)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.count = 0
        self.worst_s = 0.0
        self.since_s: float | None = None

    def tick(self, now_s: float, interval_s: float) -> str | None:
        if interval_s > LATE_TICK_PERIODS * self.period_s:
            self.count += 1
            self.worst_s = max(self.worst_s, interval_s)
            self.since_s = now_s if self.since_s is None else self.since_s
        if self.count and now_s - self.since_s >= LATE_REPORT_S:
            report = (f"loop running late: {self.count} tick(s) more than {LATE_TICK_PERIODS:g} periods apart in "
                      f"{now_s - self.since_s:.1f} s, the worst {1e3 * self.worst_s:.0f} ms (period "
                      f"{1e3 * self.period_s:.0f} ms): the machine is short of CPU")
            self.count, self.worst_s, self.since_s = 0, 0.0, None
            return report
        return None


class Agent:
    """The agent of one drone: the asyncio shell around its :class:`~swarmctl.agent.core.AgentCore`.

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
        self.solo = solo
        self.endurance = endurance
        self.dry_run = dry_run
        self.policy = make_policy(cfg, drone_id, solo, endurance, excitation)
        self.neighbour = self.policy.neighbour
        self.law_kind = self.policy.law_kind
        self.followers = list(getattr(self.policy, "followers", ()))
        watch = list(getattr(self.policy, "candidates", ()))  # every in-neighbour it may re-attach to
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
        self._clock = clock
        self._wall_clock = wall_clock
        self.machine = ModeMachine(clock, on_change=self._mode_changed)
        self.commands = CommandSlot()
        self.core: AgentCore | None = None  # built at the end of the preflight, before the first tick
        self.tick_row: list = []  # the last tick's log row, in LOG_COLUMNS order
        self._last_t = 0.0
        self._wake: asyncio.Future | None = None  # tick_on data: resolved when the tick's input arrives
        self._trigger = DataTickTrigger(self.dt_s)  # tick_on data: when the next tick runs
        self._handed_over = False  # setpoints stopped for PX4 or a pilot (_watch_released): never taken back
        self._px4_seen = ("", "")  # (PX4 mode, STATUSTEXT) last put in the retained status
        self._stop = asyncio.Event()

    # ------------------------------------------------------------------ what the core holds

    @property
    def mode(self) -> AgentMode:
        """The current mode."""
        return self.machine.mode

    @property
    def reason(self) -> str:
        """Why the agent is in its mode."""
        return self.machine.reason

    @property
    def ticks(self) -> int:
        """Control ticks run."""
        return self.core.ticks if self.core is not None else 0

    @property
    def law(self):
        """The DMRAC law (None for a PID, and before the preflight built the core)."""
        return self.core.law if self.core is not None else None

    @property
    def cascade(self):
        """The altitude cascade (None before the preflight built the core)."""
        return self.core.cascade if self.core is not None else None

    @property
    def thrust(self) -> float:
        """The last tick's normalized thrust."""
        return self.core.thrust if self.core is not None else 0.0

    @property
    def roll_deg(self) -> float:
        """The last tick's roll setpoint [deg]."""
        return self.core.roll_deg if self.core is not None else 0.0

    @property
    def pitch_deg(self) -> float:
        """The last tick's pitch setpoint [deg]."""
        return self.core.pitch_deg if self.core is not None else 0.0

    # ------------------------------------------------------------------ transitions

    def _fire(self, event: Event, reason: str) -> None:
        """A mode change of the shell (its I/O's outcome), along the lifecycle's table."""
        self.machine.fire(event, reason)

    def _mode_changed(self, old: AgentMode, new: AgentMode, event: Event, reason: str) -> None:
        """Every mode change, the core's and the shell's: log why, and tell the bus."""
        log.info("%s: %s -> %s (%s)", self.drone.id, old, new, reason)
        self.flog.event("mode", drone=self.drone.id, old=old, new=new, reason=reason)
        self.bus.update_status(mode=new, reason=reason, **self._vehicle_status())

    def _fail(self, reason: str) -> None:
        """Mode ``failed`` (a link error, a bug), if the lifecycle has it from here; else only logged."""
        if self.machine.can(Event.ERROR):
            self.machine.fire(Event.ERROR, reason)
        else:
            self.flog.event("error", message=f"{reason} (in mode {self.mode})")

    def _vehicle_status(self) -> dict:
        """Armed flag, battery, PX4 mode and latest STATUSTEXT for the retained status (the bus
        publishes bad values as null)."""
        st = self.link.state
        return {"armed": st.armed, "battery_v": st.battery_v, "battery_pct": st.battery_remaining * 100.0,
                "px4_mode": st.flight_mode, "statustext": st.last_status_text}

    def request_stop(self, action: CommandAction = CommandAction.LAND, why: str = "Ctrl-C") -> None:
        """Ask the agent to land (or hold, or kill) at its next tick (Ctrl-C, ground command)."""
        self.commands.stop(action, why)
        self._stop.set()

    def go(self, why: str = "in-process") -> None:
        """The common start: an agent waiting in ``standby`` arms and flies; ignored (and logged) in
        any other mode, so a late or repeated go changes nothing."""
        if self.mode != AgentMode.STANDBY or self._go.is_set():
            self.flog.event("go", ignored=f"in mode {self.mode}", note=why)
            return
        self.flog.event("go", note=why)
        self._go.set()

    def _core_event(self, kind: str, **fields) -> None:
        """An event of the core: into the events log; a succession also changes the retained
        status's role (the monitor, and whoever waits on roles, see the new leader)."""
        self.flog.event(kind, **fields)
        if kind == "lead":
            self.bus.update_status(role="leader")

    def _on_command(self, cmd) -> None:
        self.flog.event("command", action=str(cmd.action), sender=cmd.sender, target=cmd.target)
        if cmd.action is CommandAction.GO:
            self.go(f"from {cmd.sender}")
        elif cmd.action is CommandAction.RESUME:
            self.commands.resume = f"from {cmd.sender}"
        elif cmd.action is CommandAction.ATTACH:
            if cmd.target is None or cmd.neighbour is None:  # an edge is one drone's: never a broadcast
                self.flog.event("refused", action="attach", reason="an attach names its drone and its in-neighbour")
            else:
                self.commands.attach = (cmd.neighbour, f"from {cmd.sender}")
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
            self._fail(str(err))
        except asyncio.CancelledError:
            self.machine.reason = "cancelled"
            raise
        except Exception as err:  # a bug: the log says so before the landing :meth:`_finish` starts
            self._fail(f"agent error: {err!r}")
            raise
        finally:
            with contextlib.suppress(Exception):
                await asyncio.shield(self._finish())
        landed = self.link.state.landed_state == "ON_GROUND" and not self.link.state.armed
        return AgentResult(self.drone.id, self.mode, self.reason, landed, self.ticks, str(self.flog.path))

    async def _preflight(self) -> None:
        fs = self.cfg.failsafe
        self._fire(Event.START, f"connecting to {self.drone.url} (system id {self.drone.system_id})")
        await self.link.connect(fs.connect_timeout_s)
        if not await self.bus.wait_connected(fs.connect_timeout_s):
            raise LinkError(f"{self.drone.id}: MQTT broker {self.bus.address} not reachable")
        await self._check_px4_params()
        if self.mocap is not None:  # before health: a mocap-only PX4 needs vision to get a position
            m = self.cfg.mocap
            first = await self.mocap.start(self.link, fs.connect_timeout_s)
            self.flog.event("mocap", what="started", body=self.drone.rigid_body, server=f"{m.server}:{m.command_port}",
                            z_m=first.z_m, forward_rate_hz=m.forward_rate_hz, use_for_control=m.use_for_control)
        self._fire(Event.CONNECTED, "waiting for PX4 to be armable with a valid local position")
        await self.link.wait_healthy(fs.connect_timeout_s)
        await self._record_autopilot_version()
        data_driven = self.cfg.tick_on == "data"  # then the stream is the tick's clock: at the loop rate
        position_hz = self.cfg.loop_rate_hz if data_driven else max(50.0, self.cfg.loop_rate_hz)
        await self.link.set_rates(position_hz=position_hz, battery_hz=10.0)
        hover = self.cfg.control.thrust.hover_thrust
        if hover is None:
            hover = await self.link.read_param_float("MPC_THR_HOVER")
            self.flog.event("param", name="MPC_THR_HOVER", value=hover)
        self.core = make_core(self.cfg, self.drone.id, self.policy, hover, self.link.state.battery_v, self.machine,
                              self.bus, self.commands, endless=self.endurance is not None)
        self.core.on_event = self._core_event
        st = self.link.state
        if math.isfinite(st.battery_remaining) and st.battery_remaining < self.cfg.failsafe.battery_land_remaining:
            raise LinkError(f"{self.drone.id}: battery at {st.battery_remaining:.0%}, below "
                            f"failsafe.battery_land_remaining: not arming")
        if self._stop.is_set():
            raise LinkError(f"{self.drone.id}: stop requested before takeoff")
        if self.dry_run:
            self._fire(Event.DRY_RUN_DONE, f"dry run: connected, healthy, PX4 parameters as required, hover thrust "
                       f"{hover:.3f}, battery {st.battery_v:.2f} V; not arming")
            return
        if self.wait_for_go:
            await self._standby(f"healthy, MPC_THR_HOVER={hover:.3f}, battery {st.battery_v:.2f} V")
        frozen = freeze_before_flight()  # full GC passes out of the flight (swarmctl.heap)
        log.debug("%s: %d objects frozen out of the garbage collector", self.drone.id, frozen)
        st = self.link.state
        self._fire(Event.ARMING, f"healthy, MPC_THR_HOVER={hover:.3f}, battery {st.battery_v:.2f} V")
        core = self.core
        core.yaw_hold_deg = st.yaw_deg if math.isfinite(st.yaw_deg) else 0.0
        core.hold_ne_m = tuple(self.drone.hold_ned_m) if self.drone.hold_ned_m is not None \
            else (st.north_m, st.east_m)  # hold where it takes off
        # Offboard first, then arm (PX4's own recommendation): PX4 checks arming for the mode it is in,
        # and its default Hold needs a global position that an indoor, mocap-positioned vehicle lacks.
        await self.link.start_offboard(core.thrust_map.thrust_min, yaw_deg=core.yaw_hold_deg)
        await self.link.arm(timeout_s=fs.connect_timeout_s)
        self._fire(Event.ARMED, f"offboard: climbing to {self.cfg.profile.start_altitude_m:g} m")

    async def _standby(self, why: str) -> None:
        """Healthy and disarmed: wait for the go (the retained status says ``standby`` and is
        refreshed every second), then check health and battery again.

        Raises
        ------
        LinkError
            A stop (command, Ctrl-C) or ``go_timeout_s`` came first, or the vehicle is no longer fit
            to fly when the go comes; nothing was armed.
        """
        self._fire(Event.HEALTHY, f"{why}: waiting for the go")
        deadline = math.inf if self.go_timeout_s is None else time.monotonic() + self.go_timeout_s
        while not self._go.is_set():
            if self._stop.is_set():
                c = self.commands
                raise LinkError(f"{self.drone.id}: stop requested before takeoff "
                                f"({c.action.value if c.action else 'stop'} {c.why})")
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
        required = self.cfg.px4_params_of(self.drone.id)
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
                self.bus.on_state = lambda drone, _msg: self._input_arrived() if drone == self.core.neighbour else None
            elif self.mocap is not None and self.cfg.mocap.use_for_control:
                self.mocap.bridge.on_pose = lambda _drone: self._input_arrived()
            else:
                self.link.on_position = self._input_arrived
        next_t = time.monotonic()
        last_t = next_t
        late = _LateTicks(self.dt_s)
        while self.mode in FLYING_MODES:
            now = time.monotonic()
            self._tick(now, now - last_t)
            if (report := late.tick(now, now - last_t)) is not None:
                log.warning("%s: %s", self.drone.id, report)
                self.flog.event("late", message=report)
            last_t = now
            await self.link.set_attitude(self.roll_deg, self.pitch_deg, self.core.yaw_hold_deg, self.thrust)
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
        if self.core.neighbour is not None:
            nb = self.bus.latest(self.core.neighbour)
            return nb is not None and nb[0] is not self.core.nb_msg
        if self.mocap is not None and self.cfg.mocap.use_for_control:
            return self.mocap.bridge.vertical(self.drone.id).received_s != self._last_t
        return self.link.state.pv_time_s != self._last_t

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
        """One tick: the vehicle's telemetry (z, v_z from mocap when it is used for control), the
        mocap watchdog, the core's tick, its state published, the retained status refreshed once a
        second and at once on PX4 news, the log row kept for the loop to write."""
        core = self.core
        st = self.link.state
        mocap = self.mocap.control_sample(now) if self.mocap is not None else None
        if mocap is not None:  # mocap.use_for_control: z and v_z (NED) from mocap, not PX4's estimate
            st = replace(st, z_m=mocap.z_m, vz_mps=mocap.vz_mps)
        sample_t = mocap.received_s if mocap is not None else st.pv_time_s
        self._last_t = sample_t
        if self.mocap is not None and self.mode in FLYING_MODES:
            self._check_mocap(now)
        self.bus.publish_state(core.tick(now, self._wall_clock(), st, sample_t, tick_dt_s))
        px4_seen = (st.flight_mode, st.last_status_text)
        if core.ticks % max(1, round(self.cfg.loop_rate_hz)) == 0 or px4_seen != self._px4_seen:
            self._px4_seen = px4_seen  # the retained status: once a second, and at once on PX4 news
            self.bus.update_status(**self._vehicle_status())
        self.tick_row = core.log_row(self._wall_clock(), st, tick_dt_s,  # written once the setpoint is out
                                     self.mocap.age_s(now) if self.mocap is not None else math.nan)

    def _gain_values(self) -> list[float]:
        """The adaptive parameters, in the order of the ``theta_*`` columns (nan before the law exists)."""
        if self.law is None:
            return [math.nan] * self._n_gains
        return self.core.gain_values()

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
            st.north_m, st.east_m, nan, nan, nan, nan,
            self.law.effectiveness_value if self.law is not None else nan, *self._gain_values(),
        ])

    def _publish_descent(self) -> None:
        """While PX4 lands or holds the vehicle: its telemetry at 10 Hz, so the ground station sees it."""
        st = self.link.state
        self.bus.update_status(**self._vehicle_status())
        if self.core is not None and math.isfinite(st.vz_mps):
            self.bus.publish_state(self.core.descent_state(self._wall_clock(), st))

    def _check_mocap(self, now: float) -> None:
        """Mocap dropout watchdog: a warning once per dropout; when lost, the core lands the drone."""
        for ev in self.mocap.check(now):
            why = self.mocap.describe(ev)
            self.flog.event("mocap", what=ev.kind, body=self.drone.rigid_body, age_s=round(ev.age_s, 3),
                            dropouts=ev.dropouts, message=why)
            if ev.kind == "lost":
                self.core.request_land(why)
            else:
                log.warning("%s: %s", self.drone.id, why)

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
            self._fire(Event.RELEASED, f"PX4 refused to land ({err}): setpoints stopped, PX4's "
                          f"offboard-loss failsafe has the vehicle; land asked again every {LAND_RETRY_S:g} s")
            await self._watch_released(land_refused=True)
            return
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.link.state
            self._publish_descent()
            self._log_descent_row(DESCENT_PERIOD_S)
            if st.landed_state == "ON_GROUND" and not st.armed:
                self._fire(Event.TOUCHDOWN, f"on ground and disarmed ({self.reason})")
                self._log_descent_row(DESCENT_PERIOD_S)
                return
            if self._kill_while_landing():
                return
            if (cmd := self.commands.take()) is not None:  # a land, a hold, Ctrl-C again: PX4 lands it already
                # (left pending, the watch would send it over a pilot who takes over)
                self.flog.event("command", action=cmd[0].value, note=f"({cmd[1]}) while PX4 lands: nothing to do")
            if st.armed and (why := landing_taken_over_reason(st, self._clock(), land_sent_s)):
                self._fire(Event.RELEASED, why)
                await self._watch_released()
                return
            await asyncio.sleep(DESCENT_PERIOD_S)
        self._fire(Event.ERROR, f"not landed {timeout_s:g} s after the land command")
        self._log_descent_row(DESCENT_PERIOD_S)

    def _kill_while_landing(self) -> bool:
        """A pending kill ends the landing in mode ``kill`` (:meth:`_finish` cuts the motors)."""
        if self.commands.action is not CommandAction.KILL:
            return False
        _, why = self.commands.take()
        self._fire(Event.KILL_COMMAND, f"kill command ({why}) while landing")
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
                    self._fire(Event.TOUCHDOWN, f"on ground and disarmed under PX4's control ({self.reason})")
                    self._log_descent_row(DESCENT_PERIOD_S)
                    return
                if self.commands.action is CommandAction.KILL:
                    self._fire(Event.KILL_COMMAND, f"kill command ({self.commands.take()[1]})")
                    return
                if (cmd := self.commands.take()) is not None:
                    self.flog.event("command", action="land", note=f"{cmd[0].value} command ({cmd[1]}) while released")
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
        self._fire(Event.ERROR, f"still flying {timeout_s:g} s after PX4 took over")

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
            if self.mode == AgentMode.LAND or self.machine.can(Event.STOPPING):
                if self.mode != AgentMode.LAND:
                    self._fire(Event.STOPPING, self.reason or "agent stopping")
                await self._land()
            else:
                self.flog.event("error", message=f"armed in mode {self.mode}: not landed by the agent")
        if self.mode == AgentMode.KILL:  # commanded in flight, while landing, or while released
            self._fire(Event.MOTORS_CUT, await self._kill())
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
