"""PeerBus: one drone's MQTT edge — with :mod:`swarmctl.bus.tap`, the only module that imports aiomqtt.

The control tick never waits on the network: :meth:`PeerBus.publish_state` sets the outbound slot
(the newest state not yet sent; one it replaces is counted as superseded, since a receiver keeps
only the latest) drained by a background task, and :meth:`PeerBus.latest` reads a latest-value
slot filled by the receive task. A supervisor task owns the connection: it connects, registers the
last will (offline :class:`~swarmctl.bus.schema.StatusMsg`, retained), publishes the retained
online status, subscribes only to the in-neighbours' state and status topics plus the swarm
command topic (a ground station with ``discover=True`` subscribes to every drone of the swarm
through two wildcards instead), and on any connection loss leaves the aiomqtt context and
re-enters it after an exponential backoff (aiomqtt 2.x has no automatic reconnect).

Everything that arrives is validated (:mod:`swarmctl.bus.schema`); malformed, forged (sender
differs from the topic's drone id), duplicate or reordered (seq not increasing) messages are
counted and dropped. Nothing a peer sends can raise out of this module.

With ``auth`` (:class:`~swarmctl.bus.auth.MessageAuth`) every outgoing payload is sealed
(HMAC on state/status, ground-station signature on commands, per-boot epoch, per-topic seq,
timestamp) at transmit time, and every incoming one must pass :func:`~swarmctl.bus.auth.open_envelope`
and the :class:`~swarmctl.bus.auth.ReplayGuard` before it is decoded: forged, replayed and stale
messages are counted per reason and dropped.

All methods must be called from the event-loop thread that called :meth:`PeerBus.start`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import inspect
import logging
import random
import re
import socket
import ssl
import time
from collections.abc import Awaitable, Callable, Iterable

import aiomqtt
import msgspec

from swarmctl.broker_url import BrokerAddress, parse_broker_url, redact_url
from swarmctl.bus.auth import AuthError, MessageAuth, ReplayGuard, Sealer, open_envelope
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    STATUSTEXT_MAX,
    CommandMsg,
    DecodeError,
    StateMsg,
    StatusMsg,
    cmd_topic,
    decode_command,
    decode_state,
    decode_status,
    encode,
    parse_topic,
    state_topic,
    status_topic,
    validate_id,
)

__all__ = ["BrokerAddress", "BusCounters", "PeerBus", "parse_broker_url", "redact_url"]

_log = logging.getLogger(__name__)

CommandCallback = Callable[[CommandMsg], Awaitable[None] | None]


@dataclasses.dataclass(frozen=True)
class BusCounters:
    """Snapshot of a PeerBus's counters (all monotonically increasing).

    Attributes
    ----------
    sent : int
        State messages handed to the MQTT client.
    sent_status, sent_commands : int
        Status (retained) and command publishes completed.
    received : int
        Accepted state messages from in-neighbours.
    received_status, received_commands : int
        Accepted status messages and accepted (new, addressed to us) commands.
    dropped_malformed : int
        Undecodable, wrong-version, out-of-range or oversize payloads.
    dropped_forged : int
        Payloads whose ``sender`` differs from the drone id of their topic; with authentication
        also every payload without a valid MAC / ground-station signature.
    dropped_replayed : int
        Authenticated payloads already seen (seq not newer in the sender's epoch, an earlier
        epoch, a will that is not the announced one). QoS 1 redeliveries count here too.
    dropped_stale : int
        Authenticated payloads outside the freshness window (sender clock vs receiver clock).
    dropped_old : int
        State messages whose seq is not newer than the last accepted one; repeated command nonces.
    dropped_outbound : int
        Outgoing messages discarded: the oldest command evicted from a full command queue, a
        message lost in a disconnect, or one published after :meth:`PeerBus.close`.
    superseded : int
        State messages not sent because a newer one was published before the transmit task came
        to them (a slow event loop, or a disconnect): a receiver keeps only the latest state, so
        only the newest goes out.
    dropped_unexpected : int
        Messages on topics we did not subscribe to (should stay 0).
    connects : int
        Successful connections (first one included).
    reconnects : int
        Successful connections after the first.
    connect_failures : int
        Connection attempts that failed.
    """

    sent: int = 0
    sent_status: int = 0
    sent_commands: int = 0
    received: int = 0
    received_status: int = 0
    received_commands: int = 0
    dropped_malformed: int = 0
    dropped_forged: int = 0
    dropped_replayed: int = 0
    dropped_stale: int = 0
    dropped_old: int = 0
    dropped_outbound: int = 0
    superseded: int = 0
    dropped_unexpected: int = 0
    connects: int = 0
    reconnects: int = 0
    connect_failures: int = 0


_COUNTER_NAMES = tuple(f.name for f in dataclasses.fields(BusCounters))


_REASON_MAX = 160
_PX4_MODE_RE = re.compile(r"^[A-Za-z0-9_.-]{1,24}$")
_STATUS_RANGES = {"battery_v": (0.0, 100.0), "battery_pct": (0.0, 100.0)}

#: Longest wait at a clean close for the bus's own offline status to come back from the broker [s]
#: (:meth:`PeerBus._sign_off`); a broker that never echoes it only delays the close by this much.
SIGN_OFF_TIMEOUT_S = 1.0


def _short_reason(reason: object) -> str:
    text = str(reason)
    return text if len(text) <= _REASON_MAX else text[: _REASON_MAX - 1] + "…"


def _sanitized_status_changes(changes: dict[str, object]) -> dict[str, object]:
    """Status updates happen on failsafe paths, which must not raise on *runtime* values: a long
    reason is truncated, a non-finite or out-of-range battery reading becomes ``None``. Labels
    (mode, role) are not repaired: a bad one is a programming error and raises."""
    out = dict(changes)
    if "reason" in out:
        out["reason"] = _short_reason(out["reason"])
    for name, (lo, hi) in _STATUS_RANGES.items():
        value = out.get(name)
        if value is not None:
            try:
                ok = lo <= float(value) <= hi  # NaN fails
            except (TypeError, ValueError):
                ok = False
            out[name] = float(value) if ok else None
    if "armed" in out:
        out["armed"] = bool(out["armed"])
    if out.get("px4_mode") is not None:  # a vehicle's value: never raise, publish null if unusable
        mode = str(out["px4_mode"])
        out["px4_mode"] = mode if _PX4_MODE_RE.match(mode) else None
    if "statustext" in out:
        text = "".join(c if " " <= c <= "~" else "?" for c in str(out["statustext"] or "")).strip()
        out["statustext"] = text[:STATUSTEXT_MAX] or None
    return out


def _checked(msg):
    """Round-trip a (rare) outgoing status/command through the strict decoder: a bad field is the
    caller's bug and raises ``ValueError`` here instead of being silently dropped by every peer."""
    payload = encode(msg)
    try:
        if isinstance(msg, StatusMsg):
            decode_status(payload, msg.sender)
        else:
            decode_command(payload)
    except DecodeError as exc:
        raise ValueError(f"invalid outgoing {type(msg).__name__}: {exc}") from None
    return msg


