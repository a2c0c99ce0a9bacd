"""The monitor's model: what a ground station knows about a swarm, built from bus messages only.

:class:`SwarmView` ingests :class:`~swarmctl.bus.schema.StateMsg` and
:class:`~swarmctl.bus.schema.StatusMsg` values together with the monitor's own clock reading at
reception, and produces immutable :class:`Snapshot` values: one :class:`DroneRow` per drone, the
communication graph and the :class:`MonitorWarning` list. It does no I/O, has no asyncio and no
UI, so it is tested with plain function calls (``tests/test_monitor.py``); the textual App and
``swarmctl monitor --once --json`` both render its snapshots.

Clocks. Every ``now_s`` argument is a reading of one monotonic receiver clock [s] (the App and
the CLI pass ``time.monotonic()``). Link ages are computed on that clock only, so the
senders' clock offsets never matter; ``t_s`` stamps inside the messages are not used for ages.

Graph. With a config the edges are known up front (``edges_source == "graph"``). Without one
they are *inferred*: a follower publishes ``sync_err = v_z(own) - v_z(in-neighbour)`` computed
from the neighbour's latest message, so ``v_z - sync_err`` of a follower equals (to rounding)
the ``v_z`` of one recent message of its in-neighbour and of nobody else. Each exact match is a
vote (ambiguous matches, e.g. every drone at rest, do not count); a drone's in-neighbour
is the candidate with the most votes once it has :attr:`MonitorLimits.infer_min_votes` of them
(``edges_source == "inferred"``).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any

from swarmctl.bus.schema import StateMsg, StatusMsg

__all__ = [
    "DONE_MODES",
    "FAILSAFE_MODES",
    "DroneRow",
    "DropCounts",
    "MonitorLimits",
    "MonitorWarning",
    "Snapshot",
    "SwarmView",
]

#: Agent modes after which a drone is expected to go quiet (no stale / offline warning).
DONE_MODES: frozenset[str] = frozenset({"landed", "killed", "failed"})
#: Agent modes that mean a failsafe, an operator command or the end of the flight is under way.
FAILSAFE_MODES: frozenset[str] = frozenset({"hold", "land", "kill", "killed", "failed"})

#: Role a monitor's own PeerBus announces; such senders are ground stations, not drones.
GROUND_ROLE = "ground"


@dataclasses.dataclass(frozen=True)
class MonitorLimits:
    """Thresholds of the monitor's warnings and sizes of its buffers.

    Attributes
    ----------
    stale_s : float
        A drone that is not done and whose latest message is older than this is *stale* [s].
        Agents publish at the loop rate (50 Hz by default), so 1 s is ~50 missed messages.
    low_battery_pct : float
        Warn when the reported remaining charge is below this [%].
    low_battery_v : float or None
        Warn when the reported voltage is below this [V]; ``None`` disables the voltage check
        (the cell count is not on the bus).
    history_period_s : float
        The v_z plot keeps at most one sample per this interval [s].
    history_len : int
        Samples kept per drone for the v_z plot [-] (``history_len * history_period_s`` seconds).
    infer_window : int
        Recent messages per drone searched for a match when inferring edges [-].
    infer_min_votes : int
        Exact matches needed before an inferred edge is reported [-].
    infer_tolerance_mps : float
        Largest |v_z(candidate) - (v_z - sync_err)| counted as a match [m/s] (float rounding).
    loss_window_s : float
        Window of the recent bus-loss figure :attr:`DroneRow.loss_recent_pct` [s].
    loss_warn_pct : float
        Warn when the recent loss of a drone's states is above this [%].
    """

    stale_s: float = 1.0
    low_battery_pct: float = 20.0
    low_battery_v: float | None = None
    history_period_s: float = 0.1
    history_len: int = 150
    infer_window: int = 8
    infer_min_votes: int = 5
    infer_tolerance_mps: float = 1e-9
    loss_window_s: float = 5.0
    loss_warn_pct: float = 5.0


@dataclasses.dataclass(frozen=True)
class DropCounts:
    """Payloads this ground station dropped on one drone's topics, by reason (``PeerBus.drops_of``).

    A forged message is counted under the drone whose topic it came on, not under its author.

    Attributes
    ----------
    forged : int
        No valid tag (unsealed, another key, tampered), or sender != topic.
    replayed : int
        Already-seen sequence numbers or an earlier epoch (QoS 1 redeliveries count here too).
    stale : int
        Sealed outside the freshness window (a skewed clock; a retained status sealed long ago).
    malformed : int
        Authentic but not a valid schema message.
    """

    forged: int = 0
    replayed: int = 0
    stale: int = 0
    malformed: int = 0


@dataclasses.dataclass(frozen=True)
class DroneRow:
    """One drone as the monitor sees it at one instant. ``None`` means "not reported (yet)".

    Attributes
    ----------
    drone : str
        Drone id.
    role : str or None
        ``"leader"`` or ``"follower"`` (from the config or the retained status).
    online : bool or None
        The retained status's ``online`` flag (``False`` after a clean shutdown or when the
        broker published the last will); without any status, ``True`` while states are fresh.
    link_age_s : float or None
        Time since the latest message (state or status) was received, monitor clock [s]. While
        landing an agent sends no state but republishes its status (10 Hz), so it stays fresh.
    state_age_s : float or None
        Time since the latest *state* was received [s]; the state-derived fields (altitude,
        v_z, reference, sync error, thrust, gains) are that old. Agents send no state while
        landing, so these freeze then.
    stale : bool
        Not done, and nothing received for longer than :attr:`MonitorLimits.stale_s` (or never).
    mode : str or None
        Agent mode label of the message (state or status) the drone sent last, by the sender's
        stamps (``t_s``).
    armed : bool or None
        Armed flag of the latest status.
    alt_m : float or None
        Altitude above the NED origin, positive up (``-z_m``) [m].
    vz_mps : float or None
        Vertical velocity, NED (positive down) [m/s].
    vz_ref_mps : float or None
        Reference vertical velocity being tracked, NED [m/s].
    sync_err_mps : float or None
        Synchronization error to the in-neighbour as the drone computed it [m/s].
    in_neighbour : str or None
        The drone it listens to (graph or inferred); ``None`` for the leader or when unknown.
    thrust_norm : float or None
        Normalized thrust command [0..1].
    battery_v : float or None
        Battery voltage (state if any, else status) [V].
    battery_pct : float or None
        Remaining battery [%] (status only).
    gain_norm : float or None
        Frobenius norm of the adaptive gains [-].
    reason : str
        Last failsafe / transition / shutdown reason of the status, ``""`` if none.
    px4_mode : str or None
        PX4 flight mode of the latest status (``OFFBOARD``, ``HOLD``, ``LAND``, ...).
    statustext : str or None
        Latest PX4 STATUSTEXT of the latest status.
    statustext_age_s : float or None
        Time since that text first appeared in a status, monitor clock [s] (an upper bound on
        how long ago PX4 said it, to within the status period).
    states_received : int
        States accepted from this drone [-].
    states_lost : int
        States missing between accepted ones: gaps in their ``seq`` [-] (a restarted agent
        starts a new numbering, which counts no gap). What this monitor lost, whoever lost it
        (sender queue, broker, this process).
    loss_recent_pct : float or None
        Lost / (received + lost) over the last :attr:`MonitorLimits.loss_window_s` [%];
        ``None`` without a state in that window.
    drops : DropCounts
        Payloads dropped on this drone's topics by this monitor's bus.
    """

    drone: str
    role: str | None
    online: bool | None
    link_age_s: float | None
    state_age_s: float | None
    stale: bool
    mode: str | None
    armed: bool | None
    alt_m: float | None
    vz_mps: float | None
    vz_ref_mps: float | None
    sync_err_mps: float | None
    in_neighbour: str | None
    thrust_norm: float | None
    battery_v: float | None
    battery_pct: float | None
    gain_norm: float | None
    reason: str
    px4_mode: str | None = None
    statustext: str | None = None
    statustext_age_s: float | None = None
    states_received: int = 0
    states_lost: int = 0
    loss_recent_pct: float | None = None
    drops: DropCounts = DropCounts()


@dataclasses.dataclass(frozen=True)
class MonitorWarning:
    """Something the operator must see.

    Attributes
    ----------
    drone : str
        Drone concerned.
    kind : str
        ``"stale"``, ``"offline"``, ``"battery"``, ``"mode"`` (failsafe, hold, land, kill),
        ``"loss"`` (recent bus loss) or ``"forged"`` (forged payloads on the drone's topics).
    severity : str
        ``"error"`` (offline unexpectedly, failed, kill) or ``"warning"``.
    text : str
        One human-readable line.
    """

    drone: str
    kind: str
    severity: str
    text: str


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """Everything the monitor shows, at one instant.

    Attributes
    ----------
    swarm : str
        Swarm id.
    rows : tuple of DroneRow
        One per known drone: config order first, then in order of discovery.
    edges : tuple of (str, str)
        ``(from, to)``: ``from`` is the in-neighbour of ``to``.
    edges_source : str
        ``"graph"`` (from the config), ``"inferred"`` (from sync errors, possibly partial) or
        ``"none"``.
    warnings : tuple of MonitorWarning
        Errors first.
    has_data : bool
        At least one message from a drone of the swarm was received.
    """

    swarm: str
    rows: tuple[DroneRow, ...]
    edges: tuple[tuple[str, str], ...]
    edges_source: str
    warnings: tuple[MonitorWarning, ...]
    has_data: bool

    def row(self, drone: str) -> DroneRow:
        """The row of ``drone``. Raises ``KeyError`` if it is unknown."""
        for r in self.rows:
            if r.drone == drone:
                return r
        raise KeyError(drone)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``swarmctl monitor --once --json``): rows keyed by drone id."""
        return {
            "swarm": self.swarm,
            "has_data": self.has_data,
            "drones": {r.drone: dataclasses.asdict(r) for r in self.rows},
            "edges": [list(e) for e in self.edges],
            "edges_source": self.edges_source,
            "warnings": [dataclasses.asdict(w) for w in self.warnings],
        }


class _Track:
    """Everything received from one drone (mutable, internal)."""

    __slots__ = ("drops", "history", "last_hist_s", "last_seq", "lost", "received", "recent_seq", "recent_vz",
                 "state", "state_recv_s", "status", "status_recv_s", "text_since_s", "votes")

    def __init__(self, limits: MonitorLimits) -> None:
        self.state: StateMsg | None = None
        self.state_recv_s = -math.inf
        self.status: StatusMsg | None = None
        self.status_recv_s = -math.inf
        self.history: collections.deque[tuple[float, float]] = collections.deque(maxlen=limits.history_len)
        self.last_hist_s = -math.inf
        self.recent_vz: collections.deque[float] = collections.deque(maxlen=limits.infer_window)
        self.votes: collections.Counter[str] = collections.Counter()
        self.last_seq: int | None = None
        self.received = 0
        self.lost = 0
        self.recent_seq: collections.deque[tuple[float, int]] = collections.deque()  # (receive time, gap before it)
        self.text_since_s = -math.inf
        self.drops = DropCounts()


class SwarmView:
    """Aggregates a swarm's bus messages into snapshots (pure; see the module docstring).

    Parameters
    ----------
    swarm : str
        Swarm id.
    roles : mapping of str to str, optional
        Drone id -> role known up front (from ``--graph``); these drones get rows at once.
    edges : iterable of (str, str), optional
        Known communication edges ``(from, to)``. When given, no inference is made.
    limits : MonitorLimits, optional
        Warning thresholds and buffer sizes.

    Attributes
    ----------
    swarm : str
    limits : MonitorLimits
    """

    def __init__(self, swarm: str, roles: Mapping[str, str] | None = None,
                 edges: Iterable[tuple[str, str]] = (), limits: MonitorLimits | None = None) -> None:
        self.swarm = swarm
        self.limits = limits or MonitorLimits()
        self._roles = dict(roles or {})
        self._edges = tuple((str(a), str(b)) for a, b in edges)
        self._tracks: dict[str, _Track] = {d: _Track(self.limits) for d in self._roles}

    # ------------------------------------------------------------------ ingest

    @property
    def drones(self) -> tuple[str, ...]:
        """Known drone ids, config order first, then in order of discovery."""
        return tuple(self._tracks)

    @property
    def has_data(self) -> bool:
        """True once any drone's state or status was ingested."""
        return any(t.state is not None or t.status is not None for t in self._tracks.values())

    def _track(self, drone: str) -> _Track:
        track = self._tracks.get(drone)
        if track is None:
            track = self._tracks[drone] = _Track(self.limits)
        return track

    def ingest_state(self, msg: StateMsg, now_s: float) -> None:
        """Take one (validated) state message received at ``now_s`` [s, monitor clock]."""
        track = self._track(msg.sender)
        track.state = msg
        track.state_recv_s = now_s
        gap = msg.seq - track.last_seq - 1 if track.last_seq is not None and msg.seq > track.last_seq else 0
        track.last_seq = msg.seq
        track.received += 1
        track.lost += gap
        recent = track.recent_seq
        recent.append((now_s, gap))
        while recent[0][0] < now_s - self.limits.loss_window_s:
            recent.popleft()
        vz = msg.x[0]
        if now_s - track.last_hist_s >= self.limits.history_period_s:
            track.history.append((now_s, vz))
            track.last_hist_s = now_s
        if not self._edges and msg.sync_err is not None:
            self._vote(msg.sender, vz - msg.sync_err)
        track.recent_vz.append(vz)

    def ingest_status(self, msg: StatusMsg, now_s: float) -> bool:
        """Take one (validated) status message received at ``now_s`` [s, monitor clock].

        Statuses of ground stations (role ``"ground"``, e.g. other monitors) are ignored unless
        the drone is known from the config. Returns True if the status was taken.
        """
        if msg.role == GROUND_ROLE and msg.sender not in self._roles:
            return False
        track = self._track(msg.sender)
        if msg.statustext != (track.status.statustext if track.status is not None else None):
            track.text_since_s = now_s
        track.status = msg
        track.status_recv_s = now_s
        return True

    def ingest_drops(self, drone: str, drops: DropCounts) -> None:
        """The bus's drop counts on ``drone``'s topics (cumulative); ignored for a drone never heard
        (a forged topic name must not make a row)."""
        track = self._tracks.get(drone)
        if track is not None:
            track.drops = drops

    def _vote(self, drone: str, implied_vz_mps: float) -> None:
        tol = self.limits.infer_tolerance_mps
        matches = [other for other, t in self._tracks.items()
                   if other != drone and any(abs(v - implied_vz_mps) <= tol for v in t.recent_vz)]
        if len(matches) == 1:  # several drones with the same v_z (e.g. all 0 on the ground) prove nothing
            self._tracks[drone].votes[matches[0]] += 1

    # ------------------------------------------------------------------ queries

    def edges(self) -> tuple[tuple[tuple[str, str], ...], str]:
        """``(edges, source)``: the live graph once any state names the chain it follows
        (``StateMsg.path``: its next-to-last drone is the sender's in-neighbour; a path of one, a
        drone that leads), the configured edge of a drone whose state names none; else the
        configured edges; else the inferred ones (see module doc)."""
        live: dict[str, str | None] = {}
        for drone, track in self._tracks.items():
            path = track.state.path if track.state is not None else None
            if path:
                live[drone] = path[-2] if len(path) > 1 else None
        if live:
            configured = {b: a for a, b in self._edges}
            out = [(nb, d) for d, nb in ((d, live[d] if d in live else configured.get(d)) for d in self._tracks)
                   if nb is not None]
            return tuple(out), "live"
        if self._edges:
            return self._edges, "graph"
        inferred = []
        for drone, track in self._tracks.items():
            if self._role(drone) == "leader" or not track.votes:
                continue
            (best, votes), *rest = [*track.votes.most_common(2), ("", 0)]
            if votes >= self.limits.infer_min_votes and votes > rest[0][1]:
                inferred.append((best, drone))
        return tuple(inferred), ("inferred" if inferred else "none")

    def history(self, drone: str) -> tuple[float, ...]:
        """Recent v_z samples of ``drone``, oldest first, NED [m/s] (empty if unknown)."""
        track = self._tracks.get(drone)
        return tuple(v for _, v in track.history) if track is not None else ()

    def _role(self, drone: str) -> str | None:
        track = self._tracks.get(drone)
        if track is not None and track.status is not None and track.status.role != GROUND_ROLE:
            return track.status.role
        return self._roles.get(drone)

    def row(self, drone: str, now_s: float, in_neighbour: str | None = None) -> DroneRow:
        """The :class:`DroneRow` of ``drone`` at ``now_s`` [s, monitor clock]."""
        track = self._track(drone)
        st, status = track.state, track.status
        last_recv_s = max(track.state_recv_s, track.status_recv_s)
        age = now_s - last_recv_s if math.isfinite(last_recv_s) else None
        # the mode of the message the drone sent last, by its own stamps: the statuses are taken at
        # poll() time, not when they arrive, so the monitor's receive times cannot order the two
        if status is not None and (st is None or status.t_s >= st.t_s):
            mode = status.mode
        else:
            mode = st.mode if st is not None else None
        done = mode in DONE_MODES
        stale = not done and (age is None or age > self.limits.stale_s)
        if status is not None:
            online: bool | None = status.online
        elif st is not None:
            online = not stale
        else:
            online = None
        battery_v = st.battery_v if st is not None and st.battery_v is not None else (
            status.battery_v if status is not None else None)
        return DroneRow(
            drone=drone,
            role=self._role(drone),
            online=online,
            link_age_s=age,
            state_age_s=now_s - track.state_recv_s if st is not None else None,
            stale=stale,
            mode=mode,
            armed=status.armed if status is not None else None,
            alt_m=-st.z_m if st is not None else None,
            vz_mps=st.x[0] if st is not None else None,
            vz_ref_mps=st.r_mps if st is not None else None,
            sync_err_mps=st.sync_err if st is not None else None,
            in_neighbour=in_neighbour,
            thrust_norm=st.thrust_norm if st is not None else None,
            battery_v=battery_v,
            battery_pct=status.battery_pct if status is not None else None,
            gain_norm=st.gain_norm if st is not None else None,
            reason=status.reason if status is not None else "",
            px4_mode=status.px4_mode if status is not None else None,
            statustext=status.statustext if status is not None else None,
            statustext_age_s=now_s - track.text_since_s if status is not None and status.statustext else None,
            states_received=track.received,
            states_lost=track.lost,
            loss_recent_pct=self._recent_loss_pct(track, now_s),
            drops=track.drops,
        )

    def _recent_loss_pct(self, track: _Track, now_s: float) -> float | None:
        since = now_s - self.limits.loss_window_s
        gaps = [gap for t, gap in track.recent_seq if t >= since]
        if not gaps:
            return None
        return 100.0 * sum(gaps) / (len(gaps) + sum(gaps))

    def warnings_for(self, row: DroneRow) -> list[MonitorWarning]:
        """The warnings one row deserves (see :class:`MonitorWarning` for the kinds)."""
        out: list[MonitorWarning] = []
        d = row.drone
        done = row.mode in DONE_MODES
        why = f": {row.reason}" if row.reason else ""
        if row.online is False and not done:
            out.append(MonitorWarning(d, "offline", "error", f"{d} OFFLINE in mode {row.mode}{why}"))
        elif row.stale and (row.link_age_s is not None or row.online):
            age = "never heard" if row.link_age_s is None else f"nothing for {row.link_age_s:.1f} s"
            out.append(MonitorWarning(d, "stale", "warning", f"{d} stale link: {age}"))
        if row.mode in FAILSAFE_MODES:
            severity = "error" if row.mode in ("kill", "killed", "failed") else "warning"
            out.append(MonitorWarning(d, "mode", severity, f"{d} {row.mode.upper()}{why}"))
        lim = self.limits
        if row.battery_pct is not None and row.battery_pct < lim.low_battery_pct:
            out.append(MonitorWarning(d, "battery", "warning",
                                      f"{d} low battery: {row.battery_pct:.0f} % < {lim.low_battery_pct:g} %"))
        elif lim.low_battery_v is not None and row.battery_v is not None and row.battery_v < lim.low_battery_v:
            out.append(MonitorWarning(d, "battery", "warning",
                                      f"{d} low battery: {row.battery_v:.2f} V < {lim.low_battery_v:g} V"))
        if row.loss_recent_pct is not None and row.loss_recent_pct > lim.loss_warn_pct:
            out.append(MonitorWarning(d, "loss", "warning", f"{d} bus loss {row.loss_recent_pct:.0f} % of its "
                                      f"states over {lim.loss_window_s:g} s"))
        if row.drops.forged:
            out.append(MonitorWarning(d, "forged", "warning",
                                      f"{d}: {row.drops.forged} forged messages on its topics (dropped)"))
        return out

    def snapshot(self, now_s: float) -> Snapshot:
        """Rows, graph and warnings at ``now_s`` [s, monitor clock]."""
        edges, source = self.edges()
        nb = {b: a for a, b in edges}
        rows = tuple(self.row(d, now_s, nb.get(d)) for d in self._tracks)
        warnings = [w for r in rows for w in self.warnings_for(r)]
        warnings.sort(key=lambda w: w.severity != "error")
        return Snapshot(self.swarm, rows, edges, source, tuple(warnings), self.has_data)
