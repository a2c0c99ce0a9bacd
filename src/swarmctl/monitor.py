"""``swarmctl monitor``: live ground-station view of the swarms flown by any process on a broker.

It joins the broker as a ground station of each watched swarm (one
:class:`~swarmctl.bus.peer_bus.PeerBus` with role ``ground`` and the swarm's ground key per
swarm), feeds every accepted state and retained status into a
:class:`~swarmctl.monitor_view.SwarmView` (the pure model) and renders its snapshots:

* a textual App (default): one row per drone in a table whose columns collapse by priority to
  fit the terminal (80x24 included), a detail pane for the selected drone (PX4 mode, link age,
  bus loss, STATUSTEXT, failsafe reason, everything the table had to drop), the warnings, and on
  large terminals a v_z plot and the communication graph. Keys: ``enter`` opens the selected
  drone's commands (land, hold, resume, kill after a confirmation), ``l`` lands every drone,
  ``k`` kills every drone after a confirmation, ``q`` quits;
* without ``--swarm`` / ``--graph``: a picker that lists the swarms heard on the broker
  (:mod:`swarmctl.monitor_discovery`) — ``enter`` watches one, ``a`` watches all;
* ``--once [--json]``: one snapshot on stdout, for scripts (exit 1 if nothing arrived in
  ``--timeout`` seconds); without a swarm, the list of swarms on the broker.

Commands go out as :class:`~swarmctl.bus.schema.CommandMsg` on ``swarm/<swarm>/cmd`` (QoS 1),
signed with the ground-station key, to one drone (``target``) or to every drone. See
docs/monitor.md.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import os
import random
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen, Screen
from textual.timer import Timer
from textual.widgets import DataTable, Footer, Label, Static

from swarmctl.bus.peer_bus import BusCounters, PeerBus, redact_url
from swarmctl.bus.schema import CommandAction, CommandMsg, StatusMsg
from swarmctl.go import command
from swarmctl.monitor_discovery import SwarmDirectory, SwarmEntry
from swarmctl.monitor_view import DONE_MODES, DroneRow, DropCounts, MonitorLimits, Snapshot, SwarmView

__all__ = ["COLUMNS", "Column", "ConfirmKill", "DroneActions", "MonitorApp", "SwarmLink", "SwarmPicker",
           "add_arguments", "detail_text", "discover_once", "format_snapshot", "graph_text", "layout_columns",
           "plot_text", "row_cells", "run", "snapshot_once", "sparkline", "warnings_text"]

#: Unicode blocks of the v_z plot, lowest first.
BLOCKS = "▁▂▃▄▅▆▇█"


@dataclasses.dataclass(frozen=True)
class Column:
    """One column of the drone table.

    Attributes
    ----------
    key : str
        Cell key (:func:`row_cells`) and DataTable column key.
    header : str
        Header text.
    width : int
        Content width [characters]; 0 = flexible: at least :data:`FLEX_MIN_W`, and it shares what
        the fixed columns leave.
    priority : int
        Lower is kept longer: on a narrow terminal the columns are dropped from the highest
        priority number down, so the same columns always go first.
    """

    key: str
    header: str
    width: int
    priority: int


#: The drone table in display order. At 80 columns: drone, link, age, mode, PX4, alt, v_z, bat %,
#: loss (everything else is in the detail pane of the selected drone).
COLUMNS: tuple[Column, ...] = (
    Column("drone", "drone", 6, 0), Column("swarm", "swarm", 10, 1), Column("role", "role", 8, 17),
    Column("online", "link", 7, 2), Column("age", "age s", 5, 5), Column("mode", "mode", 9, 3),
    Column("px4", "PX4", 8, 4), Column("armed", "armed", 8, 11), Column("alt", "alt m", 5, 7),
    Column("vz", "v_z", 5, 8), Column("ref", "ref", 5, 12), Column("sync", "sync", 6, 13),
    Column("thrust", "thr", 4, 14), Column("bat_v", "bat V", 5, 15), Column("bat_pct", "bat%", 4, 6),
    Column("gain", "|θ|", 5, 16), Column("loss", "loss%", 5, 9), Column("reason", "last reason", 0, 10),
    Column("statustext", "PX4 says", 0, 18),
)
#: Smallest width of a flexible column [characters].
FLEX_MIN_W = 14
#: Cells a DataTable column takes besides its content (cell padding 1 on each side).
CELL_PAD_W = 2
#: Cells kept free for the table's vertical scrollbar.
SCROLLBAR_W = 2
#: PX4 mode names shortened for the table (the detail pane shows them whole).
PX4_SHORT = {"RETURN_TO_LAUNCH": "RTL", "STABILIZED": "STAB", "FOLLOW_ME": "FOLLOW", "RATTITUDE": "RATT"}
#: Style of the picker's "verified" cell.
VERIFIED_STYLE = {"yes": "green", "forged": "bold red"}
#: A terminal smaller than this (width, height) gets the compact layout: no plot, no graph panel.
WIDE_SIZE = (120, 36)


def layout_columns(width: int, drone_w: int = 6, swarm_w: int | None = None) -> tuple[tuple[str, int], ...]:
    """Which columns fit a table ``width`` cells wide, and their content widths, in display order.

    Columns are taken by :attr:`Column.priority` until the next one does not fit (then none
    after it either: collapse is by priority only); flexible columns share what is left.

    Parameters
    ----------
    width : int
        Width available to the table [cells].
    drone_w : int
        Width of the drone column (the longest id) [characters].
    swarm_w : int or None
        Width of the swarm column; ``None`` hides it (one swarm watched).
    """
    avail = width - SCROLLBAR_W
    chosen: dict[str, int] = {}
    for col in sorted(COLUMNS, key=lambda c: c.priority):
        if col.key == "swarm" and swarm_w is None:
            continue
        w = {"drone": drone_w, "swarm": swarm_w}.get(col.key, col.width)
        need = (w or FLEX_MIN_W) + CELL_PAD_W
        if need > avail:
            break
        chosen[col.key] = w
        avail -= need
    flex = [k for k, w in chosen.items() if w == 0]
    for i, key in enumerate(flex):
        chosen[key] = FLEX_MIN_W + avail // len(flex) + (1 if i < avail % len(flex) else 0)
    return tuple((c.key, chosen[c.key]) for c in COLUMNS if c.key in chosen)


# ------------------------------------------------------------------------------------ the link


class SwarmLink:
    """The monitor's bus edge to one swarm: one ground-station PeerBus pumping messages into a SwarmView.

    Parameters
    ----------
    url : str
        Broker URL ``mqtt://host:port``.
    view : SwarmView
        Model to feed; its ``swarm`` is the swarm listened to.
    drones : iterable of str
        Drone ids to subscribe to (from ``--graph``); empty with ``discover``.
    ground_id : str or None
        Bus id of this ground station (MQTT client id ``swarmctl-<swarm>-<id>``); default
        ``monitor-<pid>-<4 random hex digits>``, unique per process and per link.
    clock : callable
        Monotonic clock handed to the view [s].
    discover : bool
        Subscribe to every drone of the swarm (``swarm/<swarm>/+/state`` and ``+/status``)
        instead of ``drones``: the rows appear as the drones are heard.
    bus_options : dict or None
        Security arguments of the PeerBus (``auth``, ``username``, ``password``, ``tls_context``:
        :func:`swarmctl.security.join.bus_kwargs` for the ground station).

    Attributes
    ----------
    bus : PeerBus
    view : SwarmView
    url : str
    ever_connected : bool
        The bus was connected to the broker at some :meth:`poll`.
    """

    def __init__(self, url: str, view: SwarmView, drones=(), ground_id: str | None = None,
                 clock: Callable[[], float] = time.monotonic, discover: bool = False,
                 bus_options: dict | None = None) -> None:
        self.url = url
        self.view = view
        self.clock = clock
        ground_id = ground_id or f"monitor-{os.getpid()}-{random.randrange(16**4):04x}"
        self.bus = PeerBus(url, view.swarm, ground_id, list(drones), role="ground",
                           on_state=lambda _drone, msg: view.ingest_state(msg, clock()), discover=discover,
                           **(bus_options or {}))
        self._seen: dict[str, StatusMsg] = {}
        self.ever_connected = False

    async def start(self) -> None:
        """Connect in the background (returns at once)."""
        await self.bus.start()

    async def close(self) -> None:
        """Disconnect (publishes this ground station's offline status)."""
        await self.bus.close(reason="monitor closed")

    def poll(self) -> Snapshot:
        """Ingest statuses that changed since the last call and the drop counts; return the current snapshot."""
        now = self.clock()
        self.ever_connected = self.ever_connected or self.bus.connected
        for drone in self.bus.peers:
            status = self.bus.status_of(drone)
            if status is not None and self._seen.get(drone) is not status:
                self._seen[drone] = status
                self.view.ingest_status(status, now)
            self.view.ingest_drops(drone, DropCounts(**self.bus.drops_of(drone)))
        return self.view.snapshot(now)

    def send(self, action: CommandAction, target: str | None = None) -> CommandMsg:
        """Queue ``action`` for drone ``target``, or for every drone of the swarm (QoS 1); returns the command."""
        return command(self.bus, action, target)


# ------------------------------------------------------------------------------- presentation


def sparkline(values, lo: float, hi: float) -> str:
    """One unicode block per value, scaled so ``lo`` is the lowest block and ``hi`` the highest.

    Parameters
    ----------
    values : iterable of float
        Samples [any unit, same as ``lo``/``hi``].
    lo, hi : float
        Range mapped onto the blocks; values outside are clipped.
    """
    span = hi - lo
    top = len(BLOCKS) - 1
    out = []
    for v in values:
        level = 0 if span <= 0 else round((min(max(v, lo), hi) - lo) / span * top)
        out.append(BLOCKS[level])
    return "".join(out)


def _num(x: float | None, spec: str) -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, spec)


