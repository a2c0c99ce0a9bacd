"""What every flying command checks before anything starts: the ``--broker`` argument, and the
operator's confirmation before real vehicles arm. Shared by ``fly``, ``go``, ``agent`` and ``excite``.
"""

from __future__ import annotations

import logging
import sys

from swarmctl.bus.peer_bus import parse_broker_url, redact_url
from swarmctl.config import ConfigError, SwarmConfig

__all__ = ["check_broker_arg", "confirm_real_vehicles"]

log = logging.getLogger(__name__)


def confirm_real_vehicles(name: str, cfg: SwarmConfig, yes: bool, dry_run: bool) -> bool:
    """Real vehicles (``backend: hardware``) never arm without an explicit confirmation: ``--yes``,
    or ``yes`` typed at the prompt of an interactive terminal. True when the flight may go on."""
    if cfg.backend != "hardware" or dry_run or yes:
        return True
    drones = ", ".join(f"{d.id} ({d.url}, sysid {d.system_id})" for d in cfg.drones)
    if not sys.stdin.isatty():
        print(f"{name}: {cfg.path} flies real vehicles ({drones}): pass --yes to arm them, or --dry-run to only "
              "check them", file=sys.stderr)
        return False
    print(f"{name}: about to ARM {len(cfg.drones)} real vehicle(s): {drones}.\n"
          "Clear the flight area, a safety pilot ready. Type 'yes' to arm: ", end="", file=sys.stderr, flush=True)
    answer = sys.stdin.readline().strip().lower()
    if answer != "yes":
        print(f"{name}: not confirmed: nothing armed", file=sys.stderr)
        return False
    return True


def check_broker_arg(url: str | None, *, from_argv: bool = True) -> None:
    """A ``--broker`` argument must parse; one given in argv with a password gets a warning (argv is
    world-readable).

    Raises
    ------
    ConfigError
        The URL is not ``mqtt://host:port`` / ``mqtts://host:port``.
    """
    if url is None:
        return
    try:
        address = parse_broker_url(url)
    except ValueError as err:
        raise ConfigError([("--broker", f"expected mqtt://host:port or mqtts://host:port, got {redact_url(url)!r} "
                                        f"({str(err).rpartition(': ')[2]})")], path="command line") from None
    if address.password is not None and from_argv:
        log.warning("a password in --broker is visible to every user of this machine (ps); use security.secrets")


def unknown_drones(cfg: SwarmConfig, flag: str, ids: list[str | None]) -> str | None:
    """``flag ID: no such drone in FILE; known: ...`` when one of ``ids`` (None: not given) is not a
    drone of ``cfg``, else None."""
    known = [d.id for d in cfg.drones]
    unknown = [i for i in ids if i is not None and i not in known]
    if not unknown:
        return None
    return f"{flag} {', '.join(unknown)}: no such drone in {cfg.path}; known: {', '.join(known)}"
