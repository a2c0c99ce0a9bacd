"""Drone link: a thin adapter over MAVSDK 4's asyncio API for one vehicle.

Everything swarmctl asks of a PX4 vehicle goes through :class:`DroneLink`: connect (with a
timeout and an error naming the URL and the system id), wait for health, read parameters,
arm, offboard attitude + thrust setpoints, land, disarm, kill, and mocap forwarding.

Telemetry subscriptions in MAVSDK 4 are unbounded async generators that only yield on new
messages; a consumer slower than the stream lags further every second. The link therefore
runs one background task per stream that drains it into a latest-value slot (a frozen
:class:`VehicleState` replaced as a whole), so the control tick reads the freshest value
without waiting and never sees stale queued data.

The same class flies the mock PX4, PX4 SITL and real hardware; only the URL differs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude

from swarmctl.vehicle_state import VehicleState

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")
_routed = False


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines (printed to stdout by default) to the ``mavsdk`` Python logger."""
    global _routed
    if _routed:
        return
    from mavsdk.logging import log_subscribe

    def handler(level, message, file, line) -> bool:
        lvl = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}.get(int(level), logging.INFO)
        _mavsdk_log.log(lvl, "%s", message)
        return True  # suppress MAVSDK's default printing

    log_subscribe(handler)
    _routed = True


#: How long :meth:`DroneLink.close` waits for commands still in flight [s]: MAVSDK answers or times
#: out each one well within this (its command timeout and retries, a few seconds under load).
COMMAND_DRAIN_S = 15.0


#: A vehicle's newest flight log must keep its size this long before it is fetched [s].
LOG_SETTLE_S = 1.0


class LinkError(RuntimeError):
    """A vehicle could not be reached or refused a command; the message names drone, URL and sysid."""


@dataclass(frozen=True)
class AutopilotVersion:
    """The vehicle's software, from its AUTOPILOT_VERSION (MAVSDK's Info plugin).

    Attributes
    ----------
    flight_sw : str
        Flight software version ``major.minor.patch`` (PX4's, e.g. ``1.16.0``).
    flight_sw_type : str
        Release type as MAVSDK names it (RELEASE, RC, BETA, ALPHA, DEV, UNKNOWN).
    flight_sw_git_hash : str
        Git hash of the flight software build ("" when the vehicle sends none).
    vendor_sw : str
        Vendor version ``major.minor.patch``.
    os_sw : str
        Operating system version ``major.minor.patch`` (NuttX on a flight controller).
    os_sw_git_hash : str
        Git hash of the operating system build.
    """

    flight_sw: str
    flight_sw_type: str
    flight_sw_git_hash: str
    vendor_sw: str
    os_sw: str
    os_sw_git_hash: str


@dataclass(frozen=True)
class DownloadedLog:
    """A flight log fetched from the vehicle (MAVSDK's LogFiles plugin).

    Attributes
    ----------
    path : str
        Where it was written.
    size_bytes : int
        Its size as the vehicle listed it.
    entry_id : int
        The vehicle's log id.
    date : str
        The vehicle's UTC time stamp of the log (ISO 8601; 1970 when it had no clock).
    """

    path: str
    size_bytes: int
    entry_id: int
    date: str


