"""Ground truth of PX4 SITL's SIH quadrotor, read from MAVLink ``HIL_STATE_QUATERNION``.

PX4 SITL with SIH opens a "display" MAVLink link per instance ``i`` (``px4-rc.mavlink``): it
binds UDP ``19450 + i`` and sends to ``127.0.0.1:19410 + i`` — HIL_ACTUATOR_CONTROLS at 200 Hz
and HIL_STATE_QUATERNION (SIH's true state) at 25 Hz. Nothing else listens there: swarmctl binds
``19410 + i``, turns HIL_ACTUATOR_CONTROLS off and raises HIL_STATE_QUATERNION to ``rate_hz``
with MAV_CMD_SET_MESSAGE_INTERVAL, so the truth never competes with the agent's MAVSDK link
(measured: 100.0 Hz, largest gap 15 ms, three instances on 2 cores).

Quirks of the message (measured on PX4 v1.16.0): ``time_usec`` is 0 (the receive time is used),
``lat``/``lon`` in 1e-7 deg (~1.1 cm), ``alt`` in mm above MSL, ``vx, vy, vz`` in cm/s NED
(int16), the acceleration fields are unusable. Positions are made local (NED, metres) about an
origin: by default where the vehicle first rests on the ground for :data:`REST_S` (SIH can start
an instance ~0.4 m above its ground plane and drop it there: an origin taken from the very first
sample put that drone's "ground" 0.4 m up). No sample is served before the origin is fixed.

The quantization matters: 1 mm of altitude between two samples 10 ms apart is 0.1 m/s, 1.1 cm
horizontally 1.1 m/s, far more than a lab's motion capture (0.1-0.5 mm). The link therefore
reconstructs the position with a complementary filter of the quantized position and the
integrated velocity (:class:`TruthSmoother`, time constant 0.1 s): the velocity's 1 cm/s steps
integrate to 0.1 mm per sample and the position keeps it from drifting. A lab-like noise is
added afterwards by the NatNet emulator.

:func:`truth_from_hil_state` is pure; :class:`SitlTruthLink` is the asyncio edge;
:class:`TruthPoseSource` turns the latest samples into the pose source of a NatNet emulator.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swarmctl.link.datagram import parse_datagram

log = logging.getLogger(__name__)

#: Mean Earth radius used for the local tangent-plane projection [m] (as PX4's map projection).
EARTH_RADIUS_M = 6371000.0
#: Columns of a recorded truth (``<drone>.truth.csv``): wall-clock time [s], NED position [m], velocity [m/s].
TRUTH_COLUMNS = ["t_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps"]
#: How long the vehicle must be still (|v_z| <= 1 cm/s, altitude within 2 mm) to fix the origin [s].
REST_S = 1.0
#: First UDP port PX4 SITL's SIH display link sends to (instance i: +i).
TRUTH_PORT_BASE = 19410
#: First UDP port the SIH display link listens on (instance i: +i).
PX4_TRUTH_PORT_BASE = 19450


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """Origin of the local frame.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Latitude, longitude [deg].
    alt_m : float
        Altitude above MSL [m].
    """

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class TruthSample:
    """One true state of a simulated vehicle, local NED about a :class:`GeoOrigin`.

    Attributes
    ----------
    received_s : float
        Receive time on ``time.monotonic`` [s] (the message carries no usable stamp).
    position_ned_m : tuple of 3 float
        North, east, down [m].
    velocity_ned_mps : tuple of 3 float
        North, east, down velocity [m/s] (1 cm/s resolution).
    quaternion_wxyz : tuple of 4 float
        Attitude of body FRD in NED, w first, normalized, w >= 0.
    """

    received_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]


def geo_origin(msg) -> GeoOrigin:
    """The origin at the position of a HIL_STATE_QUATERNION message."""
    return GeoOrigin(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)


def truth_from_hil_state(msg, origin: GeoOrigin, received_s: float) -> TruthSample | None:
    """Convert one HIL_STATE_QUATERNION to a :class:`TruthSample`; None if it is not finite.

    The projection is the local tangent plane at ``origin`` (equirectangular: exact to far
    below a millimetre over the few metres of a lab or SITL flight).
    """
    q = np.asarray(msg.attitude_quaternion, dtype=float)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and norm > 1e-6):
        return None
    q = q / norm
    if q[0] < 0.0:
        q = -q
    lat0 = math.radians(origin.lat_deg)
    north = math.radians(msg.lat * 1e-7 - origin.lat_deg) * EARTH_RADIUS_M
    east = math.radians(msg.lon * 1e-7 - origin.lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
    down = -(msg.alt * 1e-3 - origin.alt_m)
    return TruthSample(float(received_s), (north, east, down),
                       (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
                       (float(q[0]), float(q[1]), float(q[2]), float(q[3])))


class TruthSmoother:
    """Complementary filter of quantized position and velocity (pure).

    ``p <- p + v dt`` (prediction with the reported velocity), then ``p <- p + (dt / tau)
    (p_meas - p)``: below ``1/tau`` the position follows the measurement, above it the
    integrated velocity.

    Parameters
    ----------
    tau_s : float
        Cross-over time constant [s].
    max_gap_s : float
        A longer gap between samples restarts the filter at the measurement [s].
    """

    def __init__(self, tau_s: float = 0.1, max_gap_s: float = 0.1) -> None:
        self.tau_s = tau_s
        self.max_gap_s = max_gap_s
        self._p: list[float] | None = None
        self._t = 0.0

    def update(self, t_s: float, position_m, velocity_mps) -> tuple[float, float, float]:
        """Filtered position [m] after a sample at ``t_s`` [s]."""
        dt = t_s - self._t
        if self._p is None or not 0.0 < dt <= self.max_gap_s:
            self._p = [float(v) for v in position_m]
        else:
            a = min(1.0, dt / self.tau_s)
            self._p = [p + v * dt + a * (m - (p + v * dt))
                       for p, v, m in zip(self._p, velocity_mps, position_m, strict=True)]
        self._t = t_s
        return (self._p[0], self._p[1], self._p[2])


class _TruthProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: SitlTruthLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        self.link._on_datagram(data, addr)


class SitlTruthLink:
    """Receives one SITL instance's ground truth on its SIH display link.

    Parameters
    ----------
    instance : int
        PX4 SITL instance number ``i`` (MAV_SYS_ID ``i + 1``).
    rate_hz : float
        HIL_STATE_QUATERNION rate to request [Hz] (SIH runs at 250 Hz).
    host : str
        Address of the PX4 instance.
    origin : GeoOrigin or None
        Local frame origin; None = where the vehicle first rests for :data:`REST_S`.
    clock : callable
        Receive clock [s].
    history_s : float
        How much of the past is kept for :meth:`at` [s].
    record : FlightLog or None
        Every sample is appended to it (columns :data:`TRUTH_COLUMNS`, ``t_s`` on the wall clock
        like the agents' logs), so a flight's true trajectory is part of its run folder.

    Attributes
    ----------
    latest : TruthSample or None
        Newest sample.
    samples : int
        Samples received.
    bad : int
        Datagrams that did not parse, or HIL_STATE_QUATERNION with a degenerate attitude.
    """

    def __init__(self, instance: int, rate_hz: float = 100.0, host: str = "127.0.0.1",
                 origin: GeoOrigin | None = None, clock: Callable[[], float] = time.monotonic,
                 history_s: float = 0.5, record=None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.instance = int(instance)
        self.system_id = self.instance + 1
        self.rate_hz = float(rate_hz)
        self.host = host
        self.origin = origin
        self.clock = clock
        self.latest: TruthSample | None = None
        self.samples = 0
        self.bad = 0
        self._history: deque[TruthSample] = deque(maxlen=max(4, int(history_s * rate_hz * 2)))
        self._mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self._mav.robust_parsing = True
        self._smoother = TruthSmoother()
        self.record = record
        self._rest: tuple[float, int] | None = None  # (since [s], altitude [mm]) while waiting to fix the origin
        self._transport: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task | None = None
        self._first = asyncio.Event()

    @property
    def local_port(self) -> int:
        """UDP port this link binds (PX4 sends the truth here)."""
        return TRUTH_PORT_BASE + self.instance

    @property
    def px4_port(self) -> int:
        """UDP port of PX4's SIH display link."""
        return PX4_TRUTH_PORT_BASE + self.instance

    async def start(self) -> None:
        """Bind the port and keep asking PX4 for the truth stream until it flows."""
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: _TruthProtocol(self),
                                                               local_addr=("0.0.0.0", self.local_port))
        except OSError as err:
            raise OSError(f"SITL instance {self.instance}: cannot bind the truth port udp {self.local_port} "
                          f"({err.strerror}): another swarmctl using this instance?") from None
        self._transport = transport  # type: ignore[assignment]
        self._task = asyncio.create_task(self._request_loop(), name=f"sitl{self.instance}:truth-request")

    async def wait_first(self, timeout_s: float) -> TruthSample:
        """The first sample; TimeoutError naming the instance and port after ``timeout_s`` [s]."""
        try:
            await asyncio.wait_for(self._first.wait(), timeout_s)
        except TimeoutError:
            what = ("the vehicle never rested still on the ground" if self._rest is not None
                    else "no HIL_STATE_QUATERNION")
            raise TimeoutError(f"SITL instance {self.instance}: {what} on udp {self.local_port} "
                               f"within {timeout_s:g} s (is PX4 running with SIH?)") from None
        assert self.latest is not None
        return self.latest

    async def close(self) -> None:
        """Stop requesting, close the socket and the record (idempotent)."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self.record is not None:
            self.record.close()
            self.record = None

    def at(self, t_s: float, max_extrapolation_s: float = 0.05) -> TruthSample | None:
        """The truth at time ``t_s`` (receive clock): interpolated between the two samples around
        it, else extrapolated from the nearest one with its velocity by at most
        ``max_extrapolation_s``. None before the first sample."""
        hist = self._history
        if not hist:
            return None
        newest = hist[-1]
        if t_s >= newest.received_s or len(hist) == 1:
            return _extrapolate(newest, t_s, max_extrapolation_s)
        for k in range(len(hist) - 1, 0, -1):
            a, b = hist[k - 1], hist[k]
            if a.received_s <= t_s <= b.received_s:
                w = (t_s - a.received_s) / (b.received_s - a.received_s) if b.received_s > a.received_s else 1.0
                pos = tuple(pa + w * (pb - pa) for pa, pb in zip(a.position_ned_m, b.position_ned_m, strict=True))
                vel = tuple(va + w * (vb - va) for va, vb in zip(a.velocity_ned_mps, b.velocity_ned_mps, strict=True))
                return TruthSample(t_s, pos, vel, b.quaternion_wxyz if w >= 0.5 else a.quaternion_wxyz)
        return _extrapolate(hist[0], t_s, max_extrapolation_s)

    # -------------------------------------------------------------- internals

    def _send(self, msg) -> None:
        if self._transport is not None:
            self._transport.sendto(msg.pack(self._mav), (self.host, self.px4_port))

    def _request(self) -> None:
        for msg_id, interval_us in ((mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 1e6 / self.rate_hz),
                                    (mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, -1.0)):
            self._send(self._mav.command_long_encode(self.system_id, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                     float(msg_id), float(interval_us), 0, 0, 0, 0, 0))

    async def _request_loop(self) -> None:
        """Request until the stream runs at >= 80 % of the asked rate, then check every 5 s."""
        while True:
            n0, t0 = self.samples, self.clock()
            self._request()
            await asyncio.sleep(1.0)
            rate = (self.samples - n0) / max(1e-3, self.clock() - t0)
            if rate >= 0.8 * self.rate_hz:
                await asyncio.sleep(4.0)

    def _on_datagram(self, data: bytes, addr) -> None:
        msgs, bad = parse_datagram(self._mav, data)
        self.bad += int(bad)
        now = self.clock()
        for msg in msgs:
            if msg.get_type() != "HIL_STATE_QUATERNION" or msg.get_srcSystem() != self.system_id:
                continue
            if self.origin is None and not self._at_rest(msg, now):
                continue
            sample = truth_from_hil_state(msg, self.origin, now)
            if sample is None:
                self.bad += 1
                continue
            sample = TruthSample(now, self._smoother.update(now, sample.position_ned_m, sample.velocity_ned_mps),
                                 sample.velocity_ned_mps, sample.quaternion_wxyz)
            self.latest = sample
            self._history.append(sample)
            if self.record is not None:
                self.record.row([time.time(), *sample.position_ned_m, *sample.velocity_ned_mps])
            self.samples += 1
            self._first.set()


    def _at_rest(self, msg, now: float) -> bool:
        """Fix the origin once the vehicle has been still for REST_S; True once it is fixed."""
        still = abs(msg.vz) <= 1 and (self._rest is None or abs(msg.alt - self._rest[1]) <= 2)
        if not still or self._rest is None:
            self._rest = (now, msg.alt)
            return False
        if now - self._rest[0] < REST_S:
            return False
        self.origin = geo_origin(msg)
        return True


def _extrapolate(s: TruthSample, t_s: float, limit_s: float) -> TruthSample:
    dt = min(limit_s, max(-limit_s, t_s - s.received_s))
    pos = tuple(p + v * dt for p, v in zip(s.position_ned_m, s.velocity_ned_mps, strict=True))
    return TruthSample(t_s, pos, s.velocity_ned_mps, s.quaternion_wxyz)


class TruthPoseSource:
    """Pose source of a NatNet emulator from SITL truth links (as Motive sees the vehicles).

    Parameters
    ----------
    links : mapping of str to SitlTruthLink
        Rigid-body name -> the truth of its vehicle.
    clock : callable
        Nominal exposure time of the frame being built [s] (``NatNetEmulator.frame_time_s``).
    latency_s : float
        Extra age of every pose [s]: the frame shows the truth ``latency_s`` before its exposure
        time (a lab's camera-to-client latency).
    offsets_ned_m : mapping of str to 3 floats, optional
        Position of each vehicle's origin in the room [m] (SITL instances all start at the same
        home point; offsets spread them out in the mocap frame).
    """

    def __init__(self, links: Mapping[str, SitlTruthLink], clock: Callable[[], float] = time.monotonic,
                 latency_s: float = 0.0, offsets_ned_m: Mapping[str, tuple[float, float, float]] | None = None) -> None:
        self.links = dict(links)
        self.clock = clock
        self.latency_s = float(latency_s)
        self.offsets = dict(offsets_ned_m or {})

    def __call__(self) -> dict[str, tuple[tuple[float, float, float], np.ndarray]]:
        """``{name: (position_ned_m (3,), quaternion_ned_wxyz (4,))}`` of every vehicle with a truth."""
        t = self.clock() - self.latency_s
        out = {}
        for name, link in self.links.items():
            s = link.at(t)
            if s is not None:
                out[name] = (s.position_ned_m, np.asarray(s.quaternion_wxyz))
        return out
