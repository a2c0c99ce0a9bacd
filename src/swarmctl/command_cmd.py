"""``swarmctl command hold|resume|land|abort|kill|attach [--drone ID] --graph FILE``: a ground command from a script.

The same signed command as the monitor's keys (the ground station's key; the agents drop an
unsigned or forged one), for every drone of the swarm or for ``--drone`` alone, then the drones'
retained statuses watched for ``--wait`` seconds until each shows the command took effect: hold ->
``hold``; resume -> out of ``hold``; land and abort -> ``land``/``landed``; kill ->
``kill``/``killed``; attach -> its states name the new in-neighbour. A drone that has already
ended (landed, failed, ...) has nothing to obey and counts as done. Removing a drone from a flight
is ``land --drone ID``: it lands, and its followers re-attach to another drone that reaches the
leader (``network``, docs/architecture.md). ``attach --drone f2 --to leader`` changes an edge:
f2 follows the leader from now on (one of its candidates, valid now; else it refuses, and says
why in its events log), and goes back to the others only if the leader is lost.

Exit status: 0 every target showed the effect, 2 not (unreachable broker, no status, a drone that
did not obey within ``--wait``), with each drone's last mode printed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time

from swarmctl.bus.schema import CommandAction
from swarmctl.modes import ENDED_MODES

#: The modes that show each action took effect (resume: anything but ``hold``).
EFFECT = {CommandAction.HOLD: {"hold"}, CommandAction.LAND: {"land", "landed"},
          CommandAction.ABORT: {"land", "landed"}, CommandAction.KILL: {"kill", "killed"}}

ACTIONS = ("hold", "resume", "land", "abort", "kill", "attach")


def obeyed(action: CommandAction, mode: str, follows: str | None = None, neighbour: str | None = None) -> bool:
    """Does a drone in ``mode`` (following ``follows``: the in-neighbour its last state names)
    show that ``action`` took effect (or has it nothing left to obey)? ``neighbour``: an
    attach's."""
    if mode in ENDED_MODES:
        return True
    if action is CommandAction.ATTACH:
        return follows is not None and follows == neighbour
    return mode not in ("hold", "-", "offline") if action is CommandAction.RESUME else mode in EFFECT[action]


def follows(bus, drone: str) -> str | None:
    """The in-neighbour ``drone``'s last state names (its path's next-to-last), else None."""
    latest = bus.latest(drone)
    path = latest[0].path if latest else None
    return path[-2] if path and len(path) > 1 else None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl command``."""
    parser.add_argument("action", choices=ACTIONS, help="what the drones do: hold (stop, hold the altitude), resume "
                        "(end a commanded hold), land, abort (land now), kill (motors off: the drone falls), attach "
                        "(--drone follows --to from now on)")
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--drone", default=None, metavar="ID", help="this drone only (default: every drone)")
    parser.add_argument("--to", default=None, metavar="ID", help="attach: the drone's new in-neighbour")
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port or mqtts://host:port (default: the config's broker)")
    parser.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="how long to watch the statuses for the effect [s] (default 5)")
    parser.add_argument("--yes", action="store_true", help="kill on backend hardware: without asking")


def run(args: argparse.Namespace) -> int:
    """Send the command, watch for its effect; 0 when every target obeyed, 2 otherwise."""
    from swarmctl.cli_checks import check_broker_arg, unknown_drones
    from swarmctl.config import load_swarm
    from swarmctl.go import command, modes_of
    from swarmctl.security.join import member_bus
    from swarmctl.security.store import GROUND

    cfg = load_swarm(args.graph)
    check_broker_arg(args.broker)
    ids = [d.id for d in cfg.drones]
    if (args.action == "attach") != (args.to is not None) or (args.action == "attach" and args.drone is None):
        print("swarmctl command: attach needs --drone ID and --to ID (and only attach takes --to)", file=sys.stderr)
        return 2
    for flag, drone in (("--drone", args.drone), ("--to", args.to)):
        if (unknown := unknown_drones(cfg, flag, [drone])) is not None:
            print(f"swarmctl command: {unknown}", file=sys.stderr)
            return 2
    if not args.wait >= 0.0:
        print(f"swarmctl command: --wait must be >= 0 s, got {args.wait:g}", file=sys.stderr)
        return 2
    url = args.broker or cfg.broker
    if not url:
        print("swarmctl command: no broker: pass --broker mqtt://host:port or set broker: in the config",
              file=sys.stderr)
        return 2
    action = CommandAction(args.action)
    if action is CommandAction.KILL and cfg.backend == "hardware" and not args.yes and not _confirm_kill(args.drone):
        return 2
    targets = [args.drone] if args.drone else ids

    async def main() -> tuple[str | None, dict]:
        bus = member_bus(cfg, url, "command", ids, member=GROUND, role="ground")
        await bus.start()
        try:
            if not await bus.wait_connected(cfg.failsafe.connect_timeout_s):
                return f"broker {bus.address} not reachable", {}
            command(bus, action, args.drone, args.to)
            print(f"swarmctl command: {action.value} sent to {args.drone or 'every drone'}", file=sys.stderr)
            deadline = time.monotonic() + args.wait
            while True:
                modes = modes_of(bus, targets)
                heads = {d: follows(bus, d) for d in targets}
                shown = {d: m + (f", following {heads[d] or '-'}" if action is CommandAction.ATTACH else "")
                         for d, m in modes.items()}
                if all(obeyed(action, m, heads[d], args.to) for d, m in modes.items()):
                    return None, shown
                if time.monotonic() > deadline:
                    why = f"not every drone obeyed within {args.wait:g} s"
                    return why + (" (a refusal says why in the drone's events log)" if args.to else ""), shown
                await asyncio.sleep(0.1)
        finally:
            await bus.close()  # waits until the broker routed the command

    why, modes = asyncio.run(main())
    shown = ", ".join(f"{d} {m}" for d, m in modes.items())
    if why is None:
        print(f"swarmctl command: {action.value}: done ({shown})")
        return 0
    print(f"swarmctl command: {action.value}: {why}" + (f" ({shown})" if shown else ""), file=sys.stderr)
    return 2


def _confirm_kill(drone: str | None) -> bool:
    """``backend: hardware``: a kill stops the motors in the air, so ``kill`` must be typed first."""
    what = drone or "EVERY drone"
    if not sys.stdin.isatty():
        print(f"swarmctl command kill: real vehicles: pass --yes to stop the motors of {what} (they fall)",
              file=sys.stderr)
        return False
    print(f"swarmctl command: about to STOP THE MOTORS of {what}, in the air: they fall. Type 'kill' to send: ",
          end="", file=sys.stderr, flush=True)
    if sys.stdin.readline().strip().lower() != "kill":
        print("swarmctl command: not confirmed: nothing sent", file=sys.stderr)
        return False
    return True
