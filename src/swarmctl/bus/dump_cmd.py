"""``swarmctl bus dump``: a readable mirror of the bus, one JSON object per message on stdout.

It listens (a :class:`~swarmctl.bus.tap.BusTap`: publishes nothing, joins no swarm) and prints
every message as a :class:`~swarmctl.bus.readable.Reading`: topic, retained flag, the envelope
and the decoded message by field name, ``auth`` (``ok`` / ``forged`` / ``unverified`` /
``plain``) and the replay-guard verdict. Each swarm's traffic is verified with its keys when this
machine has them (``$SWARMCTL_HOME/swarms/<swarm>``, or ``--secrets`` with ``--swarm``). Pipe it
into ``jq``; see docs/bus.md, "Reading the bus".
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from pathlib import Path

__all__ = ["add_arguments", "dump", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl bus`` (one action: ``dump``)."""
    sub = parser.add_subparsers(dest="bus_action", metavar="ACTION", required=True)
    p = sub.add_parser("dump", help="print every bus message decoded, as JSON lines",
                       description="Print every message on the broker's swarm topics decoded, one JSON object per "
                       "line, verified with each swarm's keys when this machine has them.")
    p.add_argument("--broker", required=True, metavar="URL", help="MQTT broker mqtt://host:port (or mqtts://)")
    p.add_argument("--swarm", default=None, metavar="ID", help="only this swarm (topics swarm/ID/#)")
    p.add_argument("--topic", action="append", default=None, metavar="FILTER",
                   help="MQTT topic filter to listen to, repeatable (default swarm/# or swarm/ID/#)")
    p.add_argument("--secrets", default=None, metavar="DIR",
                   help="with --swarm: that swarm's secrets folder (default $SWARMCTL_HOME/swarms/<swarm>)")
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N messages")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="give up (exit 1) when the broker is not reachable within S seconds (default 10)")
    p.add_argument("--freshness", type=float, default=3.0, metavar="S",
                   help="freshness window of the replay check [s] (the swarm's security.freshness_s, default 3)")


def _usage_error(args: argparse.Namespace) -> str | None:
    from swarmctl.bus.peer_bus import parse_broker_url, redact_url
    from swarmctl.bus.schema import validate_id

    try:
        address = parse_broker_url(args.broker)
    except ValueError as err:
        return f"--broker: expected mqtt://host:port or mqtts://host:port, got {redact_url(args.broker)!r} ({err})"
    if args.swarm is not None:
        try:
            validate_id(args.swarm, "swarm id")
        except ValueError as err:
            return f"--swarm: {err}"
    if args.secrets and not args.swarm:
        return "--secrets is one swarm's folder: pass --swarm ID with it"
    if address.tls and not args.swarm:
        return ("an mqtts:// broker needs a member's TLS credentials: pass --swarm ID (its ground/ folder is used; "
                "the secure bus's ACL lets it read that swarm only)")
    if args.count is not None and args.count < 1:
        return "--count must be >= 1"
    if args.duration is not None and not args.duration > 0:
        return "--duration must be > 0"
    return None


async def dump(tap_factory, out, count: int | None, duration_s: float | None, timeout_s: float, url_text: str) -> int:
    """Print readings until ``count`` messages or ``duration_s`` [s] (else until cancelled).

    Parameters
    ----------
    tap_factory : callable
        ``tap_factory(on_message) -> BusTap`` (not started).
    out : text stream
        Where the JSON lines go (flushed per line).
    count, duration_s : int or None, float or None
        Stop conditions.
    timeout_s : float
        Connection deadline [s].
    url_text : str
        The (redacted) broker URL for messages.

    Returns
    -------
    int
        0, or 1 when the broker was not reachable within ``timeout_s``.
    """
    done = asyncio.Event()
    written = 0
    broken = False

    def write(line: str) -> None:
        nonlocal written, broken
        if done.is_set():
            return
        try:
            out.write(line + "\n")
            out.flush()
        except BrokenPipeError:  # the reader (head, jq) left
            broken = True
            done.set()
            return
        written += 1
        if count is not None and written >= count:
            done.set()

    tap = tap_factory(write)
    await tap.start()
    try:
        if not await tap.wait_connected(timeout_s):
            print(f"swarmctl bus dump: could not connect to the broker {url_text} within {timeout_s:g} s",
                  file=sys.stderr)
            return 1
        print(f"swarmctl bus dump: listening on {url_text} to {' '.join(tap.filters)}", file=sys.stderr, flush=True)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(done.wait(), duration_s)
    finally:
        await tap.close()
    if broken:
        raise BrokenPipeError
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of ``swarmctl bus dump``: 0, 1 when the broker is unreachable, 2 on bad usage."""
    from swarmctl.bus.peer_bus import redact_url
    from swarmctl.bus.readable import BusReader, reader_keys
    from swarmctl.bus.tap import BusTap
    from swarmctl.config import SecurityConfig
    from swarmctl.security.join import bus_kwargs
    from swarmctl.security.store import GROUND, default_root

    error = _usage_error(args)
    if error:
        print(f"swarmctl bus dump: {error}", file=sys.stderr)
        return 2
    filters = args.topic or [f"swarm/{args.swarm}/#" if args.swarm else "swarm/#"]
    chosen = Path(args.secrets) if args.secrets else None

    def keys_for(swarm: str):
        return reader_keys(chosen if chosen is not None and swarm == args.swarm else default_root(swarm))

    reader = BusReader(keys_for, freshness_s=args.freshness)
    credentials = {}
    if args.broker.startswith("mqtts://"):  # SecretsError (exit 2) when the ground TLS files are missing
        credentials = bus_kwargs(chosen or default_root(args.swarm), GROUND,
                                 SecurityConfig(message_auth=False, tls=True))

    def tap_factory(write):
        return BusTap(args.broker, filters, lambda m: write(json.dumps(reader.read(m).to_json())), **credentials)

    try:
        return asyncio.run(dump(tap_factory, sys.stdout, args.count, args.duration, args.timeout,
                                redact_url(args.broker)))
    except KeyboardInterrupt:  # Ctrl-C is how an open-ended dump ends
        return 0