class _Slot:
    """Latest-value slot of one in-neighbour (mutable, internal)."""

    __slots__ = ("latency_s", "msg", "recv_s", "reset_seq", "status")

    def __init__(self) -> None:
        self.msg: StateMsg | None = None
        self.recv_s = 0.0  # receiver clock at acceptance [s]
        self.latency_s: float | None = None  # receiver wall time - msg.t_s [s]
        self.status: StatusMsg | None = None
        self.reset_seq = False  # next state is accepted whatever its seq (peer reconnected)


class PeerBus:
    """MQTT peer bus of one drone.

    Parameters
    ----------
    url : str
        Broker URL, ``mqtt://[user:pass@]host[:port]`` (``mqtts://`` uses ``tls_context`` or the
        system default CA store).
    swarm : str
        Swarm id (topic prefix ``swarm/<swarm>/``).
    drone : str
        This drone's id; also the MQTT client id ``swarmctl-<swarm>-<drone>`` — two processes
        with the same id will keep kicking each other off the broker.
    neighbours : iterable of str
        In-neighbour drone ids; only their state/status topics are subscribed.
    status_only : iterable of str
        Drones whose status only is subscribed (a leader waiting for its followers to be ready
        needs their mode, not their 50-250 states/s each); :meth:`status_of` answers for them.
    role : str
        ``"leader"``, ``"follower"`` or ``"ground"``, published in the status.
    auth : MessageAuth or None
        Seal and verify every message (see the module docstring); ``None``: plain payloads.
    username, password : str or None
        Broker credentials; override those of the URL.
    on_state : callable or None
        ``on_state(neighbour, msg)`` called synchronously for every *accepted* state message
        (logging, monitors, latency benches). Must be fast; exceptions are logged and ignored.
    on_command : callable or None
        Called with every accepted :class:`CommandMsg` addressed to this drone (or to all). May be
        a plain function or a coroutine function (run as a task). Exceptions are logged, never
        propagated. Commands also go to :attr:`commands`.
    keepalive_s : int
        MQTT keep-alive [s]; the broker fires the last will after ~1.5 x this with no traffic from
        a silently dead client (an abrupt socket close fires it at once).
    timeout_s : float
        Connect / subscribe / QoS-1 publish timeout [s].
    backoff_initial_s, backoff_max_s : float
        Reconnect delay: doubles from initial up to max, with 50–100 % jitter [s].
    seq_reset_s : float
        A state message with a seq not newer than the last accepted one is still accepted when the
        last one was received more than this long ago (the sender restarted) [s].
    clock : callable
        Receiver clock for ages and staleness [s], default ``time.monotonic``.
    wall_clock : callable
        Wall clock for ``t_s`` stamps and relay latency [s], default ``time.time``.
    tls_context : ssl.SSLContext or None
        TLS settings for ``mqtts://``.
    tcp_nodelay : bool
        Disable Nagle on the client socket (default). Off only to measure its effect.
    discover : bool
        Ground stations (monitors): subscribe to ``swarm/<swarm>/+/state`` and
        ``swarm/<swarm>/+/status`` instead of the neighbours' topics; every drone heard on them
        becomes a neighbour (its slot is created by its first message, see :attr:`peers`). Our
        own messages echoed by the wildcards are ignored.

    Attributes
    ----------
    drone, swarm, role : str
        As given.
    neighbours : tuple of str
        As given, deduplicated, in order.
    status_only : tuple of str
        As given, deduplicated, in order (without the neighbours).
    commands : asyncio.Queue of CommandMsg
        Accepted commands (capacity 64, oldest dropped when full).
    """

    def __init__(
        self,
        url: str,
        swarm: str,
        drone: str,
        neighbours: Iterable[str] = (),
        *,
        status_only: Iterable[str] = (),
        role: str = "follower",
        auth: MessageAuth | None = None,
        username: str | None = None,
        password: str | None = None,
        on_state: Callable[[str, StateMsg], None] | None = None,
        on_command: CommandCallback | None = None,
        keepalive_s: int = 5,
        timeout_s: float = 3.0,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 2.0,
        seq_reset_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        tls_context: ssl.SSLContext | None = None,
        tcp_nodelay: bool = True,
        discover: bool = False,
    ) -> None:
        self.address = parse_broker_url(url)
        if username is not None or password is not None:
            self.address = dataclasses.replace(self.address, username=username, password=password)
        self.auth = auth
        self._sealer = Sealer(auth.keys) if auth is not None else None
        self._guard = ReplayGuard(auth.freshness_s) if auth is not None else None
        self._cmd_guard = ReplayGuard(auth.freshness_s, multi_session=True) if auth is not None else None
        self.swarm = validate_id(swarm, "swarm id")
        self.drone = validate_id(drone, "drone id")
        self.neighbours = tuple(dict.fromkeys(validate_id(n, "neighbour id") for n in neighbours))
        self.status_only = tuple(n for n in dict.fromkeys(validate_id(n, "drone id") for n in status_only)
                                 if n not in self.neighbours)
        if self.drone in self.neighbours or self.drone in self.status_only:
            raise ValueError(f"drone {drone!r} cannot be its own neighbour")
        self.role = role
        self.on_state = on_state
        self.on_command = on_command
        self.keepalive_s = int(keepalive_s)
        self.timeout_s = float(timeout_s)
        self.backoff_initial_s = float(backoff_initial_s)
        self.backoff_max_s = float(backoff_max_s)
        self.seq_reset_s = float(seq_reset_s)
        self.clock = clock
        self.wall_clock = wall_clock
        self._tls_context = tls_context
        self.tcp_nodelay = bool(tcp_nodelay)
        self.discover = bool(discover)

        self.state_topic = state_topic(self.swarm, self.drone)
        self.status_topic = status_topic(self.swarm, self.drone)
        self.cmd_topic = cmd_topic(self.swarm)
        self._slots: dict[str, _Slot] = {n: _Slot() for n in (*self.neighbours, *self.status_only)}
        # topic -> (kind, drone id); the only topics we accept
        self._routes: dict[str, tuple[str, str | None]] = {self.cmd_topic: ("cmd", None)}
        for n in self.neighbours:
            self._routes[state_topic(self.swarm, n)] = ("state", n)
            self._routes[status_topic(self.swarm, n)] = ("status", n)
        for n in self.status_only:
            self._routes[status_topic(self.swarm, n)] = ("status", n)
        if self.discover:  # our own publishes come back through the wildcards
            self._routes[self.state_topic] = self._routes[self.status_topic] = ("own", None)

        self.commands: asyncio.Queue[CommandMsg] = asyncio.Queue(maxsize=64)
        self._outbound_state: bytes | None = None  # the newest state not yet sent
        self._outbound_cmds: collections.deque[bytes] = collections.deque(maxlen=64)
        self._status = _checked(
            StatusMsg(SCHEMA_VERSION, self.drone, True, role, "init", False, "", 0.0)
        )
        self._status_dirty = False
        self._seen_nonces: collections.deque[int] = collections.deque(maxlen=256)
        self._counts = dict.fromkeys(_COUNTER_NAMES, 0)
        self._drops: collections.Counter[tuple[str | None, str]] = collections.Counter()  # (topic drone, kind)
        self._wake = asyncio.Event()
        self._connected_evt = asyncio.Event()
        self._closing = asyncio.Event()
        self._supervisor: asyncio.Task[None] | None = None
        self._callback_tasks: set[asyncio.Task[None]] = set()

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> PeerBus:
        """Start the connection supervisor (returns at once; see :meth:`wait_connected`)."""
        if self._supervisor is None:
            self._closing.clear()
            if not self._status.online:  # started again after close()
                self._status = msgspec.structs.replace(self._status, online=True, reason="")
            self._supervisor = asyncio.create_task(self._supervise(), name=f"peerbus-{self.drone}")
        return self

    async def wait_connected(self, timeout_s: float | None = None) -> bool:
        """Wait until connected and subscribed; return the connected flag (False on timeout)."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._connected_evt.wait(), timeout_s)
        return self._connected_evt.is_set()

    async def close(self, reason: str = "shutdown") -> None:
        """Publish a retained offline status (a clean disconnect does not fire the last will),
        disconnect and stop all tasks. Idempotent."""
        if self._supervisor is None:
            return
        self._status = msgspec.structs.replace(
            self._status, online=False, reason=_short_reason(reason)
        )
        self._closing.set()
        self._wake.set()
        with contextlib.suppress(asyncio.CancelledError):
            try:
                await asyncio.wait_for(asyncio.shield(self._supervisor), 2 * self.timeout_s + 1)
            except TimeoutError:
                self._supervisor.cancel()
                await self._supervisor
        self._supervisor = None
        for task in list(self._callback_tasks):
            task.cancel()

    async def __aenter__(self) -> PeerBus:
        return await self.start()

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ hot path (sync)

    def publish_state(self, msg: StateMsg) -> None:
        """Queue one state message for publishing (QoS 0); never blocks, never raises on I/O.

        ``msg.sender`` must be this drone. It replaces a state not yet sent, which is counted in
        ``superseded``: a receiver keeps only the latest state, so only the newest goes out.
        """
        if msg.sender != self.drone:
            raise ValueError(f"state sender {msg.sender!r} is not this drone {self.drone!r}")
        if self._closing.is_set():
            self._counts["dropped_outbound"] += 1
            return
        if self._outbound_state is not None:
            self._counts["superseded"] += 1
        self._outbound_state = encode(msg)
        self._wake.set()

    def latest(self, neighbour: str) -> tuple[StateMsg, float] | None:
        """Latest accepted state of an in-neighbour and its age [s] on the receiver clock.

        The age is ``clock() - reception time``; it excludes the relay latency (so it is immune to
        clock offsets between drones). ``None`` if nothing was received yet.

        Raises
        ------
        KeyError
            If ``neighbour`` is not an in-neighbour of this bus.
        """
        slot = self._slots[neighbour]
        if slot.msg is None:
            return None
        return slot.msg, self.clock() - slot.recv_s

    def is_stale(self, neighbour: str, limit_s: float, now: float | None = None) -> bool:
        """True if no state from ``neighbour`` was accepted within the last ``limit_s`` [s].

        ``now`` is a reading of the bus clock (default ``clock()``). Never-heard neighbours are
        stale. Reception-based: a neighbour whose retained status says offline but whose state
        still arrives is not stale.
        """
        slot = self._slots[neighbour]
        if slot.msg is None:
            return True
        if now is None:
            now = self.clock()
        return now - slot.recv_s > limit_s

    def latency_s(self, neighbour: str) -> float | None:
        """Relay latency of the latest accepted state: receiver wall time minus ``msg.t_s`` [s].

        Meaningful only when both clocks are synchronized (same host, or NTP/PTP).
        """
        return self._slots[neighbour].latency_s

    def status_of(self, neighbour: str) -> StatusMsg | None:
        """Latest retained status of an in-neighbour (``online=False`` after its last will)."""
        return self._slots[neighbour].status

    @property
    def status(self) -> StatusMsg:
        """This drone's current status as published (or to be published)."""
        return self._status

    def update_status(self, **changes: object) -> None:
        """Change fields of this drone's retained status and publish it (QoS 1) in the background.

        Accepts the :class:`StatusMsg` fields ``mode``, ``armed``, ``reason``, ``battery_v``,
        ``battery_pct``, ``role``, ``px4_mode``, ``statustext``. ``t_s`` is stamped with the wall
        clock; ``online`` is managed by the bus.

        A reason longer than 160 characters is truncated; a non-finite or out-of-range battery
        value is published as ``None`` (failsafe paths must not raise on sensor values); so are a
        PX4 mode that is not a label and an empty STATUSTEXT (non-printable characters become
        ``?``, the text is cut at :data:`~swarmctl.bus.schema.STATUSTEXT_MAX`).

        Raises
        ------
        ValueError
            Unknown field, or a label the schema rejects (mode/role: 1–24 ``[A-Za-z0-9_.-]``).
        """
        bad = set(changes) - {"mode", "armed", "reason", "battery_v", "battery_pct", "role", "px4_mode", "statustext"}
        if bad:
            raise ValueError(f"cannot set status field(s) {sorted(bad)}")
        changes = _sanitized_status_changes(changes)
        self._status = _checked(msgspec.structs.replace(self._status, **changes))  # type: ignore[arg-type]
        self._status_dirty = True
        self._wake.set()

    def publish_command(self, cmd: CommandMsg) -> None:
        """Queue a command for the swarm command topic (QoS 1, not retained); non-blocking.

        Raises ``ValueError`` if the command would fail validation at the receivers.
        """
        if self.auth is not None and self.auth.keys.ground_private is None:
            raise ValueError(f"{self.drone}: no ground-station key: this bus cannot sign commands")
        if self._closing.is_set():
            self._counts["dropped_outbound"] += 1
            return
        if len(self._outbound_cmds) == self._outbound_cmds.maxlen:
            self._counts["dropped_outbound"] += 1
        self._outbound_cmds.append(encode(_checked(cmd)))
        self._wake.set()

    @property
    def peers(self) -> tuple[str, ...]:
        """Drones with a latest-value slot: the neighbours, plus (``discover=True``) every drone
        heard so far, in order of first message."""
        return tuple(self._slots)

    @property
    def connected(self) -> bool:
        """True while connected to the broker with subscriptions in place."""
        return self._connected_evt.is_set()

    @property
    def counters(self) -> BusCounters:
        """A frozen snapshot of the counters."""
        return BusCounters(**self._counts)

    def drops_of(self, drone: str | None) -> dict[str, int]:
        """Payloads dropped on the topics of ``drone`` (``None``: the command topic), by reason.

        Keys ``forged``, ``replayed``, ``stale``, ``malformed``; they add up (over every drone and
        the command topic) to the matching ``dropped_*`` counters. A forged message is counted
        under the drone whose topic it was published on, not under its (unknown) author.
        """
        return {kind: self._drops[drone, kind] for kind in ("forged", "replayed", "stale", "malformed")}

    @property
    def outbound_pending(self) -> int:
        """State messages waiting to be sent: 0 or 1 (the newest)."""
        return int(self._outbound_state is not None)

    # ------------------------------------------------------------------ receive path

    def _on_message(self, topic: str, payload: object) -> None:
        route = self._routes.get(topic)
        counts = self._counts
        if route is None and self.discover:
            route = self._discovered_route(topic)
        if route is None:
            counts["dropped_unexpected"] += 1
            return
        if route[0] == "own":
            return
        kind, drone = route
        if not isinstance(payload, bytes | bytearray):
            counts["dropped_malformed"] += 1
            self._drops[drone, "malformed"] += 1
            return
        if self.auth is not None:
            try:
                env = open_envelope(self.auth.keys, topic, payload)
                guard = self._cmd_guard if kind == "cmd" else self._guard
                guard.check(topic, env, self.wall_clock())
            except AuthError as exc:
                counts[f"dropped_{exc.kind}"] += 1
                self._drops[drone, exc.kind] += 1
                _log.debug("%s: dropped %s on %s: %s", self.drone, exc.kind, topic, exc)
                return
            payload = env.body
        try:
            if kind == "state":
                self._on_state(drone, decode_state(payload, drone))  # type: ignore[arg-type]
            elif kind == "status":
                self._on_status(drone, decode_status(payload, drone))  # type: ignore[arg-type]
            else:
                self._on_command(decode_command(payload))
        except DecodeError as exc:
            kind = "forged" if exc.kind == "forged" else "malformed"
            counts[f"dropped_{kind}"] += 1
            self._drops[drone, kind] += 1
            _log.debug("%s: dropped %s on %s: %s", self.drone, exc.kind, topic, exc)

    def _discovered_route(self, topic: str) -> tuple[str, str | None] | None:
        """discover mode: the first message of a drone of our swarm gives it a slot and routes."""
        try:
            swarm, drone, kind = parse_topic(topic)
        except ValueError:
            return None
        if swarm != self.swarm or drone is None or kind == "cmd":
            return None
        self._slots[drone] = _Slot()
        self._routes[state_topic(swarm, drone)] = ("state", drone)
        self._routes[status_topic(swarm, drone)] = ("status", drone)
        return self._routes[topic]

    def _on_state(self, drone: str, msg: StateMsg) -> None:
        slot = self._slots[drone]
        now = self.clock()
        last = slot.msg
        if (
            last is not None
            and self.auth is None  # authenticated: the replay guard already ordered it
            and msg.seq <= last.seq
            and not slot.reset_seq
            and now - slot.recv_s <= self.seq_reset_s
        ):
            self._counts["dropped_old"] += 1
            return
        slot.reset_seq = False
        slot.msg = msg
        slot.recv_s = now
        slot.latency_s = self.wall_clock() - msg.t_s
        self._counts["received"] += 1
        if self.on_state is not None:
            try:
                self.on_state(drone, msg)
            except Exception:
                _log.exception("%s: on_state callback failed", self.drone)

    def _on_status(self, drone: str, msg: StatusMsg) -> None:
        slot = self._slots[drone]
        if msg.online:
            slot.reset_seq = True  # a (re)connected peer may have restarted its seq
        slot.status = msg
        self._counts["received_status"] += 1

    def _on_command(self, cmd: CommandMsg) -> None:
        if cmd.target is not None and cmd.target != self.drone:
            return
        if cmd.nonce in self._seen_nonces:
            self._counts["dropped_old"] += 1
            return
        self._seen_nonces.append(cmd.nonce)
        self._counts["received_commands"] += 1
        if self.commands.full():
            self.commands.get_nowait()
        self.commands.put_nowait(cmd)
        if self.on_command is not None:
            try:
                result = self.on_command(cmd)
                if inspect.isawaitable(result):
                    task = asyncio.ensure_future(result)
                    self._callback_tasks.add(task)
                    task.add_done_callback(self._callback_done)
            except Exception:
                _log.exception("%s: on_command callback failed", self.drone)

    def _callback_done(self, task: asyncio.Future[None]) -> None:
        self._callback_tasks.discard(task)  # type: ignore[arg-type]
        if not task.cancelled() and task.exception() is not None:
            _log.error("%s: on_command task failed: %r", self.drone, task.exception())

    # ------------------------------------------------------------------ connection (aiomqtt)

    def _wire(self, topic: str, body: bytes, *, will: bool = False) -> bytes:
        """The payload as published: sealed when authenticating (stamped now), else as is."""
        if self._sealer is None:
            return body
        return self._sealer.seal(topic, body, self.wall_clock(), will=will)

    def _make_client(self) -> aiomqtt.Client:
        will_status = msgspec.structs.replace(
            self._status, online=False, reason="connection lost", t_s=self.wall_clock()
        )
        tls_context = None
        if self.address.tls:
            tls_context = self._tls_context or ssl.create_default_context()
        return aiomqtt.Client(
            self.address.host,
            self.address.port,
            username=self.address.username,
            password=self.address.password,
            identifier=f"swarmctl-{self.swarm}-{self.drone}",
            protocol=aiomqtt.ProtocolVersion.V311,
            will=aiomqtt.Will(self.status_topic, self._wire(self.status_topic, encode(will_status), will=True),
                              qos=1, retain=True),
            clean_session=True,
            keepalive=self.keepalive_s,
            timeout=self.timeout_s,
            tls_context=tls_context,
            # Nagle + the broker's delayed ACK holds a small publish up to ~40 ms when the
            # previous one is unacknowledged (measured: p99 20 ms, max 44 ms at 50 Hz).
            socket_options=((socket.IPPROTO_TCP, socket.TCP_NODELAY, int(self.tcp_nodelay)),),
        )

    async def _supervise(self) -> None:
        attempt = 0
        while not self._closing.is_set():
            try:
                async with self._make_client() as client:
                    attempt = 0
                    await self._serve(client)
            except aiomqtt.MqttError as exc:
                if self._connected_evt.is_set():
                    _log.warning("%s: connection lost: %s", self.drone, exc)
                else:
                    self._counts["connect_failures"] += 1
                    _log.debug("%s: connect failed: %s", self.drone, exc)
            except Exception:  # never let the supervisor die on an unexpected error
                _log.exception("%s: bus error", self.drone)
            finally:
                self._connected_evt.clear()
            if self._closing.is_set():
                break
            delay = min(self.backoff_max_s, self.backoff_initial_s * 2.0**attempt)
            attempt += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._closing.wait(), delay * random.uniform(0.5, 1.0))

    async def _serve(self, client: aiomqtt.Client) -> None:
        """One connected session: subscribe, announce, run rx/tx until loss or close."""
        if self.discover:  # wildcards only: exact topics as well would deliver duplicates
            wild = f"swarm/{self.swarm}/+"
            topics = [(self.cmd_topic, 1), (f"{wild}/state", 0), (f"{wild}/status", 1)]
        else:
            topics = [(t, 1 if kind != "state" else 0) for t, (kind, _) in self._routes.items()]
        await client.subscribe(topics)
        self._status_dirty = True  # (re)announce online, retained
        self._counts["connects"] += 1
        if self._counts["connects"] > 1:
            self._counts["reconnects"] += 1
        self._connected_evt.set()
        self._wake.set()
        rx = asyncio.create_task(self._rx_loop(client))
        tx = asyncio.create_task(self._tx_loop(client))
        try:
            done, _ = await asyncio.wait({rx, tx}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (rx, tx):
                task.cancel()
            await asyncio.gather(rx, tx, return_exceptions=True)
        for task in done:  # re-raise MqttError so the supervisor reconnects
            if not task.cancelled() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]
        if self._closing.is_set():
            with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
                await self._sign_off(client)
            self._connected_evt.clear()

    async def _sign_off(self, client: aiomqtt.Client) -> None:
        """A clean close: the commands still queued, then the retained offline status (a clean
        DISCONNECT discards the will), then wait until that status comes back to us.

        The wait is a barrier: a broker routes one client's messages in order, so once our own last
        message has been routed back, every earlier one has been routed too. Without it the
        embedded amqtt broker drops what it acknowledged but had not routed when the DISCONNECT
        arrived (docs/bus.md, "The embedded broker loses a client's last messages"). Bounded by
        :data:`SIGN_OFF_TIMEOUT_S`.
        """
        counts = self._counts
        await client.subscribe(self.status_topic, qos=1)  # before the publish: its echo is the barrier
        await self._send_commands(client, until_closing=False)
        offline = self._wire(self.status_topic, encode(msgspec.structs.replace(self._status, t_s=self.wall_clock())))
        await client.publish(self.status_topic, offline, qos=1, retain=True)
        counts["sent_status"] += 1

        async def echoed() -> None:
            async for message in client.messages:  # the retained status of before comes first
                if message.topic.matches(self.status_topic) and bytes(message.payload) == offline:
                    return

        await asyncio.wait_for(echoed(), SIGN_OFF_TIMEOUT_S)

    async def _rx_loop(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            try:
                self._on_message(message.topic.value, message.payload)
            except Exception:  # defensive: a bug here must not kill the connection
                _log.exception("%s: error handling message on %s", self.drone, message.topic)

    async def _send_commands(self, client: aiomqtt.Client, until_closing: bool) -> None:
        """Publish the queued commands in order (QoS 1); ``until_closing``: stop once a close began
        (the sign-off sends the rest). A command the broker connection fails on is counted in
        ``dropped_outbound``."""
        cmds = self._outbound_cmds
        while cmds and not (until_closing and self._closing.is_set()):
            payload = cmds.popleft()
            try:
                await client.publish(self.cmd_topic, self._wire(self.cmd_topic, payload), qos=1)
            except aiomqtt.MqttError:
                self._counts["dropped_outbound"] += 1
                raise
            self._counts["sent_commands"] += 1

    async def _tx_loop(self, client: aiomqtt.Client) -> None:
        counts = self._counts
        wake = self._wake
        while not self._closing.is_set():
            # Clear first, then look: a publish_state() during one of the awaits below sets the
            # event again, so the wait at the bottom cannot sleep on queued work.
            wake.clear()
            if self._status_dirty:
                self._status_dirty = False
                status = msgspec.structs.replace(self._status, t_s=self.wall_clock())
                await client.publish(self.status_topic, self._wire(self.status_topic, encode(status)),
                                     qos=1, retain=True)
                counts["sent_status"] += 1
            await self._send_commands(client, until_closing=True)
            while self._outbound_state is not None and not self._closing.is_set():
                # One publish takes ~3 loop turns: states published meanwhile replace each other
                # (publish_state), so the next one out is the newest, never a queue of old ones.
                payload, self._outbound_state = self._outbound_state, None
                try:
                    await client.publish(self.state_topic, self._wire(self.state_topic, payload), qos=0)
                except aiomqtt.MqttError:
                    counts["dropped_outbound"] += 1
                    raise
                counts["sent"] += 1
            await wake.wait()
