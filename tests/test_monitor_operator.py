"""What an operator works with in ``swarmctl monitor``: columns that collapse by priority (80x24),
the detail pane, per-drone commands with the kill confirmation, bus loss and drops, and the swarm
picker. The App runs headless (``run_test`` + Pilot) against a real mosquitto and drones that are
real authenticated PeerBuses (``fake_swarm``); the commands are judged by what the drones' buses
received. The vehicles' side (a per-drone land landing only that drone) is in
``test_monitor_flight.py``. Timeouts are failure guards, never assertions on durations.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import sys
import time

import aiomqtt
import pytest
from textual.widgets import DataTable

from fake_swarm import FakeSwarm
from swarmctl.bus.auth import MessageKeys, Sealer
from swarmctl.bus.peer_bus import PeerBus, parse_broker_url
from swarmctl.bus.readable import BusReader, reader_keys
from swarmctl.bus.schema import SCHEMA_VERSION, StateMsg, StatusMsg, encode
from swarmctl.bus.tap import TapMessage
from swarmctl.config import SecurityConfig
from swarmctl.monitor import (
    CELL_PAD_W,
    COLUMNS,
    SCROLLBAR_W,
    ConfirmKill,
    DroneActions,
    MonitorApp,
    SwarmLink,
    SwarmPicker,
    _can_watch,
    _directory_tap,
    layout_columns,
)
from swarmctl.monitor_discovery import SwarmDirectory
from swarmctl.monitor_view import DropCounts, MonitorLimits, SwarmView
from swarmctl.security import store
from swarmctl.security.join import bus_kwargs

CHAIN = {"leader": "leader", "f1": "follower", "f2": "follower"}


def state(sender: str, seq: int) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, time.time(), (0.0, 0.0), -1.5, 0.1, 0.0, "profile")


def status(sender: str, **kw) -> StatusMsg:
    fields = {"online": True, "role": "follower", "mode": "profile", "armed": True, "reason": "", "t_s": time.time()}
    fields.update(kw)
    return StatusMsg(SCHEMA_VERSION, sender, **fields)


# ------------------------------------------------------------------------------------ pure parts


def test_columns_collapse_by_priority_and_fit():
    at80 = layout_columns(80)
    assert [k for k, _ in at80] == ["drone", "online", "age", "mode", "px4", "alt", "vz", "bat_pct", "loss"]
    assert sum(w + CELL_PAD_W for _, w in at80) + SCROLLBAR_W <= 80
    wide = layout_columns(250)
    assert {k for k, _ in wide} == {c.key for c in COLUMNS} - {"swarm"}
    assert "swarm" in dict(layout_columns(250, swarm_w=8))
    priority = {c.key: c.priority for c in COLUMNS}
    previous: set[str] = set()
    for width in range(20, 251):  # a wider terminal only ever adds columns, least important last
        keys = {k for k, _ in layout_columns(width)}
        assert previous <= keys, width
        assert all(priority[k] < priority[m] for k in keys for m in set(priority) - keys - {"swarm"}), width
        assert sum(w + CELL_PAD_W for _, w in layout_columns(width)) + SCROLLBAR_W <= width
        previous = keys


def test_view_counts_seq_gaps_as_loss_and_a_restart_as_none():
    view = SwarmView("s", limits=MonitorLimits(loss_window_s=1.0, loss_warn_pct=5.0))
    t = 0.0
    for seq in [*range(1, 51), *range(52, 201, 2)]:  # then every other state lost: 75 lost
        t += 0.02
        view.ingest_state(state("f1", seq), t)
    row = view.snapshot(t).row("f1")
    assert row.states_received == 125 and row.states_lost == 75
    assert row.loss_recent_pct == pytest.approx(50.0)  # the last second: half of them lost
    assert any(w.kind == "loss" for w in view.snapshot(t).warnings)
    for seq in range(1, 60):  # the agent restarted: a new numbering, no gap
        t += 0.02
        view.ingest_state(state("f1", seq), t)
    row = view.snapshot(t).row("f1")
    assert row.states_lost == 75 and row.loss_recent_pct == 0.0
    assert not any(w.kind == "loss" for w in view.snapshot(t).warnings)
    assert view.snapshot(t + 5.0).row("f1").loss_recent_pct is None  # nothing in the window


def test_view_statustext_px4_mode_and_drops():
    view = SwarmView("s")
    view.ingest_status(status("f1", px4_mode="OFFBOARD", statustext="Armed by external command"), 1.0)
    view.ingest_status(status("f1", px4_mode="OFFBOARD", statustext="Armed by external command"), 2.0)
    row = view.snapshot(3.5).row("f1")
    assert row.px4_mode == "OFFBOARD" and row.statustext == "Armed by external command"
    assert row.statustext_age_s == pytest.approx(2.5)  # since it first appeared, not since the last status
    view.ingest_status(status("f1", px4_mode="LAND", statustext="Landing detected"), 4.0)
    assert view.snapshot(4.5).row("f1").statustext_age_s == pytest.approx(0.5)
    view.ingest_drops("f1", DropCounts(forged=3))
    view.ingest_drops("stranger", DropCounts(forged=9))  # a topic nobody verified makes no row
    snap = view.snapshot(5.0)
    assert [r.drone for r in snap.rows] == ["f1"] and snap.row("f1").drops.forged == 3
    assert "f1: 3 forged messages on its topics (dropped)" in [w.text for w in snap.warnings]
    assert json.loads(json.dumps(snap.to_dict()))["drones"]["f1"]["drops"]["forged"] == 3


def test_directory_lists_swarms_and_says_what_it_verified():
    keys = {"lab": MessageKeys.generate(), "other": MessageKeys.generate()}
    seal = {s: Sealer(k) for s, k in keys.items()}
    mine = {"lab": keys["lab"], "wrongkeys": MessageKeys.generate()}
    directory = SwarmDirectory(BusReader(mine.get), live_s=2.0)

    def feed(swarm, drone, kind, msg, sealer, t):
        topic = f"swarm/{swarm}/{drone}/{kind}"
        directory.ingest(TapMessage(topic, sealer.seal(topic, encode(msg), time.time()), kind == "status", 0,
                                    time.time(), t))

    feed("lab", "leader", "status", status("leader", role="leader"), seal["lab"], 0.0)
    feed("lab", "f1", "status", status("f1", online=False), seal["lab"], 0.0)
    feed("lab", "monitor-1", "status", status("monitor-1", role="ground"), seal["lab"], 0.0)
    feed("lab", "leader", "state", state("leader", 1), seal["lab"], 9.0)
    feed("other", "x", "state", state("x", 1), seal["other"], 9.5)
    feed("wrongkeys", "y", "state", state("y", 1), seal["other"], 9.5)
    lab, other, wrong = directory.entries(10.0)
    assert (lab.swarm, lab.drones, lab.live, lab.online, lab.verified) == ("lab", ("f1", "leader"), 1, 1, "yes")
    assert lab.keys and lab.age_s == pytest.approx(1.0)
    assert (other.swarm, other.drones, other.verified, other.keys) == ("other", ("x",), "no keys", False)
    assert (wrong.swarm, wrong.drones, wrong.verified) == ("wrongkeys", ("y",), "forged")
    assert directory.entries(20.0)[0].live == 0


# ------------------------------------------------------------------------- the App on a real broker


def ground_link(url: str, fake: FakeSwarm, graph: bool = True) -> SwarmLink:
    options = bus_kwargs(fake.root, store.GROUND, SecurityConfig())
    view = SwarmView(fake.swarm, fake.roles if graph else {}, [("leader", "f1"), ("f1", "f2")] if graph else ())
    return SwarmLink(url, view, list(fake.roles) if graph else (), discover=not graph, bus_options=options)


async def until(pilot, predicate, timeout_s: float, what: str) -> None:
    """Let the App run until ``predicate()``; fail after ``timeout_s`` (a guard, not a measurement)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await pilot.pause(0.1)


