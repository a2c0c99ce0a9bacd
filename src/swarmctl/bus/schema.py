"""Wire schema of the peer bus: versioned, compact, validated payloads and topic names.

Every payload is a msgpack array (msgspec ``array_like`` struct): field names are not sent, the
field *order* is the contract. The first element is the schema version ``v``. Appending optional
fields at the end is a backward-compatible change (old decoders ignore extra trailing elements,
new decoders fill missing trailing optionals with ``None``); anything else bumps
:data:`SCHEMA_VERSION`.

Decoding is strict: wrong version, wrong types, non-finite or out-of-range floats, ids that are not
MQTT-safe, oversize payloads and a ``sender`` that differs from the drone id in the topic all raise
:class:`DecodeError`. Callers count and drop; nothing here logs or raises anything else.

Encoding does **not** validate (msgspec does not check constraints on construction); a sender that
puts NaN into a message is caught by every receiver, which drops it.

Topics::

    swarm/<swarm>/<drone>/state    StateMsg,   QoS 0, not retained, ~50 Hz
    swarm/<swarm>/<drone>/status   StatusMsg,  QoS 1, retained, also the MQTT last will
    swarm/<swarm>/cmd              CommandMsg, QoS 1, not retained, from the ground station
"""

from __future__ import annotations

import enum
import re
from typing import Annotated, Final

import msgspec

__all__ = [
    "MAX_PAYLOAD_B",
    "SCHEMA_VERSION",
    "STATUSTEXT_MAX",
    "CommandAction",
    "CommandMsg",
    "DecodeError",
    "StateMsg",
    "StatusMsg",
    "cmd_topic",
    "decode_command",
    "decode_state",
    "decode_status",
    "encode",
    "parse_topic",
    "state_topic",
    "status_topic",
    "validate_id",
]

SCHEMA_VERSION: Final[int] = 1
"""Version written into, and required from, every payload."""

MAX_PAYLOAD_B: Final[int] = 768
"""Largest payload accepted by the decoders [bytes]; a StateMsg is ~80–150 bytes (its ``path``
grows by an id per hop from the leader)."""

MAX_PATH: Final[int] = 15
"""Most drones a ``StateMsg.path`` names (the leader's chain to the sender)."""

STATUSTEXT_MAX: Final[int] = 100
"""Longest ``StatusMsg.statustext`` [characters] (PX4 sends at most 50 per STATUSTEXT chunk)."""

ID_PATTERN: Final[str] = r"^[A-Za-z0-9_-]{1,32}$"
"""Swarm and drone ids: MQTT-safe (no ``/``, ``+``, ``#``, spaces), 1–32 characters."""

_ID_RE = re.compile(ID_PATTERN)

# Constrained scalar types. Bounds are physical sanity limits, not flight envelopes: their job is
# to reject NaN, ±inf and garbage (NaN fails every ``ge``/``le`` comparison).
Id = Annotated[str, msgspec.Meta(pattern=ID_PATTERN)]
Label = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.-]{1,24}$")]
Reason = Annotated[str, msgspec.Meta(max_length=160)]
StatusText = Annotated[str, msgspec.Meta(max_length=STATUSTEXT_MAX)]
Seq = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Time_s = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e11)]
Vel_mps = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]
Acc_mps2 = Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
Pos_m = Annotated[float, msgspec.Meta(ge=-1.0e5, le=1.0e5)]
Force_n = Annotated[float, msgspec.Meta(ge=-1.0e4, le=1.0e4)]
Volt_v = Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
Pct = Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Diag = Annotated[float, msgspec.Meta(ge=-1.0e9, le=1.0e9)]
Path = Annotated[tuple[Id, ...], msgspec.Meta(min_length=1, max_length=MAX_PATH)]


