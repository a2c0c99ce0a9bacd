"""The agent's modes: one state machine for every drone (docs/architecture.md, "Lifecycle").

A mode is a :class:`AgentMode`, a string enum: its value is what the event log, the tick log's
``mode`` column and the bus's ``mode`` field carry, so a mode received as a plain string compares
equal to the member (``"profile" == AgentMode.PROFILE``).
"""

from __future__ import annotations

import enum

__all__ = ["ENDED_MODES", "FLYING_MODES", "TRANSITIONS", "AgentMode", "Event", "ModeMachine", "TransitionError",
           "transition_rows"]


class AgentMode(enum.StrEnum):
    """What an agent is doing (in lifecycle order).

    * ``init`` -- constructed, nothing started;
    * ``connect``, ``preflight`` -- finding the vehicle, waiting for its health, checking its
      PX4 parameters;
    * ``checked`` -- a dry run ended there (nothing armed);
    * ``standby`` -- healthy and disarmed, waiting for the common start (``go``);
    * ``arm``, ``climb``, ``ready`` -- offboard, armed, climbing to and holding the start altitude;
    * ``profile`` -- the leader flies the reference, a follower its DMRAC law;
    * ``excite`` -- the identification flight (altitude hold plus the excitation);
    * ``hold`` -- holds the altitude where it began (a stale in-neighbour, a hold command);
    * ``land`` -- PX4 lands the vehicle; ``landed`` -- on the ground and disarmed;
    * ``released`` -- PX4 or the pilot took the vehicle out of offboard: the agent commands nothing;
    * ``kill`` -- motors cut on a kill command; ``killed`` -- the end after it;
    * ``failed`` -- could not start, or the vehicle is not known to be down.
    """

    INIT = "init"
    CONNECT = "connect"
    PREFLIGHT = "preflight"
    CHECKED = "checked"
    STANDBY = "standby"
    ARM = "arm"
    CLIMB = "climb"
    READY = "ready"
    PROFILE = "profile"
    EXCITE = "excite"
    HOLD = "hold"
    LAND = "land"
    LANDED = "landed"
    RELEASED = "released"
    KILL = "kill"
    KILLED = "killed"
    FAILED = "failed"


#: Modes in which the agent sends offboard setpoints.
FLYING_MODES = frozenset({AgentMode.CLIMB, AgentMode.READY, AgentMode.PROFILE, AgentMode.EXCITE, AgentMode.HOLD})

#: Modes an agent does not leave: it is done.
ENDED_MODES = frozenset({AgentMode.FAILED, AgentMode.CHECKED, AgentMode.LANDED, AgentMode.KILLED})


class Event(enum.StrEnum):
    """What moves an agent from one mode to another (the columns of :data:`TRANSITIONS`).

    The shell's events (its I/O: connecting, arming, PX4's landing) and the core's (the tick's
    decisions) are in one table, so that every mode change of every backend is checked against it.
    """

    START = "start"  #: the agent starts looking for its vehicle
    CONNECTED = "connected"  #: vehicle and broker found
    DRY_RUN_DONE = "dry_run_done"  #: a dry run's checks passed: nothing armed
    HEALTHY = "healthy"  #: fit to fly: wait for the common start
    ARMING = "arming"  #: offboard started, arming (at once, or after the go)
    ARMED = "armed"  #: armed in offboard: the climb starts
    SETTLED = "settled"  #: 1 s within 0.15 m and 0.15 m/s of the start altitude
    START_PROFILE = "start_profile"  #: the role's start rule (followers ready, in-neighbour in profile, alone)
    START_EXCITATION = "start_excitation"  #: the identification flight's excitation starts
    DONE = "done"  #: the profile's, the excitation's or the endurance flight's end
    FAILSAFE = "failsafe"  #: a rule of :mod:`swarmctl.failsafe` or of the role: land now
    NEIGHBOUR_STALE = "neighbour_stale"  #: the in-neighbour's state too old, or its last will
    NEIGHBOUR_FRESH = "neighbour_fresh"  #: fresh in-neighbour states again after a stale hold
    REATTACHED = "reattached"  #: a lost in-neighbour replaced by another that reaches the leader
    TAKE_LEAD = "take_lead"  #: the leader lost: its successor flies the profile from where it was
    HOLD_COMMAND = "hold_command"  #: the ground station's hold
    RESUME_COMMAND = "resume_command"  #: the ground station's resume of a commanded hold
    LAND_COMMAND = "land_command"  #: the ground station's land / abort, Ctrl-C
    KILL_COMMAND = "kill_command"  #: the ground station's kill
    RELEASED = "released"  #: PX4 or a pilot has the vehicle (left offboard, left its landing, refused to land)
    TOUCHDOWN = "touchdown"  #: on the ground and disarmed
    MOTORS_CUT = "motors_cut"  #: the kill was sent (confirmed or not: the reason says)
    ERROR = "error"  #: could not start, a link error, the agent's own bug, a landing that timed out
    STOPPING = "stopping"  #: the agent stops while its vehicle may still fly: land it


_M = AgentMode
_PRE_FLIGHT = (_M.CONNECT, _M.PREFLIGHT, _M.STANDBY, _M.ARM)
_AIRBORNE = tuple(sorted(FLYING_MODES))


