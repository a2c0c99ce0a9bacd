"""End-to-end message authentication of the peer bus: sealed envelopes, MACs, signatures, replay guard.

Every payload of :mod:`swarmctl.bus.schema` travels inside an envelope::

    wire = tag || msgpack [v, epoch, seq, t_s, will_seq, body]

* ``tag``: HMAC-SHA256 truncated to :data:`MAC_B` bytes, keyed with the swarm key, on drone
  traffic (``state``, ``status``); an Ed25519 signature (:data:`SIG_B` bytes) by the
  ground-station key on commands (``cmd``). Both cover a domain string, the MQTT topic and the
  msgpack array, so a valid message cannot be moved to another topic, swarm or kind.
* ``epoch``: random 63-bit number drawn once per sender boot (per :class:`Sealer`).
* ``seq``: +1 per message, per topic, within an epoch.
* ``t_s``: sender wall clock at sealing [s since the Unix epoch], checked against the receiver's
  wall clock within a freshness window.
* ``will_seq``: on ``status`` topics, the seq reserved for the sender's currently registered MQTT
  last will (0 elsewhere). The broker publishes a will long after it was sealed (its ``t_s`` is
  the connect time), so the freshness check cannot apply to it: a will is accepted only when its
  ``(epoch, seq)`` is the one the sender announced in its latest status, and only once.
* ``body``: the schema payload (:func:`swarmctl.bus.schema.encode`).

The tag is checked before anything is parsed. Holders of the swarm key (agents, ground stations)
can authenticate drone traffic; only holders of the ground-station private key can issue commands
(drones get the public key only). See docs/bus.md, "Message authentication", for the threat model.

Nothing here does I/O; :class:`swarmctl.bus.peer_bus.PeerBus` calls it.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import hmac
import os
from typing import Annotated, Final

import msgspec
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

__all__ = [
    "AUTH_VERSION",
    "MAC_B",
    "SIG_B",
    "SWARM_KEY_B",
    "AuthError",
    "Envelope",
    "MessageAuth",
    "MessageKeys",
    "ReplayGuard",
    "Sealer",
    "open_envelope",
]

AUTH_VERSION: Final[int] = 1
"""Envelope format version (first array element)."""

MAC_B: Final[int] = 16
"""Length of the truncated HMAC-SHA256 tag on state and status messages [bytes] (128 bits)."""

SIG_B: Final[int] = 64
"""Length of the Ed25519 signature on commands [bytes]."""

SWARM_KEY_B: Final[int] = 32
"""Length of the swarm's symmetric key [bytes]."""

MAX_ENVELOPE_B: Final[int] = 1024
"""Largest sealed payload accepted [bytes] (schema bodies are at most 768)."""

_DOMAIN: Final[bytes] = b"swarmctl/bus/v1\x00"
_MAX_U63: Final[int] = 2**63 - 1
_U63 = Annotated[int, msgspec.Meta(ge=0, le=_MAX_U63)]