class DecodeError(ValueError):
    """A payload that must be dropped.

    Attributes
    ----------
    kind : str
        ``"oversize"``, ``"malformed"`` (not msgpack, wrong shape/types, out of range, NaN),
        ``"version"`` (well-formed array whose first element is another schema version) or
        ``"forged"`` (``sender`` differs from the drone id of the topic it arrived on).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


class StateMsg(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """One control tick of one drone, broadcast to its out-neighbours.

    Attributes
    ----------
    v : int
        Schema version, :data:`SCHEMA_VERSION`.
    sender : str
        Drone id of the publisher; must equal the ``<drone>`` of the topic.
    seq : int
        Per-sender counter, +1 per message (0 .. 2**63-1). Receivers drop a message whose seq is not
        greater than the last accepted one (duplicate or reordered), see ``PeerBus``.
    t_s : float
        Sender wall-clock time at publish [s since the Unix epoch] (``time.time()``).
        Receivers on synchronized clocks measure relay latency as ``now - t_s``.
    x : tuple[float, float]
        State vector ``[v_z, a_z]``: vertical velocity [m/s] and acceleration [m/s^2], NED
        (positive down).
    z_m : float
        Altitude in NED (negative above the origin) [m].
    u_n : float
        Control action of this tick, vertical force increment dF_z [N] (NED).
    r_mps : float
        Reference vertical velocity being tracked [m/s] (NED).
    mode : str
        Agent mode label, e.g. ``"offboard"``, ``"hold"``, ``"land"`` (1–24 chars ``[A-Za-z0-9_.-]``).
    battery_v : float or None
        Battery voltage [V].
    thrust_norm : float or None
        Normalized thrust command sent to PX4 [0..1].
    sync_err : float or None
        Synchronization error used by the follower law [m/s].
    gain_norm : float or None
        Frobenius norm of the adaptive gains [-] (diagnostic for parameter drift).
    path : tuple of str or None
        The chain this state follows, from the leader to the sender (the leader: its own id);
        None when the sender follows no live chain (not flying the profile or waiting for it, or
        its in-neighbour stale). A follower re-attaches only to a drone whose path does not name
        it (:mod:`swarmctl.graph`).
    profile_t_s : float or None
        Time into the leader's profile [s] the sender flies (the leader's own; a follower relays
        its in-neighbour's); None before the profile. A successor continues the profile from it.
    """

    v: int
    sender: Id
    seq: Seq
    t_s: Time_s
    x: tuple[Vel_mps, Acc_mps2]
    z_m: Pos_m
    u_n: Force_n
    r_mps: Vel_mps
    mode: Label
    battery_v: Volt_v | None = None
    thrust_norm: Unit | None = None
    sync_err: Diag | None = None
    gain_norm: Diag | None = None
    path: Path | None = None
    profile_t_s: Time_s | None = None


class StatusMsg(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """Retained liveness and health of one drone; the offline variant is its MQTT last will.

    Attributes
    ----------
    v : int
        Schema version.
    sender : str
        Drone id; must equal the ``<drone>`` of the topic.
    online : bool
        ``True`` while the agent's bus is connected; ``False`` in the last will and on a clean
        shutdown.
    role : str
        ``"leader"``, ``"follower"`` or ``"ground"``.
    mode : str
        Agent mode label (as in :class:`StateMsg`).
    armed : bool
        Vehicle armed state as last reported by PX4.
    reason : str
        Last failsafe / shutdown reason, ``""`` if none (≤ 160 chars).
    t_s : float
        Sender wall-clock time [s since the Unix epoch]. For a last will this is the time the
        will was *registered* (connect time), not the time of death.
    battery_v : float or None
        Battery voltage [V].
    battery_pct : float or None
        Remaining battery [%], 0..100.
    px4_mode : str or None
        PX4 flight mode as MAVSDK names it (``OFFBOARD``, ``HOLD``, ``LAND``, ...), ``None`` if
        not reported (agents before this field, ground stations).
    statustext : str or None
        The latest STATUSTEXT the vehicle sent (printable ASCII, at most
        :data:`STATUSTEXT_MAX` characters), ``None`` if none yet.
    """

    v: int
    sender: Id
    online: bool
    role: Label
    mode: Label
    armed: bool
    reason: Reason
    t_s: Time_s
    battery_v: Volt_v | None = None
    battery_pct: Pct | None = None
    px4_mode: Label | None = None
    statustext: StatusText | None = None


class CommandAction(enum.StrEnum):
    """Ground-station commands: ``go`` (the common start: agents waiting healthy and disarmed in
    ``standby`` arm and fly), ``resume`` (ends a commanded hold), then the stops, most to least
    benign: hold < land < abort < kill. A decoder of an older schema drops ``go`` and ``resume`` as
    malformed (the drone stays in standby or in its hold: fail safe). ``attach`` (for one drone,
    naming its new in-neighbour in ``neighbour``) changes an edge of the graph in flight."""

    GO = "go"
    RESUME = "resume"
    ATTACH = "attach"
    HOLD = "hold"
    LAND = "land"
    ABORT = "abort"
    KILL = "kill"


class CommandMsg(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """A command from the ground station.

    Attributes
    ----------
    v : int
        Schema version.
    sender : str
        Id of the issuing ground station.
    action : CommandAction
        What to do.
    t_s : float
        Issue time, ground-station wall clock [s since the Unix epoch].
    nonce : int
        Random integer in 0 .. 2**63-1 chosen by the issuer; receivers drop repeats (QoS 1 may deliver twice).
    target : str or None
        Drone id the command is for; ``None`` means every drone of the swarm.
    neighbour : str or None
        ``attach`` only: the drone the target follows from now on (one of its candidates).
    """

    v: int
    sender: Id
    action: CommandAction
    t_s: Time_s
    nonce: Seq
    target: Id | None = None
    neighbour: Id | None = None


_encoder = msgspec.msgpack.Encoder()
_state_decoder = msgspec.msgpack.Decoder(StateMsg)
_status_decoder = msgspec.msgpack.Decoder(StatusMsg)
_command_decoder = msgspec.msgpack.Decoder(CommandMsg)


def encode(msg: StateMsg | StatusMsg | CommandMsg) -> bytes:
    """Serialize a message to its msgpack array form (no validation, see module docstring)."""
    return _encoder.encode(msg)


def _classify(payload: bytes, exc: Exception) -> DecodeError:
    """Turn a msgspec error into a DecodeError; error path only, so cost is irrelevant."""
    try:
        raw = msgspec.msgpack.decode(payload)
    except msgspec.DecodeError:
        return DecodeError("malformed", str(exc))
    first = raw[0] if isinstance(raw, list) and raw else None
    if isinstance(first, int) and not isinstance(first, bool) and first != SCHEMA_VERSION:
        return DecodeError("version", f"schema version {first}, expected {SCHEMA_VERSION}")
    return DecodeError("malformed", str(exc))


def _decode(decoder: msgspec.msgpack.Decoder, payload: bytes):
    if len(payload) > MAX_PAYLOAD_B:
        raise DecodeError("oversize", f"{len(payload)} bytes > {MAX_PAYLOAD_B}")
    try:
        msg = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise _classify(payload, exc) from None
    if msg.v != SCHEMA_VERSION:
        raise DecodeError("version", f"schema version {msg.v}, expected {SCHEMA_VERSION}")
    return msg


def decode_state(payload: bytes, expected_sender: str | None = None) -> StateMsg:
    """Decode and validate a state payload.

    Parameters
    ----------
    payload : bytes
        Raw MQTT payload.
    expected_sender : str or None
        Drone id taken from the topic; a different ``sender`` raises ``DecodeError("forged")``.

    Raises
    ------
    DecodeError
    """
    msg: StateMsg = _decode(_state_decoder, payload)
    if expected_sender is not None and msg.sender != expected_sender:
        raise DecodeError("forged", f"sender {msg.sender!r} on topic of {expected_sender!r}")
    return msg


def decode_status(payload: bytes, expected_sender: str | None = None) -> StatusMsg:
    """Decode and validate a status payload (see :func:`decode_state`)."""
    msg: StatusMsg = _decode(_status_decoder, payload)
    if expected_sender is not None and msg.sender != expected_sender:
        raise DecodeError("forged", f"sender {msg.sender!r} on topic of {expected_sender!r}")
    return msg


def decode_command(payload: bytes) -> CommandMsg:
    """Decode and validate a command payload.

    Raises
    ------
    DecodeError
    """
    return _decode(_command_decoder, payload)


# --------------------------------------------------------------------------------------- topics


def validate_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a valid swarm/drone id, else raise ``ValueError``.

    Parameters
    ----------
    value : str
        Candidate id.
    what : str
        Name used in the error message (e.g. ``"drone id"``).
    """
    if not isinstance(value, str) or _ID_RE.match(value) is None:
        raise ValueError(f"invalid {what} {value!r}: must match {ID_PATTERN}")
    return value


