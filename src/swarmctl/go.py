"""The common start of distributed agents: the ground station's ``go``.

Agents started with ``wait_for_go`` (``swarmctl agent``, every agent of ``swarmctl fly
--distributed``) connect, check their vehicle and wait in mode ``standby``, healthy and disarmed.
The ground station watches their retained statuses; once **every** drone of the swarm is in
``standby`` it publishes ``go`` on ``swarm/<swarm>/cmd``, signed with the ground station's key
(the agents drop an unsigned or forged one), and repeats it every second until no drone is left in
standby (a go is not retained, and a standby agent ignores repeats: it has gone). If a drone fails
before that — its status ends in ``failed``, or goes offline after it was heard online in this
wait, or its process exits — or the wait runs out, the ground station sends ``land`` instead:
every agent still in standby ends without arming. Nothing takes off unless everything can.

``swarmctl go --graph FILE --broker URL`` is that ground station for agents on companion
computers; ``swarmctl fly --distributed`` does the same by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import random
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg
from swarmctl.modes import ENDED_MODES  # an agent in one of them never reaches standby any more

#: How often the go is repeated while a drone is still in standby [s].
REPEAT_S = 1.0

#: A status older than this when the ground station starts waiting is from an earlier flight [s]
#: (an agent in standby republishes its status every second).
FRESH_S = 3.0


@dataclass(frozen=True)
class GoResult:
    """What the ground station did.

    Attributes
    ----------
    sent : bool
        ``go`` was sent (every drone was in standby).
    reason : str
        Why not, or "every drone in standby".
    modes : dict of str to str
        Each drone's mode when it decided.
    """

    sent: bool
    reason: str
    modes: dict


def modes_of(bus, drones: list[str], since_s: float = 0.0) -> dict[str, str]:
    """Each drone's mode from its retained status: ``offline`` after its last will, ``-`` when
    unheard or when the status was published before ``since_s`` (wall clock [s]: a retained
    status left on the broker by an earlier flight says nothing about this one; an agent in
    standby republishes its status every second)."""
    out = {}
    for d in drones:
        s = bus.status_of(d)
        out[d] = "-" if s is None or s.t_s < since_s else (s.mode if s.online else "offline")
    return out


def command(bus, action: CommandAction, target: str | None = None, neighbour: str | None = None) -> CommandMsg:
    """Publish ``action`` for every drone, or for ``target`` alone (signed by the bus's
    ground-station key); ``neighbour``: an attach's new in-neighbour."""
    cmd = CommandMsg(SCHEMA_VERSION, bus.drone, action, time.time(), random.getrandbits(63), target, neighbour)
    bus.publish_command(cmd)
    return cmd


async def go_when_ready(bus, drones: list[str], timeout_s: float, gone: Callable[[], str | None] = lambda: None,
                        progress: Callable[[dict], None] | None = None,
                        confirm: Callable[[], Awaitable[bool]] | None = None, target: str | None = None) -> GoResult:
    """Send ``go`` once every drone is in standby, else ``land`` (the module's rules).

    Parameters
    ----------
    bus : PeerBus
        Connected as the ground station (it holds the ground key), watching ``drones``.
    drones : list of str
        Every drone of the swarm.
    timeout_s : float
        Longest wait for all to be in standby [s].
    gone : callable
        Returns why a drone can no longer start (e.g. its process exited), else None.
    progress : callable, optional
        Called with the modes about every 0.1 s while waiting.
    confirm : coroutine function, optional
        Asked once every drone is in standby; False sends ``land`` instead of the go.
    target : str, optional
        The one drone (of ``drones``) the go or land is for: a late drone joining a flight in
        progress, whose land must not reach the drones already flying. None: every drone.
    """
    deadline = time.monotonic() + timeout_s
    since_s = time.time() - FRESH_S
    seen = set()  # drones heard online in this wait: only their going offline ends it
    while True:
        modes = modes_of(bus, drones, since_s)
        if all(m == "standby" for m in modes.values()):
            break
        seen.update(d for d, m in modes.items() if m not in ("-", "offline"))
        # an offline status of a drone not yet heard is an earlier flight's (an agent that closed
        # within FRESH_S of this wait, e.g. flights back to back): the timeout covers one that never comes
        ended = [f"{d} is {m}" for d, m in modes.items() if m in ENDED_MODES or (m == "offline" and d in seen)]
        why = "; ".join(ended) or gone() or (f"not every drone in standby after {timeout_s:g} s"
                                             if time.monotonic() > deadline else None)
        if why:
            command(bus, CommandAction.LAND, target)
            return GoResult(False, why, modes)
        if progress:
            progress(modes)
        await asyncio.sleep(0.1)
    if confirm is not None and not await confirm():
        command(bus, CommandAction.LAND, target)
        return GoResult(False, "not confirmed", modes)
    while "standby" in modes.values():
        command(bus, CommandAction.GO, target)
        repeat_at = time.monotonic() + REPEAT_S
        while time.monotonic() < repeat_at and "standby" in modes.values():
            await asyncio.sleep(0.1)
            modes = modes_of(bus, drones, since_s)
    return GoResult(True, "every drone in standby", modes)


