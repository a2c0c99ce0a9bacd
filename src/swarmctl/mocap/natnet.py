"""NatNet wire format: pure parsers (and request encoders) for OptiTrack Motive's UDP stream.

No sockets, no threads, no asyncio: every function takes bytes and returns frozen dataclasses,
or raises :class:`ParseError`. The asyncio receiver lives in :mod:`swarmctl.mocap.client`;
the stand-in server (and the frame *encoder*) in :mod:`swarmctl.mocap.emulator`.

Packet layout (all little-endian)::

    uint16 message_id | uint16 payload_size | payload[payload_size]

Versions handled: NatNet 3.0, 3.1, 4.0, 4.1 and later 4.x. The layout changed in 4.1: every
section of a frame (marker sets, unlabeled markers, rigid bodies, skeletons, assets, labeled
markers, force plates, devices) carries an ``int32 byte count`` after its ``int32 item count``,
an *assets* section appears after skeletons, the suffix gains a precision timestamp, and every
model-definition entry carries an ``int32 byte count`` after its type. This module uses the
byte counts to skip sections it does not need (and to cross-check the ones it parses).
NatNet 2.x is rejected with :class:`UnsupportedVersionError`.

Units are Motive's: metres, and quaternions as ``(qx, qy, qz, qw)`` in Motive's world frame
(see :mod:`swarmctl.mocap.frames` for the conversion to PX4 NED).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# ---------------------------------------------------------------------------------------------
# Message ids and defaults
# ---------------------------------------------------------------------------------------------
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"

#: Model-definition entry types.
DATASET_MARKERSET = 0
DATASET_RIGIDBODY = 1
DATASET_SKELETON = 2
DATASET_FORCEPLATE = 3
DATASET_DEVICE = 4
DATASET_CAMERA = 5
DATASET_ASSET = 6

#: Size of the sender-name field of NAT_SERVERINFO / NAT_CONNECT.
SENDER_NAME_BYTES = 256
#: Largest payload a uint16 size field can describe.
MAX_PAYLOAD_BYTES = 0xFFFF

Version = tuple[int, int]
"""NatNet stream version as ``(major, minor)``."""

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_I16 = struct.Struct("<h")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_U64 = struct.Struct("<Q")
_VEC3 = struct.Struct("<3f")
# id, x, y, z, qx, qy, qz, qw, mean marker error, params  (NatNet >= 3.0)
_RIGID_BODY = struct.Struct("<i3f4ffh")
# id, x, y, z, size, params, residual  (NatNet >= 3.0)
_LABELED_MARKER = struct.Struct("<i3ffhf")

#: Upper bound on any item count, to reject garbage before looping on it.
_MAX_COUNT = 100_000


class ParseError(ValueError):
    """A NatNet packet is malformed or truncated. Callers count it and drop the packet."""


class UnsupportedVersionError(ParseError):
    """The packet's NatNet version is outside what this parser handles (3.0 – 4.x)."""