class DroneLink:
    """One vehicle through MAVSDK.

    Parameters
    ----------
    drone_id : str
        Name used in messages and logs.
    url : str
        MAVSDK connection URL, e.g. ``udpin://0.0.0.0:14541``.
    system_id : int
        MAVLink system id of the vehicle; any other system on the link is ignored.
    """

    def __init__(self, drone_id: str, url: str, system_id: int) -> None:
        self.drone_id = drone_id
        self.url = url
        self.system_id = system_id
        self.state = VehicleState()
        self.on_position: Callable[[], None] | None = None  # called on every new position/velocity sample
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._tasks: list[asyncio.Task] = []
        self._in_flight: set[asyncio.Future] = set()  # commands whose MAVSDK call has not returned
        self.telemetry: TelemetryAsync | None = None
        self.action: ActionAsync | None = None
        self.offboard: OffboardAsync | None = None  # kept for the whole flight (see notes)
        self._offboard_sync = None  # its synchronous plugin, for the per-tick setpoint
        self.param: ParamAsync | None = None
        self.mocap: MocapAsync | None = None
        self.mavlink_direct: MavlinkDirectAsync | None = None  # raw messages MAVSDK has no call for (ODOMETRY)
        self.info: InfoAsync | None = None  # AUTOPILOT_VERSION
        self.setpoints_sent = 0
        self._param_types: dict[str, str] = {}  # parameter name -> "int" | "float", learned on read

    def _where(self) -> str:
        return f"{self.drone_id} (system id {self.system_id} on {self.url})"

    # ------------------------------------------------------------------ connection

    async def connect(self, timeout_s: float = 30.0) -> None:
        """Open the link and wait until the vehicle with ``system_id`` is seen.

        Raises
        ------
        LinkError
            The URL is rejected or no such vehicle answered within ``timeout_s``.
        """
        route_mavsdk_logs()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await self._mavsdk.add_any_connection(self.url)
        except Exception as err:
            raise LinkError(f"{self._where()}: MAVSDK rejected the connection: {err}") from None
        deadline = time.monotonic() + timeout_s
        others: set[int] = set()
        while time.monotonic() < deadline:
            for system in await self._mavsdk.get_systems():
                sysid = await system.get_system_id()
                if sysid == self.system_id and await system.is_connected():
                    self._system = system
                    break
                others.add(sysid)
            if self._system is not None:
                break
            await asyncio.sleep(0.1)
        if self._system is None:
            seen = f"; saw system ids {sorted(others)}" if others else "; nothing answered"
            await self.close()
            raise LinkError(f"{self._where()}: no vehicle within {timeout_s:g} s{seen}")
        self.telemetry = TelemetryAsync(self._system)
        self.action = ActionAsync(self._system)
        self.offboard = OffboardAsync(self._system)
        # OffboardAsync.set_attitude runs the plugin's call in the default thread pool: a thread
        # hop and a future per setpoint (every tick of every agent). The C call only stores the
        # setpoint and queues one UDP datagram (MAVSDK resends it at 20 Hz), so the tick makes it
        # directly (bench/bench_scale.py: tick latency before/after in docs/performance.md).
        self._offboard_sync = getattr(self.offboard, "_plugin", None)
        self.param = ParamAsync(self._system)
        self.mocap = MocapAsync(self._system)
        self.mavlink_direct = MavlinkDirectAsync(self._system)
        self.info = InfoAsync(self._system)
        self._start_drains()
        log.info("%s: connected", self._where())

    def _start_drains(self) -> None:
        tel = self.telemetry

        def pv(m):
            self.state = replace(self.state, pv_time_s=time.monotonic(), z_m=m.position.down_m,
                                 north_m=m.position.north_m, east_m=m.position.east_m,
                                 vz_mps=m.velocity.down_m_s, vn_mps=m.velocity.north_m_s,
                                 ve_mps=m.velocity.east_m_s)
            if self.on_position is not None:
                self.on_position()

        def att(m):
            self.state = replace(self.state, roll_deg=m.roll_deg, pitch_deg=m.pitch_deg, yaw_deg=m.yaw_deg)

        def bat(m):
            remaining = m.remaining_percent / 100.0 if m.remaining_percent is not None else math.nan
            self.state = replace(self.state, battery_v=m.voltage_v, battery_remaining=remaining,
                                 battery_current_a=m.current_battery_a)

        streams = [
            (tel.subscribe_position_velocity_ned, pv),
            (tel.subscribe_attitude_euler, att),
            (tel.subscribe_battery, bat),
            (tel.subscribe_flight_mode, self._flight_mode),
            (tel.subscribe_armed, self._armed),
            (tel.subscribe_landed_state, lambda m: self._set(landed_state=getattr(m, "name", str(m)))),
            (tel.subscribe_health, self._health),
            (tel.subscribe_status_text, self._status_text),
        ]
        for subscribe, update in streams:
            self._tasks.append(asyncio.create_task(self._drain(subscribe, update),
                                                   name=f"{self.drone_id}:{subscribe.__name__}"))

    def _set(self, **kw) -> None:
        self.state = replace(self.state, **kw)

    def _armed(self, m) -> None:
        if m:
            self._set(armed=True, armed_seen_s=time.monotonic())
        else:
            self._set(armed=False)

    def _flight_mode(self, m) -> None:
        mode = getattr(m, "name", str(m))
        if mode == "OFFBOARD":
            self._set(flight_mode=mode, offboard_seen_s=time.monotonic())
        elif mode == "LAND":
            self._set(flight_mode=mode, land_seen_s=time.monotonic())
        else:
            self._set(flight_mode=mode)

    def _health(self, m) -> None:
        checks = {"gyro calibration": m.is_gyrometer_calibration_ok,
                  "accelerometer calibration": m.is_accelerometer_calibration_ok,
                  "local position": m.is_local_position_ok}
        failing = ", ".join(name for name, ok in checks.items() if not ok)
        self._set(healthy=not failing, health=failing)

    def _status_text(self, m) -> None:
        text = getattr(m, "text", str(m))
        self._set(last_status_text=text)
        log.info("%s: PX4 says: %s", self.drone_id, text)

    async def _drain(self, subscribe, update) -> None:
        try:
            async for msg in subscribe():
                update(msg)
        except asyncio.CancelledError:
            raise
        except Exception:  # a broken stream must not take the agent down; the tick sees staleness
            log.exception("%s: telemetry stream %s ended", self.drone_id, subscribe.__name__)

    async def close(self, drain_timeout_s: float = COMMAND_DRAIN_S) -> None:
        """Wait for the commands still in flight, cancel the drain tasks, then destroy the MAVSDK
        instance (order matters, see notes).

        A command whose caller gave up (cancelled) still runs in an executor thread until MAVSDK
        answers or times it out; destroying the instance under it leaves that thread blocked for
        good, and ``asyncio.run`` then waits for it at exit: the process hangs (seen with 50 agents
        in one process, a land command pending when the vehicle touched down)."""
        pending = [f for f in self._in_flight if not f.done()]
        if pending:
            _done, stuck = await asyncio.wait(pending, timeout=drain_timeout_s)
            if stuck:
                log.warning("%s: %d command(s) still unanswered %g s after close; destroying MAVSDK anyway",
                            self._where(), len(stuck), drain_timeout_s)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # ------------------------------------------------------------------ software and logs

    async def read_version(self, timeout_s: float = 5.0) -> AutopilotVersion:
        """The vehicle's AUTOPILOT_VERSION; LinkError when it sends none within ``timeout_s``."""
        try:
            v = await asyncio.wait_for(self.info.get_version(), timeout_s)
        except Exception as err:
            raise LinkError(f"{self._where()}: no AUTOPILOT_VERSION within {timeout_s:g} s: "
                            f"{err or type(err).__name__}") from None
        kind = getattr(v.flight_sw_version_type, "name", str(v.flight_sw_version_type))
        return AutopilotVersion(
            flight_sw=f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}", flight_sw_type=kind,
            flight_sw_git_hash=v.flight_sw_git_hash,
            vendor_sw=f"{v.flight_sw_vendor_major}.{v.flight_sw_vendor_minor}.{v.flight_sw_vendor_patch}",
            os_sw=f"{v.os_sw_major}.{v.os_sw_minor}.{v.os_sw_patch}", os_sw_git_hash=v.os_sw_git_hash)

    async def download_latest_log(self, path: str, timeout_s: float) -> DownloadedLog:
        """Fetch the vehicle's newest flight log (PX4 closes it at disarm) into ``path``.

        The log is listed until its size stays the same for :data:`LOG_SETTLE_S`, then fetched;
        all of it is bounded by ``timeout_s``; on a timeout the download is cancelled (MAVSDK
        deletes the partial file).

        Raises
        ------
        LinkError
            The vehicle lists no log, refuses, or the time ran out.
        """
        plugin = LogFilesAsync(self._system)
        deadline = time.monotonic() + timeout_s

        async def newest_entry():
            entries = await plugin.get_entries()
            if not entries:
                raise LinkError(f"{self._where()}: the vehicle lists no flight log")
            return max(entries, key=lambda e: e.id)

        async def fetch() -> DownloadedLog:
            # PX4's logger still writes its last buffers after disarm: list again until the newest
            # log stops growing (measured on SITL: listed at once, 0.26 s of the flight's end was cut)
            newest = await newest_entry()
            while True:
                await asyncio.sleep(LOG_SETTLE_S)
                again = await newest_entry()
                if again.id == newest.id and again.size_bytes == newest.size_bytes:
                    break
                newest = again
            async for _result, _progress in plugin.download_log_file(newest, path):
                pass
            return DownloadedLog(path, int(newest.size_bytes), int(newest.id), str(newest.date))

        try:
            return await asyncio.wait_for(fetch(), max(0.0, deadline - time.monotonic()))
        except LinkError:
            raise
        except TimeoutError:
            with contextlib.suppress(Exception):
                await plugin.cancel_download_log_file()
            raise LinkError(f"{self._where()}: flight log not downloaded within {timeout_s:g} s") from None
        except Exception as err:
            raise LinkError(f"{self._where()}: flight log download failed: {err or type(err).__name__}") from None

    # ------------------------------------------------------------------ preflight

    async def wait_healthy(self, timeout_s: float) -> None:
        """Wait until :attr:`VehicleState.healthy` and a first position; LinkError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.state.healthy and self.state.pv_time_s > 0:
                return
            await asyncio.sleep(0.05)
        raise LinkError(f"{self._where()}: not healthy after {timeout_s:g} s "
                        f"(not ok: {self.state.health or '-'}; position={'yes' if self.state.pv_time_s else 'no'}"
                        f"{', PX4: ' + self.state.last_status_text if self.state.last_status_text else ''})")

    async def read_param_float(self, name: str) -> float:
        """A float PX4 parameter; LinkError naming the parameter on failure."""
        try:
            return float(await self.param.get_param_float(name))
        except Exception as err:
            raise LinkError(f"{self._where()}: cannot read {name}: {err}") from None

    async def read_param(self, name: str) -> float:
        """A PX4 parameter of either type (INT32 or FLOAT) as a number; LinkError naming it on failure.

        MAVSDK asks for the parameter with the type of the call; PX4 answers a mismatch with
        WRONG_TYPE, so the other type is tried and remembered.
        """
        first = self._param_types.get(name, "float")
        for kind in (first, "int" if first == "float" else "float"):
            getter = self.param.get_param_int if kind == "int" else self.param.get_param_float
            try:
                value = await getter(name)
            except Exception as err:
                if "WRONG_TYPE" in str(err) or "TYPE_MISMATCH" in str(err):
                    continue
                raise LinkError(f"{self._where()}: cannot read parameter {name}: {err}") from None
            self._param_types[name] = kind
            return float(value)
        raise LinkError(f"{self._where()}: cannot read parameter {name}: neither INT32 nor FLOAT")

    async def write_param(self, name: str, value: float) -> None:
        """Set a PX4 parameter with its own type (read it first to learn the type).

        Raises
        ------
        LinkError
            Naming the parameter: unknown, refused, or an integer parameter given a fraction.
        """
        if name not in self._param_types:
            await self.read_param(name)
        try:
            if self._param_types[name] == "int":
                if not float(value).is_integer():
                    raise LinkError(f"{self._where()}: parameter {name} is an integer, got {value!r}")
                await self.param.set_param_int(name, int(value))
            else:
                await self.param.set_param_float(name, float(value))
        except LinkError:
            raise
        except Exception as err:
            raise LinkError(f"{self._where()}: cannot set parameter {name} = {value:g}: {err}") from None

    async def set_rates(self, position_hz: float, battery_hz: float, attitude_hz: float = 10.0) -> None:
        """Ask for telemetry rates [Hz] (a vehicle that refuses keeps its defaults; logged).

        ``attitude_hz``: ATTITUDE, which PX4 streams at 100 Hz and of which the agent reads only the
        heading at arming: each message costs a decode and a callback on the agent's loop, and, on
        the mock fleet, an encode in its process (docs/performance.md, "The CPU of one flight").
        """
        for setter, hz in ((self.telemetry.set_rate_position_velocity_ned, position_hz),
                           (self.telemetry.set_rate_battery, battery_hz),
                           (self.telemetry.set_rate_attitude_euler, attitude_hz)):
            try:
                await setter(hz)
            except Exception as err:
                log.warning("%s: %s(%g) refused: %s", self.drone_id, setter.__name__, hz, err)

    # ------------------------------------------------------------------ commands

    async def _command(self, name: str, coro) -> None:
        """Run one MAVSDK command; a caller cancelled on the way leaves it running to its answer
        (MAVSDK's own timeout), tracked so that :meth:`close` waits for it."""
        call = asyncio.ensure_future(coro)
        self._in_flight.add(call)
        call.add_done_callback(self._retire)
        try:
            await asyncio.shield(call)  # a cancelled caller leaves ``call`` running
        except Exception as err:
            raise LinkError(f"{self._where()}: {name} failed: {err}") from None

    def _retire(self, call: asyncio.Future) -> None:
        """A command answered: out of the in-flight set, its outcome retrieved (one whose caller
        was cancelled must not log "exception was never retrieved")."""
        self._in_flight.discard(call)
        if not call.cancelled():
            call.exception()

    async def arm(self, timeout_s: float = 0.0) -> None:
        """Arm the motors, retrying a denial for up to ``timeout_s`` seconds.

        PX4 refuses to arm until its estimator and preflight checks are ready (SITL: ~10 s after
        boot); the refusal reason arrives as STATUSTEXT and ends up in the error message.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                await self.action.arm()
                return
            except Exception as err:
                if time.monotonic() >= deadline or "DENIED" not in str(err).upper():
                    why = f" (PX4: {self.state.last_status_text})" if self.state.last_status_text else ""
                    raise LinkError(f"{self._where()}: arm failed: {err}{why}") from None
            await asyncio.sleep(0.5)

    async def disarm(self) -> None:
        """Disarm the motors."""
        await self._command("disarm", self.action.disarm())

    async def kill(self) -> None:
        """Cut the motors at once, in flight too."""
        await self._command("kill", self.action.kill())

    async def land(self) -> None:
        """Switch PX4 to AUTO.LAND (it descends, touches down and disarms)."""
        await self._command("land", self.action.land())

    async def hold(self) -> None:
        """Switch PX4 to AUTO.LOITER (hold position)."""
        await self._command("hold", self.action.hold())

    async def start_offboard(self, thrust: float, yaw_deg: float = 0.0) -> None:
        """Send a first level attitude setpoint at ``yaw_deg``, then enter offboard (PX4 needs the stream first)."""
        await self.set_attitude(0.0, 0.0, yaw_deg, thrust)
        await self._command("offboard start", self.offboard.start())

    async def stop_offboard(self) -> None:
        """Leave offboard (MAVSDK switches PX4 to hold)."""
        await self._command("offboard stop", self.offboard.stop())

    def release_offboard(self) -> None:
        """Stop MAVSDK's 20 Hz re-send of the last setpoint without sending any mode change.

        ``offboard.stop()`` would switch PX4 to Hold: wrong when the pilot or a PX4 failsafe has
        just chosen another mode. Destroying the plugin's handle is what ends the re-send (see
        docs/mock_px4.md); the asyncio wrapper exposes no ``destroy``, hence its ``_plugin``.
        """
        plugin = getattr(self.offboard, "_plugin", None)
        if plugin is not None:
            plugin.destroy()
        self.offboard = None
        self._offboard_sync = None

    async def set_attitude(self, roll_deg: float, pitch_deg: float, yaw_deg: float, thrust: float) -> None:
        """Attitude [deg] + normalized thrust [0..1] setpoint (MAVSDK resends it at 20 Hz)."""
        att = Attitude(float(roll_deg), float(pitch_deg), float(yaw_deg), float(thrust))
        try:
            if self._offboard_sync is not None:  # on the loop: no thread-pool round trip per tick
                self._offboard_sync.set_attitude(att)
            else:
                await self.offboard.set_attitude(att)
        except Exception as err:
            raise LinkError(f"{self._where()}: setpoint refused: {err}") from None
        self.setpoints_sent += 1
