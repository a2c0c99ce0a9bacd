"""Relay latency and throughput of the peer bus on loopback, through mosquitto and amqtt.

For each broker and rate, a publisher PeerBus sends StateMsg at a fixed rate for ``--duration``
seconds; a subscriber PeerBus (same process and event loop, as in ``swarmctl fly``) records
``time.time() - msg.t_s`` for every accepted message. Also measured: the caller-side cost of
``publish_state`` (what the control tick pays), a saturation run (msgs/s), and msgspec
encode/decode cost per message.

Every row runs with message authentication off and on (``--auth``); ``--tls`` adds mosquitto
rows through the secure bus (TLS with client certificates, passwords, ACL, authentication on).
The per-message cost of authentication (seal; verify + replay check; Ed25519 sign/verify of a
command) is printed first.

Usage::

    python bench/bench_bus_latency.py                  # 10 s per (broker, rate, auth)
    python bench/bench_bus_latency.py --duration 3 --brokers mosquitto --rates 50 --tls
    python bench/bench_bus_latency.py --nagle          # the same without TCP_NODELAY
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from swarmctl.bus.auth import MessageAuth, MessageKeys, ReplayGuard, Sealer, open_envelope
from swarmctl.bus.broker import EmbeddedBroker, MosquittoBroker
from swarmctl.bus.peer_bus import PeerBus
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    StateMsg,
    cmd_topic,
    decode_state,
    encode,
    state_topic,
)
from swarmctl.security import store

SWARM = "bench"


def make_state(seq: int) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, "leader", seq, time.time(), (-0.5, 0.1), -1.5, 0.12, -0.5,
                    "offboard", 15.7, 0.43, 0.012, 2.5)


def pct(values_s: list[float]) -> str:
    if not values_s:
        return "no samples"
    a = np.asarray(values_s) * 1e3
    return (f"p50 {np.percentile(a, 50):6.3f} ms  p99 {np.percentile(a, 99):6.3f} ms  "
            f"max {a.max():7.3f} ms  (n={a.size})")


async def run_rate(
    url: str, rate_hz: float, duration_s: float, nodelay: bool = True, pub_kw=None, sub_kw=None
) -> dict[str, object]:
    latencies_s: list[float] = []

    def on_state(_neighbour: str, msg: StateMsg) -> None:
        latencies_s.append(time.time() - msg.t_s)

    pub = PeerBus(url, SWARM, "leader", role="leader", tcp_nodelay=nodelay, **(pub_kw or {}))
    sub = PeerBus(url, SWARM, "f1", ["leader"], on_state=on_state, tcp_nodelay=nodelay, **(sub_kw or {}))
    await pub.start()
    await sub.start()
    assert await pub.wait_connected(10) and await sub.wait_connected(10)
    await asyncio.sleep(0.2)
    call_s: list[float] = []
    period_s = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    t_next = time.monotonic()
    for seq in range(n):
        t_next += period_s
        delay = t_next - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        t0 = time.perf_counter()
        pub.publish_state(make_state(seq))
        call_s.append(time.perf_counter() - t0)
    await asyncio.sleep(0.5)
    result = {"sent": pub.counters.sent, "received": sub.counters.received,
              "dropped_outbound": pub.counters.dropped_outbound,
              "latency": pct(latencies_s), "call": pct(call_s)}
    await pub.close()
    await sub.close()
    return result


async def run_saturation(url: str, duration_s: float) -> tuple[float, float]:
    received = 0

    def on_state(_neighbour: str, _msg: StateMsg) -> None:
        nonlocal received
        received += 1

    pub = PeerBus(url, SWARM, "leader")
    sub = PeerBus(url, SWARM, "f1", ["leader"], on_state=on_state)
    await pub.start()
    await sub.start()
    assert await pub.wait_connected(10) and await sub.wait_connected(10)
    seq = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < duration_s:
        pub.publish_state(make_state(seq))
        seq += 1
        while pub.outbound_pending:  # each state taken before the next: a newer one would supersede it
            await asyncio.sleep(0)
    elapsed_s = time.monotonic() - t0
    await asyncio.sleep(0.5)
    sent = pub.counters.sent
    await pub.close()
    await sub.close()
    return sent / elapsed_s, received / elapsed_s


def auth_cost() -> dict[str, float]:
    """Per-message cost [s] of sealing a state, of verifying + replay-checking it, and of the
    Ed25519 signature of a command and its check."""
    keys = MessageKeys.generate()
    topic, ctopic = state_topic(SWARM, "leader"), cmd_topic(SWARM)
    body = encode(make_state(1))
    sealer = Sealer(keys)
    n = 50_000
    seal_s = timeit.timeit(lambda: sealer.seal(topic, body, time.time()), number=n) / n
    sealed = [sealer.seal(topic, body, time.time()) for _ in range(n)]
    guard = ReplayGuard(3.0)
    it = iter(sealed)
    open_s = timeit.timeit(lambda: guard.check(topic, open_envelope(keys, topic, next(it)), time.time()), number=n) / n
    cmd = encode(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.LAND, time.time(), 1))
    m = 2_000
    sign_s = timeit.timeit(lambda: sealer.seal(ctopic, cmd, time.time()), number=m) / m
    signed = sealer.seal(ctopic, cmd, time.time())
    verify_s = timeit.timeit(lambda: open_envelope(keys, ctopic, signed), number=m) / m
    return {"seal": seal_s, "open": open_s, "sign": sign_s, "verify": verify_s,
            "sealed_b": len(sealed[0]) - len(body)}


def codec_cost() -> tuple[float, float, int]:
    msg = make_state(123)
    payload = encode(msg)
    n = 200_000
    enc_s = timeit.timeit(lambda: encode(msg), number=n) / n
    dec_s = timeit.timeit(lambda: decode_state(payload, "leader"), number=n) / n
    return enc_s, dec_s, len(payload)


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per (broker, rate)")
    parser.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0], help="Hz")
    parser.add_argument("--brokers", nargs="+", default=["mosquitto", "amqtt"])
    parser.add_argument("--nagle", action="store_true",
                        help="leave Nagle on (client sockets and mosquitto) to see its cost")
    parser.add_argument("--auth", choices=("off", "on", "both"), default="both", help="message authentication")
    parser.add_argument("--tls", action="store_true", help="also mosquitto as the secure bus (TLS, ACL, auth on)")
    args = parser.parse_args()

    print(f"machine: {platform.platform()}  cpus={os.cpu_count()}  "
          f"python {sys.version.split()[0]}  loadavg={os.getloadavg()}")
    enc_s, dec_s, size_b = codec_cost()
    print(f"StateMsg: {size_b} bytes; encode {enc_s * 1e6:.2f} us, validated decode "
          f"{dec_s * 1e6:.2f} us per message")
    a = auth_cost()
    print(f"auth: +{a['sealed_b']} bytes per message; seal (HMAC-SHA256/128) {a['seal'] * 1e6:.2f} us, "
          f"verify + replay check {a['open'] * 1e6:.2f} us; command Ed25519 sign {a['sign'] * 1e6:.1f} us, "
          f"verify {a['verify'] * 1e6:.1f} us")
    keys = MessageKeys.generate()
    modes = {"off": [False], "on": [True], "both": [False, True]}[args.auth]
    for name in args.brokers:
        for rate_hz in args.rates:
            for auth in modes:
                kw = {"auth": MessageAuth(keys)} if auth else {}
                if name == "mosquitto":
                    async with MosquittoBroker(tcp_nodelay=not args.nagle) as broker:
                        r = await run_rate(broker.url, rate_hz, args.duration, not args.nagle, kw, kw)
                else:
                    async with EmbeddedBroker() as broker:
                        r = await run_rate(broker.url, rate_hz, args.duration, not args.nagle, kw, kw)
                label = f"{name}{'+auth' if auth else ''}"
                print(f"{label:14s} {rate_hz:5.0f} Hz  relay {r['latency']}  sent={r['sent']} "
                      f"received={r['received']} dropped_outbound={r['dropped_outbound']}")
                print(f"{'':14s} {'':5s}     publish_state() call {r['call']}")
            if name == "mosquitto" and args.tls:
                root = Path(tempfile.mkdtemp(prefix="bench-secrets-"))
                store.ensure(root, SWARM, ["leader", "f1"], tls=True)

                def member(m: str, root: Path = root) -> dict:
                    s = store.load_member(root, m, tls=True)
                    return {"auth": MessageAuth(s.keys), "username": s.username, "password": s.password,
                            "tls_context": s.tls.context()}

                async with MosquittoBroker(secure=store.broker_files(root)) as broker:
                    r = await run_rate(broker.url, rate_hz, args.duration, True, member("leader"), member("f1"))
                print(f"{'mosquitto+tls':14s} {rate_hz:5.0f} Hz  relay {r['latency']}  sent={r['sent']} "
                      f"received={r['received']} (TLS, client certs, passwords, ACL, auth on)")
                print(f"{'':14s} {'':5s}     publish_state() call {r['call']}")
        if name == "mosquitto":
            async with MosquittoBroker() as broker:
                sent_hz, recv_hz = await run_saturation(broker.url, min(args.duration, 3.0))
        else:
            async with EmbeddedBroker() as broker:
                sent_hz, recv_hz = await run_saturation(broker.url, min(args.duration, 3.0))
        print(f"{name:9s} saturation: {sent_hz:8.0f} msgs/s sent, {recv_hz:8.0f} msgs/s received "
              "(one process publishes and subscribes)")


if __name__ == "__main__":
    asyncio.run(main())
