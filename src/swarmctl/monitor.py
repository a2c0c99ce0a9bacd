"""``swarmctl monitor``: live ground-station view of a swarm flown by any process on the broker.

It joins the broker as a ground station (a :class:`~swarmctl.bus.peer_bus.PeerBus` with role
``ground``), feeds every accepted state and retained status into a
:class:`~swarmctl.monitor_view.SwarmView` (the pure model) and renders its snapshots:

* a textual App (default): one row per drone, a unicode v_z plot, the communication graph, the
  warnings; keys ``l`` land all, ``k`` kill all (after a confirmation), ``q`` quit;
* ``--once [--json]``: one snapshot on stdout, for scripts (exit 1 if nothing arrived in
  ``--timeout`` seconds).

Commands go out as :class:`~swarmctl.bus.schema.CommandMsg` on ``swarm/<swarm>/cmd`` (QoS 1) to
every drone (``target=None``); the agents obey them. See docs/monitor.md.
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
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen
from textual.timer import Timer
from textual.widgets import DataTable, Footer, Label, Static

from swarmctl.bus.peer_bus import PeerBus, redact_url
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg, StatusMsg
from swarmctl.monitor_view import DONE_MODES, DroneRow, MonitorLimits, Snapshot, SwarmView

__all__ = ["ConfirmKill", "MonitorApp", "SwarmLink", "add_arguments", "format_snapshot", "graph_text", "plot_text",
           "row_cells", "run", "snapshot_once", "sparkline", "warnings_text"]

#: Unicode blocks of the v_z plot, lowest first.
BLOCKS = "▁▂▃▄▅▆▇█"

#: Columns of the drone table: (key, header).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("drone", "drone"), ("role", "role"), ("online", "link"), ("age", "age s"), ("mode", "mode"),
    ("armed", "armed"), ("alt", "alt m"), ("vz", "v_z m/s"), ("ref", "ref m/s"), ("sync", "sync err"),
    ("thrust", "thrust"), ("bat_v", "bat V"), ("bat_pct", "bat %"), ("gain", "|θ|"), ("reason", "last reason"),
)


# ------------------------------------------------------------------------------------ the link


class SwarmLink:
    """The monitor's bus edge: one ground-station PeerBus pumping messages into a SwarmView.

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
        """Ingest statuses that changed since the last call; return the current snapshot."""
        now = self.clock()
        self.ever_connected = self.ever_connected or self.bus.connected
        for drone in self.bus.peers:
            status = self.bus.status_of(drone)
            if status is not None and self._seen.get(drone) is not status:
                self._seen[drone] = status
                self.view.ingest_status(status, now)
        return self.view.snapshot(now)

    def send(self, action: CommandAction) -> CommandMsg:
        """Queue ``action`` for every drone of the swarm (QoS 1); returns the command sent."""
        cmd = CommandMsg(SCHEMA_VERSION, self.bus.drone, action, time.time(), random.getrandbits(63))
        self.bus.publish_command(cmd)
        return cmd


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


def row_cells(row: DroneRow, limits: MonitorLimits | None = None) -> dict[str, Text | str]:
    """Table cells of one row, keyed like :data:`COLUMNS`, styled with the thresholds of ``limits``."""
    limits = limits or MonitorLimits()
    if row.online is None:
        online = Text("?", style="dim")
    elif row.online and not row.stale:
        online = Text("online", style="bold green")
    elif row.online:
        online = Text("stale", style="bold yellow")
    else:
        online = Text("OFFLINE", style="bold white on red")
    age = Text(_num(row.link_age_s, ".2f"), style="bold yellow" if row.stale and row.link_age_s else "")
    mode_style = "bold red" if row.mode in ("hold", "land", "kill", "killed", "failed") else ""
    low_bat = row.battery_pct is not None and row.battery_pct < limits.low_battery_pct
    old = row.state_age_s is not None and row.state_age_s > limits.stale_s  # frozen values (no state while landing)

    def state_cell(x: float | None, spec: str) -> Text:
        return Text(_num(x, spec), style="dim italic" if old else "")

    return {
        "drone": Text(row.drone, style="bold"),
        "role": row.role or "?",
        "online": online,
        "age": age,
        "mode": Text(row.mode or "–", style=mode_style),
        "armed": "–" if row.armed is None else ("ARMED" if row.armed else "disarmed"),
        "alt": state_cell(row.alt_m, ".2f"),
        "vz": state_cell(row.vz_mps, "+.2f"),
        "ref": state_cell(row.vz_ref_mps, "+.2f"),
        "sync": state_cell(row.sync_err_mps, "+.3f"),
        "thrust": state_cell(row.thrust_norm, ".2f"),
        "bat_v": _num(row.battery_v, ".2f"),
        "bat_pct": Text(_num(row.battery_pct, ".0f"), style="bold red" if low_bat else ""),
        "gain": state_cell(row.gain_norm, ".2f"),
        "reason": (row.reason[:48] + "…") if len(row.reason) > 49 else row.reason,
    }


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

    label = {"graph": "from --graph", "inferred": "inferred from sync errors", "none": "unknown yet"}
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