def all_up(app: MonitorApp, drones) -> bool:
    snaps = app.snapshots
    rows = [r for s in snaps.values() for r in s.rows]
    return {r.drone for r in rows} >= set(drones) and all(
        r.online and not r.stale and r.px4_mode and r.vz_mps is not None for r in rows)


async def commands_of(bus: PeerBus, n: int) -> list[tuple[str, str | None]]:
    """The first ``n`` commands the drone's bus received: (action, target)."""
    out = []
    for _ in range(n):
        cmd = await asyncio.wait_for(bus.commands.get(), 10)
        out.append((cmd.action.value, cmd.target))
    return out


async def test_app_80x24_fits_the_table_and_details_the_selected_drone(mosquitto_broker):
    url = mosquitto_broker.url
    async with FakeSwarm(url, "op80", CHAIN) as fake:
        fake.skip["f2"] = 4  # every 4th state of f2 never published
        app = MonitorApp(ground_link(url, fake), refresh_s=0.1)
        async with app.run_test(size=(80, 24)) as pilot:
            await until(pilot, lambda: all_up(app, CHAIN), 20, "three drones up")
            table = app.query_one("#drones", DataTable)
            assert [k for k, _ in app.columns] == ["drone", "online", "age", "mode", "px4", "alt", "vz", "bat_pct",
                                                   "loss"]
            assert table.virtual_size.width <= table.size.width <= 80  # no horizontal scrolling
            assert str(table.get_cell("leader", "px4")) == "OFFBOARD" and str(table.get_cell("f1", "bat_pct")) == "87"
            assert app.query_one("#detail").region.bottom <= 23 and app.query_one("#warnings").region.height >= 3
            detail = str(app.query_one("#detail").render())
            assert detail.startswith("leader · leader → f1 · swarm op80")
            for part in ("PX4 OFFBOARD", "ARMED", "battery 12.10 V 87 %", "PX4 says: Armed by external command",
                         "reason: leader: in-neighbour started the profile", "no drops"):
                assert part in detail, (part, detail)
            await pilot.press("down", "down")
            await until(pilot, lambda: str(app.query_one("#detail").render()).startswith("f2 · follower ← f1"), 5,
                        "the detail pane on f2")
            await until(pilot, lambda: (app.snapshot.row("f2").loss_recent_pct or 0) > 10, 20, "f2's loss")
            assert "f2 bus loss" in str(app.query_one("#warnings").render())
            assert float(str(table.get_cell("f2", "loss"))) > 10 and str(table.get_cell("f1", "loss")) == "0.0"
            await pilot.resize_terminal(220, 50)
            await until(pilot, lambda: len(app.columns) == len(COLUMNS) - 1, 5, "every column on a wide terminal")
            assert app.query_one("#plot").display and "f2 (follower)" not in str(app.query_one("#graph").render())
            assert str(table.get_cell("f1", "reason")).startswith("f1: in-neighbour")