def _table() -> dict[tuple[AgentMode, Event], frozenset[AgentMode]]:
    t: dict[tuple[AgentMode, Event], set[AgentMode]] = {}

    def add(froms, event: Event, *tos: AgentMode) -> None:
        for f in (froms if isinstance(froms, tuple) else (froms,)):
            t.setdefault((f, event), set()).update(tos)

    add(_M.INIT, Event.START, _M.CONNECT)
    add(_M.CONNECT, Event.CONNECTED, _M.PREFLIGHT)
    add(_M.PREFLIGHT, Event.DRY_RUN_DONE, _M.CHECKED)
    add(_M.PREFLIGHT, Event.HEALTHY, _M.STANDBY)
    add((_M.PREFLIGHT, _M.STANDBY), Event.ARMING, _M.ARM)
    add(_M.ARM, Event.ARMED, _M.CLIMB)
    add(_M.CLIMB, Event.SETTLED, _M.READY)
    add(_M.READY, Event.START_PROFILE, _M.PROFILE)
    add(_M.READY, Event.START_EXCITATION, _M.EXCITE)
    add((_M.PROFILE, _M.EXCITE), Event.DONE, _M.LAND)
    add(_AIRBORNE, Event.FAILSAFE, _M.LAND)
    add(_M.PROFILE, Event.NEIGHBOUR_STALE, _M.HOLD)
    add(_M.HOLD, Event.NEIGHBOUR_FRESH, _M.PROFILE)
    add((_M.PROFILE, _M.HOLD), Event.REATTACHED, _M.PROFILE)
    add(_M.READY, Event.REATTACHED, _M.READY)
    add((_M.PROFILE, _M.HOLD), Event.TAKE_LEAD, _M.PROFILE)
    add(_AIRBORNE, Event.HOLD_COMMAND, _M.HOLD)
    add(_M.HOLD, Event.RESUME_COMMAND, _M.CLIMB, _M.PROFILE, _M.EXCITE)  # the mode the hold interrupted
    add(_AIRBORNE, Event.LAND_COMMAND, _M.LAND)
    add((*_AIRBORNE, _M.LAND, _M.RELEASED), Event.KILL_COMMAND, _M.KILL)
    add((*_AIRBORNE, _M.LAND), Event.RELEASED, _M.RELEASED)
    add((_M.LAND, _M.RELEASED), Event.TOUCHDOWN, _M.LANDED)
    add(_M.KILL, Event.MOTORS_CUT, _M.KILLED)
    add((_M.INIT, *_PRE_FLIGHT, *_AIRBORNE, _M.LAND, _M.RELEASED), Event.ERROR, _M.FAILED)
    add((*_PRE_FLIGHT, *_AIRBORNE, _M.FAILED), Event.STOPPING, _M.LAND)
    return {k: frozenset(v) for k, v in t.items()}


#: The lifecycle: ``(mode, event) -> the modes it may lead to`` (one, but for a resume, which returns
#: to the mode the hold interrupted). :class:`ModeMachine` refuses any other change; docs/architecture.md
#: prints this table (:func:`transition_rows`, checked by a test).
TRANSITIONS: dict[tuple[AgentMode, Event], frozenset[AgentMode]] = _table()


class TransitionError(RuntimeError):
    """A mode change the lifecycle does not have: a bug in the agent, never a flight condition."""


class ModeMachine:
    """An agent's mode, changed only along :data:`TRANSITIONS`.

    Parameters
    ----------
    clock : callable
        Monotonic clock [s] that stamps each change (``since_s``).
    on_change : callable, optional
        ``on_change(old, new, event, reason)`` after every change (the shell logs it and tells the bus).

    Attributes
    ----------
    mode : AgentMode
    reason : str
        Why it is in ``mode``.
    since_s : float
        When ``mode`` began [s, ``clock``].
    """

    __slots__ = ("_clock", "mode", "on_change", "reason", "since_s")

    def __init__(self, clock, on_change=None) -> None:
        self._clock = clock
        self.on_change = on_change
        self.mode = AgentMode.INIT
        self.reason = ""
        self.since_s = clock()

    def fire(self, event: Event, reason: str, to: AgentMode | None = None) -> AgentMode:
        """Take the transition of ``event`` from the current mode (``to`` picks among several).

        Returns
        -------
        AgentMode
            The new mode.

        Raises
        ------
        TransitionError
            ``(mode, event)`` is not in :data:`TRANSITIONS`, or ``to`` is not one of its targets.
        """
        targets = TRANSITIONS.get((self.mode, event))
        if targets is None:
            raise TransitionError(f"no transition from {self.mode} on {event} ({reason})")
        if to is None:
            if len(targets) != 1:
                raise TransitionError(f"{self.mode} on {event} leads to one of {sorted(targets)}: name it")
            (to,) = targets
        elif to not in targets:
            raise TransitionError(f"{self.mode} on {event} cannot lead to {to} ({reason})")
        if to == self.mode:  # e.g. a hold command while holding: nothing changes, nothing is logged
            return to
        old = self.mode
        self.mode, self.reason, self.since_s = to, reason, self._clock()
        if self.on_change is not None:
            self.on_change(old, to, event, reason)
        return to

    def can(self, event: Event) -> bool:
        """Whether ``event`` has a transition from the current mode."""
        return (self.mode, event) in TRANSITIONS


def transition_rows() -> list[tuple[str, str, str]]:
    """:data:`TRANSITIONS` as ``(from modes, event, to modes)`` rows, one per event and target set,
    in lifecycle order: what docs/architecture.md prints."""
    order = list(AgentMode)
    grouped: dict[tuple[Event, frozenset[AgentMode]], list[AgentMode]] = {}
    for (frm, event), tos in TRANSITIONS.items():
        grouped.setdefault((event, tos), []).append(frm)
    rows = []
    for event in Event:
        for (ev, tos), froms in grouped.items():
            if ev is event:
                rows.append((", ".join(sorted(froms, key=order.index)), str(event),
                             " or ".join(sorted(tos, key=order.index))))
    return rows