def warnings_text(snap: Snapshot) -> Text:
    """The warnings, errors first, or a calm line."""
    if not snap.warnings:
        return Text("no warnings", style="green")
    text = Text()
    for w in snap.warnings:
        style = "bold white on red" if w.severity == "error" else "bold yellow"
        text.append(("✖ " if w.severity == "error" else "▲ ") + w.text + "\n", style=style)
    return text


# ----------------------------------------------------------------------------------- the App


class ConfirmKill(ModalScreen[bool]):
    """Modal asking to confirm the kill command: ``y`` kills, ``n`` / Escape cancels."""

    BINDINGS: ClassVar[list[Binding]] = [Binding("y", "answer(True)", "kill"), Binding("n", "answer(False)", "cancel"),
                                         Binding("escape", "answer(False)", "cancel")]
    DEFAULT_CSS = """
    ConfirmKill { align: center middle; }
    ConfirmKill > Label { border: thick red; padding: 1 2; background: $panel; }
    """

    def compose(self) -> ComposeResult:
        yield Label("KILL every drone of the swarm? Motors stop in the air.\n\n"
                    "  y = kill all     n / Esc = cancel", id="question")

    def action_answer(self, yes: bool) -> None:
        """Close the modal with the answer."""
        self.dismiss(yes)


class MonitorApp(App[int]):
    """The live monitor.

    Parameters
    ----------
    link : SwarmLink
        Bus edge and model (started on mount, closed on unmount).
    refresh_s : float
        Screen refresh period [s].

    Attributes
    ----------
    link : SwarmLink
    snapshot : Snapshot or None
        The latest rendered snapshot.
    sent : list of CommandMsg
        Commands sent by this App, oldest first.
    """

    TITLE = "swarmctl monitor"
    BINDINGS: ClassVar[list[Binding]] = [
        Binding("l", "land", "land all"), Binding("k", "kill", "kill all…"), Binding("q", "quit", "quit")]
    DEFAULT_CSS = """
    #title { height: 1; background: $boost; text-style: bold; }
    #waiting { height: 3; content-align: center middle; color: $warning; }
    #drones { height: auto; max-height: 60%; }
    #bottom { height: 1fr; }
    #plot { width: 2fr; border: round $primary; padding: 0 1; }
    #side { width: 1fr; }
    #graph { border: round $primary; padding: 0 1; height: auto; }
    #warnings { border: round $warning; padding: 0 1; height: 1fr; }
    """

    def __init__(self, link: SwarmLink, refresh_s: float = 0.25) -> None:
        super().__init__()
        self.link = link
        self.refresh_s = refresh_s
        self.snapshot: Snapshot | None = None
        self.sent: list[CommandMsg] = []
        self._row_keys: set[str] = set()
        self._timer: Timer | None = None

    def compose(self) -> ComposeResult:
        yield Static(f"swarm {self.link.view.swarm} on {redact_url(self.link.url)}", id="title")
        yield Static(self.waiting_text(), id="waiting")
        table = DataTable(id="drones", cursor_type="row", zebra_stripes=True)
        for key, header in COLUMNS:
            table.add_column(header, key=key)
        table.display = False
        yield table
        with Horizontal(id="bottom"):
            yield Static("", id="plot")
            with Vertical(id="side"):
                yield Static("", id="graph")
                yield Static("", id="warnings")
        yield Footer()

    def waiting_text(self) -> str:
        """The line shown until the first message arrives."""
        return f"waiting for swarm {self.link.view.swarm} on {redact_url(self.link.url)}…"

    async def on_mount(self) -> None:
        """Connect and start refreshing."""
        await self.link.start()
        self._timer = self.set_interval(self.refresh_s, self.refresh_view)
        self.refresh_view()

    async def on_unmount(self) -> None:
        """Stop redrawing (the widgets are going away), then leave the broker cleanly."""
        if self._timer is not None:
            self._timer.stop()
            self._timer = None
        await self.link.close()

    def refresh_view(self) -> None:
        """Poll the link and redraw table, plot, graph and warnings."""
        snap = self.link.poll()
        self.snapshot = snap
        try:
            table = self.query_one("#drones", DataTable)
            title, waiting, plot, graph, warnings = (
                self.query_one(f"#{name}", Static) for name in ("title", "waiting", "plot", "graph", "warnings"))
        except NoMatches:  # the main screen is not the active one (modal on top) or is being torn down
            return
        connected = "" if self.link.bus.connected else " (not connected to the broker yet)"
        if not snap.has_data:
            waiting.update(self.waiting_text() + connected)
            return
        waiting.display = False
        table.display = True
        for row in snap.rows:
            cells = row_cells(row, self.link.view.limits)
            if row.drone not in self._row_keys:
                table.add_row(*(cells[k] for k, _ in COLUMNS), key=row.drone)
                self._row_keys.add(row.drone)
            else:
                for key, _ in COLUMNS:
                    table.update_cell(row.drone, key, cells[key], update_width=True)
        online = sum(1 for r in snap.rows if r.online and not r.stale)
        title.update(f"swarm {snap.swarm} on {redact_url(self.link.url)}{connected} — {len(snap.rows)} drones, "
                     f"{online} online — {bus_text(self.link.bus.counters)}")
        width = plot.content_size.width - max(len(r.drone) for r in snap.rows) - 1
        plot.update(plot_text(self.link.view, snap, max(width, 10)))
        graph.update(graph_text(snap))
        warnings.update(warnings_text(snap))

    def action_land(self) -> None:
        """``l``: land every drone."""
        self.sent.append(self.link.send(CommandAction.LAND))
        self.notify("LAND sent to every drone", severity="warning")

    def action_kill(self) -> None:
        """``k``: ask, then kill every drone."""

        def answered(yes: bool | None) -> None:
            if yes:
                self.sent.append(self.link.send(CommandAction.KILL))
                self.notify("KILL sent to every drone", severity="error")
            else:
                self.notify("kill cancelled")

        self.push_screen(ConfirmKill(), answered)


