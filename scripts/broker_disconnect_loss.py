"""Does a broker route every message a client published before its clean DISCONNECT?

Each round, one client connects, publishes ``--messages`` messages (QoS 1: each acknowledged by the
broker before the next is sent) and disconnects at once; a subscriber counts what arrives. With
``--delay-ms`` the embedded amqtt broker awaits that long before routing each message, as it does
when the event loop it shares with the agents is busy.

    python scripts/broker_disconnect_loss.py                               # amqtt, 50 ms, 4 messages
    python scripts/broker_disconnect_loss.py --delay-ms 2 --rounds 50 --messages 3
    python scripts/broker_disconnect_loss.py --broker mosquitto            # the same rounds on mosquitto

Measured with amqtt 0.12.1 (docs/bus.md, "The embedded broker loses a client's last messages"):
when the DISCONNECT arrives while the broker is still routing one of the client's messages, it
routes at most one more of those already acknowledged and drops the rest. Outside the suite:
its delays are wall-clock.
"""

from __future__ import annotations

import argparse
import asyncio
import platform

import aiomqtt

from swarmctl.bus.broker import EmbeddedBroker, MosquittoBroker


def _slow_amqtt_routing(delay_s: float) -> None:
    """Make amqtt's per-message routing await ``delay_s`` first (a busy shared event loop)."""
    from amqtt.broker import Broker

    route = Broker._handle_message_delivery

    async def slow(self, *args, **kwargs):
        await asyncio.sleep(delay_s)
        return await route(self, *args, **kwargs)

    Broker._handle_message_delivery = slow


async def rounds(host: str, port: int, n_rounds: int, n_messages: int, settle_s: float) -> list[list[int]]:
    """Each round's missing message indices (0-based, in publishing order)."""
    got: set[tuple[int, int]] = set()
    async with aiomqtt.Client(host, port, identifier="loss-sub") as sub:
        await sub.subscribe("loss/#", qos=1)

        async def receive() -> None:
            async for message in sub.messages:
                r, k = bytes(message.payload).decode().split(":")
                got.add((int(r), int(k)))

        rx = asyncio.create_task(receive())
        for r in range(n_rounds):
            async with aiomqtt.Client(host, port, identifier=f"loss-pub-{r}") as pub:
                for k in range(n_messages):
                    await pub.publish(f"loss/{r}", f"{r}:{k}".encode(), qos=1)
        await asyncio.sleep(settle_s)
        rx.cancel()
    return [[k for k in range(n_messages) if (r, k) not in got] for r in range(n_rounds)]


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--broker", choices=("embedded", "mosquitto"), default="embedded")
    ap.add_argument("--delay-ms", type=float, default=50.0, help="amqtt only: extra await per routed message")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--messages", type=int, default=4, help="messages published before each DISCONNECT")
    args = ap.parse_args()
    import amqtt

    print(f"machine: {platform.node()} {platform.machine()}, Python {platform.python_version()}, "
          f"amqtt {amqtt.__version__}, aiomqtt {aiomqtt.__version__ if hasattr(aiomqtt, '__version__') else '?'}")
    settle_s = 1.0 + 2 * args.delay_ms / 1e3 * args.rounds * args.messages
    if args.broker == "embedded":
        if args.delay_ms > 0:
            _slow_amqtt_routing(args.delay_ms / 1e3)
        async with EmbeddedBroker() as broker:
            missing = await rounds(broker.host, broker.port, args.rounds, args.messages, settle_s)
        what = f"embedded amqtt, routing delayed {args.delay_ms:g} ms"
    else:
        broker = MosquittoBroker().start()
        try:
            missing = await rounds(broker.host, broker.port, args.rounds, args.messages, settle_s)
        finally:
            broker.terminate()
        what = "mosquitto"
    lost = sum(len(m) for m in missing)
    print(f"{what}: {args.rounds} rounds of {args.messages} QoS-1 messages then DISCONNECT: "
          f"{args.rounds * args.messages - lost} delivered, {lost} lost in {sum(1 for m in missing if m)} rounds")
    for r, m in enumerate(missing):
        if m:
            print(f"  round {r}: lost messages {m} (0 = first published)")


if __name__ == "__main__":
    asyncio.run(main())
