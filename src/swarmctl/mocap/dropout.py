"""Mocap dropout detection: a pure state machine on the age of a rigid body's last valid pose.

States: ``ok`` -> ``warning`` (age > ``warn_s``) -> ``lost`` (age > ``land_s``). A warning is
reported once per dropout (entering ``warning``); ``lost`` once; a fresh pose (age <=
``warn_s``) returns to ``ok`` and reports ``recovered`` (from ``lost`` too: whoever acted on
the loss decides what recovery means; the agent keeps landing). An age that jumps straight
past ``land_s`` reports ``warning`` then ``lost`` in one update, so every loss is preceded
by its warning in the logs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

DropoutState = Literal["ok", "warning", "lost"]


@dataclass(frozen=True, slots=True)
class DropoutEvent:
    """A transition of :class:`DropoutMonitor`.

    Attributes
    ----------
    kind : {'warning', 'lost', 'recovered'}
        What happened.
    age_s : float
        Age of the last valid pose when it happened [s].
    dropouts : int
        Dropouts counted so far (including this one).
    """

    kind: Literal["warning", "lost", "recovered"]
    age_s: float
    dropouts: int


class DropoutMonitor:
    """Dropout state of one rigid body.

    Parameters
    ----------
    warn_s : float
        Age above which a dropout is reported [s].
    land_s : float
        Age above which the body is lost [s] (> ``warn_s``).

    Attributes
    ----------
    state : {'ok', 'warning', 'lost'}
    dropouts : int
        Dropouts seen (each counted once, when its warning is raised).
    longest_s : float
        Largest age seen [s].
    """

    def __init__(self, warn_s: float, land_s: float) -> None:
        if not 0.0 < warn_s < land_s:
            raise ValueError(f"expected 0 < warn_s < land_s, got {warn_s}, {land_s}")
        self.warn_s = warn_s
        self.land_s = land_s
        self.state: DropoutState = "ok"
        self.dropouts = 0
        self.longest_s = 0.0

    def update(self, age_s: float) -> tuple[DropoutEvent, ...]:
        """Feed the current age [s] (inf = never seen); returns the transitions, oldest first."""
        self.longest_s = max(self.longest_s, age_s) if age_s == age_s else self.longest_s
        events: list[DropoutEvent] = []
        if age_s <= self.warn_s:
            if self.state != "ok":
                self.state = "ok"
                events.append(DropoutEvent("recovered", age_s, self.dropouts))
            return tuple(events)
        if self.state == "ok":
            self.state = "warning"
            self.dropouts += 1
            events.append(DropoutEvent("warning", age_s, self.dropouts))
        if self.state == "warning" and age_s > self.land_s:
            self.state = "lost"
            events.append(DropoutEvent("lost", age_s, self.dropouts))
        return tuple(events)