def _age(x: float | None) -> str:
    """An age in at most 5 characters [s]."""
    if x is None or not math.isfinite(x):
        return "–"
    return format(x, ".2f" if x < 10 else ".1f" if x < 100 else ".0f") if x < 1e5 else "old"


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[: max(width - 1, 0)] + "…"


def row_cells(row: DroneRow, limits: MonitorLimits | None = None, swarm: str = "",
              widths: dict[str, int] | None = None) -> dict[str, Text | str]:
    """Table cells of one row, keyed like :data:`COLUMNS`, styled with the thresholds of ``limits``.

    ``widths`` (column key -> width) cuts the flexible texts to their column; without it they are whole.
    """
    limits = limits or MonitorLimits()
    widths = widths or {}
    if row.online is None:
        online = Text("?", style="dim")
    elif row.online and not row.stale:
        online = Text("online", style="bold green")
    elif row.online:
        online = Text("stale", style="bold yellow")
    else:
        online = Text("OFFLINE", style="bold white on red")
    age = Text(_age(row.state_age_s), style="bold yellow" if row.stale and row.link_age_s else "")
    mode_style = "bold red" if row.mode in ("hold", "land", "kill", "killed", "failed") else ""
    low_bat = row.battery_pct is not None and row.battery_pct < limits.low_battery_pct
    old = row.state_age_s is not None and row.state_age_s > limits.stale_s  # frozen values (no state while landing)
    lossy = row.loss_recent_pct is not None and row.loss_recent_pct > limits.loss_warn_pct

    def state_cell(x: float | None, spec: str) -> Text:
        return Text(_num(x, spec), style="dim italic" if old else "")

    def flex(key: str, text: str) -> str:
        return _cut(text, widths[key]) if key in widths else text

    return {
        "drone": Text(row.drone, style="bold"),
        "swarm": swarm,
        "role": row.role or "?",
        "online": online,
        "age": age,
        "mode": Text(row.mode or "–", style=mode_style),
        "px4": PX4_SHORT.get(row.px4_mode, row.px4_mode) if row.px4_mode else "–",
        "armed": "–" if row.armed is None else ("ARMED" if row.armed else "disarmed"),
        "alt": state_cell(row.alt_m, ".2f"),
        "vz": state_cell(row.vz_mps, "+.2f"),
        "ref": state_cell(row.vz_ref_mps, "+.2f"),
        "sync": state_cell(row.sync_err_mps, "+.3f"),
        "thrust": state_cell(row.thrust_norm, ".2f"),
        "bat_v": _num(row.battery_v, ".2f"),
        "bat_pct": Text(_num(row.battery_pct, ".0f"), style="bold red" if low_bat else ""),
        "gain": state_cell(row.gain_norm, ".2f"),
        "loss": Text(_num(row.loss_recent_pct, ".1f"), style="bold yellow" if lossy else ""),
        "reason": flex("reason", row.reason),
        "statustext": flex("statustext", row.statustext or ""),
    }