async def test_per_drone_commands_and_kill_confirmation_reach_only_their_drone(mosquitto_broker):
    url = mosquitto_broker.url
    async with FakeSwarm(url, "opcmd", CHAIN) as fake:
        app = MonitorApp(ground_link(url, fake), refresh_s=0.1)
        async with app.run_test(size=(80, 24)) as pilot:
            await until(pilot, lambda: all_up(app, CHAIN), 20, "three drones up")
            await pilot.press("down")  # f1
            await until(pilot, lambda: app.selected == ("opcmd", "f1"), 5, "f1 selected")
            await pilot.press("enter")
            assert isinstance(app.screen, DroneActions)
            await pilot.press("k")
            assert isinstance(app.screen, ConfirmKill) and "f1" in str(app.screen.query_one("#question").render())
            await pilot.press("n")
            assert not isinstance(app.screen, ConfirmKill | DroneActions) and app.sent == []
            await pilot.press("enter", "escape")  # the menu cancelled: nothing either
            assert app.sent == []
            await pilot.press("enter", "k", "y")
            await pilot.press("enter", "h")
            await pilot.press("enter", "r")
            await pilot.press("enter", "l")
            await pilot.press("l")  # every drone
            await pilot.press("k", "n")  # kill all cancelled
            assert [(c.action.value, c.target) for c in app.sent] == [
                ("kill", "f1"), ("hold", "f1"), ("resume", "f1"), ("land", "f1"), ("land", None)]
            assert await commands_of(fake.buses["f1"], 5) == [(c.action.value, c.target) for c in app.sent]
            for other in ("leader", "f2"):  # the first command they got is the swarm-wide land
                assert await commands_of(fake.buses[other], 1) == [("land", None)]
                assert fake.buses[other].commands.empty()


