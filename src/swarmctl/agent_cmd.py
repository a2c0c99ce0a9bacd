"""``swarmctl agent --graph FILE --id ID --broker URL``: one drone's agent alone.

This is how an agent runs on a companion computer: it flies its own vehicle and talks to its
peers only through the broker. Once its vehicle is healthy it waits, disarmed, in mode
``standby`` for the ground station's ``go`` (:mod:`swarmctl.go`: ``swarmctl go``, or ``swarmctl
fly --distributed``), so every drone of the swarm starts together; ``--no-go`` arms at once.
Ctrl-C (SIGINT) or SIGTERM lands the drone before exiting (in standby: ends without arming).
Exit status: :mod:`swarmctl.outcome`, for this drone.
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
from swarmctl.outcome import DroneOutcome, ExitCode, exit_code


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
                        help="backend hardware with --no-go: arm the real vehicle without asking (with a go, the "
                        "go is the confirmation: swarmctl go asks for it)")
    parser.add_argument("--no-go", action="store_true",
                        help="arm as soon as the vehicle is healthy instead of waiting for the ground station's go")
    parser.add_argument("--go-timeout", type=float, default=600.0, metavar="S",
                        help="longest wait in standby for the go [s] (default 600); then exit 2 without arming")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every transition to stderr")


def run(args: argparse.Namespace) -> int:
    """Fly one drone; the exit status of :mod:`swarmctl.outcome` for it (0: it flew its whole
    profile and landed)."""
    from swarmctl.agent import Agent
    from swarmctl.bus.schema import CommandAction
    from swarmctl.fly import FlightSetupError, check_broker_arg, check_ports_free, confirm_real_vehicles

    cfg = load_swarm(args.graph)
    cfg.drone(args.id)  # KeyError names the known ids
    url = sys.stdin.readline().strip() if args.broker == "-" else args.broker  # before any confirmation prompt
    check_broker_arg(url, from_argv=args.broker != "-")
    if args.no_go and not confirm_real_vehicles("swarmctl agent", cfg, yes=args.yes, dry_run=args.dry_run):
        return ExitCode.SETUP
    url = url or cfg.broker
    if not url:
        print("swarmctl agent: no broker: pass --broker mqtt://host:port or set broker: in the config",
              file=sys.stderr)
        return ExitCode.SETUP
    try:
        check_ports_free(cfg, only=[args.id], listen_s=0.0)  # its vehicle is already up
    except FlightSetupError as err:
        print(f"swarmctl agent: {err}", file=sys.stderr)
        return ExitCode.SETUP
    run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}-{cfg.swarm}-{args.id}")
    run_dir.mkdir(parents=True, exist_ok=True)

    async def main():
        agent = Agent(cfg, args.id, url, run_dir, dry_run=args.dry_run, wait_for_go=not args.no_go,
                      go_timeout_s=args.go_timeout)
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
    if args.dry_run:
        return ExitCode.OK if result.mode == "checked" else ExitCode.SETUP
    code = agent_exit_code(result, cfg, run_dir)
    if code != ExitCode.OK:
        print(f"swarmctl agent: exit {int(code)}: {code.meaning}", file=sys.stderr)
    return int(code)


def agent_exit_code(result, cfg, run_dir: Path) -> ExitCode:
    """This drone's exit status: it took off when its tick log has rows; it completed when it was
    in ``profile`` for ``profile.duration_s`` (less :data:`swarmctl.report.PROFILE_SLACK_S`)."""
    from swarmctl.flight_log import read_log
    from swarmctl.report import PROFILE_SLACK_S

    path = Path(result.log_path)
    cols = read_log(path) if path.exists() else {}
    t = [ts for ts, m in zip(cols.get("t_s", []), cols.get("mode", []), strict=True) if m == "profile"]
    completed = bool(t) and t[-1] - t[0] >= cfg.profile.duration_s - PROFILE_SLACK_S
    return exit_code([DroneOutcome(took_off=bool(cols.get("t_s")),
                                   landed=result.mode == "landed" and result.landed, completed=completed)])