# ---------------------------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RigidBodyPose:
    """One rigid body in one frame, exactly as Motive streams it.

    Attributes
    ----------
    id : int
        Streaming id of the rigid body (Motive "Streaming ID").
    position_m : tuple[float, float, float]
        Position (x, y, z) in Motive's world frame [m].
    quaternion_xyzw : tuple[float, float, float, float]
        Orientation (qx, qy, qz, qw) in Motive's world frame, body→world, as streamed
        (not re-normalized).
    mean_error_m : float
        Mean marker error (residual) of the fit [m].
    tracking_valid : bool
        Bit 0x01 of the rigid body's params: False when Motive lost the body this frame
        (its pose fields are then stale or zero and must not be used).
    """

    id: int
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error_m: float = 0.0
    tracking_valid: bool = True


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """A parsed NAT_FRAMEOFDATA packet (only the parts swarmctl uses).

    Attributes
    ----------
    frame_number : int
        Motive's frame counter (increments by one per camera frame).
    rigid_bodies : tuple[RigidBodyPose, ...]
        Top-level rigid bodies, in stream order (skeleton bones and asset bodies excluded).
    timestamp_s : float
        Motive's frame timestamp [s] since Motive's clock start.
    timecode, timecode_sub : int
        SMPTE timecode words (0 when no timecode generator).
    camera_mid_exposure_ticks, data_received_ticks, transmit_ticks : int
        High-resolution host clock stamps [ticks of ServerInfo.clock_frequency_hz].
    precision_timestamp_s : int
        NatNet >= 4.1 precision timestamp, whole seconds (0 before 4.1).
    precision_timestamp_frac : int
        NatNet >= 4.1 precision timestamp, fractional part (0 before 4.1).
    params : int
        Frame params (0x01 recording, 0x02 tracked models changed).
    """

    frame_number: int
    rigid_bodies: tuple[RigidBodyPose, ...]
    timestamp_s: float = 0.0
    timecode: int = 0
    timecode_sub: int = 0
    camera_mid_exposure_ticks: int = 0
    data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0

    @property
    def tracked_models_changed(self) -> bool:
        """True when Motive says the set of tracked models changed (re-request model defs)."""
        return bool(self.params & 0x02)


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body entry of NAT_MODELDEF.

    Attributes
    ----------
    name : str
        Asset name in Motive (what the swarm config refers to).
    id : int
        Streaming id, as in :attr:`RigidBodyPose.id`.
    parent_id : int
        Parent id (-1 for a top-level body).
    offset_m : tuple[float, float, float]
        Pivot offset from the parent [m], Motive frame.
    """

    name: str
    id: int
    parent_id: int = -1
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ModelDefinitions:
    """A parsed NAT_MODELDEF packet: the rigid bodies (other kinds are skipped).

    Attributes
    ----------
    rigid_bodies : tuple[RigidBodyDescription, ...]
        Top-level rigid body descriptions, in packet order.
    """

    rigid_bodies: tuple[RigidBodyDescription, ...] = ()

    def id_of(self, name: str) -> int | None:
        """Streaming id of the rigid body called ``name`` (the last one if repeated), or None."""
        return self.name_to_id.get(name)

    @property
    def name_to_id(self) -> dict[str, int]:
        """New dict: rigid body name → streaming id."""
        return {rb.name: rb.id for rb in self.rigid_bodies}


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """A parsed NAT_SERVERINFO packet (Motive's answer to NAT_CONNECT).

    Attributes
    ----------
    app_name : str
        Sending application ("Motive").
    app_version : tuple[int, int, int, int]
        Application version.
    natnet_version : tuple[int, int, int, int]
        NatNet stream version the server sends; frames must be parsed with its first two.
    clock_frequency_hz : int
        Host high-resolution clock frequency [ticks/s] (0 if absent).
    data_port : int
        Data port the server streams on (0 if absent).
    is_multicast : bool
        Server streams multicast (False if absent).
    multicast_group : str
        Multicast group address ("" if absent).
    """

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency_hz: int = 0
    data_port: int = 0
    is_multicast: bool = False
    multicast_group: str = ""

    @property
    def version(self) -> Version:
        """``(major, minor)`` of the NatNet stream."""
        return (self.natnet_version[0], self.natnet_version[1])


# ---------------------------------------------------------------------------------------------
# Cursor
# ---------------------------------------------------------------------------------------------
class _Reader:
    """Bounds-checked little-endian cursor over a buffer; every read names its field."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes | memoryview, start: int = 0, end: int | None = None) -> None:
        self.buf = buf if isinstance(buf, bytes) else bytes(buf)
        self.pos = start
        self.end = len(buf) if end is None else end

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > self.end:
            raise ParseError(
                f"truncated packet: {what} needs {n} bytes at offset {self.pos}, {self.end - self.pos} left"
            )

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        self.need(st.size, what)
        out = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return out

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str, min_item_bytes: int) -> int:
        """Read an int32 item count and check it is plausible for the bytes left."""
        n = self.i32(what)
        if n < 0 or n > _MAX_COUNT or n * min_item_bytes > self.end - self.pos:
            raise ParseError(f"implausible {what} {n} at offset {self.pos - 4}")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.pos += n

    def cstring(self, what: str) -> str:
        """Read a NUL-terminated string (UTF-8, undecodable bytes replaced)."""
        nul = self.buf.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise ParseError(f"truncated packet: {what} string has no terminator at {self.pos}")
        text = self.buf[self.pos : nul].decode("utf-8", errors="replace")
        self.pos = nul + 1
        return text


def _has_section_sizes(version: Version) -> bool:
    """NatNet >= 4.1 puts an int32 byte count after each section/dataset count."""
    return version >= (4, 1)


