"""One mock PX4 vehicle: MAVLink 2 / UDP endpoint + physics loop, on an asyncio event loop.

Why asyncio and not a thread per vehicle
    One process has to serve 10+ vehicles. With asyncio every vehicle is one
    ``DatagramProtocol`` (the kernel does the waiting, no polling) plus one task that wakes
    at ``wake_rate_hz`` (100 Hz default) and runs as many fixed physics steps as the wall
    clock demands (and at the step its position stream is due, see ``_run``). Threads would
    add a GIL hand-off per datagram and per tick for no gain: all the work is Python code
    under the GIL anyway. pymavlink objects are used only to
    encode and parse bytes (``MAVLink(file=None)``), never to own the socket.

What it looks like from MAVSDK (PX4 SITL instance ``i``)
    System id ``options.system_id``, component 1, HEARTBEAT 1 Hz (type quadrotor, autopilot
    PX4, base_mode custom|armed, PX4 custom_mode), streams at PX4 "onboard" link rates
    (:data:`DEFAULT_STREAM_RATES_HZ`), changeable with MAV_CMD_SET_MESSAGE_INTERVAL. It
    sends to ``(client_host, client_port)`` from its own bound port, exactly like PX4 SITL
    sends to 14540+i; MAVSDK (``udpin://0.0.0.0:PORT``) replies to that source address.
    Sending never depends on the client being there, so a client that leaves and comes
    back is served again.

Time
    The vehicle has its own simulated clock (``sim_time_s``), advanced in fixed physics
    steps and paced to the wall clock. If the process is starved it does not jump: after
    more than ``max_catchup_s`` of lag the clock slips (counted in ``counters.clock_slips``),
    so simulated time runs slower than real time instead of teleporting the vehicle. All
    MAVLink timestamps and all timeouts (COM_OF_LOSS_T, auto-disarm) use simulated time.

Robustness
    Garbage, unknown messages, MAVLink 1 frames, messages addressed to another system and
    malformed fields are ignored and counted in :class:`Counters`; a handler exception
    is caught, counted (``handler_errors``) and never stops the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

from swarmctl.link.datagram import parse_datagram
from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import Plant, PlantParams
from swarmctl.sim.px4_control import (
    NAN,
    AttitudeThrust,
    ControllerLimits,
    PositionController,
    TrajectorySetpoint,
    auto_setpoint,
)
from swarmctl.sim.px4_estimator import (
    SENSOR_VISION_POSITION,
    Estimate,
    Estimator,
    EstimatorOptions,
)
from swarmctl.sim.px4_modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    SEVERITY_EMERGENCY,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    BatteryWarning,
    FlightLogic,
    FlightMode,
    Outcome,
    StatusText,
)
from swarmctl.sim.px4_params import PX4_PARAMS, ParamStore, encode_param_value
from swarmctl.sim.truth import Truth

log = logging.getLogger(__name__)

COMPONENT_ID = 1
FORCE_MAGIC = 21196
#: PX4 SITL's default home (Zurich), degrees / metres AMSL.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
_EARTH_RADIUS_M = 6_378_137.0
_UINT16_MAX = 65535
_INT16_MAX = 32767

#: Default stream rates [Hz] (PX4 v1.16 "onboard" link as measured on SITL; see notes).
DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "ODOMETRY": 30.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "GPS_RAW_INT": 1.0,
    "VFR_HUD": 4.0,
    "SYSTEM_TIME": 1.0,
    # PX4 streams these too (ALTITUDE 10 Hz, HIGHRES_IMU 50 Hz); off by default in the mock
    # to save CPU, available through MAV_CMD_SET_MESSAGE_INTERVAL (set_rate_altitude/imu).
    "ALTITUDE": 0.0,
    "HIGHRES_IMU": 0.0,
}

_STREAM_IDS: dict[str, int] = {
    name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_STREAM_RATES_HZ
}
_STREAM_NAMES_BY_ID = {v: k for k, v in _STREAM_IDS.items()}

_SENSORS_BASE = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)
#: PX4 v1.16.0, release type "official" (0xFF) in the low byte.
_FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 0xFF

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK).
_IGNORE_PX, _IGNORE_PY, _IGNORE_PZ = 1, 2, 4
_IGNORE_VX, _IGNORE_VY, _IGNORE_VZ = 8, 16, 32
_IGNORE_AX, _IGNORE_AY, _IGNORE_AZ = 64, 128, 256
_IGNORE_YAW = 1024
# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK).
_ATT_IGNORE_ROLL_RATE, _ATT_IGNORE_PITCH_RATE, _ATT_IGNORE_YAW_RATE = 1, 2, 4
_ATT_IGNORE_THRUST, _ATT_IGNORE_ATTITUDE = 64, 128

_MOCAP_ODOMETRY_FRAMES = frozenset({1, 14, 16, 18, 20})  # LOCAL_NED, MOCAP_NED, VISION_NED…
#: ODOMETRY estimator types PX4 v1.16's mavlink receiver hands to EKF2 as vision (UNKNOWN,
#: VISION, VIO); MOCAP goes to a topic EKF2 does not fuse.
_FUSED_ODOMETRY_ESTIMATORS = frozenset({0, 2, 3})


@dataclass(frozen=True)
class VehicleOptions:
    """Everything that makes one mock vehicle (what the lead's swarm config maps onto).

    Attributes
    ----------
    system_id : int
        MAVLink system id (PX4 SITL instance i uses i + 1). Must be unique per client.
    client_host : str
        Where the vehicle sends its MAVLink (the ground station / MAVSDK host).
    client_port : int
        The client's UDP port (PX4 SITL instance i sends to 14540 + i).
    bind_host : str
        Local address to bind.
    bind_port : int
        Local UDP port; 0 = ephemeral (the chosen one is in ``MockVehicle.local_address``).
    plant : PlantParams
        Physical parameters of the airframe (mass, payload, spread).
    truth : Truth
        How the vehicle differs from the nominal model: applied to ``plant`` (delay, motor lag,
        thrust curve, battery, ground effect), to the reported ``v_z`` (lag, noise) and to the
        reported ``MPC_THR_HOVER``.
    battery : BatteryParams or None
        Battery pack; None = ideal supply (never empties, ``remaining`` reported as 100 %).
    battery_soc : float
        Initial state of charge [0..1].
    params : mapping of str to number
        PX4 parameter overrides (e.g. ``{"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4}``).
        ``MPC_THR_HOVER`` defaults to ``truth.mpc_thr_hover``: a nominal value, like a real
        vehicle's parameter, that includes neither the payload nor the airframe's spread.
    estimator : EstimatorOptions
        Sensor noise (with seed) and mocap timeout.
    position_ned_m : tuple of 3 floats
        Start position NED [m]; z = 0 is the ground (home is the start position).
    home_lat_deg, home_lon_deg, home_alt_m : float
        Geodetic origin of the local frame (GLOBAL_POSITION_INT, HOME_POSITION).
    stream_rates_hz : mapping of str to float
        Overrides of :data:`DEFAULT_STREAM_RATES_HZ` by message name (0 disables).
    physics_rate_hz : float
        Fixed physics/controller rate [Hz] (PX4 SIH: 250 Hz).
    wake_rate_hz : float
        How often the event loop task wakes to catch up physics and streams [Hz].
    max_catchup_s : float
        Largest lag the simulated clock makes up at once before it slips [s].
    ready_after_s : float
        Simulated time after start before arming is allowed [s] (PX4 SITL needs ~10 s).
    name : str
        Label used in logs and the fleet listing (defaults to ``"px4-<sysid>"``).
    """

    system_id: int = 1
    client_host: str = "127.0.0.1"
    client_port: int = 14540
    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    plant: PlantParams = field(default_factory=PlantParams)
    truth: Truth = field(default_factory=Truth)
    battery: BatteryParams | None = field(default_factory=BatteryParams)
    battery_soc: float = 1.0
    params: Mapping[str, float | int] = field(default_factory=dict)
    estimator: EstimatorOptions = field(default_factory=EstimatorOptions)
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_lat_deg: float = DEFAULT_HOME[0]
    home_lon_deg: float = DEFAULT_HOME[1]
    home_alt_m: float = DEFAULT_HOME[2]
    stream_rates_hz: Mapping[str, float] = field(default_factory=dict)
    physics_rate_hz: float = 250.0
    wake_rate_hz: float = 100.0
    max_catchup_s: float = 0.25
    ready_after_s: float = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 254:
            raise ValueError(f"system_id must be 1..254, got {self.system_id}")
        if not 0 < self.client_port < 65536:
            raise ValueError(f"client_port must be 1..65535, got {self.client_port}")
        unknown = set(self.stream_rates_hz) - set(DEFAULT_STREAM_RATES_HZ)
        if unknown:
            raise ValueError(f"unknown stream(s) {sorted(unknown)}; "
                             f"known: {sorted(DEFAULT_STREAM_RATES_HZ)}")
        unknown_params = set(self.params) - {spec.name for spec in PX4_PARAMS}
        if unknown_params:
            raise ValueError(f"unknown PX4 parameter(s) {sorted(unknown_params)}; the mock knows "
                             f"{[spec.name for spec in PX4_PARAMS]}")
        if self.physics_rate_hz <= 0 or self.wake_rate_hz <= 0:
            raise ValueError("physics_rate_hz and wake_rate_hz must be > 0")

    @property
    def label(self) -> str:
        """``name`` or ``"px4-<sysid>"``."""
        return self.name or f"px4-{self.system_id}"


@dataclass
class Counters:
    """Traffic and error counters of one vehicle (monotonic, never reset).

    Attributes
    ----------
    rx_datagrams : int
        UDP datagrams received.
    rx_messages : int
        Valid MAVLink 2 messages parsed.
    rx_bad : int
        Bytes / frames that failed to parse (garbage, bad CRC, truncated).
    rx_unknown : int
        Valid messages the vehicle does not handle (ignored).
    rx_wrong_target : int
        Messages addressed to another system or component (ignored).
    rx_invalid : int
        Handled messages with unusable content (NaN quaternion, unknown frame, …).
    rx_odometry_unfused : int
        ODOMETRY that PX4 v1.16's EKF2 does not fuse: ``estimator_type`` other than VISION, VIO or
        UNKNOWN (MAVSDK's ``Mocap.set_odometry`` sends MOCAP, which PX4 routes to a topic EKF2
        ignores, silently); the vehicle ignores it too.
    handler_errors : int
        Exceptions caught inside message handlers.
    tx_messages : int
        Messages sent.
    tx_errors : int
        Send errors (e.g. ICMP port unreachable while no client listens).
    clock_slips : int
        Times the simulated clock gave up catching up with the wall clock.
    by_type : collections.Counter
        Received message count per MAVLink message name.
    sent_by_type : collections.Counter
        Sent message count per MAVLink message name.
    commands : collections.Counter
        Received COMMAND_LONG / COMMAND_INT per command id.
    """

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_wrong_target: int = 0
    rx_invalid: int = 0
    rx_odometry_unfused: int = 0
    handler_errors: int = 0
    tx_messages: int = 0
    tx_errors: int = 0
    clock_slips: int = 0
    by_type: Counter = field(default_factory=Counter)
    commands: Counter = field(default_factory=Counter)
    sent_by_type: Counter = field(default_factory=Counter)


def true_hover_thrust(plant_params: PlantParams, battery_params: BatteryParams | None,
                      truth: Truth | None = None) -> float:
    """Normalized hover thrust of an airframe (under ``truth``) at full battery, sag at hover included."""
    battery = Battery(battery_params) if battery_params is not None else None
    plant = Plant.hovering((truth or Truth()).apply(plant_params), 1.0, battery)
    return float(plant.hover_thrust_norm())


def _euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, vehicle: MockVehicle) -> None:
        self.vehicle = vehicle

    def datagram_received(self, data: bytes, addr) -> None:
        self.vehicle._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.vehicle.counters.tx_errors += 1


class _Stream:
    __slots__ = ("default_interval_s", "interval_s", "name", "next_due_s")

    def __init__(self, name: str, rate_hz: float) -> None:
        self.name = name
        self.default_interval_s = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.interval_s = self.default_interval_s
        self.next_due_s = 0.0



def _mode_byte(value: float) -> int | None:
    """A DO_SET_MODE parameter as the byte PX4 reads (``(uint8_t)param``), None when not finite.

    NaN, +-inf or a value outside 0..255 is refused (the command is denied), never an exception:
    ``int(inf)`` raised OverflowError here once and a property test found it.
    """
    if not math.isfinite(value) or not 0.0 <= value < 256.0:
        return None
    return int(value)

class MockVehicle:
    """A simulated PX4 quadrotor that unmodified MAVSDK treats like PX4 SITL.

    Parameters
    ----------
    options : VehicleOptions
        Identity, addresses, physics, battery, PX4 parameters, noise.

    Attributes
    ----------
    options : VehicleOptions
    params : ParamStore
        Live PX4 parameters (PARAM_SET changes them).
    plant : Plant
        Physics (true state).
    logic : FlightLogic
        Arming / mode / failsafe state machine.
    estimator : Estimator
        What the vehicle believes and reports.
    counters : Counters
        Traffic and error counters.
    last_estimate : Estimate or None
        Estimate of the last physics step.
    home_ned_m : tuple of 3 floats
        Home (the start position), NED [m].
    controller : PositionController
        The internal position/velocity controller (AUTO modes, offboard position/velocity).
    client_heartbeats : int
        HEARTBEATs received from other systems (the ground station's liveness).
    """

    def __init__(self, options: VehicleOptions) -> None:
        self.options = options
        overrides = dict(options.params)
        overrides.setdefault("MPC_THR_HOVER", options.truth.mpc_thr_hover)
        overrides.setdefault("MAV_SYS_ID", options.system_id)
        if options.battery is not None:
            overrides.setdefault("BAT1_N_CELLS", options.battery.cells)
        self.params = ParamStore(overrides)
        battery = (Battery(options.battery, soc=options.battery_soc)
                   if options.battery is not None else None)
        self.plant = Plant(options.truth.apply(options.plant), battery, position_ned_m=options.position_ned_m)
        self.home_ned_m = tuple(float(v) for v in self.plant.position_ned_m)
        self.logic = FlightLogic(self.params, ready_after_s=options.ready_after_s)
        self.estimator = Estimator(replace(options.estimator, vz_lag_s=options.truth.vz_lag_s,
                                           vz_noise_mps=options.truth.vz_noise_mps))
        self.controller = PositionController()
        self.counters = Counters()
        self.last_estimate: Estimate | None = None
        self._dt_s = 1.0 / options.physics_rate_hz
        self._mav = mavlink.MAVLink(None, srcSystem=options.system_id, srcComponent=COMPONENT_ID)
        self._parser = mavlink.MAVLink(None, srcSystem=options.system_id,
                                       srcComponent=COMPONENT_ID)
        self._parser.robust_parsing = True
        rates = {**DEFAULT_STREAM_RATES_HZ, **options.stream_rates_hz}
        self._streams = {_STREAM_IDS[name]: _Stream(name, hz) for name, hz in rates.items()}
        self._next_due_s = 0.0
        self._client = (options.client_host, options.client_port)
        self._transport: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task | None = None
        self._last_mode_epoch = -1
        self._hold_ned_m = self.home_ned_m
        # Offboard setpoint: ("attitude", AttitudeThrust, rates) or ("trajectory", setpoint).
        self._offboard_kind = "none"
        self._offboard_att = AttitudeThrust(0.0)
        self._offboard_rates = (0.0, 0.0, 0.0)
        self._offboard_traj = TrajectorySetpoint()
        self._limits = self._controller_limits()
        self._prev_att = (0.0, 0.0, 0.0)
        self._rates_rps = (0.0, 0.0, 0.0)
        self._last_cmd = AttitudeThrust(0.0)
        self._handlers = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "VISION_POSITION_ESTIMATE": self._on_vision_position_estimate,
            "ODOMETRY": self._on_odometry,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_SET": self._on_param_set,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "HEARTBEAT": self._on_heartbeat,
        }
        self.client_heartbeats = 0

    # ------------------------------------------------------------------ lifecycle
    @property
    def system_id(self) -> int:
        """MAVLink system id."""
        return self.options.system_id

    @property
    def sim_time_s(self) -> float:
        """The vehicle's simulated clock [s] (0 at start)."""
        return self.plant.time_s

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) the vehicle's socket is bound to (valid after :meth:`start`)."""
        if self._transport is None:
            raise RuntimeError("vehicle not started")
        return self._transport.get_extra_info("sockname")[:2]

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._task is not None and not self._task.done()

    async def start(self) -> None:
        """Bind the UDP socket and start the physics / stream task."""
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(self.options.bind_host, self.options.bind_port))
        self._transport = transport
        self._task = loop.create_task(self._run(), name=f"mock-px4-{self.system_id}")

    async def stop(self) -> None:
        """Stop the task and close the socket (idempotent)."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> MockVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ------------------------------------------------------------------ time loop
    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self._dt_s
        wake = 1.0 / self.options.wake_rate_hz
        wall0 = loop.time() - self.plant.time_s
        max_steps = max(1, int(self.options.max_catchup_s / dt))
        position = self._streams[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        while True:
            lag_s = (loop.time() - wall0) - self.plant.time_s
            n = int(lag_s / dt)
            if n > max_steps:
                self.counters.clock_slips += 1
                wall0 += (n - max_steps) * dt
                n = max_steps
            for _ in range(n):
                try:
                    self.step(dt)
                except Exception:  # never let one bad step kill the vehicle
                    self.counters.handler_errors += 1
                    if self.counters.handler_errors <= 10:
                        log.exception("%s: physics step failed", self.options.label)
            # Wake at the physics step the position stream is due at (as PX4 sends it from its
            # 250 Hz estimator: a 100 Hz stream 8 and 12 ms apart, never two at once), else after
            # ``wake``; the other streams go out at those wakes.
            t = self.plant.time_s
            target = min(position.next_due_s, t + wake) if position.interval_s != math.inf else t + wake
            steps = max(1, math.ceil((target - t) / dt - 1e-9))
            await asyncio.sleep(max(0.0, wall0 + t + steps * dt - loop.time()))

    def step(self, dt_s: float) -> None:
        """One physics + control + logic + streams step of ``dt_s`` simulated seconds.

        Public so tests and benchmarks can drive a vehicle without an event loop
        (messages are then only sent if the vehicle was started).
        """
        plant = self.plant
        logic = self.logic
        est = self.last_estimate or self._estimate()
        if logic.mode_epoch != self._last_mode_epoch:
            self._last_mode_epoch = logic.mode_epoch
            self._hold_ned_m = est.position_ned_m
            self._limits = self._controller_limits()
            if not logic.armed:
                self.controller.reset()
        cmd = self._command(dt_s, est)
        self._last_cmd = cmd
        plant.step(dt_s, cmd.thrust_norm, cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad,
                   armed=logic.armed)
        t = plant.time_s
        if self.estimator.check_timeout(t):
            self._send_status(StatusText(SEVERITY_WARNING,
                                         "Vision position fusion stopped: using GPS"))
        est = self._estimate()
        battery = plant.battery
        pos = est.position_ned_m
        logic.update(t, plant.on_ground,
                     battery.remaining if battery is not None else None,
                     altitude_m=self.home_ned_m[2] - pos[2],
                     home_distance_m=math.hypot(pos[0] - self.home_ned_m[0],
                                                pos[1] - self.home_ned_m[1]))
        if battery is not None and battery.depleted and logic.armed:
            # An empty pack cannot drive the motors (the shared plant would still give thrust
            # at the empty open-circuit voltage): the mock cuts them like a brown-out.
            logic.disarm(t, force=True)
            self._send_status(StatusText(SEVERITY_EMERGENCY, "Battery depleted: motors off"))
        for text in logic.pop_status_texts():
            self._send_status(text)
        if t >= self._next_due_s:
            self._send_due_streams(t)

    def _controller_limits(self) -> ControllerLimits:
        """The internal position controller's limits from the parameters, with the hover thrust of
        PX4's hover-thrust estimator (``MPC_USE_HTE``, on by default), which learns the true hover
        in flight: the vehicle's own modes fly on it while ``MPC_THR_HOVER`` stays nominal."""
        limits = ControllerLimits.from_params(self.params)
        true_hover = self.plant.hover_thrust_norm()
        if not math.isfinite(true_hover):
            return limits
        return replace(limits, hover_thrust_norm=min(max(true_hover, 0.1), 0.9))

    def _estimate(self) -> Estimate:
        p = self.plant
        t = p.time_s
        att = p.attitude_rad
        prev = self._prev_att
        dt = self._dt_s
        a0, a1, a2 = float(att[0]), float(att[1]), float(att[2])
        dyaw = (a2 - prev[2] + math.pi) % (2 * math.pi) - math.pi
        self._rates_rps = ((a0 - prev[0]) / dt, (a1 - prev[1]) / dt, dyaw / dt)
        self._prev_att = (a0, a1, a2)
        est = self.estimator.estimate(t, p.position_ned_m, p.velocity_ned_mps, (a0, a1, a2))
        self.last_estimate = est
        return est

    def _command(self, dt_s: float, est: Estimate) -> AttitudeThrust:
        logic = self.logic
        if not logic.armed:
            return AttitudeThrust(0.0, 0.0, 0.0, est.attitude_rad[2])
        mode = logic.mode
        if mode is FlightMode.OFFBOARD:
            if self._offboard_kind == "attitude":
                att = self._offboard_att
                r = self._offboard_rates
                if r != (0.0, 0.0, 0.0):  # integrate body-rate setpoints (approximation)
                    att = AttitudeThrust(att.thrust_norm, att.roll_rad + r[0] * dt_s,
                                         att.pitch_rad + r[1] * dt_s, att.yaw_rad + r[2] * dt_s)
                    self._offboard_att = att
                return att
            if self._offboard_kind == "trajectory":
                sp = self._offboard_traj
                if logic.landed and not self._wants_climb(sp, est):
                    return AttitudeThrust(0.0, 0.0, 0.0, est.attitude_rad[2])
                return self.controller.update(dt_s, sp, est.position_ned_m,
                                              est.velocity_ned_mps, est.attitude_rad[2],
                                              self._limits)
            return AttitudeThrust(0.0, 0.0, 0.0, est.attitude_rad[2])
        sp = auto_setpoint(mode, logic.rtl_phase, logic.landed, self._hold_ned_m,
                           self.home_ned_m, self.params)
        return self.controller.update(dt_s, sp, est.position_ned_m, est.velocity_ned_mps,
                                      est.attitude_rad[2], self._limits)

    @staticmethod
    def _wants_climb(sp: TrajectorySetpoint, est: Estimate) -> bool:
        if not math.isnan(sp.z_m):
            return sp.z_m < est.position_ned_m[2] - 0.05
        if not math.isnan(sp.vz_mps):
            return sp.vz_mps < -0.05
        return not math.isnan(sp.az_mps2) and sp.az_mps2 < 0

    # ------------------------------------------------------------------ sending
    def _send(self, msg) -> None:
        if self._transport is None:
            return
        try:
            self._transport.sendto(msg.pack(self._mav), self._client)
            self.counters.tx_messages += 1
            self.counters.sent_by_type[msg.get_type()] += 1
        except OSError:
            self.counters.tx_errors += 1

    def _send_status(self, text: StatusText) -> None:
        self._send(self._mav.statustext_encode(text.severity, text.text.encode()[:50]))

    def _send_due_streams(self, t: float) -> None:
        next_due = math.inf
        for msg_id, stream in self._streams.items():
            if stream.interval_s == math.inf:
                continue
            if t >= stream.next_due_s:
                self._send_stream(msg_id)
                # keep the average rate; do not burst after a long stall
                stream.next_due_s = max(stream.next_due_s + stream.interval_s,
                                        t - stream.interval_s)
            next_due = min(next_due, stream.next_due_s)
        self._next_due_s = next_due

    def _send_stream(self, msg_id: int) -> None:
        builder = self._builders.get(msg_id)
        if builder is not None:
            self._send(builder(self))

    def _reschedule(self) -> None:
        t = self.plant.time_s
        self._next_due_s = min((s.next_due_s for s in self._streams.values()
                                if s.interval_s != math.inf), default=math.inf)
        self._next_due_s = min(self._next_due_s, t)

    # -------- message builders
    def _time_boot_ms(self) -> int:
        return int(self.plant.time_s * 1000.0) & 0xFFFFFFFF

    def _time_usec(self) -> int:
        return int(self.plant.time_s * 1e6)

    def _heartbeat(self):
        logic = self.logic
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if logic.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
            logic.mode.custom_mode, logic.system_status)

    def _attitude(self):
        r, p, y = self._est().attitude_rad
        wr = self._rates_rps
        return self._mav.attitude_encode(self._time_boot_ms(), r, p, y, wr[0], wr[1], wr[2])

    def _attitude_quaternion(self):
        q = _quaternion_from_euler(*self._est().attitude_rad)
        wr = self._rates_rps
        return self._mav.attitude_quaternion_encode(self._time_boot_ms(), q[0], q[1], q[2], q[3],
                                                    wr[0], wr[1], wr[2])

    def _local_position_ned(self):
        e = self._est()
        (x, y, z), (vx, vy, vz) = e.position_ned_m, e.velocity_ned_mps
        return self._mav.local_position_ned_encode(self._time_boot_ms(), x, y, z, vx, vy, vz)

    def _geodetic(self, pos) -> tuple[int, int, int]:
        lat0 = math.radians(self.options.home_lat_deg)
        north = pos[0] - self.home_ned_m[0]
        east = pos[1] - self.home_ned_m[1]
        lat = self.options.home_lat_deg + math.degrees(north / _EARTH_RADIUS_M)
        lon = self.options.home_lon_deg + math.degrees(east / (_EARTH_RADIUS_M * math.cos(lat0)))
        alt = self.options.home_alt_m - (pos[2] - self.home_ned_m[2])
        return round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0)

    def _global_position_int(self):
        e = self._est()
        lat, lon, alt_mm = self._geodetic(e.position_ned_m)
        rel_mm = round((self.home_ned_m[2] - e.position_ned_m[2]) * 1000.0)
        vx, vy, vz = (int(max(-32768, min(32767, round(v * 100.0)))) for v in e.velocity_ned_mps)
        hdg = round(math.degrees(e.attitude_rad[2]) * 100.0) % 36000
        return self._mav.global_position_int_encode(self._time_boot_ms(), lat, lon, alt_mm,
                                                    rel_mm, vx, vy, vz, hdg)

    def _odometry(self):
        e = self._est()
        roll, pitch, yaw = e.attitude_rad
        q = _quaternion_from_euler(roll, pitch, yaw)
        vn, ve, vd = e.velocity_ned_mps
        # PX4 sends the velocity in the child frame (body FRD): v_body = R^T v_ned.
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        vbx = cy * cp * vn + sy * cp * ve - sp * vd
        vby = (cy * sp * sr - sy * cr) * vn + (sy * sp * sr + cy * cr) * ve + cp * sr * vd
        vbz = (cy * sp * cr + sy * sr) * vn + (sy * sp * cr - cy * sr) * ve + cp * cr * vd
        wr = self._rates_rps
        nan21 = [NAN] * 21
        x, y, z = e.position_ned_m
        return self._mav.odometry_encode(
            self._time_usec(), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            x, y, z, q, vbx, vby, vbz, wr[0], wr[1], wr[2], nan21, nan21, 0,
            mavlink.MAV_ESTIMATOR_TYPE_VISION if e.source == "mocap"
            else mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100)

    def _sensor_bits(self) -> tuple[int, int, int]:
        present = _SENSORS_BASE
        health = _SENSORS_BASE
        if self.logic.battery_warning >= BatteryWarning.CRITICAL:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if not self._armable():
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if self.estimator.mocap_ever:
            present |= SENSOR_VISION_POSITION
            if self.estimator.mocap_active:
                health |= SENSOR_VISION_POSITION
        return present, present, health

    def _armable(self) -> bool:
        logic = self.logic
        return (self.plant.time_s >= logic.ready_after_s and not logic.terminated
                and logic.battery_warning < BatteryWarning.CRITICAL)

    def _battery_numbers(self) -> tuple[int, int, int]:
        """(voltage mV, current cA, remaining %) with PX4's 'unknown' values if no battery."""
        b = self.plant.battery
        if b is None:
            return _UINT16_MAX, -1, -1
        return (int(min(b.voltage_v * 1000.0, 65534)), round(b.current_a * 100.0),
                round(b.remaining * 100.0))

    def _sys_status(self):
        present, enabled, health = self._sensor_bits()
        mv, ca, pct = self._battery_numbers()
        c = self.counters
        drop = min(10000, int(10000 * c.rx_bad / max(1, c.rx_bad + c.rx_messages)))
        return self._mav.sys_status_encode(present, enabled, health, 250, mv, ca, pct, drop,
                                           min(c.rx_bad, 65535), 0, 0, 0, 0)

    def _battery_status(self):
        b = self.plant.battery
        warning = self.logic.battery_warning
        if b is None:
            cells = [_UINT16_MAX] * 10
            return self._mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                                   mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX,
                                                   cells, -1, -1, -1, -1, 0,
                                                   mavlink.MAV_BATTERY_CHARGE_STATE_OK)
        n = b.params.cells
        cell_mv = round(b.cell_voltage_v * 1000.0)
        cells = [cell_mv] * min(n, 10) + [_UINT16_MAX] * (10 - min(n, 10))
        consumed_mah = round(b.consumed_ah * 1000.0)
        energy_hj = round(b.energy_wh * 36.0)  # 1 Wh = 3600 J = 36 hJ
        current = b.current_a
        time_remaining = (int(b.soc * b.params.capacity_ah / current * 3600.0)
                          if current > 0.01 else 0)
        return self._mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX,
            cells, round(current * 100.0), consumed_mah, energy_hj,
            round(b.remaining * 100.0), time_remaining, int(warning) + 1)

    def _extended_sys_state(self):
        return self._mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                   int(self.logic.landed_state))

    def _home_position(self):
        lat, lon, alt = self._geodetic(self.home_ned_m)
        x, y, z = self.home_ned_m
        return self._mav.home_position_encode(lat, lon, alt, x, y, z, [1.0, 0.0, 0.0, 0.0],
                                              0.0, 0.0, 0.0, self._time_usec())

    def _gps_raw_int(self):
        e = self._est()
        lat, lon, alt = self._geodetic(e.position_ned_m)
        vn, ve, _ = e.velocity_ned_mps
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if speed > 0.1 else 0
        return self._mav.gps_raw_int_encode(self._time_usec(), mavlink.GPS_FIX_TYPE_3D_FIX, lat,
                                            lon, alt, 70, 100, int(speed * 100.0), cog, 12)

    def _vfr_hud(self):
        e = self._est()
        vn, ve, vd = e.velocity_ned_mps
        heading = round(math.degrees(e.attitude_rad[2])) % 360
        return self._mav.vfr_hud_encode(0.0, math.hypot(vn, ve), heading,
                                        round(self._last_cmd.thrust_norm * 100.0),
                                        self.options.home_alt_m - e.position_ned_m[2]
                                        + self.home_ned_m[2], -vd)

    def _system_time(self):
        return self._mav.system_time_encode(0, self._time_boot_ms())  # no GPS time: unix 0

    def _altitude(self):
        e = self._est()
        local = self.home_ned_m[2] - e.position_ned_m[2]
        amsl = self.options.home_alt_m + local
        return self._mav.altitude_encode(self._time_usec(), amsl, amsl, -e.position_ned_m[2],
                                         local, NAN, local)

    def _highres_imu(self):
        p = self.plant
        roll, pitch, yaw = (float(a) for a in p.attitude_rad)
        an, ae, ad = (float(a) for a in p.acceleration_ned_mps2)
        fd = ad - 9.80665  # specific force = a - g, NED
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        fx = cy * cp * an + sy * cp * ae - sp * fd
        fy = (cy * sp * sr - sy * cr) * an + (sy * sp * sr + cy * cr) * ae + cp * sr * fd
        fz = (cy * sp * cr + sy * sr) * an + (sy * sp * cr - cy * sr) * ae + cp * cr * fd
        wr = self._rates_rps
        alt = self.options.home_alt_m + self.home_ned_m[2] - float(p.position_ned_m[2])
        return self._mav.highres_imu_encode(self._time_usec(), fx, fy, fz, wr[0], wr[1], wr[2],
                                            0.21, 0.0, 0.43, 1013.25 - alt * 0.12, 0.0, alt,
                                            25.0, 0x1FFF)

    def _autopilot_version(self):
        uid = 0x4D4F434B00000000 | self.system_id  # "MOCK" + sysid
        return self._mav.autopilot_version_encode(
            _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, uid, [0] * 18)

    def _est(self) -> Estimate:
        return self.last_estimate or self._estimate()

    _builders: ClassVar[dict[int, Callable[[MockVehicle], object]]] = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mavlink.MAVLINK_MSG_ID_ODOMETRY: _odometry,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        mavlink.MAVLINK_MSG_ID_ALTITUDE: _altitude,
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: _highres_imu,
    }

    # ------------------------------------------------------------------ receiving
    def _on_datagram(self, data: bytes, addr) -> None:
        c = self.counters
        c.rx_datagrams += 1
        msgs, bad = parse_datagram(self._parser, data)  # UDP: no bytes carried over between datagrams
        if bad:
            c.rx_bad += 1
        for msg in msgs:
            mtype = msg.get_type()
            if mtype.startswith("UNKNOWN"):
                c.rx_unknown += 1
                continue
            c.rx_messages += 1
            c.by_type[mtype] += 1
            handler = self._handlers.get(mtype)
            if handler is None:
                c.rx_unknown += 1
                continue
            try:
                handler(msg)
            except Exception:
                c.handler_errors += 1
                if c.handler_errors <= 10:  # no log flood from a client that keeps sending it
                    log.exception("%s: handling %s failed", self.options.label, mtype)

    def _addressed_to_me(self, msg, check_component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.system_id) or (check_component and tc not in (0, COMPONENT_ID)):
            self.counters.rx_wrong_target += 1
            return False
        return True

    def _on_heartbeat(self, msg) -> None:
        if msg.get_srcSystem() != self.system_id:
            self.client_heartbeats += 1

    def _on_ping(self, msg) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self._send(self._mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                             msg.get_srcComponent()))

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:
            self._send(self._mav.timesync_encode(int(self.plant.time_s * 1e9), msg.ts1))

    # -------- commands
    def _ack(self, msg, command: int, result: int, text: StatusText | None = None) -> None:
        if text is not None:
            self._send_status(text)
        self._send(self._mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))

    def _on_command_long(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._command_received(msg, msg.command, params)

    def _on_command_int(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command_received(msg, msg.command, params)

    def _command_received(self, msg, command: int, p: tuple) -> None:
        self.counters.commands[command] += 1
        t = self.plant.time_s
        logic = self.logic
        outcome: Outcome
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                was = logic.armed
                outcome = logic.arm(t)
                if outcome.accepted and not was:
                    self.controller.reset()
            elif p[0] == 0.0:
                outcome = logic.disarm(t, force=p[1] == FORCE_MAGIC)  # MAVSDK: NaN unless kill
            else:
                outcome = Outcome(MAV_RESULT_DENIED)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = None
            base, main, sub = _mode_byte(p[0]), _mode_byte(p[1]), _mode_byte(p[2])
            if base is not None and main is not None and base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                mode = FlightMode.from_px4(main, sub if sub is not None else 0)
            outcome = logic.set_mode(t, mode) if mode is not None else Outcome(MAV_RESULT_DENIED)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            outcome = logic.set_mode(t, FlightMode.AUTO_LAND)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            outcome = logic.set_mode(t, FlightMode.AUTO_TAKEOFF)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            outcome = logic.set_mode(t, FlightMode.AUTO_RTL)
        elif command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] >= 0.5:
                logic.terminated = True
                outcome = logic.disarm(t, force=True)
            else:
                outcome = Outcome(MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            outcome = self._set_message_interval(p[0], p[1])
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            outcome = self._get_message_interval(p[0])
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            outcome = self._request_message(msg, command, p[0])
            if outcome is None:  # ACK already sent before the message
                return
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, command, MAV_RESULT_ACCEPTED)
            self._send(self._autopilot_version())
            return
        else:
            outcome = Outcome(MAV_RESULT_UNSUPPORTED)
        self._ack(msg, command, outcome.result, outcome.text)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM or command in (
                mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_LAND,
                mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mavlink.MAV_CMD_DO_FLIGHTTERMINATION):
            for text in logic.pop_status_texts():
                self._send_status(text)
            if outcome.accepted:  # PX4 publishes the new state right away
                self._send(self._heartbeat())

    def _set_message_interval(self, msg_id_f: float, interval_us_f: float) -> Outcome:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us_f)):
            return Outcome(MAV_RESULT_DENIED)
        stream = self._streams.get(int(msg_id_f))
        if stream is None:
            return Outcome(MAV_RESULT_DENIED)
        interval_us = int(interval_us_f)
        if interval_us == 0:
            stream.interval_s = stream.default_interval_s
        elif interval_us < 0:
            stream.interval_s = math.inf
        else:
            stream.interval_s = max(interval_us * 1e-6, self._dt_s)
        stream.next_due_s = self.plant.time_s
        self._reschedule()
        return Outcome(MAV_RESULT_ACCEPTED)

    def _get_message_interval(self, msg_id_f: float) -> Outcome:
        if not math.isfinite(msg_id_f):
            return Outcome(MAV_RESULT_DENIED)
        msg_id = int(msg_id_f)
        stream = self._streams.get(msg_id)
        if stream is None:
            interval = 0
        elif stream.interval_s == math.inf:
            interval = -1
        else:
            interval = round(stream.interval_s * 1e6)
        self._send(self._mav.message_interval_encode(msg_id, interval))
        return Outcome(MAV_RESULT_ACCEPTED)

    def _request_message(self, msg, command: int, msg_id_f: float) -> Outcome | None:
        if not math.isfinite(msg_id_f):
            return Outcome(MAV_RESULT_DENIED)
        msg_id = int(msg_id_f)
        builder = self._builders.get(msg_id)
        if builder is None:
            return Outcome(MAV_RESULT_UNSUPPORTED)
        self._ack(msg, command, MAV_RESULT_ACCEPTED)
        self._send(builder(self))
        return None

    # -------- offboard setpoints
    def _on_set_attitude_target(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        mask = msg.type_mask
        q = msg.q
        if mask & _ATT_IGNORE_ATTITUDE:
            roll, pitch, yaw = (self._offboard_att.roll_rad, self._offboard_att.pitch_rad,
                                self._offboard_att.yaw_rad)
        else:
            norm = math.sqrt(sum(v * v for v in q))
            if not (math.isfinite(norm) and norm > 1e-6):
                self.counters.rx_invalid += 1
                return
            roll, pitch, yaw = _euler_from_quaternion(*(v / norm for v in q))
        thrust = self._offboard_att.thrust_norm if mask & _ATT_IGNORE_THRUST else msg.thrust
        if not math.isfinite(thrust):
            self.counters.rx_invalid += 1
            return
        rates = (0.0 if mask & _ATT_IGNORE_ROLL_RATE else msg.body_roll_rate,
                 0.0 if mask & _ATT_IGNORE_PITCH_RATE else msg.body_pitch_rate,
                 0.0 if mask & _ATT_IGNORE_YAW_RATE else msg.body_yaw_rate)
        if not all(math.isfinite(r) for r in rates):
            rates = (0.0, 0.0, 0.0)
        self._offboard_kind = "attitude"
        self._offboard_att = AttitudeThrust(min(max(thrust, 0.0), 1.0), roll, pitch, yaw)
        self._offboard_rates = rates if mask & _ATT_IGNORE_ATTITUDE else (0.0, 0.0, 0.0)
        self.logic.note_setpoint(self.plant.time_s)

    def _on_set_position_target_local_ned(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        frame = msg.coordinate_frame
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            self.counters.rx_invalid += 1
            return
        m = msg.type_mask

        def pick(bit: int, value: float) -> float:
            return NAN if m & bit or not math.isfinite(value) else float(value)

        vx, vy = pick(_IGNORE_VX, msg.vx), pick(_IGNORE_VY, msg.vy)
        x, y = pick(_IGNORE_PX, msg.x), pick(_IGNORE_PY, msg.y)
        if frame == mavlink.MAV_FRAME_BODY_NED:  # velocity/position relative to heading
            yaw = self._est().attitude_rad[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            if not math.isnan(vx) and not math.isnan(vy):
                vx, vy = cy * vx - sy * vy, sy * vx + cy * vy
            if not math.isnan(x) and not math.isnan(y):
                px, py, _ = self._est().position_ned_m
                x, y = px + cy * x - sy * y, py + sy * x + cy * y
        sp = TrajectorySetpoint(
            x_m=x, y_m=y, z_m=pick(_IGNORE_PZ, msg.z),
            vx_mps=vx, vy_mps=vy, vz_mps=pick(_IGNORE_VZ, msg.vz),
            ax_mps2=pick(_IGNORE_AX, msg.afx), ay_mps2=pick(_IGNORE_AY, msg.afy),
            az_mps2=pick(_IGNORE_AZ, msg.afz), yaw_rad=pick(_IGNORE_YAW, msg.yaw))
        self._offboard_kind = "trajectory"
        self._offboard_traj = sp
        self.logic.note_setpoint(self.plant.time_s)

    # -------- mocap
    def _mocap(self, position) -> None:
        if self.estimator.note_mocap(self.plant.time_s, position, self.plant.position_ned_m):
            self._send_status(StatusText(SEVERITY_INFO, "Vision position fusion started"))

    def _on_vision_position_estimate(self, msg) -> None:
        self._mocap((msg.x, msg.y, msg.z))

    def _on_odometry(self, msg) -> None:
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == COMPONENT_ID:
            return
        if msg.frame_id not in _MOCAP_ODOMETRY_FRAMES:
            self.counters.rx_invalid += 1
            return
        if msg.estimator_type not in _FUSED_ODOMETRY_ESTIMATORS:  # as PX4 v1.16 (SITL-measured)
            self.counters.rx_odometry_unfused += 1
            return
        self._mocap((msg.x, msg.y, msg.z))

    # -------- parameters
    def _param_value(self, name: str):
        spec = ParamStore.spec(name)
        value = self.params[name]
        return self._mav.param_value_encode(name.encode(), encode_param_value(value,
                                            spec.param_type), spec.param_type,
                                            len(self.params), self.params.index(name))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_read(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        name: str | None
        name = self.params.name_at(msg.param_index) if msg.param_index >= 0 else self._param_name(msg.param_id)
        if name is None or name not in self.params:
            self.counters.rx_invalid += 1
            return  # PX4 stays silent for unknown parameters
        self._send(self._param_value(name))

    def _on_param_request_list(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        for spec in PX4_PARAMS:
            self._send(self._param_value(spec.name))

    def _on_param_set(self, msg) -> None:
        if not self._addressed_to_me(msg):
            return
        name = self._param_name(msg.param_id)
        stored = self.params.set_from_mavlink(name, msg.param_value, msg.param_type)
        if stored is None:
            self.counters.rx_invalid += 1
            if name in self.params:  # wrong type or unusable value: say so, echo the old value
                self._send_status(StatusText(SEVERITY_WARNING, f"param set {name} refused"))
                self._send(self._param_value(name))
            return
        self._limits = self._controller_limits()
        self._send(self._param_value(name))