async def test_picker_lists_the_swarms_and_watches_the_ones_it_has_keys_for(mosquitto_broker):
    url = mosquitto_broker.url
    async with (FakeSwarm(url, "pick-a", CHAIN) as a, FakeSwarm(url, "pick-b", CHAIN) as b,
                FakeSwarm(url, "pick-nokeys", {"x": "leader"}) as stranger):
        shutil.rmtree(stranger.root)  # this machine has no keys for it
        directory, tap = _directory_tap(url, no_auth=False)
        limits = MonitorLimits()

        def make_link(swarm: str) -> SwarmLink:
            options = bus_kwargs(store.default_root(swarm), store.GROUND, SecurityConfig())
            return SwarmLink(url, SwarmView(swarm, limits=limits), discover=True, bus_options=options)

        app = MonitorApp(picker=SwarmPicker(url, tap, directory, _can_watch(False)), make_link=make_link,
                         refresh_s=0.1)
        async with app.run_test(size=(80, 24)) as pilot:
            picker = app.screen
            assert isinstance(picker, SwarmPicker)
            ours = ("pick-a", "pick-b", "pick-nokeys")

            def listed():
                return {e.swarm: e for e in picker.entries if e.swarm in ours}

            await until(pilot, lambda: len(listed()) == 3 and all(e.live == len(e.drones) for e in listed().values()),
                        20, "the three swarms, live")
            entries = listed()
            assert entries["pick-a"].drones == ("f1", "f2", "leader") and entries["pick-a"].verified == "yes"
            assert entries["pick-nokeys"].verified == "no keys" and entries["pick-nokeys"].drones == ("x",)
            await pilot.press("a")  # watch all: the two with keys
            await until(pilot, lambda: not isinstance(app.screen, SwarmPicker), 5, "the picker to close")
            watched = [link.view.swarm for link in app.links]
            assert "pick-nokeys" not in watched and {"pick-a", "pick-b"} <= set(watched)
            await until(pilot, lambda: all_up(app, CHAIN) and {"pick-a", "pick-b"} <= set(app.snapshots), 20,
                        "rows of both swarms")
            assert "swarm" in dict(app.columns)
            table = app.query_one("#drones", DataTable)
            assert str(table.get_cell("pick-b/f2", "swarm")) == "pick-b"
            table.move_cursor(row=table.get_row_index("pick-b/f1"))
            await until(pilot, lambda: app.selected == ("pick-b", "f1"), 5, "pick-b/f1 selected")
            await pilot.press("enter", "l")  # lands f1 of pick-b, not f1 of pick-a
            await pilot.press("l")
            assert await commands_of(b.buses["f1"], 2) == [("land", "f1"), ("land", None)]
            assert await commands_of(a.buses["f1"], 1) == [("land", None)]


async def test_once_without_a_swarm_lists_the_swarms_on_the_broker(mosquitto_broker):
    url = mosquitto_broker.url

    async def monitor(*args):
        proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "swarmctl.cli", "monitor", *args,
                                                    stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        return proc.returncode, out.decode(), err.decode()

    code, out, err = await monitor("--broker", url, "--once", "--json", "--timeout", "1")
    assert code == 1 and out == "" and f"no swarm on {url} within 1 s" in err
    code, _, err = await monitor("--broker", url, "--secrets", "/nowhere")
    assert code == 2 and "--secrets is one swarm's folder" in err
    async with FakeSwarm(url, "listed", CHAIN):
        code, out, err = await monitor("--broker", url, "--once", "--json", "--timeout", "20")
        text_code, text, _ = await monitor("--broker", url, "--once", "--timeout", "20")
    assert code == 0, err
    listing = json.loads(out)
    assert listing["broker"] == url
    (entry,) = [e for e in listing["swarms"] if e["swarm"] == "listed"]
    assert entry["drones"] == ["f1", "f2", "leader"] and entry["verified"] == "yes" and entry["online"] == 3
    assert text_code == 0 and "listed: 3 drones (f1, f2, leader)" in text


async def test_forged_traffic_is_counted_under_the_drone_it_pretends_to_be(mosquitto_broker):
    """An intruder without the swarm key publishes on f1's topic: f1's row counts the drops, f1's
    figures stay its own, the operator is warned."""
    url = mosquitto_broker.url
    address = parse_broker_url(url)
    topic = "swarm/opforge/f1/state"
    forger = Sealer(MessageKeys.generate())
    async with FakeSwarm(url, "opforge", CHAIN) as fake:
        app = MonitorApp(ground_link(url, fake), refresh_s=0.1)
        async with app.run_test(size=(80, 24)) as pilot, aiomqtt.Client(address.host, address.port) as intruder:
            await until(pilot, lambda: all_up(app, CHAIN), 20, "three drones up")
            deadline = time.monotonic() + 20
            while app.snapshot.row("f1").drops.forged < 5:
                assert time.monotonic() < deadline, app.snapshot.row("f1")
                await intruder.publish(topic, forger.seal(topic, encode(state("f1", 10**9)), time.time()))
                await pilot.pause(0.05)
            row = app.snapshot.row("f1")
            assert app.snapshot.row("leader").drops == DropCounts() and row.states_lost == 0
            await until(pilot, lambda: "forged messages on its topics" in str(app.query_one("#warnings").render()),
                        5, "the forged warning")
            await pilot.press("down")
            await until(pilot, lambda: "dropped on its topics:" in str(app.query_one("#detail").render()), 5,
                        "f1's drops in the detail pane")


def test_reader_keys_from_a_drone_folder_when_the_ground_one_is_absent(tmp_path):
    store.ensure(tmp_path / "s", "s", ["d1"])
    keys = reader_keys(tmp_path / "s")
    assert keys is not None and keys.ground_private is None  # reading needs no signing key
    shutil.rmtree(tmp_path / "s" / "ground")
    assert reader_keys(tmp_path / "s").swarm_key == keys.swarm_key
    assert reader_keys(tmp_path / "nothing") is None