def detail_text(row: DroneRow, snap: Snapshot, view: SwarmView | None = None, history_w: int = 0) -> Text:
    """The detail pane of one drone: every field of its row in short lines of words (and its v_z
    sparkline when ``history_w`` > 0 and ``view`` is given)."""
    limits = view.limits if view is not None else MonitorLimits()
    cells = row_cells(row, limits)
    out_nb = [b for a, b in snap.edges if a == row.drone]
    graph = (f" ← {row.in_neighbour}" if row.in_neighbour else "") + (f" → {', '.join(out_nb)}" if out_nb else "")
    text = Text(row.drone, style="bold")
    text.append(f" · {row.role or 'role ?'}{graph} · swarm {snap.swarm} · link ")
    text.append_text(cells["online"])
    text.append(f", state {_age(row.state_age_s)} s ago\nmode ")
    text.append_text(cells["mode"])
    text.append(f" · PX4 {row.px4_mode or '–'} · {cells['armed']} · battery {_num(row.battery_v, '.2f')} V ")
    text.append_text(cells["bat_pct"])
    text.append(" %\n")
    text.append(f"alt {_num(row.alt_m, '.2f')} m · v_z {_num(row.vz_mps, '+.2f')} (ref {_num(row.vz_ref_mps, '+.2f')})"
                f" m/s · sync {_num(row.sync_err_mps, '+.3f')} · thr {_num(row.thrust_norm, '.2f')} · |θ| "
                f"{_num(row.gain_norm, '.2f')}\n")
    lost, total = row.states_lost, row.states_received + row.states_lost
    lost_pct = _num(100.0 * lost / total if total else None, ".1f")
    text.append(f"bus: {row.states_received} states, {lost} lost ({lost_pct} %), ")
    text.append_text(cells["loss"])
    text.append(f" % in the last {limits.loss_window_s:g} s")
    d = row.drops
    if d == DropCounts():
        text.append(", no drops\n")
    else:
        text.append(f"\ndropped on its topics: {d.forged} forged, {d.replayed} replayed, {d.stale} stale, "
                    f"{d.malformed} malformed\n", style="bold red" if d.forged else "bold yellow")
    text.append("PX4 says: ", style="bold")
    text.append(f"{row.statustext} ({_age(row.statustext_age_s)} s ago)" if row.statustext else "–")
    text.append("\nreason: ", style="bold")
    text.append(row.reason or "–")
    series = view.history(row.drone)[-history_w:] if history_w > 0 and view is not None else ()
    if series:
        lo, hi = min(series), max(series)
        if hi - lo < 0.2:
            mid = 0.5 * (hi + lo)
            lo, hi = mid - 0.1, mid + 0.1
        text.append(f"\nv_z {lo:+.2f}…{hi:+.2f} ", style="dim")
        text.append(sparkline(series, lo, hi), style="cyan")
    return text


def plot_text(view: SwarmView, snap: Snapshot, width: int = 60) -> Text:
    """The v_z plot: one sparkline per drone on a shared scale, NED (down is up the blocks)."""
    series = {r.drone: view.history(r.drone)[-width:] for r in snap.rows}
    values = [v for s in series.values() for v in s]
    if not values:
        return Text("v_z plot: no data yet", style="dim")
    lo, hi = min(values), max(values)
    if hi - lo < 0.2:  # do not magnify hover noise into full-height bars
        mid = 0.5 * (hi + lo)
        lo, hi = mid - 0.1, mid + 0.1
    name_w = max(len(d) for d in series)
    text = Text(f"v_z [m/s, NED +down]  {lo:+.2f} … {hi:+.2f}\n", style="bold")
    for drone, s in series.items():
        text.append(f"{drone:>{name_w}} ", style="bold")
        text.append(sparkline(s, lo, hi) + "\n", style="cyan")
    return text


def graph_text(snap: Snapshot) -> Text:
    """The communication graph: one ``from ─▶ to`` line per edge, ids coloured by link state."""
    state = {r.drone: r for r in snap.rows}

    def node(d: str) -> Text:
        r = state.get(d)
        style = "dim" if r is None or r.online is None else (
            "green" if r.online and not r.stale else ("yellow" if r.online else "red"))
        return Text(d, style=f"bold {style}")

    label = {"live": "live, from the states' paths", "graph": "from --graph", "inferred": "inferred from sync errors",
             "none": "unknown yet"}
    text = Text(f"graph ({label[snap.edges_source]})\n", style="bold")
    for a, b in snap.edges:
        text.append_text(node(a))
        text.append(" ─▶ ")
        text.append_text(node(b))
        text.append("\n")
    linked = {n for e in snap.edges for n in e}
    for r in snap.rows:
        if r.drone not in linked:
            text.append_text(node(r.drone))
            text.append(f" ({r.role or '?'})\n", style="dim")
    return text


def warnings_text(snap: Snapshot | Sequence[Snapshot]) -> Text:
    """The warnings of one or several swarms, errors first, or a calm line."""
    snaps = [snap] if isinstance(snap, Snapshot) else list(snap)
    multi = len(snaps) > 1
    warnings = sorted(((s.swarm, w) for s in snaps for w in s.warnings), key=lambda sw: sw[1].severity != "error")
    if not warnings:
        return Text("no warnings", style="green")
    text = Text()
    for swarm, w in warnings:
        style = "bold white on red" if w.severity == "error" else "bold yellow"
        text.append(("✖ " if w.severity == "error" else "▲ ") + (f"{swarm}: " if multi else "") + w.text + "\n",
                    style=style)
    return text


