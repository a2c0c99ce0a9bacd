"""Which swarms fly on a broker: the model behind ``swarmctl monitor`` without ``--swarm``.

A :class:`SwarmDirectory` is fed every message of a :class:`~swarmctl.bus.tap.BusTap` on
``swarm/+/+/state`` and ``swarm/+/+/status`` (retained statuses make every swarm that ever
connected appear at once) and lists the swarms as :class:`SwarmEntry` values: the drones heard,
how many are live (a state within :attr:`SwarmDirectory.live_s`) and online, and whether this
machine has the swarm's keys to verify them. Each message goes through a
:class:`~swarmctl.bus.readable.BusReader`; without keys the names and counts come from topics and
unverified payloads, and the entry says so (anyone on an open broker can publish a topic name).
Ground stations (role ``ground``) are not drones. No I/O here.
"""

from __future__ import annotations

import dataclasses
import math

from swarmctl.bus.readable import BusReader
from swarmctl.bus.tap import TapMessage

__all__ = ["SwarmDirectory", "SwarmEntry"]


@dataclasses.dataclass(frozen=True)
class SwarmEntry:
    """One swarm seen on the broker.

    Attributes
    ----------
    swarm : str
        Swarm id.
    drones : tuple of str
        Drones heard on its topics (sorted; ground stations excluded; a swarm of ground stations
        only is not listed). Topics that only carried forged payloads count only when nothing
        else verifies (so the operator sees a swarm whose keys are not these).
    live : int
        Drones whose state arrived within the directory's ``live_s``.
    online : int
        Drones whose latest status says online.
    keys : bool
        This machine has keys for the swarm (its ground station can join).
    verified : str
        ``"yes"`` (keys, and its messages verify), ``"forged"`` (keys, and nothing verifies:
        another swarm's key, or an impostor) or ``"no keys"`` (names and counts unverified).
    age_s : float or None
        Time since the newest message of the swarm [s].
    """

    swarm: str
    drones: tuple[str, ...]
    live: int
    online: int
    keys: bool
    verified: str
    age_s: float | None


class _Seen:
    """What one swarm sent (mutable, internal)."""

    __slots__ = ("forged", "forged_names", "ground", "last_s", "ok", "online", "state_s")

    def __init__(self) -> None:
        self.state_s: dict[str, float] = {}  # drone -> monotonic time of its latest state
        self.online: dict[str, bool] = {}  # drone -> online flag of its latest status
        self.ground: set[str] = set()
        self.forged_names: set[str] = set()  # topic names that only carried forged payloads
        self.ok = 0
        self.forged = 0
        self.last_s = -math.inf


class SwarmDirectory:
    """The swarms on a broker, from the messages of a tap (see the module docstring).

    Parameters
    ----------
    reader : BusReader
        Decodes and verifies each message (its ``keys_for`` says which swarms have keys here).
    live_s : float
        A drone with a state within this is live [s].
    """

    def __init__(self, reader: BusReader, live_s: float = 2.0) -> None:
        self.reader = reader
        self.live_s = live_s
        self._swarms: dict[str, _Seen] = {}

    def ingest(self, m: TapMessage) -> None:
        """Take one message (any topic; non-swarm topics are ignored)."""
        r = self.reader.read(m)
        if r.swarm is None or r.drone is None:
            return
        seen = self._swarms.setdefault(r.swarm, _Seen())
        seen.last_s = max(seen.last_s, m.recv_mono_s)
        if r.auth == "forged":
            seen.forged += 1
            seen.forged_names.add(r.drone)
            return
        seen.ok += r.auth == "ok"
        if r.kind == "state":
            seen.state_s[r.drone] = m.recv_mono_s
        elif r.msg is not None:  # a status
            if r.msg["role"] == "ground":
                seen.ground.add(r.drone)
            else:
                seen.online[r.drone] = r.msg["online"]

    def entries(self, now_s: float) -> tuple[SwarmEntry, ...]:
        """Every swarm heard, by id, at ``now_s`` [s, the tap's monotonic clock]."""
        out = []
        for swarm in sorted(self._swarms):
            seen = self._swarms[swarm]
            drones = (set(seen.state_s) | set(seen.online) or seen.forged_names) - seen.ground
            keys = self.reader.keys(swarm) is not None
            if not drones:  # only ground stations (e.g. a monitor's retained offline status)
                continue
            verified = ("yes" if seen.ok else "forged") if keys else "no keys"
            out.append(SwarmEntry(
                swarm=swarm, drones=tuple(sorted(drones)),
                live=sum(1 for d in drones if now_s - seen.state_s.get(d, -math.inf) <= self.live_s),
                online=sum(1 for d in drones if seen.online.get(d)), keys=keys, verified=verified,
                age_s=now_s - seen.last_s if math.isfinite(seen.last_s) else None))
        return tuple(out)