# ------------------------------------------------------------------------------------- the CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl monitor``."""
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="MQTT broker mqtt://host:port (default: the --graph config's broker)")
    parser.add_argument("--swarm", default=None, metavar="ID", help="swarm id (default: the --graph config's)")
    parser.add_argument("--graph", default=None, metavar="FILE",
                        help="swarm config YAML: the drones and edges up front (default: discover them)")
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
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


def _setup(args: argparse.Namespace) -> tuple[str, SwarmView, list[str], dict] | str:
    """(broker URL, view, drones, bus options) from the arguments, or an error message. No drones = discover.

    Raises
    ------
    SecretsError
        The ground station's keys (or TLS files) are missing.
    """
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
    if not swarm:
        return "no swarm: pass --swarm ID or --graph FILE"
    if not url:
        return "no broker: pass --broker mqtt://host:port (or a --graph config with broker: set)"
    if security is None:
        security = SecurityConfig(message_auth=not args.no_auth, tls=url.startswith("mqtts://"))
    options = bus_kwargs(root or default_root(swarm), GROUND, security)
    limits = MonitorLimits(stale_s=args.stale, low_battery_pct=args.low_battery)
    return url, SwarmView(swarm, roles, edges, limits), list(roles), options


def bus_text(c) -> str:
    """The bus counters of the title bar: accepted traffic, and every drop by its reason."""
    return (f"bus: {c.received} states, {c.received_status} statuses, {c.reconnects} reconnects — dropped: "
            f"{c.dropped_forged} forged, {c.dropped_replayed} replayed, {c.dropped_stale} stale, "
            f"{c.dropped_malformed} malformed")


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


def format_snapshot(snap: Snapshot) -> str:
    """Plain-text form of a snapshot (``--once`` without ``--json``)."""
    lines = [f"swarm {snap.swarm}: {len(snap.rows)} drones"]
    for r in snap.rows:
        cells = row_cells(r)
        lines.append("  " + "  ".join(f"{h}={cells[k]}" for k, h in COLUMNS))
    lines.append("graph: " + (", ".join(f"{a}->{b}" for a, b in snap.edges) or "unknown")
                 + f" ({snap.edges_source})")
    lines.extend(f"{w.severity}: {w.text}" for w in snap.warnings)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``swarmctl monitor``: 0 on success, 1 if ``--once`` got nothing, 2 on bad usage."""
    setup = _setup(args)
    if isinstance(setup, str):
        print(f"swarmctl monitor: {setup}", file=sys.stderr)
        return 2
    url, view, drones, options = setup
    if args.once:
        link = SwarmLink(url, view, drones, args.id, discover=not drones, bus_options=options)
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
    app = MonitorApp(SwarmLink(url, view, drones, args.id, discover=not drones, bus_options=options))
    app.run()
    return 0