def bus_text(c: BusCounters) -> str:
    """The bus counters of ``--once``: accepted traffic, and every drop by its reason."""
    return (f"bus: {c.received} states, {c.received_status} statuses, {c.reconnects} reconnects — dropped: "
            f"{c.dropped_forged} forged, {c.dropped_replayed} replayed, {c.dropped_stale} stale, "
            f"{c.dropped_malformed} malformed")


def _title_text(links: Sequence[SwarmLink], snaps: dict[str, Snapshot]) -> str:
    """The one-line title: what is watched where, how many drones are up, the drops (most important first)."""
    rows = [r for s in snaps.values() for r in s.rows]
    up = sum(1 for r in rows if r.online and not r.stale)
    c = [link.bus.counters for link in links]
    connected = "" if all(link.bus.connected for link in links) else " (NOT connected)"
    what = links[0].view.swarm if len(links) == 1 else f"{len(links)} swarms"
    return (f"{what} @ {redact_url(links[0].url)}{connected} · {up}/{len(rows)} up · drops: "
            f"{sum(x.dropped_forged for x in c)} forged, {sum(x.dropped_replayed for x in c)} replayed, "
            f"{sum(x.dropped_stale for x in c)} stale, {sum(x.dropped_malformed for x in c)} malformed · "
            f"{sum(x.received for x in c)} states, {sum(x.reconnects for x in c)} reconnects")


# ----------------------------------------------------------------------------------- screens


class ConfirmKill(ModalScreen[bool]):
    """Modal asking to confirm a kill: ``y`` kills, ``n`` / Escape cancels.

    Parameters
    ----------
    what : str
        Who would be killed, e.g. ``"every drone of the swarm"`` or ``"f2 (swarm lab)"``.
    """

    BINDINGS: ClassVar[list[Binding]] = [Binding("y", "answer(True)", "kill"), Binding("n", "answer(False)", "cancel"),
                                         Binding("escape", "answer(False)", "cancel")]
    DEFAULT_CSS = """
    ConfirmKill { align: center middle; }
    ConfirmKill > Label { border: thick red; padding: 1 2; background: $panel; max-width: 76; }
    """

    def __init__(self, what: str = "every drone of the swarm") -> None:
        super().__init__()
        self.what = what

    def compose(self) -> ComposeResult:
        yield Label(f"KILL {self.what}? Motors stop in the air.\n\n  y = kill     n / Esc = cancel", id="question")

    def action_answer(self, yes: bool) -> None:
        """Close the modal with the answer."""
        self.dismiss(yes)


class DroneActions(ModalScreen[str | None]):
    """The commands of one drone: ``l`` land, ``h`` hold, ``r`` resume, ``k`` kill (confirmed next), Esc cancels.

    Parameters
    ----------
    drone : str
        Drone id.
    swarm : str
        Its swarm.
    """

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("l", "pick('land')", "land"), Binding("h", "pick('hold')", "hold"),
        Binding("r", "pick('resume')", "resume"), Binding("k", "pick('kill')", "kill…"),
        Binding("escape", "pick(None)", "cancel"), Binding("q", "pick(None)", "cancel", show=False)]
    DEFAULT_CSS = """
    DroneActions { align: center middle; }
    DroneActions > Label { border: thick $warning; padding: 1 2; background: $panel; max-width: 76; }
    """

    def __init__(self, drone: str, swarm: str) -> None:
        super().__init__()
        self.drone = drone
        self.swarm = swarm

    def compose(self) -> ComposeResult:
        yield Label(f"{self.drone} (swarm {self.swarm}):\n\n"
                    "  l = land   h = hold altitude   r = resume   k = kill…   Esc = cancel", id="actions")

    def action_pick(self, action: str | None) -> None:
        """Close the modal with the chosen action (``None``: cancelled)."""
        self.dismiss(action)