# ---------------------------------------------------------------------------------- the command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl go``."""
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port or mqtts://host:port (default: the config's broker)")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S",
                        help="longest wait for every drone to be in standby [s] (default 300)")
    parser.add_argument("--drone", default=None, metavar="ID",
                        help="the go for this drone alone: a late drone (network.late) joining the flight in progress "
                        "(default: every drone but the late ones)")
    parser.add_argument("--yes", action="store_true", help="backend hardware: send the go without asking")


def run(args: argparse.Namespace) -> int:
    """Wait for every agent in standby, then send the go; 0 when sent, 2 otherwise (land sent)."""
    from swarmctl.cli_checks import check_broker_arg, unknown_drones
    from swarmctl.config import load_swarm
    from swarmctl.security.join import member_bus
    from swarmctl.security.store import GROUND

    cfg = load_swarm(args.graph)
    check_broker_arg(args.broker)
    url = args.broker or cfg.broker
    if not url:
        print("swarmctl go: no broker: pass --broker mqtt://host:port or set broker: in the config", file=sys.stderr)
        return 2
    if (unknown := unknown_drones(cfg, "--drone", [args.drone])) is not None:
        print(f"swarmctl go: {unknown}", file=sys.stderr)
        return 2
    drones = [args.drone] if args.drone else cfg.starters

    def show(modes: dict) -> None:
        print("\rswarmctl go: waiting for standby: " + ", ".join(f"{d} {m}" for d, m in modes.items()),
              end="   ", file=sys.stderr, flush=True)

    reached = [False]

    async def main() -> GoResult:
        bus = member_bus(cfg, url, "go", drones, member=GROUND, role="ground")
        await bus.start()
        try:
            wait_s = min(args.timeout, cfg.failsafe.connect_timeout_s)  # --timeout bounds the whole wait
            if not await bus.wait_connected(wait_s):
                return GoResult(False, f"broker {bus.address} not reachable within {wait_s:g} s", {})
            reached[0] = True
            ask = None if args.yes or cfg.backend != "hardware" else _confirmation(cfg)
            return await go_when_ready(bus, drones, args.timeout, progress=show, confirm=ask, target=args.drone)
        finally:
            await bus.close()  # sends the last command first, and waits until the broker routed it

    result = asyncio.run(main())
    print(file=sys.stderr)
    if result.sent:
        print(f"swarmctl go: go sent ({', '.join(f'{d} {m}' for d, m in result.modes.items())})")
        return 0
    told = "land sent, nothing armed" if reached[0] else "nothing sent: an agent waiting in standby arms only on a go"
    print(f"swarmctl go: no go: {result.reason}; {told}", file=sys.stderr)
    return 2


def _confirmation(cfg):
    """``backend: hardware``: the go arms real vehicles, so ``yes`` must be typed first."""
    from swarmctl.cli_checks import confirm_real_vehicles

    async def ask() -> bool:
        print(file=sys.stderr)
        return await asyncio.to_thread(confirm_real_vehicles, "swarmctl go", cfg, False, False)

    return ask
