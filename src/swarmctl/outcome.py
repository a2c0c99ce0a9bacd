"""How a flight ended, as an exit status (``fly``, ``agent``, ``excite``, ``endurance``).

===  ==============  ===========================================================================
 0   ``OK``          every drone flew what it was asked (the whole profile, the excitation, the
                     endurance run to its end condition) and landed: on the ground and disarmed
 1   ``CRASHED``     swarmctl failed: an agent raised an unexpected exception (a bug: its
                     traceback is in the log; also Python's own status for an uncaught exception);
                     every vehicle that flew is down
 2   ``SETUP``       nothing took off: a config error, a port in use, no broker, a vehicle not
                     found or not healthy, arming refused or not confirmed
 3   ``FAILSAFE``    every vehicle that flew is on the ground and disarmed, but the flight is not
                     complete: a failsafe, a ``land`` command, Ctrl-C or PX4 (a pilot) landed a
                     drone early, or a drone never took off
 4   ``NOT_LANDED``  a vehicle that took off is not known to be on the ground and disarmed: killed,
                     its link lost, its landing timed out, or its agent crashed in flight — go and
                     look at it
===  ==============  ===========================================================================

When several apply the most serious wins: 4, then 1, then 3. Ctrl-C before anything flies exits
130, as any interrupted command.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class ExitCode(enum.IntEnum):
    """Exit status of a flight command (the module's table)."""

    OK = 0
    CRASHED = 1
    SETUP = 2
    FAILSAFE = 3
    NOT_LANDED = 4

    @property
    def meaning(self) -> str:
        """One line for the operator."""
        return _MEANING[self]


_MEANING = {
    ExitCode.OK: "every drone flew what it was asked and landed",
    ExitCode.CRASHED: "an agent crashed (a bug: see its traceback); every vehicle that flew is down",
    ExitCode.SETUP: "nothing took off",
    ExitCode.FAILSAFE: "landed early (failsafe, land command, Ctrl-C or PX4) or a drone never took off; "
                       "every vehicle that flew is down and disarmed",
    ExitCode.NOT_LANDED: "a vehicle that took off is not known to be down and disarmed: go and look at it",
}


@dataclass(frozen=True)
class DroneOutcome:
    """How one drone's flight ended.

    Attributes
    ----------
    took_off : bool
        Its agent armed it and flew (its tick log has rows).
    landed : bool
        It ended in mode ``landed``: on the ground and disarmed after the agent or PX4 landed it.
    completed : bool
        It flew what it was asked to the end.
    crashed : bool
        Its agent raised an unexpected exception (in-process), or its agent process died without
        a result.
    """

    took_off: bool
    landed: bool
    completed: bool
    crashed: bool = False


def exit_code(outcomes: list[DroneOutcome]) -> ExitCode:
    """The exit status of a flight of these drones (the module's table)."""
    if any(o.took_off and not o.landed for o in outcomes):
        return ExitCode.NOT_LANDED
    if any(o.crashed for o in outcomes):
        return ExitCode.CRASHED
    if not any(o.took_off for o in outcomes):
        return ExitCode.SETUP
    if all(o.completed and o.landed for o in outcomes):
        return ExitCode.OK
    return ExitCode.FAILSAFE


def drone_outcome(entry: dict) -> DroneOutcome:
    """From a summary's per-drone entry: ``took_off``, ``mode``, ``landed``, ``completed``, ``crashed``."""
    return DroneOutcome(took_off=bool(entry.get("took_off")),
                        landed=entry.get("mode") == "landed" and bool(entry.get("landed")),
                        completed=bool(entry.get("completed")), crashed=bool(entry.get("crashed")))


def summary_exit_code(summary: dict) -> ExitCode:
    """The exit status of a flight summary (``summary["drones"]`` entries as :func:`drone_outcome`
    reads them; a dry run: 0 when every drone was checked, else 2)."""
    drones = summary.get("drones", {})
    if summary.get("dry_run"):
        return ExitCode.OK if drones and all(e.get("mode") == "checked" for e in drones.values()) \
            else ExitCode.SETUP
    return exit_code([drone_outcome(e) for e in drones.values()])