class SwarmPicker(Screen[tuple[str, ...]]):
    """The swarms heard on the broker; ``enter`` watches the highlighted one, ``a`` all of them, ``q`` quits.

    Parameters
    ----------
    url : str
        Broker URL (shown redacted).
    tap : BusTap
        Listens to ``swarm/+/+/state`` and ``swarm/+/+/status``, feeding ``directory``; started
        and closed by the screen.
    directory : SwarmDirectory
    can_watch : callable
        ``can_watch(entry) -> str | None``: why a swarm cannot be watched (no keys), ``None`` if it can.
    refresh_s : float
        Refresh period [s].

    Attributes
    ----------
    entries : tuple of SwarmEntry
        As last shown.
    """

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("enter", "watch_one", "watch", priority=True), Binding("a", "watch_all", "watch all"),
        Binding("q", "app.quit", "quit")]
    DEFAULT_CSS = """
    SwarmPicker #pick-title { height: 1; background: $boost; text-style: bold; }
    SwarmPicker #pick-empty { height: 3; content-align: center middle; color: $warning; }
    SwarmPicker #swarms { height: auto; max-height: 1fr; }
    """

    def __init__(self, url: str, tap, directory: SwarmDirectory, can_watch: Callable[[SwarmEntry], str | None],
                 refresh_s: float = 0.5) -> None:
        super().__init__()
        self.url = url
        self.tap = tap
        self.directory = directory
        self.can_watch = can_watch
        self.refresh_s = refresh_s
        self.entries: tuple[SwarmEntry, ...] = ()
        self._timer: Timer | None = None

    def compose(self) -> ComposeResult:
        yield Static(f"swarms on {redact_url(self.url)} — enter watch · a watch all · q quit", id="pick-title")
        yield Static(f"listening on {redact_url(self.url)}: no swarm heard yet…", id="pick-empty")
        table = DataTable(id="swarms", cursor_type="row")
        for key, header in (("swarm", "swarm"), ("drones", "drones"), ("live", "live"), ("online", "online"),
                            ("verified", "verified"), ("age", "last heard s")):
            table.add_column(header, key=key)
        yield table
        yield Footer()

    async def on_mount(self) -> None:
        """Start listening and refreshing."""
        await self.tap.start()
        self._timer = self.set_interval(self.refresh_s, self.refresh_list)
        self.refresh_list()

    async def on_unmount(self) -> None:
        """Stop listening."""
        if self._timer is not None:
            self._timer.stop()
        await self.tap.close()

    def refresh_list(self) -> None:
        """Redraw the list of swarms."""
        self.entries = self.directory.entries(time.monotonic())
        table = self.query_one("#swarms", DataTable)
        empty = self.query_one("#pick-empty", Static)
        if not self.tap.connected:
            empty.update(f"connecting to {redact_url(self.url)}…")
        empty.display = not self.entries
        table.display = bool(self.entries)
        for e in self.entries:
            cells = {"swarm": Text(e.swarm, style="bold"), "drones": _cut(", ".join(e.drones), 40),
                     "live": f"{e.live}/{len(e.drones)}", "online": f"{e.online}/{len(e.drones)}",
                     "verified": Text(e.verified, style=VERIFIED_STYLE.get(e.verified, "yellow")),
                     "age": _age(e.age_s)}
            if e.swarm in table.rows:
                for key, value in cells.items():
                    table.update_cell(e.swarm, key, value, update_width=True)
            else:
                table.add_row(*cells.values(), key=e.swarm)

    def _pick(self, entries: Sequence[SwarmEntry]) -> None:
        blocked = [(e.swarm, why) for e in entries if (why := self.can_watch(e)) is not None]
        for swarm, why in blocked:
            self.notify(f"{swarm}: {why}", severity="error", timeout=10)
        ok = tuple(e.swarm for e in entries if self.can_watch(e) is None)
        if ok:
            self.dismiss(ok)

    def action_watch_one(self) -> None:
        """``enter``: watch the highlighted swarm."""
        table = self.query_one("#swarms", DataTable)
        if not self.entries or table.row_count == 0:
            self.notify("no swarm to watch yet", severity="warning")
            return
        key = table.coordinate_to_cell_key((table.cursor_row, 0)).row_key.value
        self._pick([e for e in self.entries if e.swarm == key])

    def action_watch_all(self) -> None:
        """``a``: watch every swarm listed (those this machine has keys for)."""
        if not self.entries:
            self.notify("no swarm to watch yet", severity="warning")
            return
        self._pick(self.entries)


# ----------------------------------------------------------------------------------- the App