def _check_version(version: Version) -> None:
    if not (isinstance(version, tuple) and len(version) == 2):
        raise UnsupportedVersionError(f"version must be (major, minor), got {version!r}")
    if version < (3, 0):
        raise UnsupportedVersionError(f"NatNet {version[0]}.{version[1]} not supported (need >= 3.0)")


# ---------------------------------------------------------------------------------------------
# Packets
# ---------------------------------------------------------------------------------------------
def split_packet(packet: bytes | memoryview) -> tuple[int, memoryview]:
    """Split a datagram into ``(message_id, payload)``.

    Parameters
    ----------
    packet : bytes
        One UDP datagram.

    Returns
    -------
    message_id : int
    payload : memoryview
        Exactly ``payload_size`` bytes (trailing datagram bytes beyond it are ignored).

    Raises
    ------
    ParseError
        Shorter than the header, or than the size the header announces.
    """
    if len(packet) < _HEADER.size:
        raise ParseError(f"packet of {len(packet)} bytes is shorter than the 4-byte header")
    message_id, size = _HEADER.unpack_from(packet, 0)
    if len(packet) - _HEADER.size < size:
        raise ParseError(f"truncated packet: header says {size} payload bytes, got {len(packet) - 4}")
    return message_id, memoryview(packet)[_HEADER.size : _HEADER.size + size]


