"""Bus payloads made readable: any MQTT message of a swarm decoded to named fields, with its verdict.

The wire format (:mod:`swarmctl.bus.schema` inside :mod:`swarmctl.bus.auth` envelopes) is binary
msgpack arrays without field names, so generic MQTT tools show nothing useful. A
:class:`BusReader` turns one :class:`~swarmctl.bus.tap.TapMessage` into a :class:`Reading`:

* the topic split into swarm, drone and kind (``state``, ``status``, ``cmd``; ``other`` for
  anything else on the broker);
* ``auth``: ``"ok"`` (tag verified with the swarm's keys), ``"forged"`` (the keys are known and
  the tag does not verify: unsealed, tampered, another key, moved to another topic),
  ``"unverified"`` (no keys here to check it) or ``"plain"`` (an unsealed schema payload and
  no keys: a swarm flown with ``security.message_auth: false``);
* ``guard``: with a verified tag, what a receiver's :class:`~swarmctl.bus.auth.ReplayGuard` says
  (``"ok"``, ``"replayed"``, ``"stale"``) — a retained status sealed long ago is ``stale`` here
  exactly as it is for a PeerBus that connects late;
* the envelope (epoch, seq, t_s, will_seq) and the message with its field names; a forged
  message is decoded too (it is what an attacker sent), marked as such.

Nothing here does I/O except :func:`reader_keys`, which reads a secrets folder.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from swarmctl.bus.auth import MAC_B, SIG_B, AuthError, Envelope, MessageKeys, ReplayGuard, open_envelope
from swarmctl.bus.schema import DecodeError, decode_command, decode_state, decode_status, parse_topic
from swarmctl.bus.tap import TapMessage

__all__ = ["BusReader", "Reading", "reader_keys"]

_envelope = msgspec.msgpack.Decoder(Envelope)
_DECODERS = {"state": decode_state, "status": decode_status, "cmd": lambda payload, _drone: decode_command(payload)}


@dataclasses.dataclass(frozen=True)
class Reading:
    """One bus message, decoded.

    Attributes
    ----------
    topic : str
        MQTT topic.
    swarm, drone : str or None
        From the topic (``drone`` is ``None`` on the command topic and on other topics).
    kind : str
        ``"state"``, ``"status"``, ``"cmd"`` or ``"other"`` (not a swarm bus topic).
    size_b : int
        Payload size [bytes].
    retained : bool
        Delivered from the broker's retained store.
    recv_t_s : float
        Reception time, wall clock [s since the Unix epoch].
    auth : str or None
        ``"ok"``, ``"forged"``, ``"unverified"`` or ``"plain"`` (see the module docstring);
        ``None`` for ``other`` topics.
    guard : str or None
        Replay-guard verdict of a verified message: ``"ok"``, ``"replayed"`` or ``"stale"``.
    envelope : dict or None
        ``epoch``, ``seq``, ``t_s`` [s], ``will_seq`` of a sealed payload.
    msg : dict or None
        The schema message by field name (``None`` when it does not decode).
    error : str
        Why the payload did not verify or decode (``""`` if it did).
    payload : str or None
        ``other`` topics, or a payload that is not a schema message: the payload as text (UTF-8)
        or, failing that, as hex (first 512 bytes).
    """

    topic: str
    swarm: str | None
    drone: str | None
    kind: str
    size_b: int
    retained: bool
    recv_t_s: float
    auth: str | None
    guard: str | None
    envelope: dict[str, Any] | None
    msg: dict[str, Any] | None
    error: str
    payload: str | None

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (``json.dumps`` it; the message's tuples become lists)."""
        return dataclasses.asdict(self)