class MonitorApp(App[int]):
    """The live monitor.

    Parameters
    ----------
    links : SwarmLink or sequence of SwarmLink
        The watched swarms' bus edges and models (started on mount, closed on unmount); empty
        with ``picker``.
    refresh_s : float
        Screen refresh period [s].
    picker : SwarmPicker or None
        Shown first when no link is given; the swarms it returns are watched through ``make_link``.
    make_link : callable or None
        ``make_link(swarm) -> SwarmLink`` for the picked swarms (may raise SecretsError).

    Attributes
    ----------
    links : list of SwarmLink
    snapshots : dict of str to Snapshot
        The latest rendered snapshot of each watched swarm.
    sent : list of CommandMsg
        Commands sent by this App, oldest first.
    selected : tuple of (str, str) or None
        ``(swarm, drone)`` of the table's cursor row (the detail pane's drone).
    columns : tuple of (str, int)
        The table's current columns and widths (:func:`layout_columns`).
    """

    TITLE = "swarmctl monitor"
    ENABLE_COMMAND_PALETTE = False  # every action is a key in the footer
    BINDINGS: ClassVar[list[Binding]] = [
        Binding("enter", "drone_menu", "drone…", priority=True), Binding("l", "land", "land all"),
        Binding("k", "kill", "kill all…"), Binding("q", "quit", "quit")]
    DEFAULT_CSS = """
    #title { height: 1; background: $boost; text-style: bold; text-wrap: nowrap; text-overflow: ellipsis; }
    #waiting { height: 3; content-align: center middle; color: $warning; }
    #drones { height: auto; max-height: 40%; }
    #detail { height: auto; border: round $primary; padding: 0 1; }
    #bottom { height: 1fr; min-height: 3; }
    #plot { width: 2fr; border: round $primary; padding: 0 1; }
    #side { width: 1fr; }
    #graph { border: round $primary; padding: 0 1; height: auto; }
    #warnings { border: round $warning; padding: 0 1; height: 1fr; }
    Screen.-compact #plot { display: none; }
    Screen.-compact #graph { display: none; }
    """

    def __init__(self, links: SwarmLink | Sequence[SwarmLink] = (), refresh_s: float = 0.25,
                 picker: SwarmPicker | None = None, make_link: Callable[[str], SwarmLink] | None = None) -> None:
        super().__init__()
        self.links: list[SwarmLink] = [links] if isinstance(links, SwarmLink) else list(links)
        if not self.links and picker is None:
            raise ValueError("MonitorApp needs a SwarmLink or a SwarmPicker")
        self.refresh_s = refresh_s
        self.picker = picker
        self.make_link = make_link
        self.snapshots: dict[str, Snapshot] = {}
        self.sent: list[CommandMsg] = []
        self.selected: tuple[str, str] | None = None
        self.columns: tuple[tuple[str, int], ...] = ()
        self._row_keys: set[str] = set()
        self._timer: Timer | None = None

    @property
    def link(self) -> SwarmLink:
        """The (first) watched swarm's link."""
        return self.links[0]

    @property
    def snapshot(self) -> Snapshot | None:
        """The latest snapshot of the (first) watched swarm, ``None`` before any."""
        return self.snapshots.get(self.links[0].view.swarm) if self.links else None

    def compose(self) -> ComposeResult:
        yield Static(self.waiting_text(), id="title")
        yield Static(self.waiting_text(), id="waiting")
        table = DataTable(id="drones", cursor_type="row", zebra_stripes=True)
        table.display = False
        yield table
        detail = Static("", id="detail")
        detail.display = False
        yield detail
        with Horizontal(id="bottom"):
            yield Static("", id="plot")
            with Vertical(id="side"):
                yield Static("", id="graph")
                yield Static("", id="warnings")
        yield Footer()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """No drone commands (nor their keys in the footer) before a swarm is watched."""
        return bool(self.links) or action not in ("land", "kill", "drone_menu")

    def waiting_text(self) -> str:
        """The line shown until the first message arrives."""
        if not self.links:
            return "pick a swarm…"
        swarms = ", ".join(link.view.swarm for link in self.links)
        return f"waiting for swarm {swarms} on {redact_url(self.links[0].url)}…"

    async def on_mount(self) -> None:
        """Connect (or ask which swarms first) and start refreshing."""
        self._set_compact()
        if self.links:
            await self._start_links()
        else:
            self.push_screen(self.picker, self._picked)

    async def _start_links(self) -> None:
        for link in self.links:
            await link.start()
        self._timer = self.set_interval(self.refresh_s, self.refresh_view)
        self.refresh_view()

    async def _picked(self, swarms: tuple[str, ...] | None) -> None:
        links = []
        try:
            links = [self.make_link(s) for s in swarms or ()]
        except Exception as err:  # SecretsError, TLS files: say it, let the operator pick again
            self.notify(str(err), severity="error", timeout=15)
        if not links:
            self.picker = SwarmPicker(self.picker.url, self.picker.tap, self.picker.directory, self.picker.can_watch)
            self.push_screen(self.picker, self._picked)
            return
        self.links = links
        await self._start_links()

    async def on_unmount(self) -> None:
        """Stop redrawing (the widgets are going away), then leave the broker cleanly."""
        if self._timer is not None:
            self._timer.stop()
            self._timer = None
        for link in self.links:
            await link.close()

    def _set_compact(self) -> None:
        """Narrow or short terminal: the compact layout (checked at every refresh, so a resize is followed)."""
        self.screen.set_class(self.size.width < WIDE_SIZE[0] or self.size.height < WIDE_SIZE[1], "-compact")

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        """The cursor moved: the detail pane follows it."""
        if event.data_table.id == "drones" and event.row_key is not None and event.row_key.value is not None:
            self.selected = self._key_to_drone(event.row_key.value)
            self._update_detail()

    def _row_key(self, swarm: str, drone: str) -> str:
        return f"{swarm}/{drone}" if len(self.links) > 1 else drone

    def _key_to_drone(self, key: str) -> tuple[str, str]:
        if len(self.links) > 1:
            swarm, _, drone = key.partition("/")
            return swarm, drone
        return self.links[0].view.swarm, key

    def _rows(self) -> list[tuple[str, DroneRow]]:
        return [(swarm, row) for swarm, snap in self.snapshots.items() for row in snap.rows]

    def _rebuild_table(self, table: DataTable, columns: tuple[tuple[str, int], ...]) -> None:
        """New column set: rebuild the table, keeping the cursor on the same drone."""
        headers = {c.key: c.header for c in COLUMNS}
        table.clear(columns=True)
        for key, width in columns:
            table.add_column(headers[key], key=key, width=width)
        self._row_keys.clear()
        self.columns = columns

    def refresh_view(self) -> None:
        """Poll the links and redraw title, table, detail pane, plot, graph and warnings."""
        self.snapshots = {link.view.swarm: link.poll() for link in self.links}
        try:
            table = self.query_one("#drones", DataTable)
            title, waiting, detail, plot, graph, warnings = (self.query_one(f"#{name}", Static) for name in (
                "title", "waiting", "detail", "plot", "graph", "warnings"))
        except NoMatches:  # the main screen is not the active one (modal on top) or is being torn down
            return
        self._set_compact()
        title.update(_title_text(self.links, self.snapshots))
        if not any(s.has_data for s in self.snapshots.values()):
            connected = "" if all(link.bus.connected for link in self.links) else " (not connected to the broker yet)"
            waiting.update(self.waiting_text() + connected)
            return
        if not table.display:  # the first data: show the table, and give it the keys (up/down select a drone)
            waiting.display = False
            table.display = detail.display = True
            table.focus()
        rows = self._rows()
        multi = len(self.links) > 1
        columns = layout_columns(self.size.width, max(5, *(len(r.drone) for _, r in rows)),
                                 max(5, *(len(s) for s in self.snapshots)) if multi else None)
        selected_key = self._row_key(*self.selected) if self.selected else None
        if columns != self.columns:
            self._rebuild_table(table, columns)
        widths = dict(columns)
        for swarm, row in rows:
            key = self._row_key(swarm, row.drone)
            cells = row_cells(row, self.links[0].view.limits, swarm, widths)
            if key not in self._row_keys:
                table.add_row(*(cells[k] for k, _ in columns), key=key)
                self._row_keys.add(key)
                if key == selected_key:
                    table.move_cursor(row=table.get_row_index(key))
            else:
                for k, _ in columns:
                    table.update_cell(key, k, cells[k])
        if self.selected is None and rows:
            self.selected = (rows[0][0], rows[0][1].drone)
        self._update_detail()
        first = self.links[0]
        snap = self.snapshots[first.view.swarm]
        width = plot.content_size.width - max((len(r.drone) for r in snap.rows), default=0) - 1
        plot.update(plot_text(first.view, snap, max(width, 10)))
        graph.update(Text("\n").join(graph_text(s) for s in self.snapshots.values()))
        warnings.update(warnings_text(list(self.snapshots.values())))

    def _update_detail(self) -> None:
        if self.selected is None:
            return
        swarm, drone = self.selected
        snap = self.snapshots.get(swarm)
        try:
            detail = self.query_one("#detail", Static)
        except NoMatches:
            return
        if snap is None or drone not in {r.drone for r in snap.rows}:
            return
        link = next(link for link in self.links if link.view.swarm == swarm)
        compact = self.screen.has_class("-compact")
        detail.border_title = f"{drone} · {swarm}" if len(self.links) > 1 else drone
        detail.update(detail_text(snap.row(drone), snap, link.view,
                                  history_w=max(detail.content_size.width - 20, 10) if compact else 0))

    def _send(self, action: CommandAction, swarm: str | None = None, target: str | None = None) -> None:
        """Send ``action`` to ``target`` of ``swarm``, or to every drone of every watched swarm."""
        for link in self.links:
            if swarm is None or link.view.swarm == swarm:
                self.sent.append(link.send(action, target))
        who = f"{target} ({swarm})" if target and len(self.links) > 1 else (target or "every drone")
        self.notify(f"{action.value.upper()} sent to {who}",
                    severity="error" if action is CommandAction.KILL else "warning")

    def action_land(self) -> None:
        """``l``: land every drone."""
        if self.links:
            self._send(CommandAction.LAND)

    def action_kill(self) -> None:
        """``k``: ask, then kill every drone."""
        if not self.links:
            return
        swarms = ", ".join(link.view.swarm for link in self.links)
        what = "every drone of the swarm" if len(self.links) == 1 else f"every drone of the swarms {swarms}"

        def answered(yes: bool | None) -> None:
            if yes:
                self._send(CommandAction.KILL)
            else:
                self.notify("kill cancelled")

        self.push_screen(ConfirmKill(what), answered)

    def action_drone_menu(self) -> None:
        """``enter``: the selected drone's commands."""
        if self.selected is None:
            self.notify("no drone selected yet", severity="warning")
            return
        swarm, drone = self.selected

        def confirmed(yes: bool | None) -> None:
            if yes:
                self._send(CommandAction.KILL, swarm, drone)
            else:
                self.notify("kill cancelled")

        def picked(action: str | None) -> None:
            if action == "kill":
                self.push_screen(ConfirmKill(f"{drone} (swarm {swarm})"), confirmed)
            elif action is not None:
                self._send(CommandAction(action), swarm, drone)

        self.push_screen(DroneActions(drone, swarm), picked)