def encode_packet(message_id: int, payload: bytes = b"") -> bytes:
    """Prefix ``payload`` with the NatNet header.

    Raises
    ------
    ValueError
        Payload larger than 65535 bytes (the size field is uint16).
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return _HEADER.pack(message_id, len(payload)) + payload


def encode_connect(requested_version: tuple[int, int, int, int] = (4, 1, 0, 0)) -> bytes:
    """NAT_CONNECT request as Motive's samples send it: "Ping", padding, wanted version.

    Layout of the payload (271 bytes): ``b"Ping"`` NUL-padded to 265 bytes, then 4 version
    bytes, then two NULs. Motive ignores everything but the id for plain connects.
    """
    body = bytearray(271)
    body[0:4] = b"Ping"
    body[265:269] = bytes(requested_version)
    return encode_packet(NAT_CONNECT, bytes(body))


def encode_request(message_id: int, command: str = "") -> bytes:
    """A client request: NAT_REQUEST_MODELDEF, NAT_KEEPALIVE, NAT_REQUEST_FRAMEOFDATA (empty
    payload) or NAT_REQUEST (NUL-terminated command string)."""
    payload = (command.encode("utf-8") + b"\0") if message_id == NAT_REQUEST else b""
    return encode_packet(message_id, payload)


def parse_connect_version(payload: bytes | memoryview) -> tuple[int, int, int, int] | None:
    """Version a NAT_CONNECT asks for (bytes 265..268 of the payload), or None if absent/zero."""
    if len(payload) < 269:
        return None
    v = tuple(bytes(payload[265:269]))
    return v if any(v) else None  # type: ignore[return-value]


def parse_server_info(payload: bytes | memoryview) -> ServerInfo:
    """Parse a NAT_SERVERINFO payload.

    Layout: ``char name[256]; uint8 app_version[4]; uint8 natnet_version[4];`` then, when
    present (NatNet >= 3), ``uint64 clock_frequency; uint16 data_port; uint8 is_multicast;
    uint8 multicast_group[4]``.

    Raises
    ------
    ParseError
        Fewer than the 264 mandatory bytes.
    """
    r = _Reader(payload)
    r.need(SENDER_NAME_BYTES + 8, "server info")
    raw_name = bytes(payload[:SENDER_NAME_BYTES])
    name = raw_name.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    app_version = tuple(bytes(payload[256:260]))
    natnet_version = tuple(bytes(payload[260:264]))
    r.pos = 264
    freq, port, mcast, group = 0, 0, False, ""
    if r.end - r.pos >= 8 + 2 + 1 + 4:
        (freq,) = r.unpack(_U64, "clock frequency")
        port, flag, a, b, c, d = struct.unpack_from("<HB4B", payload, r.pos)
        mcast = bool(flag)
        group = f"{a}.{b}.{c}.{d}"
    return ServerInfo(
        app_name=name,
        app_version=app_version,  # type: ignore[arg-type]
        natnet_version=natnet_version,  # type: ignore[arg-type]
        clock_frequency_hz=freq,
        data_port=port,
        is_multicast=mcast,
        multicast_group=group,
    )


# ---------------------------------------------------------------------------------------------
# Frame of data
# ---------------------------------------------------------------------------------------------
def _section(r: _Reader, version: Version, what: str, min_item_bytes: int) -> tuple[int, int]:
    """Read a section header: ``(count, end_offset or -1)``; end offset only for >= 4.1."""
    n = r.count(f"{what} count", min_item_bytes)
    if _has_section_sizes(version):
        size = r.i32(f"{what} byte count")
        if size < 0 or size > r.end - r.pos:
            raise ParseError(f"{what} byte count {size} exceeds the {r.end - r.pos} bytes left")
        return n, r.pos + size
    return n, -1


def _close_section(r: _Reader, end: int, what: str) -> None:
    """For >= 4.1: the parse must land inside the declared bytes; jump to their end."""
    if end < 0:
        return
    if r.pos > end:
        raise ParseError(f"{what} overran its byte count by {r.pos - end} bytes")
    r.pos = end


def _skip_marker_sets(r: _Reader, version: Version) -> None:
    n, end = _section(r, version, "marker set", 5)
    if end >= 0:
        r.pos = end  # sizes known: no need to walk the names
        return
    for _ in range(n):
        r.cstring("marker set name")
        m = r.count("marker set marker count", 12)
        r.skip(12 * m, "marker set markers")


def _skip_points(r: _Reader, version: Version, what: str, item_bytes: int) -> None:
    n, end = _section(r, version, what, item_bytes)
    r.skip(n * item_bytes, what)
    _close_section(r, end, what)


def _read_rigid_body(r: _Reader) -> RigidBodyPose:
    rb_id, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RIGID_BODY, "rigid body")
    return RigidBodyPose(
        id=rb_id,
        position_m=(x, y, z),
        quaternion_xyzw=(qx, qy, qz, qw),
        mean_error_m=err,
        tracking_valid=bool(params & 0x01),
    )


def _skip_skeletons(r: _Reader, version: Version) -> None:
    n, end = _section(r, version, "skeleton", 8)
    for _ in range(n):
        r.skip(4, "skeleton id")
        m = r.count("skeleton bone count", _RIGID_BODY.size)
        r.skip(m * _RIGID_BODY.size, "skeleton bones")
    _close_section(r, end, "skeletons")


def _skip_assets(r: _Reader, version: Version) -> None:
    """Assets (NatNet >= 4.1 only, so always with a byte count): skipped whole."""
    _, end = _section(r, version, "asset", 12)
    r.pos = end


def _skip_channels(r: _Reader, version: Version, what: str) -> None:
    """Force plates and devices: id, n_channels, per channel: n_frames, n_frames float32."""
    n, end = _section(r, version, what, 8)
    for _ in range(n):
        r.skip(4, f"{what} id")
        channels = r.count(f"{what} channel count", 4)
        for _ in range(channels):
            frames = r.count(f"{what} channel frame count", 4)
            r.skip(4 * frames, f"{what} channel data")
    _close_section(r, end, what)


def parse_frame_of_data(payload: bytes | memoryview, version: Version) -> FrameOfData:
    """Parse a NAT_FRAMEOFDATA payload (header already stripped).

    Parameters
    ----------
    payload : bytes
        The packet payload.
    version : tuple[int, int]
        ``(major, minor)`` NatNet version of the stream (from :class:`ServerInfo`).

    Returns
    -------
    FrameOfData

    Raises
    ------
    ParseError
        Truncated or inconsistent packet.
    UnsupportedVersionError
        ``version`` < 3.0.
    """
    _check_version(version)
    r = _Reader(payload)
    frame_number = r.i32("frame number")
    _skip_marker_sets(r, version)
    _skip_points(r, version, "unlabeled markers", 12)

    n, end = _section(r, version, "rigid body", _RIGID_BODY.size)
    bodies = tuple(_read_rigid_body(r) for _ in range(n))
    _close_section(r, end, "rigid bodies")

    _skip_skeletons(r, version)
    if version >= (4, 1):
        _skip_assets(r, version)
    _skip_points(r, version, "labeled markers", _LABELED_MARKER.size)
    _skip_channels(r, version, "force plate")
    _skip_channels(r, version, "device")

    timecode, timecode_sub = r.unpack(struct.Struct("<II"), "timecode")
    (timestamp,) = r.unpack(_F64, "timestamp")
    mid, received, transmit = r.unpack(struct.Struct("<3Q"), "high-resolution stamps")
    prec_s, prec_frac = 0, 0
    if version >= (4, 1):
        prec_s, prec_frac = r.unpack(struct.Struct("<II"), "precision timestamp")
    (params,) = r.unpack(_I16, "frame params")
    # An int32 end-of-data tag (0) may follow; nothing after params is required.
    return FrameOfData(
        frame_number=frame_number,
        rigid_bodies=bodies,
        timestamp_s=timestamp,
        timecode=timecode,
        timecode_sub=timecode_sub,
        camera_mid_exposure_ticks=mid,
        data_received_ticks=received,
        transmit_ticks=transmit,
        precision_timestamp_s=prec_s,
        precision_timestamp_frac=prec_frac,
        params=params & 0xFFFF,
    )


# ---------------------------------------------------------------------------------------------
# Model definitions
# ---------------------------------------------------------------------------------------------
def _read_rigid_body_description(r: _Reader, version: Version) -> RigidBodyDescription:
    """Rigid body description; walks the whole entry (needed before 4.1, no byte counts)."""
    name = r.cstring("rigid body name")
    rb_id = r.i32("rigid body id")
    parent_id = r.i32("rigid body parent id")
    offset = r.unpack(_VEC3, "rigid body offset")
    if version >= (4, 2):
        r.skip(16, "rigid body offset orientation")
    markers = r.count("rigid body marker count", 16)
    r.skip(12 * markers, "rigid body marker offsets")
    r.skip(4 * markers, "rigid body marker labels")
    if version >= (4, 0):
        for _ in range(markers):
            r.cstring("rigid body marker name")
    return RigidBodyDescription(name=name, id=rb_id, parent_id=parent_id, offset_m=offset)


def _skip_dataset(r: _Reader, version: Version, kind: int) -> None:
    """Walk a non-rigid-body dataset of a pre-4.1 model definition."""
    if kind == DATASET_MARKERSET:
        r.cstring("marker set name")
        for _ in range(r.count("marker set name count", 1)):
            r.cstring("marker name")
    elif kind == DATASET_SKELETON:
        r.cstring("skeleton name")
        r.skip(4, "skeleton id")
        for _ in range(r.count("skeleton bone count", 24)):
            _read_rigid_body_description(r, version)
    elif kind == DATASET_FORCEPLATE:
        r.skip(4, "force plate id")
        r.cstring("force plate serial")
        r.skip(4 + 4 + 12 + 12 * 12 * 4 + 12 * 4 + 4 + 4, "force plate geometry")
        for _ in range(r.count("force plate channel count", 1)):
            r.cstring("force plate channel name")
    elif kind == DATASET_DEVICE:
        r.skip(4, "device id")
        r.cstring("device name")
        r.cstring("device serial")
        r.skip(8, "device types")
        for _ in range(r.count("device channel count", 1)):
            r.cstring("device channel name")
    elif kind == DATASET_CAMERA:
        r.cstring("camera name")
        r.skip(28, "camera pose")
    else:
        raise ParseError(f"unknown model definition type {kind} (cannot skip before NatNet 4.1)")


def parse_model_definitions(payload: bytes | memoryview, version: Version) -> ModelDefinitions:
    """Parse a NAT_MODELDEF payload, keeping the rigid bodies (name ↔ id).

    Parameters
    ----------
    payload : bytes
        The packet payload.
    version : tuple[int, int]
        ``(major, minor)`` NatNet version of the stream.

    Returns
    -------
    ModelDefinitions

    Raises
    ------
    ParseError
        Truncated or inconsistent packet, or (before 4.1, where entries carry no byte count)
        an entry type it cannot walk.
    """
    _check_version(version)
    r = _Reader(payload)
    n = r.count("dataset count", 4)
    bodies: list[RigidBodyDescription] = []
    for _ in range(n):
        kind = r.i32("dataset type")
        end = -1
        if _has_section_sizes(version):
            size = r.i32("dataset byte count")
            if size < 0 or size > r.end - r.pos:
                raise ParseError(f"dataset byte count {size} exceeds {r.end - r.pos} bytes left")
            end = r.pos + size
        if kind == DATASET_RIGIDBODY:
            sub = _Reader(r.buf, r.pos, end if end >= 0 else r.end)
            bodies.append(_read_rigid_body_description(sub, version))
            r.pos = sub.pos if end < 0 else end
        elif end >= 0:
            r.pos = end
        else:
            _skip_dataset(r, version, kind)
    return ModelDefinitions(rigid_bodies=tuple(bodies))