def state_topic(swarm: str, drone: str) -> str:
    """``swarm/<swarm>/<drone>/state``."""
    return f"swarm/{validate_id(swarm, 'swarm id')}/{validate_id(drone, 'drone id')}/state"


def status_topic(swarm: str, drone: str) -> str:
    """``swarm/<swarm>/<drone>/status``."""
    return f"swarm/{validate_id(swarm, 'swarm id')}/{validate_id(drone, 'drone id')}/status"


def cmd_topic(swarm: str) -> str:
    """``swarm/<swarm>/cmd``."""
    return f"swarm/{validate_id(swarm, 'swarm id')}/cmd"


def parse_topic(topic: str) -> tuple[str, str | None, str]:
    """Split a bus topic into ``(swarm, drone or None, kind)``.

    ``kind`` is ``"state"``, ``"status"`` or ``"cmd"``; ``drone`` is ``None`` for ``cmd``.

    Raises
    ------
    ValueError
        If the topic is not one of the three bus forms or an id is invalid.
    """
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "swarm" and parts[2] == "cmd":
        return validate_id(parts[1], "swarm id"), None, "cmd"
    if len(parts) == 4 and parts[0] == "swarm" and parts[3] in ("state", "status"):
        return validate_id(parts[1], "swarm id"), validate_id(parts[2], "drone id"), parts[3]
    raise ValueError(f"not a swarm bus topic: {topic!r}")