# ------------------------------------------------------------------------------------- the CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl monitor``."""
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port (default: the --graph config's broker)")
    parser.add_argument("--swarm", default=None, metavar="ID",
                        help="swarm id (default: the --graph config's; without either, pick among the swarms on the "
                        "broker)")
    parser.add_argument("--graph", default=None, metavar="FILE",
                        help="swarm config YAML: the drones and edges up front (default: discover them)")
    parser.add_argument("--once", action="store_true",
                        help="print one snapshot and exit (without a swarm: the swarms on the broker)")
    parser.add_argument("--json", action="store_true", help="with --once: the snapshot as JSON")
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="with --once: how long to wait for data [s] (default 10)")
    parser.add_argument("--stale", type=float, default=1.0, metavar="S",
                        help="link age that makes a drone stale [s] (default 1)")
    parser.add_argument("--low-battery", type=float, default=20.0, metavar="PCT",
                        help="warn below this remaining battery [%%] (default 20)")
    parser.add_argument("--id", default=None,
                        help="this ground station's bus id (default monitor-<pid>-<random>)")
    parser.add_argument("--secrets", default=None, metavar="DIR",
                        help="the swarm's secrets folder (default: the --graph config's security.secrets, else "
                        "$SWARMCTL_HOME/swarms/<swarm>); the ground station's keys are in DIR/ground")
    parser.add_argument("--no-auth", action="store_true",
                        help="the swarm flies with security.message_auth: false (without --graph)")


@dataclasses.dataclass(frozen=True)
class _Setup:
    """What the arguments ask for.

    Attributes
    ----------
    url : str
        Broker URL.
    view : SwarmView or None
        The one swarm to watch; ``None``: discover the swarms on the broker.
    drones : list of str
        Drones of the config (empty: discover them).
    options : dict
        PeerBus security arguments of the ground station.
    """

    url: str
    view: SwarmView | None
    drones: list[str]
    options: dict


def _setup(args: argparse.Namespace) -> _Setup | str:
    """What to watch from the arguments, or an error message.

    Raises
    ------
    SecretsError
        The ground station's keys (or TLS files) are missing.
    """
    from swarmctl.bus.peer_bus import parse_broker_url
    from swarmctl.config import SecurityConfig
    from swarmctl.security.join import bus_kwargs, secrets_root
    from swarmctl.security.store import GROUND, default_root

    roles: dict[str, str] = {}
    edges: list[tuple[str, str]] = []
    swarm, url = args.swarm, args.broker
    security, root = None, Path(args.secrets) if args.secrets else None
    if args.graph:
        from swarmctl.config import load_swarm

        cfg = load_swarm(args.graph)
        roles = {d.id: d.role for d in cfg.drones}
        edges = list(cfg.edge_pairs)
        swarm = swarm or cfg.swarm
        url = url or cfg.broker or None
        security, root = cfg.security, root or secrets_root(cfg)
    if not url:
        return "no broker: pass --broker mqtt://host:port (or a --graph config with broker: set)"
    try:
        tls = parse_broker_url(url).tls
    except ValueError as err:
        return f"--broker: {err}"
    if not swarm:
        if args.secrets:
            return "--secrets is one swarm's folder: pass --swarm ID with it"
        if tls:
            return ("an mqtts:// broker: pass --swarm ID or --graph FILE (its ground/ TLS credentials; the secure "
                    "bus's ACL lets a ground station read its own swarm only)")
        return _Setup(url, None, [], {})
    if security is None:
        security = SecurityConfig(message_auth=not args.no_auth, tls=tls)
    options = bus_kwargs(root or default_root(swarm), GROUND, security)
    limits = MonitorLimits(stale_s=args.stale, low_battery_pct=args.low_battery)
    return _Setup(url, SwarmView(swarm, roles, edges, limits), list(roles), options)