class AuthError(ValueError):
    """A sealed payload that must be dropped.

    Attributes
    ----------
    kind : str
        ``"forged"`` (no valid tag: unsealed, wrong key, tampered, wrong topic),
        ``"replayed"`` (a seq already seen in the sender's current epoch, an older epoch, a will
        that is not the announced one) or ``"stale"`` (timestamp outside the freshness window,
        or a will of a session this receiver never saw).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


class Envelope(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """The authenticated part of a sealed message.

    Attributes
    ----------
    v : int
        :data:`AUTH_VERSION`.
    epoch : int
        Sender boot id, random, 0 .. 2**63-1.
    seq : int
        Per-topic counter of the sender within its epoch, from 1.
    t_s : float
        Sender wall clock at sealing [s since the Unix epoch].
    will_seq : int
        Status topics: seq of the sender's registered last will (0: none); other topics: 0.
    body : bytes
        The schema payload.
    """

    v: int
    epoch: _U63
    seq: _U63
    t_s: float
    will_seq: _U63
    body: bytes


_env_decoder = msgspec.msgpack.Decoder(Envelope)
_encoder = msgspec.msgpack.Encoder()


@dataclasses.dataclass(frozen=True)
class MessageKeys:
    """The keys a bus member holds.

    Attributes
    ----------
    swarm_key : bytes
        :data:`SWARM_KEY_B` random bytes shared by every agent and ground station of the swarm
        (HMAC on state and status).
    ground_public : Ed25519PublicKey
        Verifies commands.
    ground_private : Ed25519PrivateKey or None
        Signs commands; only ground stations have it.
    """

    swarm_key: bytes
    ground_public: Ed25519PublicKey
    ground_private: Ed25519PrivateKey | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        if len(self.swarm_key) != SWARM_KEY_B:
            raise ValueError(f"swarm key must be {SWARM_KEY_B} bytes, got {len(self.swarm_key)}")

    def __repr__(self) -> str:  # never print key material
        role = "ground station" if self.ground_private is not None else "drone"
        return f"MessageKeys(<{role} keys>)"

    @classmethod
    def generate(cls) -> MessageKeys:
        """Fresh random keys with the ground-station private key (for a new swarm, or tests)."""
        private = Ed25519PrivateKey.generate()
        return cls(os.urandom(SWARM_KEY_B), private.public_key(), private)

    def drone_keys(self) -> MessageKeys:
        """The same keys without the command-signing private key (what a drone gets)."""
        return MessageKeys(self.swarm_key, self.ground_public)


@dataclasses.dataclass(frozen=True)
class MessageAuth:
    """Authentication settings of one :class:`~swarmctl.bus.peer_bus.PeerBus`.

    Attributes
    ----------
    keys : MessageKeys
        The member's keys.
    freshness_s : float
        Largest accepted |receiver wall clock - sender ``t_s``| [s]. Bounds how old a replayed
        message can be; the clocks of the swarm must agree to well within it.
    """

    keys: MessageKeys
    freshness_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.freshness_s > 0:
            raise ValueError(f"freshness_s must be > 0, got {self.freshness_s!r}")


def _mac(key: bytes, topic: str, signed: bytes) -> bytes:
    return hmac.digest(key, _DOMAIN + topic.encode() + b"\x00" + signed, hashlib.sha256)[:MAC_B]


def _is_cmd(topic: str) -> bool:
    return topic.endswith("/cmd")


class Sealer:
    """Seals one sender's outgoing messages (one per :class:`PeerBus`, i.e. per boot).

    Parameters
    ----------
    keys : MessageKeys
        Commands need ``keys.ground_private``.
    epoch : int or None
        Boot id; default random.

    Attributes
    ----------
    epoch : int
    """

    def __init__(self, keys: MessageKeys, epoch: int | None = None) -> None:
        self.keys = keys
        self.epoch = epoch if epoch is not None else int.from_bytes(os.urandom(8), "big") & _MAX_U63
        self._seq: dict[str, int] = collections.defaultdict(int)
        self._will_seq: dict[str, int] = {}

    def seal(self, topic: str, body: bytes, t_s: float, *, will: bool = False) -> bytes:
        """Wrap ``body`` for ``topic``.

        Parameters
        ----------
        topic : str
            The MQTT topic it will be published on.
        body : bytes
            Encoded schema message.
        t_s : float
            Wall-clock time [s].
        will : bool
            This is the last will being registered for ``topic`` (a status topic): it reserves a
            seq that every later status of this topic announces in ``will_seq``.

        Raises
        ------
        ValueError
            A command without the ground-station private key.
        """
        self._seq[topic] += 1
        seq = self._seq[topic]
        if will:
            self._will_seq[topic] = seq
        signed = _encoder.encode((AUTH_VERSION, self.epoch, seq, t_s, self._will_seq.get(topic, 0), body))
        if _is_cmd(topic):
            if self.keys.ground_private is None:
                raise ValueError("only a ground station (holder of the ground key) can sign commands")
            return self.keys.ground_private.sign(_DOMAIN + topic.encode() + b"\x00" + signed) + signed
        return _mac(self.keys.swarm_key, topic, signed) + signed


def open_envelope(keys: MessageKeys, topic: str, payload: bytes) -> Envelope:
    """Verify the tag of a sealed payload and decode its envelope (no replay check).

    Raises
    ------
    AuthError
        ``"forged"``: too short or long, bad tag, or not an envelope of this version.
    """
    if len(payload) > MAX_ENVELOPE_B:
        raise AuthError("forged", f"{len(payload)} bytes > {MAX_ENVELOPE_B}")
    cmd = _is_cmd(topic)
    n = SIG_B if cmd else MAC_B
    if len(payload) <= n:
        raise AuthError("forged", "no authentication tag")
    tag, signed = bytes(payload[:n]), bytes(payload[n:])
    if cmd:
        try:
            keys.ground_public.verify(tag, _DOMAIN + topic.encode() + b"\x00" + signed)
        except InvalidSignature:
            raise AuthError("forged", "bad ground-station signature") from None
    elif not hmac.compare_digest(tag, _mac(keys.swarm_key, topic, signed)):
        raise AuthError("forged", "bad MAC")
    try:
        env = _env_decoder.decode(signed)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:  # a key holder's bug
        raise AuthError("forged", f"authenticated but not an envelope: {exc}") from None
    if env.v != AUTH_VERSION or env.seq == 0:
        raise AuthError("forged", f"envelope version {env.v} (expected {AUTH_VERSION}) or seq 0")
    return env


@dataclasses.dataclass
class _Session:
    epoch: int
    seq: int
    t_s: float
    will_seq: int
    will_used: bool = False


class ReplayGuard:
    """Per-sender ordering and freshness of authenticated messages (receiver side).

    One session (epoch, last seq, last ``t_s``) is kept per key (a topic: one sender). Rules, in
    order:

    1. a will (``seq == will_seq != 0``) is accepted once, if its epoch and seq are those the
       session announced; otherwise it is ``replayed`` (known epoch) or ``stale`` (unknown);
    2. ``|now - t_s| > freshness_s`` -> ``stale``;
    3. same epoch: ``seq`` must exceed the last one, else ``replayed``;
    4. another epoch (the sender restarted): accepted as the new session only if its ``t_s`` is
       later than the last accepted one, else ``replayed`` (a recorded earlier session).

    With ``multi_session=True`` (the command topic, shared by several ground stations) every
    epoch is its own session, the :data:`max_sessions` most recent are kept, and rule 4 reduces
    to the freshness window.

    Parameters
    ----------
    freshness_s : float
        Freshness window [s].
    multi_session : bool
        See above.
    max_sessions : int
        Sessions kept with ``multi_session``.
    """

    def __init__(self, freshness_s: float, *, multi_session: bool = False, max_sessions: int = 16) -> None:
        self.freshness_s = float(freshness_s)
        self.multi_session = multi_session
        self.max_sessions = max_sessions
        self._sessions: dict[object, _Session] = {}

    def check(self, key: str, env: Envelope, now_s: float) -> None:
        """Accept ``env`` (updating the session) or raise.

        Parameters
        ----------
        key : str
            Which sender (its topic).
        env : Envelope
            An envelope whose tag was verified.
        now_s : float
            Receiver wall clock [s].

        Raises
        ------
        AuthError
            ``"replayed"`` or ``"stale"``.
        """
        sk = (key, env.epoch) if self.multi_session else key
        s = self._sessions.get(sk)
        if env.will_seq and env.seq == env.will_seq:
            if s is None or s.epoch != env.epoch:
                raise AuthError("stale", "last will of a session never seen")
            if s.will_seq != env.seq or s.will_used:
                raise AuthError("replayed", f"last will seq {env.seq} is not the announced one ({s.will_seq})")
            s.will_used = True
            return
        if not abs(now_s - env.t_s) <= self.freshness_s:  # NaN-safe
            raise AuthError("stale", f"sent {now_s - env.t_s:+.3f} s ago, window ±{self.freshness_s:g} s")
        if s is not None and s.epoch == env.epoch:
            if env.seq <= s.seq:
                raise AuthError("replayed", f"seq {env.seq} <= {s.seq} in epoch {env.epoch}")
            s.seq, s.t_s = env.seq, env.t_s
            if env.will_seq != s.will_seq:
                s.will_seq, s.will_used = env.will_seq, False
            return
        if s is not None and env.t_s <= s.t_s:
            raise AuthError("replayed", f"epoch {env.epoch} older than the current one")
        self._sessions[sk] = _Session(env.epoch, env.seq, env.t_s, env.will_seq)
        if self.multi_session and len(self._sessions) > self.max_sessions:
            del self._sessions[next(iter(self._sessions))]