def reader_keys(root: Path) -> MessageKeys | None:
    """Keys that verify a swarm's traffic from its secrets folder: the ground station's, else any
    drone's (both hold the swarm key and the ground public key); ``None`` when there are none."""
    from swarmctl.security.store import GROUND, SecretsError, load_keys_file, member_dir

    candidates = [member_dir(root, GROUND) / "keys", *sorted((Path(root) / "drones").glob("*/keys"))]
    for path in candidates:
        if path.is_file():
            try:
                return load_keys_file(path).drone_keys()
            except (SecretsError, OSError, ValueError):
                continue
    return None


def _as_text(payload: bytes) -> str:
    try:
        text = payload.decode()
        if text.isprintable():
            return text
    except UnicodeDecodeError:
        pass
    return payload[:512].hex()


def _unverified_envelope(kind: str, payload: bytes) -> Envelope | None:
    """The envelope of a sealed payload, without checking its tag (``None`` if it is not one)."""
    n = SIG_B if kind == "cmd" else MAC_B
    try:
        return _envelope.decode(payload[n:])
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


class BusReader:
    """Reads bus messages of any swarm (one :class:`ReplayGuard` per swarm, as a receiver keeps).

    Parameters
    ----------
    keys_for : callable
        ``keys_for(swarm) -> MessageKeys | None``; called once per swarm, the answer is kept.
    freshness_s : float
        Freshness window of the replay guards [s] (the swarms' ``security.freshness_s``).
    clock : callable
        Wall clock for the freshness check [s].
    """

    def __init__(self, keys_for: Callable[[str], MessageKeys | None], freshness_s: float = 3.0,
                 clock: Callable[[], float] = time.time) -> None:
        self.keys_for = keys_for
        self.freshness_s = freshness_s
        self.clock = clock
        self._keys: dict[str, MessageKeys | None] = {}
        self._guards: dict[str, tuple[ReplayGuard, ReplayGuard]] = {}

    def keys(self, swarm: str) -> MessageKeys | None:
        """The keys of ``swarm`` (looked up once)."""
        if swarm not in self._keys:
            self._keys[swarm] = self.keys_for(swarm)
        return self._keys[swarm]

    def read(self, m: TapMessage) -> Reading:
        """Decode ``m`` (never raises on its content)."""
        base = {"topic": m.topic, "size_b": len(m.payload), "retained": m.retained, "recv_t_s": m.recv_t_s}
        try:
            swarm, drone, kind = parse_topic(m.topic)
        except ValueError:
            return Reading(**base, swarm=None, drone=None, kind="other", auth=None, guard=None, envelope=None,
                           msg=None, error="", payload=_as_text(m.payload))
        keys = self.keys(swarm)
        auth, guard, error = "unverified", None, ""
        env = _unverified_envelope(kind, m.payload)
        if keys is not None:
            try:
                env = open_envelope(keys, m.topic, m.payload)
                auth = "ok"
                drones_guard, cmd_guard = self._guards.setdefault(swarm, (
                    ReplayGuard(self.freshness_s), ReplayGuard(self.freshness_s, multi_session=True)))
                (cmd_guard if kind == "cmd" else drones_guard).check(m.topic, env, self.clock())
                guard = "ok"
            except AuthError as exc:
                if auth == "ok":
                    guard = exc.kind
                else:
                    auth = "forged"
                error = str(exc)
        body = env.body if env is not None else m.payload
        if env is None and keys is None:
            auth = "plain"
        try:
            msg = msgspec.structs.asdict(_DECODERS[kind](body, drone))
        except DecodeError as exc:
            msg = None
            error = error or str(exc)
            if auth == "plain":
                auth = "unverified"  # neither sealed nor a schema message: nobody can say
        envelope = None if env is None else {"epoch": env.epoch, "seq": env.seq, "will_seq": env.will_seq,
                                             "t_s": env.t_s if math.isfinite(env.t_s) else None}  # JSON has no NaN
        return Reading(**base, swarm=swarm, drone=drone, kind=kind, auth=auth, guard=guard, envelope=envelope,
                       msg=msg, error=error, payload=None if msg is not None else _as_text(body))
