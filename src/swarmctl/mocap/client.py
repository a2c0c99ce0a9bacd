"""Asyncio NatNet client: latest pose per rigid body, filled by the socket, read by the tick.

Unicast (Motive "Transmission Type: Unicast"): one UDP socket on an ephemeral port sends
NAT_CONNECT / NAT_REQUEST_MODELDEF / NAT_KEEPALIVE to the server's command port (1510) and
receives everything on it, frames included (Motive streams unicast frames to the address the
client connected from). Multicast: the same command socket for the handshake, plus a data
socket bound to the data port (1511) joined to the group (239.255.42.99).

No threads, no blocking: datagrams are parsed in the protocol callback; the tick reads
:meth:`NatNetClient.latest_valid` (an O(1) dict lookup). Bad packets are counted and dropped.

NatNet has no authentication. What the client does check: datagrams on the command socket must
come from the server's address and its command or data port, and the data socket takes frames
only; anything else is counted in ``foreign_packets`` and dropped (a forged NAT_SERVERINFO could
otherwise switch the stream version and make every later frame unparsable). Multicast frames
cannot be checked by source (it is the server's interface address, not necessarily the
configured one). A rigid body whose pose is not finite or whose quaternion is not close to unit
length is treated as not tracked (``invalid_poses``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from swarmctl.mocap import natnet
from swarmctl.mocap.natnet import (
    FrameOfData,
    ModelDefinitions,
    ParseError,
    RigidBodyPose,
    ServerInfo,
    Version,
)

log = logging.getLogger(__name__)

#: Frames at most this far *behind* the last one are reordered/duplicated datagrams (dropped);
#: a larger backward jump means Motive restarted or looped playback (accepted, counted).
REORDER_WINDOW_FRAMES = 10

_FRAME_ID = natnet.NAT_FRAMEOFDATA.to_bytes(2, "little")  # the message id at the start of a packet


@dataclass(frozen=True, slots=True)
class TrackedPose:
    """The most recent sample of one rigid body.

    Attributes
    ----------
    pose : RigidBodyPose
        As streamed (Motive frame, metres, (qx, qy, qz, qw)).
    frame_number : int
        Motive frame it came from.
    timestamp_s : float
        Motive's frame timestamp [s].
    received_s : float
        Receive time on the client's clock (``clock()``, monotonic by default) [s].
    """

    pose: RigidBodyPose
    frame_number: int
    timestamp_s: float
    received_s: float


@dataclass(frozen=True, slots=True)
class ClientStats:
    """Counters of a :class:`NatNetClient` (a snapshot).

    Attributes
    ----------
    packets_received : int
        Datagrams received on either socket.
    frames_received : int
        Frames parsed and applied.
    parse_errors : int
        Datagrams dropped as malformed or truncated.
    frames_before_handshake : int
        Frames dropped because the stream version was not yet known.
    stale_frames : int
        Duplicate or out-of-order frames dropped.
    frames_missed : int
        Sum of gaps in frame numbers (frames lost on the wire or skipped by the server).
    stream_restarts : int
        Large backward jumps of the frame number (Motive restart, playback loop).
    foreign_packets : int
        Datagrams dropped because they did not come from the server: on the command socket not from
        the server's address and its command or data port (another NatNet server on the network, a
        stale stream, a forgery); on the data socket anything but a frame (a forged NAT_SERVERINFO
        sent to the multicast group would otherwise switch the stream version).
    invalid_poses : int
        Rigid-body samples flagged tracking-valid whose pose is non-finite or whose quaternion
        norm is outside 0.9..1.1 (e.g. (0, 0, 0, 0)); kept as untracked.
    """

    packets_received: int = 0
    frames_received: int = 0
    parse_errors: int = 0
    frames_before_handshake: int = 0
    stale_frames: int = 0
    frames_missed: int = 0
    stream_restarts: int = 0
    foreign_packets: int = 0
    invalid_poses: int = 0


def _usable(rb: RigidBodyPose) -> bool:
    """A pose that can be converted: finite, quaternion of (nearly) unit norm."""
    q = rb.quaternion_xyzw
    values = (*rb.position_m, *q)
    if not all(math.isfinite(v) for v in values):
        return False
    return 0.81 <= q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] <= 1.21


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, client: NatNetClient, unicast: bool) -> None:
        self.client = client
        self.unicast = unicast  # the command socket: only the server may talk to it

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.unicast and not self.client._from_server(addr):
            self.client._c["foreign_packets"] += 1
            return
        if not self.unicast and data[:2] != _FRAME_ID:  # the data socket carries frames only
            self.client._c["foreign_packets"] += 1
            return
        self.client._on_datagram(data)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.
        log.debug("natnet client socket error: %s", exc)


class NatNetClient:
    """Receive a NatNet stream; keep the latest pose per rigid body.

    Parameters
    ----------
    server_address : str
        Motive host address.
    command_port : int
        Server command port (Motive 1510).
    multicast : bool
        Receive frames from ``multicast_group:data_port`` instead of unicast.
    multicast_group : str
        Multicast group (Motive 239.255.42.99).
    data_port : int
        Data port (Motive 1511): joined to the group in multicast; in unicast only listened on
        when ``listen_data_port`` is set.
    listen_data_port : bool
        Unicast only: also receive on ``data_port`` (for servers that stream unicast frames to
        the client's data port rather than back to its command socket).
    local_address : str
        Local interface address (for the multicast membership and the command socket).
    natnet_version : tuple[int, int] or None
        Force the stream version (e.g. multicast without a handshake); None: from ServerInfo.
    keepalive_interval_s : float
        Period of NAT_KEEPALIVE in unicast [s] (0 disables).
    clock : callable
        Time source for receive stamps [s]; monotonic by default.
    on_frame : callable, optional
        ``on_frame(frame, received_s)`` called synchronously for every applied frame, after the
        latest-pose slots are updated (e.g. to forward poses to PX4 at the mocap rate). It must
        not block; an exception it raises is logged and swallowed.
    """

    def __init__(
        self,
        server_address: str = "127.0.0.1",
        *,
        command_port: int = natnet.DEFAULT_COMMAND_PORT,
        multicast: bool = False,
        multicast_group: str = natnet.DEFAULT_MULTICAST_GROUP,
        data_port: int = natnet.DEFAULT_DATA_PORT,
        listen_data_port: bool = False,
        local_address: str = "0.0.0.0",
        natnet_version: Version | None = None,
        keepalive_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        on_frame: Callable[[FrameOfData, float], None] | None = None,
    ) -> None:
        self.server_address = server_address
        self.command_port = command_port
        self.multicast = multicast
        self.multicast_group = multicast_group
        self.data_port = data_port
        self.listen_data_port = listen_data_port
        self.local_address = local_address
        self.keepalive_interval_s = keepalive_interval_s
        self.clock = clock
        self.on_frame = on_frame
        self._forced_version = natnet_version
        self._version: Version | None = natnet_version
        self.server_info: ServerInfo | None = None
        """The server's NAT_SERVERINFO, once received."""
        self.model_definitions: ModelDefinitions | None = None
        """The latest NAT_MODELDEF, once received."""
        self.last_frame: FrameOfData | None = None
        """The latest applied frame."""
        self._latest: dict[int, TrackedPose] = {}
        self._latest_valid: dict[int, TrackedPose] = {}
        self._names: dict[str, int] = {}
        self._cmd: asyncio.DatagramTransport | None = None
        self._data: asyncio.DatagramTransport | None = None
        self._keepalive: asyncio.Task[None] | None = None
        self._server_info_event = asyncio.Event()
        self._modeldef_event = asyncio.Event()
        self._frame_event = asyncio.Event()
        self._c = dict.fromkeys(ClientStats.__slots__, 0)
        self._server_ips: set[str] = {server_address}

    # -- lifecycle -------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the sockets (does not send anything; see :meth:`connect`)."""
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(self.server_address, self.command_port, family=socket.AF_INET,
                                       type=socket.SOCK_DGRAM)
        self._server_ips = {info[4][0] for info in infos} or {self.server_address}
        bind = "0.0.0.0" if self.local_address in ("", "0.0.0.0") else self.local_address
        self._cmd, _ = await loop.create_datagram_endpoint(  # type: ignore[assignment]
            lambda: _Protocol(self, unicast=True), local_addr=(bind, 0)
        )
        if self.multicast or self.listen_data_port:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with contextlib.suppress(OSError):  # bigger receive buffer against bursts
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            try:
                sock.bind(("", self.data_port))
                if self.multicast:
                    iface = "0.0.0.0" if bind == "0.0.0.0" else self.local_address
                    mreq = struct.pack("4s4s", socket.inet_aton(self.multicast_group), socket.inet_aton(iface))
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            except OSError:
                sock.close()
                await self.close()
                raise
            sock.setblocking(False)
            self._data, _ = await loop.create_datagram_endpoint(  # type: ignore[assignment]
                lambda: _Protocol(self, unicast=False), sock=sock
            )
        if not self.multicast and self.keepalive_interval_s > 0:
            self._keepalive = asyncio.create_task(self._keepalive_loop(), name="natnet-keepalive")

    async def close(self) -> None:
        """Stop the keep-alive task and close the sockets (idempotent)."""
        if self._keepalive is not None:
            self._keepalive.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._keepalive
            self._keepalive = None
        for t in (self._cmd, self._data):
            if t is not None:
                t.close()
        self._cmd = self._data = None

    async def __aenter__(self) -> NatNetClient:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _send(self, packet: bytes) -> None:
        if self._cmd is None:
            raise RuntimeError("client not started")
        self._cmd.sendto(packet, (self.server_address, self.command_port))

    async def _keepalive_loop(self) -> None:
        keepalive = natnet.encode_request(natnet.NAT_KEEPALIVE)
        while True:
            await asyncio.sleep(self.keepalive_interval_s)
            if self.server_info is not None and self._cmd is not None:
                self._cmd.sendto(keepalive, (self.server_address, self.command_port))

    async def _request(self, packet: bytes, event: asyncio.Event, timeout_s: float, retry_s: float) -> None:
        event.clear()
        deadline = time.monotonic() + timeout_s
        while True:
            self._send(packet)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError("no answer from the NatNet server")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(event.wait(), min(retry_s, remaining))
                return

    async def connect(self, timeout_s: float = 3.0, retry_s: float = 0.5) -> ServerInfo:
        """Send NAT_CONNECT (re-sent every ``retry_s``) until NAT_SERVERINFO arrives.

        Raises
        ------
        TimeoutError
            No server info within ``timeout_s`` [s].
        """
        await self._request(natnet.encode_connect(), self._server_info_event, timeout_s, retry_s)
        assert self.server_info is not None
        return self.server_info

    async def request_model_definitions(self, timeout_s: float = 3.0, retry_s: float = 0.5) -> ModelDefinitions:
        """Ask for NAT_MODELDEF and wait for it; updates the name → id map.

        Raises
        ------
        TimeoutError
            No answer within ``timeout_s`` [s].
        """
        await self._request(
            natnet.encode_request(natnet.NAT_REQUEST_MODELDEF),
            self._modeldef_event,
            timeout_s,
            retry_s,
        )
        assert self.model_definitions is not None
        return self.model_definitions

    async def wait_frames(self, count: int = 1, timeout_s: float = 5.0) -> FrameOfData:
        """Wait until ``count`` more frames have been applied; return the last.

        Raises
        ------
        TimeoutError
            Fewer than ``count`` frames within ``timeout_s`` [s].
        """
        target = self._c["frames_received"] + count
        async with asyncio.timeout(timeout_s):
            while self._c["frames_received"] < target:
                self._frame_event.clear()
                await self._frame_event.wait()
        assert self.last_frame is not None
        return self.last_frame

    # -- queries ---------------------------------------------------------------------------
    @property
    def version(self) -> Version | None:
        """Stream version used to parse frames (None before the handshake)."""
        return self._version

    @property
    def stats(self) -> ClientStats:
        """Snapshot of the counters."""
        return ClientStats(**self._c)

    def id_of(self, body: str | int) -> int | None:
        """Streaming id of a body given by name (needs model definitions) or id."""
        if isinstance(body, int):
            return body
        return self._names.get(body)

    def latest(self, body: str | int) -> TrackedPose | None:
        """Latest sample of ``body`` (name or id), tracked or not; None if never seen."""
        rb_id = self.id_of(body)
        return None if rb_id is None else self._latest.get(rb_id)

    def latest_valid(self, body: str | int) -> TrackedPose | None:
        """Latest *tracking-valid* sample of ``body``; None if never tracked."""
        rb_id = self.id_of(body)
        return None if rb_id is None else self._latest_valid.get(rb_id)

    def age_s(self, body: str | int, now_s: float | None = None) -> float:
        """Time since the latest tracking-valid sample of ``body`` was received [s] (inf if
        never): the quantity a dropout watchdog compares with its limit."""
        s = self.latest_valid(body)
        if s is None:
            return math.inf
        return (self.clock() if now_s is None else now_s) - s.received_s

    # -- receive path ----------------------------------------------------------------------
    def _from_server(self, addr: tuple[str, int]) -> bool:
        """A datagram on the command socket is the server's when it comes from the server's address
        and its command or data port (Motive answers from 1510 and may stream from 1511)."""
        return addr[0] in self._server_ips and addr[1] in (self.command_port, self.data_port)

    def _on_datagram(self, data: bytes) -> None:
        c = self._c
        c["packets_received"] += 1
        try:
            message_id, payload = natnet.split_packet(data)
            if message_id == natnet.NAT_FRAMEOFDATA:
                if self._version is None:
                    c["frames_before_handshake"] += 1
                    return
                self._apply_frame(natnet.parse_frame_of_data(payload, self._version))
            elif message_id == natnet.NAT_SERVERINFO:
                info = natnet.parse_server_info(payload)
                self.server_info = info
                if self._forced_version is None:
                    self._version = info.version
                self._server_info_event.set()
            elif message_id == natnet.NAT_MODELDEF:
                if self._version is None:
                    raise ParseError("model definitions before the server info")
                defs = natnet.parse_model_definitions(payload, self._version)
                self.model_definitions = defs
                self._names = defs.name_to_id
                self._modeldef_event.set()
        except ParseError as exc:
            c["parse_errors"] += 1
            log.debug("natnet: dropped packet: %s", exc)

    def _apply_frame(self, frame: FrameOfData) -> None:
        c = self._c
        last = self.last_frame
        if last is not None:
            gap = frame.frame_number - last.frame_number
            if gap <= 0:
                if -gap < REORDER_WINDOW_FRAMES:
                    c["stale_frames"] += 1
                    return
                c["stream_restarts"] += 1
            elif gap > 1:
                c["frames_missed"] += gap - 1
        now = self.clock()
        for rb in frame.rigid_bodies:
            sample = TrackedPose(rb, frame.frame_number, frame.timestamp_s, now)
            self._latest[rb.id] = sample
            if rb.tracking_valid:
                if _usable(rb):
                    self._latest_valid[rb.id] = sample
                else:
                    c["invalid_poses"] += 1
        self.last_frame = frame
        c["frames_received"] += 1
        self._frame_event.set()
        if self.on_frame is not None:
            try:
                self.on_frame(frame, now)
            except Exception:
                log.exception("natnet: on_frame callback failed")
        if frame.tracked_models_changed and self._cmd is not None:
            self._send(natnet.encode_request(natnet.NAT_REQUEST_MODELDEF))


__all__ = ["ClientStats", "NatNetClient", "RigidBodyPose", "TrackedPose"]
