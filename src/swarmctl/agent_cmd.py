"""``swarmctl agent --graph FILE --id ID [--id ID ...] --broker URL``: one drone's agent alone, or a few.

This is how an agent runs on a companion computer: it flies its own vehicle and talks to its
peers only through the broker. Several ``--id`` run those drones' agents in this one process (one
event loop, each with its own vehicle link and broker connection, so its own last will): how a
swarm too large for one process is spread over processes and machines (``swarmctl fly
--distributed --agents-per-process N``; one process sustains ~7 agents at 100 Hz on 2 cores,
docs/performance.md). Once its vehicle is healthy it waits, disarmed, in mode
``standby`` for the ground station's ``go`` (:mod:`swarmctl.go`: ``swarmctl go``, or ``swarmctl
fly --distributed``), so every drone of the swarm starts together; ``--no-go`` arms at once.
Ctrl-C (SIGINT) or SIGTERM lands the drones before exiting (in standby: ends without arming).
An agent that raises is reported ``failed`` (``crashed``) and the others fly on. Exit status:
:mod:`swarmctl.outcome`, for these drones.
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
import traceback
from pathlib import Path

from swarmctl.config import load_swarm
from swarmctl.outcome import DroneOutcome, ExitCode, drone_outcome, exit_code


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl agent``."""
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--id", required=True, action="append", dest="ids", metavar="ID",
                        help="which drone of the config to fly; repeat it to fly several from this process")
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port or mqtts://host:port (default: the config's broker); "
                        "'-' reads it from the first line of stdin (keeps a password out of argv)")
    parser.add_argument("--run-dir", default=None, metavar="DIR",
                        help="folder for the drones' logs (default runs/<timestamp>-<swarm>-<ids joined by ->)")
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
    """Fly the ``--id`` drones; the exit status of :mod:`swarmctl.outcome` for them (0: every one
    flew its whole profile and landed)."""
    from swarmctl.agent import Agent
    from swarmctl.bus.schema import CommandAction
    from swarmctl.cli_checks import check_broker_arg, confirm_real_vehicles, unknown_drones
    from swarmctl.fly import FlightSetupError, check_ports_free

    cfg = load_swarm(args.graph)
    ids = args.ids
    if (unknown := unknown_drones(cfg, "--id", ids)) is not None:
        print(f"swarmctl agent: {unknown}", file=sys.stderr)
        return ExitCode.SETUP
    twice = sorted({d for d in ids if ids.count(d) > 1})
    if twice:
        print(f"swarmctl agent: --id {', '.join(twice)} given more than once", file=sys.stderr)
        return ExitCode.SETUP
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
        check_ports_free(cfg, only=ids, listen_s=0.0)  # its vehicle is already up
    except FlightSetupError as err:
        print(f"swarmctl agent: {err}", file=sys.stderr)
        return ExitCode.SETUP
    run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}-{cfg.swarm}-{'-'.join(ids)}")
    run_dir.mkdir(parents=True, exist_ok=True)

    async def main():
        agents = [Agent(cfg, drone_id, url, run_dir, dry_run=args.dry_run, wait_for_go=not args.no_go,
                        go_timeout_s=args.go_timeout) for drone_id in ids]
        loop = asyncio.get_running_loop()

        def stop(name: str) -> None:
            for agent in agents:
                agent.request_stop(CommandAction.LAND, name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop, signal.Signals(sig).name)
        return agents, await asyncio.gather(*(agent.run() for agent in agents), return_exceptions=True)

    agents, results = asyncio.run(main())
    outcomes = []
    for agent, result in zip(agents, results, strict=True):
        if isinstance(result, BaseException):  # the agent logged it and landed (Agent.run); the others flew on
            traceback.print_exception(result, file=sys.stderr)
            st = agent.link.state
            line = {"drone_id": agent.drone.id, "mode": "failed", "reason": f"agent crashed: {result!r}",
                    "landed": st.landed_state == "ON_GROUND" and not st.armed, "ticks": agent.ticks,
                    "log_path": str(agent.flog.path), "crashed": True}
        else:
            line = dataclasses.asdict(result)
        outcomes.append(_outcome(cfg, line))
        if args.json:
            print(json.dumps(line), flush=True)
        else:
            print(f"{line['drone_id']}: {line['mode']} ({line['reason']}); log {line['log_path']}", flush=True)
    if args.dry_run:
        return ExitCode.OK if all(getattr(r, "mode", None) == "checked" for r in results) else ExitCode.SETUP
    code = exit_code(outcomes)
    if code != ExitCode.OK:
        print(f"swarmctl agent: exit {int(code)}: {code.meaning}", file=sys.stderr)
    return int(code)


def _outcome(cfg, result: dict) -> DroneOutcome:
    """One drone's outcome from its result line: it took off when its tick log has rows; it
    completed when it was in ``profile`` for ``profile.duration_s`` (less
    :data:`swarmctl.report.PROFILE_SLACK_S`)."""
    from swarmctl.flight_log import read_log
    from swarmctl.report import PROFILE_SLACK_S

    path = Path(result["log_path"])
    cols = read_log(path) if path.exists() else {}
    t = [ts for ts, m in zip(cols.get("t_s", []), cols.get("mode", []), strict=True) if m == "profile"]
    completed = bool(t) and t[-1] - t[0] >= cfg.profile.duration_s - PROFILE_SLACK_S
    return drone_outcome({**result, "took_off": bool(cols.get("t_s")), "completed": completed})