async def snapshot_once(link: SwarmLink, timeout_s: float, settle_s: float = 1.0) -> Snapshot:
    """Connect, wait for data, return one snapshot.

    Waits until every known drone has sent a state (or is done / offline) and ``settle_s`` [s]
    have passed since the first message, or until ``timeout_s`` [s]; the snapshot may then be
    partial or empty (``has_data`` False).
    """
    await link.start()
    try:
        deadline = time.monotonic() + timeout_s
        first: float | None = None
        while True:
            snap = link.poll()
            now = time.monotonic()
            if snap.has_data and first is None:
                first = now
            complete = snap.has_data and all(  # a state from every drone that is still up
                r.vz_mps is not None or r.online is False or r.mode in DONE_MODES for r in snap.rows)
            if (complete and now - first >= settle_s) or now >= deadline:
                return snap
            await asyncio.sleep(0.05)
    finally:
        await link.close()


def _directory_tap(url: str, no_auth: bool) -> tuple[SwarmDirectory, object]:
    """A swarm directory and the (not started) tap that feeds it; keys from ``$SWARMCTL_HOME/swarms/<swarm>``."""
    from swarmctl.bus.readable import BusReader, reader_keys
    from swarmctl.bus.tap import BusTap
    from swarmctl.security.store import default_root

    reader = BusReader(lambda swarm: None if no_auth else reader_keys(default_root(swarm)))
    directory = SwarmDirectory(reader)
    tap = BusTap(url, ["swarm/+/+/state", "swarm/+/+/status"], directory.ingest)
    return directory, tap


async def discover_once(url: str, timeout_s: float, no_auth: bool = False,
                        settle_s: float = 1.0) -> tuple[tuple[SwarmEntry, ...], bool]:
    """The swarms on the broker: ``(entries, connected)``, after ``settle_s`` [s] from the first one
    heard, or at ``timeout_s`` [s]."""
    directory, tap = _directory_tap(url, no_auth)
    await tap.start()
    try:
        deadline = time.monotonic() + timeout_s
        first: float | None = None
        connected = False
        while True:
            now = time.monotonic()
            connected = connected or tap.connected
            entries = directory.entries(now)
            if entries and first is None:
                first = now
            if (first is not None and now - first >= settle_s) or now >= deadline:
                return entries, connected
            await asyncio.sleep(0.05)
    finally:
        await tap.close()


def format_snapshot(snap: Snapshot) -> str:
    """Plain-text form of a snapshot (``--once`` without ``--json``)."""
    lines = [f"swarm {snap.swarm}: {len(snap.rows)} drones"]
    for r in snap.rows:
        cells = row_cells(r)
        lines.append("  " + "  ".join(f"{c.header}={cells[c.key]}" for c in COLUMNS if c.key != "swarm"))
    lines.append("graph: " + (", ".join(f"{a}->{b}" for a, b in snap.edges) or "unknown")
                 + f" ({snap.edges_source})")
    lines.extend(f"{w.severity}: {w.text}" for w in snap.warnings)
    return "\n".join(lines)


def _can_watch(no_auth: bool) -> Callable[[SwarmEntry], str | None]:
    from swarmctl.security.store import default_root

    def can_watch(e: SwarmEntry) -> str | None:
        if no_auth or e.keys:
            return None
        return (f"no keys for this swarm in {default_root(e.swarm)}: copy its ground/ folder there, or run "
                f"swarmctl monitor --swarm {e.swarm} --secrets DIR")

    return can_watch


def _run_discovery(args: argparse.Namespace, url: str) -> int:
    if args.once:
        entries, connected = asyncio.run(discover_once(url, args.timeout, args.no_auth))
        if not connected:
            print(f"swarmctl monitor: could not connect to the broker {redact_url(url)} within {args.timeout:g} s",
                  file=sys.stderr)
            return 1
        if not entries:
            print(f"swarmctl monitor: no swarm on {redact_url(url)} within {args.timeout:g} s", file=sys.stderr)
            return 1
        if args.json:
            print(json.dumps({"broker": redact_url(url), "swarms": [dataclasses.asdict(e) for e in entries]}))
        else:
            for e in entries:
                print(f"{e.swarm}: {len(e.drones)} drones ({', '.join(e.drones)}), {e.live} live, {e.online} online, "
                      f"verified: {e.verified}")
        return 0
    directory, tap = _directory_tap(url, args.no_auth)
    limits = MonitorLimits(stale_s=args.stale, low_battery_pct=args.low_battery)

    def make_link(swarm: str) -> SwarmLink:
        from swarmctl.config import SecurityConfig
        from swarmctl.security.join import bus_kwargs
        from swarmctl.security.store import GROUND, default_root

        options = bus_kwargs(default_root(swarm), GROUND, SecurityConfig(message_auth=not args.no_auth))
        return SwarmLink(url, SwarmView(swarm, limits=limits), (), args.id, discover=True, bus_options=options)

    MonitorApp(picker=SwarmPicker(url, tap, directory, _can_watch(args.no_auth)), make_link=make_link).run()
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of ``swarmctl monitor``: 0 on success, 1 if ``--once`` got nothing, 2 on bad usage."""
    setup = _setup(args)
    if isinstance(setup, str):
        print(f"swarmctl monitor: {setup}", file=sys.stderr)
        return 2
    url, view, drones = setup.url, setup.view, setup.drones
    if view is None:
        return _run_discovery(args, url)
    if args.once:
        link = SwarmLink(url, view, drones, args.id, discover=not drones, bus_options=setup.options)
        snap = asyncio.run(snapshot_once(link, args.timeout))
        if not link.ever_connected:
            print(f"swarmctl monitor: could not connect to the broker {redact_url(url)} within {args.timeout:g} s",
                  file=sys.stderr)
            return 1
        if not snap.has_data:
            print(f"swarmctl monitor: nothing from swarm {view.swarm} on {redact_url(url)} within {args.timeout:g} s "
                  f"(is a flight running on that broker?)", file=sys.stderr)
            return 1
        c = link.bus.counters
        if args.json:
            print(json.dumps({**snap.to_dict(), "bus": dataclasses.asdict(c)}))
        else:
            print(format_snapshot(snap) + "\n" + bus_text(c))
        return 0
    app = MonitorApp(SwarmLink(url, view, drones, args.id, discover=not drones, bus_options=setup.options))
    app.run()
    return 0
