"""BusTap: a read-only MQTT listener for raw payloads (``swarmctl bus dump``, the monitor's swarm discovery).

A :class:`~swarmctl.bus.peer_bus.PeerBus` is a *member* of one swarm: it announces itself,
registers a last will, routes exact topics and drops what it cannot verify. A tap is none of
that: it subscribes to topic filters (wildcards allowed, any swarm), publishes nothing, and hands
every message — retained flag, QoS and raw bytes included — to a callback. Deciding what a payload
means (and whether it is authentic) is the caller's job (:mod:`swarmctl.bus.readable`).

This is the second module that imports aiomqtt (pinned ``>=2.5,<3``; 3.0 breaks the API). It uses
the same URL parsing and the same reconnect policy (exponential backoff 0.1 s → 2 s with jitter)
as the PeerBus.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import random
import ssl
import time
from collections.abc import Callable, Iterable

import aiomqtt

from swarmctl.bus.peer_bus import parse_broker_url

__all__ = ["BusTap", "TapMessage"]

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TapMessage:
    """One message as the broker delivered it.

    Attributes
    ----------
    topic : str
        MQTT topic.
    payload : bytes
        Raw payload (sealed envelope, msgpack, or anything a stranger published).
    retained : bool
        Delivered from the broker's retained store (sent before we subscribed).
    qos : int
        Delivery QoS (the lower of the publisher's and our subscription's).
    recv_t_s : float
        Reception time, wall clock [s since the Unix epoch].
    recv_mono_s : float
        Reception time, monotonic clock [s] (for ages).
    """

    topic: str
    payload: bytes
    retained: bool
    qos: int
    recv_t_s: float
    recv_mono_s: float


class BusTap:
    """Subscribe to topic filters and call ``on_message`` for every message (sync callback, event-loop thread).

    Parameters
    ----------
    url : str
        Broker URL ``mqtt://[user:pass@]host[:port]`` or ``mqtts://...``.
    filters : iterable of str
        MQTT topic filters, e.g. ``["swarm/#"]`` (subscribed at QoS 1, so QoS-1 traffic keeps
        its at-least-once delivery; QoS-0 states stay QoS 0).
    on_message : callable
        ``on_message(msg: TapMessage)``; exceptions are logged and ignored.
    username, password : str or None
        Broker credentials; override those of the URL.
    tls_context : ssl.SSLContext or None
        TLS settings for ``mqtts://`` (default: the system CA store).
    client_id : str or None
        MQTT client id; default ``swarmctl-tap-<pid>-<random>`` (unique per tap).

    Attributes
    ----------
    filters : tuple of str
    received : int
        Messages delivered so far.
    connect_failures : int
        Connection attempts that failed.
    """

    def __init__(self, url: str, filters: Iterable[str], on_message: Callable[[TapMessage], None], *,
                 username: str | None = None, password: str | None = None,
                 tls_context: ssl.SSLContext | None = None, client_id: str | None = None) -> None:
        self.address = parse_broker_url(url)
        if username is not None or password is not None:
            self.address = dataclasses.replace(self.address, username=username, password=password)
        self.filters = tuple(filters)
        if not self.filters:
            raise ValueError("a tap needs at least one topic filter")
        self.on_message = on_message
        self._tls_context = tls_context
        self.client_id = client_id or f"swarmctl-tap-{os.getpid()}-{random.getrandbits(32):08x}"
        self.received = 0
        self.connect_failures = 0
        self._connected = asyncio.Event()
        self._closing = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    @property
    def connected(self) -> bool:
        """True while connected with the subscriptions in place."""
        return self._connected.is_set()

    async def start(self) -> BusTap:
        """Start connecting in the background (returns at once)."""
        if self._task is None:
            self._closing.clear()
            self._task = asyncio.create_task(self._supervise(), name=f"bustap-{self.client_id}")
        return self

    async def wait_connected(self, timeout_s: float | None = None) -> bool:
        """Wait until subscribed; the connected flag (False on timeout)."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        return self.connected

    async def close(self) -> None:
        """Disconnect and stop. Idempotent."""
        if self._task is None:
            return
        self._closing.set()
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        self._task = None
        self._connected.clear()

    async def __aenter__(self) -> BusTap:
        return await self.start()

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    def _client(self) -> aiomqtt.Client:
        tls_context = (self._tls_context or ssl.create_default_context()) if self.address.tls else None
        return aiomqtt.Client(self.address.host, self.address.port, username=self.address.username,
                              password=self.address.password, identifier=self.client_id,
                              protocol=aiomqtt.ProtocolVersion.V311, clean_session=True, keepalive=5, timeout=3.0,
                              tls_context=tls_context)

    async def _supervise(self) -> None:
        attempt = 0
        while not self._closing.is_set():
            try:
                async with self._client() as client:
                    await client.subscribe([(f, 1) for f in self.filters])
                    attempt = 0
                    self._connected.set()
                    async for message in client.messages:
                        self._deliver(message)
            except aiomqtt.MqttError as exc:
                if not self._connected.is_set():
                    self.connect_failures += 1
                _log.debug("tap %s: %s", self.client_id, exc)
            finally:
                self._connected.clear()
            delay = min(2.0, 0.1 * 2.0**attempt) * random.uniform(0.5, 1.0)
            attempt += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._closing.wait(), delay)

    def _deliver(self, message: aiomqtt.Message) -> None:
        payload = message.payload
        if isinstance(payload, str):
            payload = payload.encode()
        elif not isinstance(payload, bytes | bytearray):
            payload = b"" if payload is None else str(payload).encode()
        msg = TapMessage(message.topic.value, bytes(payload), bool(message.retain), int(message.qos),
                         time.time(), time.monotonic())
        self.received += 1
        try:
            self.on_message(msg)
        except Exception:
            _log.exception("tap %s: on_message failed on %s", self.client_id, msg.topic)
