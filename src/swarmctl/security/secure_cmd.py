"""``swarmctl secure init|broker --graph FILE``: the swarm's secrets, and the broker of the secure bus.

* ``init`` makes what is missing in the secrets folder (``security.secrets``, else
  ``$SWARMCTL_HOME/swarms/<swarm>``): the message keys, and with ``security.tls`` (or ``--tls``)
  the CA, the broker certificate (valid for 127.0.0.1, localhost and the config broker's host),
  one client certificate, user name and password per drone and for the ground station, the
  mosquitto password file and the ACL. It prints what goes where, never a secret.
* ``broker`` does ``init --tls`` and then runs mosquitto with them on the config broker's
  ``mqtts://host:port`` (or ``--host``/``--port``) until Ctrl-C: the lab's one command.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import signal
import sys

from swarmctl.config import load_swarm

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl secure``."""
    parser.add_argument("action", choices=("init", "broker"), help="init: make the secrets; broker: also run mosquitto")
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--tls", action="store_true", help="init: also the TLS files even if security.tls is false")
    parser.add_argument("--host", default=None, help="broker: listen address (default: the config broker's host)")
    parser.add_argument("--port", type=int, default=None, help="broker: TCP port (default: the config broker's port)")


def run(args: argparse.Namespace) -> int:
    """Make the secrets; with ``broker`` run the secure mosquitto until Ctrl-C. Exit 0, or 2 on bad input."""
    from swarmctl.bus.broker import BrokerError
    from swarmctl.bus.peer_bus import parse_broker_url
    from swarmctl.security.join import prepare, secrets_root, secure_broker

    cfg = load_swarm(args.graph)
    tls = args.tls or args.action == "broker" or cfg.security.tls
    cfg = dataclasses.replace(cfg, security=dataclasses.replace(cfg.security, tls=tls))
    root = prepare(cfg)
    print(f"secrets of swarm {cfg.swarm!r} in {root} (keep this folder private):")
    print(f"  ground station (monitor, fly): {root / 'ground'}")
    for d in cfg.drones:
        print(f"  drone {d.id}: {root / 'drones' / d.id}  <- copy to its companion computer")
    if tls:
        print(f"  CA: {root / 'ca.crt'} (ca.key: only needed to add members; keep it offline)")
        print(f"  broker: {root / 'broker'} (server.crt/.key, passwd, acl)")
    if args.action == "init":
        return 0
    address = parse_broker_url(cfg.broker) if cfg.broker else None
    host = args.host or (address.host if address else "127.0.0.1")
    port = args.port or (address.port if address else 8883)
    if not 1 <= port <= 65535:
        print(f"swarmctl secure: --port must be in 1..65535, got {port}", file=sys.stderr)
        return 2
    broker = secure_broker(cfg, host=host, port=port)

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        await broker.astart()
        print(f"secure broker on {broker.url} (TLS, client certificates, passwords, ACL); "
              f"secrets in {secrets_root(cfg)}; Ctrl-C stops it", flush=True)
        try:
            await stop.wait()
        finally:
            await broker.astop()

    try:
        asyncio.run(serve())
    except BrokerError as err:  # no mosquitto, a port taken, a broker that did not come up: one line
        print(f"swarmctl secure broker: {err}", file=sys.stderr)
        return 2
    return 0
