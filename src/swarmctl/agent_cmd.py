"""``swarmctl agent --graph FILE --id ID --broker URL``: one drone's agent alone.

This is how an agent runs on a companion computer: it flies its own vehicle and talks to its
peers only through the broker. Ctrl-C (SIGINT) or SIGTERM lands the drone before exiting.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

from swarmctl.config import load_swarm


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl agent``."""
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--id", required=True, help="which drone of the config to fly")
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port or mqtts://host:port (default: the config's broker); "
                        "'-' reads it from the first line of stdin (keeps a password out of argv)")
    parser.add_argument("--run-dir", default=None, metavar="DIR",
                        help="folder for this drone's logs (default runs/<timestamp>-<swarm>-<id>)")
    parser.add_argument("--dry-run", action="store_true",
                        help="connect, check health and PX4 parameters (nothing is set), then stop without arming")
    parser.add_argument("--yes", action="store_true",
                        help="backend hardware: arm the real vehicle without asking (for scripts)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every transition to stderr")


def run(args: argparse.Namespace) -> int:
    """Fly one drone; exit 0 when it ends landed."""
    from swarmctl.agent import Agent
    from swarmctl.bus.schema import CommandAction
    from swarmctl.fly import FlightSetupError, check_broker_arg, check_ports_free, confirm_real_vehicles

    cfg = load_swarm(args.graph)
    cfg.drone(args.id)  # KeyError names the known ids
    url = sys.stdin.readline().strip() if args.broker == "-" else args.broker  # before any confirmation prompt
    check_broker_arg(url, from_argv=args.broker != "-")
    if not confirm_real_vehicles("swarmctl agent", cfg, yes=args.yes, dry_run=args.dry_run):
        return 2
    url = url or cfg.broker
    if not url:
        print("swarmctl agent: no broker: pass --broker mqtt://host:port or set broker: in the config",
              file=sys.stderr)
        return 2
    try:
        check_ports_free(cfg, only=[args.id], listen_s=0.0)  # its vehicle is already up
    except FlightSetupError as err:
        print(f"swarmctl agent: {err}", file=sys.stderr)
        return 2
    run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}-{cfg.swarm}-{args.id}")
    run_dir.mkdir(parents=True, exist_ok=True)

    async def main():
        agent = Agent(cfg, args.id, url, run_dir, dry_run=args.dry_run)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, agent.request_stop, CommandAction.LAND, signal.Signals(sig).name)
        return await agent.run()

    result = asyncio.run(main())
    if args.json:
        print(json.dumps(dataclasses.asdict(result)))
    else:
        print(f"{result.drone_id}: {result.mode} ({result.reason}); log {result.log_path}")
    ok = result.mode == "checked" if args.dry_run else result.landed
    return 0 if ok else 1
