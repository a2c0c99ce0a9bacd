"""A NatNet server emulator: a stand-in for Motive that streams rigid bodies over UDP.

No package ships a NatNet server, so this module provides one for tests, demos and the mock
fleet. It answers NAT_CONNECT with NAT_SERVERINFO, NAT_REQUEST_MODELDEF with NAT_MODELDEF,
NAT_REQUEST_FRAMEOFDATA with the latest frame, tracks unicast clients (keep-alives), and
streams NAT_FRAMEOFDATA at ``rate_hz`` to every connected unicast client (from its command
socket, as Motive does) and/or to a multicast group.

True poses come from a caller's ``pose_source() -> {name: (position_ned_m, quaternion_wxyz)}``
in PX4 NED; they are converted into Motive's frame with the inverse of
:mod:`swarmctl.mocap.frames`. Optional seeded Gaussian noise and scheduled dropouts (a body
untracked or missing, or the whole stream stopping) are applied on the *stream clock*
``t = frame_index / rate_hz``, so a test is deterministic in frames whatever the machine load.

The byte encoders (:func:`encode_frame`, :func:`encode_model_definitions`,
:func:`encode_server_info`) are module-level and used by the emulator and the tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from swarmctl.dropout_spec import Dropout
from swarmctl.mocap import frames, natnet
from swarmctl.mocap.natnet import RigidBodyDescription, RigidBodyPose, Version

log = logging.getLogger(__name__)

PoseSource = Callable[[], Mapping[str, tuple[Sequence[float], Sequence[float]]]]
"""``() -> {rigid body name: (position_ned_m (3,), quaternion_ned_wxyz (4,))}``. A name left out
is streamed as untracked for that frame."""

Vec3 = tuple[float, float, float]


# ---------------------------------------------------------------------------------------------
# Encoders
# ---------------------------------------------------------------------------------------------
def _sized(count: int, body: bytes, version: Version) -> bytes:
    """``int32 count`` (+ ``int32 byte count`` for NatNet >= 4.1) + body."""
    if version >= (4, 1):
        return struct.pack("<ii", count, len(body)) + body
    return struct.pack("<i", count) + body


def _cstr(s: str) -> bytes:
    return s.encode("utf-8") + b"\0"


def encode_frame(
    frame_number: int,
    rigid_bodies: Sequence[RigidBodyPose],
    version: Version = (4, 1),
    *,
    timestamp_s: float = 0.0,
    marker_sets: Sequence[tuple[str, Sequence[Vec3]]] = (),
    labeled_markers: Sequence[tuple[int, Vec3]] = (),
    stamps_ticks: tuple[int, int, int] = (0, 0, 0),
    params: int = 0,
) -> bytes:
    """Encode a complete NAT_FRAMEOFDATA packet (header included).

    Parameters
    ----------
    frame_number : int
        Motive frame counter.
    rigid_bodies : sequence of RigidBodyPose
        Bodies in Motive's frame [m]; ``tracking_valid`` sets params bit 0x01.
    version : tuple[int, int]
        NatNet ``(major, minor)``, >= (3, 0).
    timestamp_s : float
        Frame timestamp [s].
    marker_sets : sequence of (name, markers)
        Marker sets to include (markers are (x, y, z) [m]); exercise a parser's skipping.
    labeled_markers : sequence of (id, (x, y, z))
        Labeled markers to include [m].
    stamps_ticks : (int, int, int)
        Camera mid-exposure, data received, transmit host-clock stamps [ticks].
    params : int
        Frame params (0x01 recording, 0x02 models changed).

    Returns
    -------
    bytes
    """
    if version < (3, 0):
        raise ValueError("encode_frame supports NatNet >= 3.0")
    out = [struct.pack("<i", frame_number)]
    ms = b"".join(
        _cstr(name) + struct.pack("<i", len(pts)) + b"".join(struct.pack("<3f", *p) for p in pts)
        for name, pts in marker_sets
    )
    out.append(_sized(len(marker_sets), ms, version))
    out.append(_sized(0, b"", version))  # legacy unlabeled markers
    rbs = b"".join(
        struct.pack(
            "<i3f4ffh",
            rb.id,
            *rb.position_m,
            *rb.quaternion_xyzw,
            rb.mean_error_m,
            0x01 if rb.tracking_valid else 0,
        )
        for rb in rigid_bodies
    )
    out.append(_sized(len(rigid_bodies), rbs, version))
    out.append(_sized(0, b"", version))  # skeletons
    if version >= (4, 1):
        out.append(_sized(0, b"", version))  # assets
    lm = b"".join(struct.pack("<i3ffhf", mid, *p, 0.014, 0, 0.0) for mid, p in labeled_markers)
    out.append(_sized(len(labeled_markers), lm, version))
    out.append(_sized(0, b"", version))  # force plates
    out.append(_sized(0, b"", version))  # devices
    out.append(struct.pack("<IId3Q", 0, 0, timestamp_s, *stamps_ticks))
    if version >= (4, 1):
        whole = math.floor(timestamp_s)
        frac = int((timestamp_s - whole) * 2**32) & 0xFFFFFFFF
        out.append(struct.pack("<II", whole & 0xFFFFFFFF, frac))
    out.append(struct.pack("<hi", params, 0))  # params, end-of-data tag
    return natnet.encode_packet(natnet.NAT_FRAMEOFDATA, b"".join(out))


def _rigid_body_description_bytes(rb: RigidBodyDescription, version: Version) -> bytes:
    markers = [(0.05, 0.0, 0.0), (-0.05, 0.0, 0.03), (0.0, 0.0, -0.05)]
    out = [_cstr(rb.name), struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset_m)]
    if version >= (4, 2):
        out.append(struct.pack("<4f", 0.0, 0.0, 0.0, 1.0))
    out.append(struct.pack("<i", len(markers)))
    out.extend(struct.pack("<3f", *m) for m in markers)
    out.extend(struct.pack("<i", 0) for _ in markers)
    if version >= (4, 0):
        out.extend(_cstr(f"Marker{i + 1}") for i in range(len(markers)))
    return b"".join(out)


def encode_model_definitions(
    rigid_bodies: Sequence[RigidBodyDescription],
    version: Version = (4, 1),
    *,
    with_marker_sets: bool = True,
) -> bytes:
    """Encode a complete NAT_MODELDEF packet (header included).

    Parameters
    ----------
    rigid_bodies : sequence of RigidBodyDescription
        Bodies to describe (each gets three dummy markers, as Motive's do).
    version : tuple[int, int]
        NatNet ``(major, minor)``.
    with_marker_sets : bool
        Also emit a marker-set dataset per body (as Motive does), before the bodies.
    """
    datasets: list[tuple[int, bytes]] = []
    if with_marker_sets:
        for rb in rigid_bodies:
            names = [f"Marker{i + 1}" for i in range(3)]
            body = _cstr(rb.name) + struct.pack("<i", len(names)) + b"".join(map(_cstr, names))
            datasets.append((natnet.DATASET_MARKERSET, body))
    for rb in rigid_bodies:
        datasets.append((natnet.DATASET_RIGIDBODY, _rigid_body_description_bytes(rb, version)))
    out = [struct.pack("<i", len(datasets))]
    for kind, body in datasets:
        if version >= (4, 1):
            out.append(struct.pack("<ii", kind, len(body)))
        else:
            out.append(struct.pack("<i", kind))
        out.append(body)
    return natnet.encode_packet(natnet.NAT_MODELDEF, b"".join(out))


def encode_server_info(
    app_name: str = "Motive",
    app_version: tuple[int, int, int, int] = (3, 1, 0, 0),
    natnet_version: tuple[int, int, int, int] = (4, 1, 0, 0),
    *,
    clock_frequency_hz: int = 1_000_000_000,
    data_port: int = natnet.DEFAULT_DATA_PORT,
    is_multicast: bool = False,
    multicast_group: str = natnet.DEFAULT_MULTICAST_GROUP,
) -> bytes:
    """Encode a complete NAT_SERVERINFO packet (header included)."""
    name = app_name.encode("utf-8")[: natnet.SENDER_NAME_BYTES - 1]
    payload = (
        name.ljust(natnet.SENDER_NAME_BYTES, b"\0")
        + bytes(app_version)
        + bytes(natnet_version)
        + struct.pack("<QHB", clock_frequency_hz, data_port, 1 if is_multicast else 0)
        + socket.inet_aton(multicast_group)
    )
    return natnet.encode_packet(natnet.NAT_SERVERINFO, payload)


# ---------------------------------------------------------------------------------------------
# Emulator configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class EmulatedBody:
    """A rigid body the emulator streams.

    Attributes
    ----------
    name : str
        Motive asset name (the key in the pose source's dict).
    id : int
        Streaming id.
    """

    name: str
    id: int


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """How the emulator streams.

    Attributes
    ----------
    rate_hz : float
        Frame rate [Hz] (Motive commonly 120 Hz; up to 360 on fast cameras).
    natnet_version : tuple[int, int]
        NatNet ``(major, minor)`` to speak: (3, 1), (4, 0), (4, 1), ...
    frame : frames.MocapFrameConfig
        Motive up axis and yaw offset used to convert the NED truth into Motive's frame.
    position_noise_std_m : float
        Std of white Gaussian noise on each position axis [m].
    angle_noise_std_rad : float
        Std of white Gaussian noise on each small-angle attitude axis [rad].
    seed : int
        Seed of the noise generator.
    dropouts : tuple[Dropout, ...]
        Scheduled tracking losses.
    host : str
        Address the command socket binds to.
    command_port : int
        Command port (Motive 1510; 0 = pick a free port).
    unicast : bool
        Stream to every client that sent NAT_CONNECT.
    multicast : bool
        Also stream to ``multicast_group:data_port``.
    multicast_group : str
        Multicast group address.
    data_port : int
        Multicast data port (Motive 1511).
    multicast_interface : str
        Local interface address for multicast sends ("127.0.0.1" keeps it on loopback).
    app_name : str
        Sender name in NAT_SERVERINFO.
    app_version : tuple[int, int, int, int]
        Application version in NAT_SERVERINFO.
    include_markers : bool
        Add a marker set and labeled markers per body, as Motive does.
    client_timeout_s : float or None
        Forget a unicast client silent (no keep-alive) for this long [s]; None keeps it forever.
    max_late_s : float
        A frame not built within this long after its exposure time is dropped, its number too
        [s] (:func:`frame_to_send`): the stream goes on at the latest frame due, as a Motive
        whose frames are lost on the way, so that every frame's timestamp stays within this of
        the instant its pose was taken.
    """

    rate_hz: float = 120.0
    natnet_version: Version = (4, 1)
    frame: frames.MocapFrameConfig = field(default_factory=frames.MocapFrameConfig)
    position_noise_std_m: float = 0.0
    angle_noise_std_rad: float = 0.0
    seed: int = 0
    dropouts: tuple[Dropout, ...] = ()
    host: str = "127.0.0.1"
    command_port: int = natnet.DEFAULT_COMMAND_PORT
    unicast: bool = True
    multicast: bool = False
    multicast_group: str = natnet.DEFAULT_MULTICAST_GROUP
    data_port: int = natnet.DEFAULT_DATA_PORT
    multicast_interface: str = "127.0.0.1"
    app_name: str = "Motive"
    app_version: tuple[int, int, int, int] = (3, 1, 0, 0)
    include_markers: bool = True
    client_timeout_s: float | None = None
    max_late_s: float = 0.025

    def __post_init__(self) -> None:
        if not (self.max_late_s > 0 and math.isfinite(self.max_late_s)):
            raise ValueError(f"max_late_s must be positive, got {self.max_late_s}")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if tuple(self.natnet_version) < (3, 0):
            raise ValueError(f"natnet_version must be >= (3, 0), got {self.natnet_version}")
        if self.position_noise_std_m < 0 or self.angle_noise_std_rad < 0:
            raise ValueError("noise standard deviations must be >= 0")


def frame_to_send(next_index: int, elapsed_s: float, period_s: float, max_late_s: float) -> int:
    """The number of the frame to build now (pure).

    Frame ``k``'s exposure time is ``k * period_s`` after the stream started. The next frame in
    order is built unless the stream is more than ``max_late_s`` behind it (an overloaded or
    suspended process); then the frames already due are dropped and the latest of them is built,
    so that a frame's pose is never taken long after its timestamp (a finite-difference velocity
    over the timestamps would otherwise see the lag as motion).

    Parameters
    ----------
    next_index : int
        The next frame in order.
    elapsed_s : float
        Time since the stream started [s].
    period_s : float
        Frame period [s].
    max_late_s : float
        Largest lateness at which the frame in order is still built [s].
    """
    if elapsed_s - next_index * period_s <= max_late_s:
        return next_index
    return max(next_index, int(elapsed_s / period_s))


def _small_rotation_wxyz(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


class _CommandProtocol(asyncio.DatagramProtocol):
    def __init__(self, emulator: NatNetEmulator) -> None:
        self.emulator = emulator

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.emulator._on_command(data, addr)


# ---------------------------------------------------------------------------------------------
# Emulator
# ---------------------------------------------------------------------------------------------
class NatNetEmulator:
    """Motive stand-in: asyncio UDP NatNet server streaming emulated rigid bodies.

    Parameters
    ----------
    bodies : sequence of EmulatedBody
        Bodies to describe and stream, in stream order.
    pose_source : PoseSource
        Truth in NED, called once per frame.
    config : EmulatorConfig
        Streaming options.

    Examples
    --------
    >>> emu = NatNetEmulator([EmulatedBody("cf1", 1)], source, EmulatorConfig(command_port=0))
    >>> await emu.start(); host, port = emu.command_address  # doctest: +SKIP
    """

    def __init__(
        self,
        bodies: Sequence[EmulatedBody],
        pose_source: PoseSource,
        config: EmulatorConfig | None = None,
    ) -> None:
        self.bodies = tuple(bodies)
        if len({b.name for b in self.bodies}) != len(self.bodies):
            raise ValueError("body names must be unique")
        if len({b.id for b in self.bodies}) != len(self.bodies):
            raise ValueError("body ids must be unique")
        self.pose_source = pose_source
        self.config = config or EmulatorConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._transport: asyncio.DatagramTransport | None = None
        self._mcast_sock: socket.socket | None = None
        self._task: asyncio.Task[None] | None = None
        self._clients: dict[tuple[str, int], float] = {}
        self._frame_index = 0
        self._frame_time_s: float | None = None
        self._last_packet: bytes | None = None
        self._last_pose_motive: dict[str, tuple[Vec3, tuple[float, float, float, float]]] = {}
        self.frames_sent = 0
        """Frames streamed (one count per frame, whatever the number of destinations)."""
        self.frames_dropped = 0
        """Frames never built because the stream was more than ``max_late_s`` behind them."""
        self.bad_requests = 0
        """Malformed or unknown datagrams received on the command port."""
        self.source_errors = 0
        """Frames not sent because the pose source (or encoding) raised."""
        self._major_minor = (int(self.config.natnet_version[0]), int(self.config.natnet_version[1]))

    # -- lifecycle -------------------------------------------------------------------------
    async def start(self) -> None:
        """Bind the command socket (and the multicast sender) and start streaming."""
        loop = asyncio.get_running_loop()
        cfg = self.config
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _CommandProtocol(self), local_addr=(cfg.host, cfg.command_port)
        )
        self._transport = transport  # type: ignore[assignment]
        if cfg.multicast:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            with contextlib.suppress(OSError):
                s.setsockopt(
                    socket.IPPROTO_IP,
                    socket.IP_MULTICAST_IF,
                    socket.inet_aton(cfg.multicast_interface),
                )
            s.setblocking(False)
            self._mcast_sock = s
        self._task = asyncio.create_task(self._stream(), name="natnet-emulator")

    async def stop(self) -> None:
        """Stop streaming and close the sockets (idempotent)."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._mcast_sock is not None:
            self._mcast_sock.close()
            self._mcast_sock = None

    async def __aenter__(self) -> NatNetEmulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def command_address(self) -> tuple[str, int]:
        """``(host, port)`` the command socket is bound to (after :meth:`start`)."""
        if self._transport is None:
            raise RuntimeError("emulator not started")
        return self._transport.get_extra_info("sockname")[:2]

    @property
    def clients(self) -> tuple[tuple[str, int], ...]:
        """Unicast clients currently streamed to."""
        return tuple(self._clients)

    @property
    def frame_number(self) -> int:
        """Number of the next frame (stream clock ``t = frame_number / rate_hz``)."""
        return self._frame_index

    @property
    def frame_time_s(self) -> float:
        """Nominal exposure time of the frame being built, on ``time.monotonic`` [s]: the stream
        start plus ``frame_index / rate_hz`` while streaming (``time.monotonic()`` otherwise). A pose
        source that can, samples its truth at this instant (see :mod:`swarmctl.mocap.sim_truth`)."""
        return time.monotonic() if self._frame_time_s is None else self._frame_time_s

    @property
    def stream_time_s(self) -> float:
        """Stream clock [s]."""
        return self._frame_index / self.config.rate_hz

    # -- frames ----------------------------------------------------------------------------
    def build_frame(self, frame_index: int) -> bytes | None:
        """Encode frame ``frame_index`` from the pose source; None inside a stream stop.

        Pure apart from the noise generator and the pose source; the streaming task calls it
        once per frame, tests may call it directly.
        """
        cfg = self.config
        t = frame_index / cfg.rate_hz
        body_dropouts: dict[str, str] = {}
        for d in cfg.dropouts:
            if d.active(t):
                if d.body is None:
                    return None
                body_dropouts[d.body] = d.mode
        truth = self.pose_source()
        poses: list[RigidBodyPose] = []
        marker_sets: list[tuple[str, Sequence[Vec3]]] = []
        labeled: list[tuple[int, Vec3]] = []
        for body in self.bodies:
            mode = body_dropouts.get(body.name)
            if mode == "missing":
                continue
            sample = truth.get(body.name)
            if mode == "untracked" or sample is None:
                poses.append(RigidBodyPose(body.id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, tracking_valid=False))
                continue
            p_ned = np.asarray(sample[0], dtype=float).reshape(3)
            q_ned = frames.normalize_quaternion(np.asarray(sample[1], dtype=float))
            if cfg.position_noise_std_m > 0:
                p_ned = p_ned + self._rng.normal(0.0, cfg.position_noise_std_m, 3)
            if cfg.angle_noise_std_rad > 0:
                dq = _small_rotation_wxyz(self._rng.normal(0.0, cfg.angle_noise_std_rad, 3))
                q_ned = frames.normalize_quaternion(frames.quaternion_multiply(q_ned, dq))
            p_m, q_m = frames.pose_ned_to_motive(p_ned, q_ned, cfg.frame)
            pos = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
            quat = (float(q_m[0]), float(q_m[1]), float(q_m[2]), float(q_m[3]))
            poses.append(RigidBodyPose(body.id, pos, quat, 0.0002, tracking_valid=True))
            if cfg.include_markers:
                marker_sets.append((body.name, [pos, pos, pos]))
                labeled.extend(((body.id << 16) | (k + 1), pos) for k in range(3))
        if cfg.include_markers:
            marker_sets.append(("all", [p for _, pts in marker_sets for p in pts]))
        ticks = int(t * 1e9)
        return encode_frame(
            frame_index,
            poses,
            self._major_minor,
            timestamp_s=t,
            marker_sets=marker_sets,
            labeled_markers=labeled,
            stamps_ticks=(ticks, ticks, ticks),
        )

    async def _stream(self) -> None:
        period = 1.0 / self.config.rate_hz
        t0 = time.monotonic()
        while True:
            k = frame_to_send(self._frame_index, time.monotonic() - t0, period, self.config.max_late_s)
            self.frames_dropped += k - self._frame_index
            self._frame_time_s = t0 + k * period
            try:
                packet = self.build_frame(k)
            except Exception:  # a broken pose source must not kill the server
                if self.source_errors == 0:
                    log.exception("natnet emulator: frame %d failed (logged once)", k)
                self.source_errors += 1
                packet = None
            if packet is not None:
                self._last_packet = packet
                self._send_frame(packet)
                self.frames_sent += 1
            self._frame_index = k + 1
            await asyncio.sleep(max(0.0, t0 + (k + 1) * period - time.monotonic()))

    def _send_frame(self, packet: bytes) -> None:
        cfg = self.config
        if cfg.unicast and self._transport is not None:
            now = time.monotonic()
            for addr, seen in list(self._clients.items()):
                if cfg.client_timeout_s is not None and now - seen > cfg.client_timeout_s:
                    del self._clients[addr]
                    continue
                self._transport.sendto(packet, addr)
        if self._mcast_sock is not None:
            with contextlib.suppress(OSError):  # no route / buffer full: a lost frame
                self._mcast_sock.sendto(packet, (cfg.multicast_group, cfg.data_port))

    # -- commands --------------------------------------------------------------------------
    def _reply(self, packet: bytes, addr: tuple[str, int]) -> None:
        if self._transport is not None:
            self._transport.sendto(packet, addr)

    def _on_command(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            message_id, payload = natnet.split_packet(data)
        except natnet.ParseError:
            self.bad_requests += 1
            return
        cfg = self.config
        addr = (addr[0], addr[1])
        if message_id == natnet.NAT_CONNECT:
            self._clients[addr] = time.monotonic()
            self._reply(
                encode_server_info(
                    cfg.app_name,
                    cfg.app_version,
                    (*self._major_minor, 0, 0),
                    data_port=cfg.data_port,
                    is_multicast=cfg.multicast,
                    multicast_group=cfg.multicast_group,
                ),
                addr,
            )
        elif message_id == natnet.NAT_KEEPALIVE:
            if addr in self._clients:
                self._clients[addr] = time.monotonic()
        elif message_id == natnet.NAT_REQUEST_MODELDEF:
            descs = [RigidBodyDescription(b.name, b.id) for b in self.bodies]
            self._reply(encode_model_definitions(descs, self._major_minor), addr)
        elif message_id == natnet.NAT_REQUEST_FRAMEOFDATA:
            if self._last_packet is not None:
                self._reply(self._last_packet, addr)
        elif message_id == natnet.NAT_DISCONNECT:
            self._clients.pop(addr, None)
        elif message_id == natnet.NAT_REQUEST:
            command = bytes(payload).split(b"\0", 1)[0].decode("utf-8", errors="replace")
            if command.startswith("Bitstream") and "," not in command:
                text = f"Bitstream,{self._major_minor[0]}.{self._major_minor[1]}"
                self._reply(natnet.encode_packet(natnet.NAT_RESPONSE, _cstr(text)), addr)
            else:
                self._reply(natnet.encode_packet(natnet.NAT_UNRECOGNIZED_REQUEST), addr)
        else:
            self.bad_requests += 1
