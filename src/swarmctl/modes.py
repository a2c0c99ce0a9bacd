"""The agent's modes: one state machine for every drone (docs/architecture.md, "Lifecycle").

A mode is a :class:`AgentMode`, a string enum: its value is what the event log, the tick log's
``mode`` column and the bus's ``mode`` field carry, so a mode received as a plain string compares
equal to the member (``"profile" == AgentMode.PROFILE``).
"""

from __future__ import annotations

import enum

__all__ = ["ENDED_MODES", "FLYING_MODES", "AgentMode"]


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
    * ``hold`` -- v_z = 0 (a stale in-neighbour, a hold command);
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
