"""``swarmctl monitor``: the pure SwarmView model, and the textual App / ``--once --json`` CLI against
real flights (``swarmctl fly`` subprocesses: real MAVSDK <-> mock PX4 over UDP) on a real mosquitto.

The flight tests judge the *vehicles* (the fly process's summary, every drone's events log), not
only the screen. Timeouts are failure guards, never assertions on durations.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import psutil
import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl.bus.peer_bus import PeerBus
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, StateMsg, StatusMsg
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_events
from swarmctl.monitor import ConfirmKill, MonitorApp, SwarmLink, graph_text, row_cells, sparkline, warnings_text
from swarmctl.monitor_view import MonitorLimits, SwarmView
from swarmctl.security.join import bus_kwargs, prepare
from swarmctl.security.store import GROUND

DRONES = ("leader", "f1", "f2")
FLYING = ("climb", "ready", "profile")


def state(sender: str, seq: int = 1, vz: float = 0.0, *, z: float = -1.5, mode: str = "profile",
          sync_err: float | None = None, battery_v: float | None = 12.1, path=None) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, time.time(), (vz, 0.0), z, 0.1, -0.3, mode, battery_v=battery_v,
                    thrust_norm=0.42, sync_err=sync_err, gain_norm=1.5, path=path)


def status(sender: str, online: bool = True, *, role: str = "follower", mode: str = "profile", reason: str = "",
           armed: bool = True, battery_pct: float | None = 80.0) -> StatusMsg:
    return StatusMsg(SCHEMA_VERSION, sender, online, role, mode, armed, reason, time.time(), battery_v=12.0,
                     battery_pct=battery_pct)


# ------------------------------------------------------------------------------ pure SwarmView


def test_view_waits_then_rows_from_state_and_status():
    view = SwarmView("s", {"leader": "leader", "f1": "follower"}, [("leader", "f1")])
    snap = view.snapshot(0.0)
    assert not snap.has_data and [r.drone for r in snap.rows] == ["leader", "f1"]
    view.ingest_status(status("leader", role="leader", mode="ready"), 1.0)
    view.ingest_state(state("leader", vz=-0.25, z=-1.6), 1.5)
    row = view.snapshot(1.6).row("leader")
    assert view.snapshot(1.6).has_data
    assert row.online is True and row.role == "leader" and row.mode == "profile"  # the state is newer
    assert row.alt_m == pytest.approx(1.6) and row.vz_mps == -0.25 and row.vz_ref_mps == -0.3
    assert row.link_age_s == pytest.approx(0.1) and not row.stale
    assert row.armed is True and row.battery_v == 12.1 and row.battery_pct == 80.0
    assert row.thrust_norm == 0.42 and row.gain_norm == 1.5
    view.ingest_status(status("leader", role="leader", mode="land", reason="land command"), 2.0)
    assert view.snapshot(2.0).row("leader").mode == "land"  # now the status is the newer message


def test_view_mode_is_the_one_the_drone_sent_last_by_its_stamps():
    """Statuses are ingested at poll() time, states as they arrive: the last state (mode land) sent
    before the landed status can be ingested after it, and must not hide it; a will stamped at
    connect time does not hide the mode the drone flew in when it vanished."""
    view = SwarmView("s", {"f1": "follower"})
    t0 = time.time()
    sent_last = msgspec.structs.replace(status("f1", mode="landed"), t_s=t0 + 0.001)
    view.ingest_status(sent_last, 10.0)
    view.ingest_state(msgspec.structs.replace(state("f1", 7, mode="land"), t_s=t0), 10.001)
    assert view.snapshot(10.1).row("f1").mode == "landed"
    view.ingest_state(msgspec.structs.replace(state("f1", 8, mode="profile"), t_s=t0 + 0.002), 10.2)
    assert view.snapshot(10.3).row("f1").mode == "profile"  # sent after the status
    will = msgspec.structs.replace(status("f1", online=False, mode="connect", reason="connection lost"), t_s=t0 - 30)
    view.ingest_status(will, 12.0)
    row = view.snapshot(12.1).row("f1")
    assert row.online is False and row.mode == "profile"
    assert "f1 OFFLINE in mode profile: connection lost" in warnings_text(view.snapshot(12.1)).plain


def test_view_staleness_on_the_monitor_clock():
    view = SwarmView("s", limits=MonitorLimits(stale_s=0.5))
    view.ingest_status(status("f1"), 0.0)
    view.ingest_state(state("f1"), 10.0)
    assert not view.snapshot(10.4).row("f1").stale
    snap = view.snapshot(11.0)
    assert snap.row("f1").stale and snap.row("f1").online is True
    assert [(w.drone, w.kind) for w in snap.warnings] == [("f1", "stale")]
    assert "nothing for 1.0 s" in snap.warnings[0].text
    # a drone that landed and went quiet is not stale
    view.ingest_status(status("f1", online=False, mode="landed", reason="landed"), 11.5)
    snap = view.snapshot(30.0)
    assert not snap.row("f1").stale and snap.warnings == ()


def test_view_offline_through_last_will():
    view = SwarmView("s", {"f2": "follower"})
    view.ingest_status(status("f2"), 0.0)
    view.ingest_state(state("f2"), 0.1)
    view.ingest_status(status("f2", online=False, mode="climb", reason="connection lost"), 0.2)  # the will
    snap = view.snapshot(0.3)
    assert snap.row("f2").online is False and snap.row("f2").reason == "connection lost"
    (w,) = snap.warnings
    assert (w.kind, w.severity) == ("offline", "error") and "OFFLINE" in w.text and "connection lost" in w.text


def test_view_warnings_battery_and_failsafe_modes():
    view = SwarmView("s", limits=MonitorLimits(low_battery_pct=20.0, low_battery_v=11.0))
    view.ingest_status(status("a", battery_pct=12.0), 0.0)
    view.ingest_status(status("b", mode="hold", reason="in-neighbour a stale (0.61 s > 0.5 s): holding its altitude"),
                       0.0)
    view.ingest_status(status("c", mode="failed", reason="link lost"), 0.0)
    view.ingest_state(state("d", battery_v=10.5), 0.0)
    for d in "abc":
        view.ingest_state(state(d, mode=view.snapshot(0.0).row(d).mode), -0.5)  # older than the status
    snap = view.snapshot(0.1)
    kinds = {(w.drone, w.kind, w.severity) for w in snap.warnings}
    assert kinds == {("a", "battery", "warning"), ("b", "mode", "warning"), ("c", "mode", "error"),
                     ("d", "battery", "warning")}
    assert snap.warnings[0].severity == "error"  # errors first
    assert any("HOLD: in-neighbour a stale" in w.text for w in snap.warnings)
    assert any("12 % < 20 %" in w.text for w in snap.warnings)


def test_view_graph_from_edges():
    cfg_edges = [("leader", "f1"), ("f1", "f2")]
    view = SwarmView("s", {"leader": "leader", "f1": "follower", "f2": "follower"}, cfg_edges)
    snap = view.snapshot(0.0)
    assert snap.edges == tuple(cfg_edges) and snap.edges_source == "graph"
    assert [r.in_neighbour for r in snap.rows] == [None, "leader", "f1"]


def test_view_shows_the_live_graph_from_the_states_paths():
    """issue 32: f2 re-attached to the leader (its path says so), f1 holds (no path: its configured
    edge), a successor leads (a path of one)."""
    cfg_edges = [("leader", "f1"), ("f1", "f2"), ("f1", "f3")]
    view = SwarmView("s", {"leader": "leader", "f1": "follower", "f2": "follower", "f3": "follower"}, cfg_edges)
    view.ingest_state(state("leader", 1, 0.1, path=("leader",)), 0.0)
    view.ingest_state(state("f1", 1, 0.1), 0.0)
    view.ingest_state(state("f2", 1, 0.1, path=("leader", "f2")), 0.0)
    view.ingest_state(state("f3", 1, 0.1, path=("f3",)), 0.0)
    snap = view.snapshot(0.1)
    assert snap.edges_source == "live"
    assert set(snap.edges) == {("leader", "f1"), ("leader", "f2")}
    assert [r.in_neighbour for r in snap.rows] == [None, "leader", "leader", None]


def test_view_infers_edges_from_sync_errors():
    """f1 listens to the leader, f2 to f1: v_z - sync_err of each follower is its neighbour's v_z."""
    rng = random.Random(1)
    view = SwarmView("s")
    view.ingest_status(status("leader", role="leader"), 0.0)
    latest = {}
    for k in range(1, 40):
        t = 0.02 * k
        for d, nb in (("leader", None), ("f1", "leader"), ("f2", "f1")):
            vz = rng.uniform(-0.3, 0.3)
            err = vz - latest[nb] if nb in latest else None
            view.ingest_state(state(d, k, vz, sync_err=err), t)
            latest[d] = vz
    snap = view.snapshot(1.0)
    assert snap.edges_source == "inferred"
    assert set(snap.edges) == {("leader", "f1"), ("f1", "f2")}
    assert snap.row("f2").in_neighbour == "f1"


def test_view_does_not_infer_from_drones_at_rest():
    view = SwarmView("s")
    for k in range(1, 30):
        for d in DRONES:
            view.ingest_state(state(d, k, 0.0, sync_err=0.0 if d != "leader" else None), 0.02 * k)
    assert view.snapshot(1.0).edges == () and view.snapshot(1.0).edges_source == "none"


def test_view_ignores_ground_stations_and_snapshot_is_json():
    view = SwarmView("s")
    assert not view.ingest_status(status("monitor-123", role="ground", mode="init"), 0.0)
    assert view.drones == () and not view.has_data
    view.ingest_state(state("f1", vz=0.1, sync_err=0.01), 0.0)
    data = json.loads(json.dumps(view.snapshot(0.5).to_dict()))
    assert data["drones"]["f1"]["vz_mps"] == 0.1 and data["drones"]["f1"]["online"] is True
    assert data["drones"]["f1"]["armed"] is None and data["edges_source"] == "none"


def test_view_history_keeps_one_sample_per_period():
    view = SwarmView("s", limits=MonitorLimits(history_period_s=0.1, history_len=5))
    for k in range(100):  # 50 Hz for 2 s
        view.ingest_state(state("f1", k + 1, vz=float(k)), 0.02 * k)
    hist = view.history("f1")
    assert len(hist) == 5 and list(hist) == sorted(hist) and hist[-1] >= 90.0
    assert view.history("nobody") == ()


def test_sparkline_scales_and_clips():
    assert sparkline([0.0, 0.5, 1.0, 2.0, -1.0], 0.0, 1.0) == "▁▅██▁"
    assert sparkline([3.0, 3.0], 3.0, 3.0) == "▁▁"


def test_rendering_of_rows_graph_and_warnings():
    view = SwarmView("s", {"leader": "leader", "f1": "follower"}, [("leader", "f1")])
    view.ingest_status(status("leader", role="leader"), 0.0)
    view.ingest_state(state("leader", vz=0.31), 0.0)
    view.ingest_status(status("f1", online=False, mode="profile", reason="connection lost"), 0.0)
    snap = view.snapshot(0.2)
    leader, f1 = (row_cells(r) for r in snap.rows)
    assert str(leader["online"]) == "online" and leader["vz"].plain == "+0.31" and leader["armed"] == "ARMED"
    assert str(f1["online"]) == "OFFLINE" and f1["alt"].plain == "–" and f1["reason"] == "connection lost"
    assert "leader ─▶ f1" in graph_text(snap).plain and "from --graph" in graph_text(snap).plain
    assert "✖ f1 OFFLINE in mode profile: connection lost" in warnings_text(snap).plain
    calm = SwarmView("s")
    assert warnings_text(calm.snapshot(0.0)).plain == "no warnings"
    assert "unknown yet" in graph_text(calm.snapshot(0.0)).plain


# -------------------------------------------------------------------------- real broker, real flights


def _cfg(tmp_path: Path, duration_s: float = 40.0) -> Path:
    def edit(data):
        data["profile"]["duration_s"] = duration_s

    return swarm_config(tmp_path, edit=edit)


def start_fly(cfg: Path, broker_url: str, runs: Path, *extra: str) -> subprocess.Popen:
    """``swarmctl fly ... --json --quiet`` in the background; stderr goes to ``<cfg>.fly.log``."""
    err = open(cfg.with_suffix(".fly.log"), "w")  # noqa: SIM115 - the child owns it
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
                             "--graph", str(cfg), "--broker", broker_url,
                             "--runs", str(runs), "--json", "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=err, text=True)
    err.close()
    proc.log_path = cfg.with_suffix(".fly.log")
    return proc


def fly_log(proc: subprocess.Popen) -> str:
    return proc.log_path.read_text()[-3000:]


@contextlib.contextmanager
def flight(cfg: Path, broker_url: str, runs: Path, *extra: str):
    """A ``swarmctl fly`` subprocess, Ctrl-C'd (lands) and reaped at the end whatever happens."""
    proc = start_fly(cfg, broker_url, runs, *extra)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                for child in psutil.Process(proc.pid).children(recursive=True):
                    with contextlib.suppress(psutil.NoSuchProcess):
                        child.kill()
                proc.kill()
                proc.wait(10)
        with contextlib.suppress(Exception):
            proc.communicate(timeout=5)


def monitor_app(cfg_path: Path, broker_url: str) -> MonitorApp:
    cfg = load_swarm(cfg_path)
    view = SwarmView(cfg.swarm, {d.id: d.role for d in cfg.drones}, cfg.edge_pairs)
    options = bus_kwargs(prepare(cfg), GROUND, cfg.security)  # the ground station's keys, as `fly` makes them
    return MonitorApp(SwarmLink(broker_url, view, [d.id for d in cfg.drones], bus_options=options), refresh_s=0.2)


def cell(app: MonitorApp, drone: str, column: str) -> str:
    from textual.widgets import DataTable

    return str(app.query_one("#drones", DataTable).get_cell(drone, column))


async def until(pilot, predicate, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    """Let the App run until ``predicate()``; fail after ``timeout_s`` (a guard) or if ``proc`` died."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"fly exited {proc.returncode} while waiting for {what}:\n{fly_log(proc)}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await pilot.pause(0.2)


def rows_in(app: MonitorApp, modes) -> bool:
    snap = app.snapshot
    return (snap is not None and snap.has_data and {r.drone for r in snap.rows} == set(DRONES)
            and all(r.online and not r.stale and r.mode in modes for r in snap.rows))


def land_reasons(run_dir: Path, drone: str) -> list[str]:
    """Reasons of the drone's transitions to ``land`` in its events log."""
    return [e["reason"] for e in read_events(run_dir / f"{drone}.events.jsonl")
            if e["event"] == "mode" and e["new"] == "land"]


def commands_from(run_dir: Path, drone: str) -> list[tuple[str, str]]:
    """``(action, sender)`` of every command the drone's agent logged."""
    return [(e["action"], e["sender"]) for e in read_events(run_dir / f"{drone}.events.jsonl")
            if e["event"] == "command"]


def landed_on_command(run_dir: Path, drone: str, monitor_id: str) -> None:
    """The drone's agent got our land command and its first land transition was that command."""
    reasons = land_reasons(run_dir, drone)
    assert reasons and reasons[0].startswith("land command"), (drone, reasons)  # agent.py: "land command (...)"
    assert ("land", monitor_id) in commands_from(run_dir, drone), (drone, commands_from(run_dir, drone))


def only_run_dir(runs: Path) -> Path:
    (run_dir,) = [p for p in runs.iterdir() if p.is_dir()]
    return run_dir


#: A textual monitor app in this worker's loop beside a real-time flight: these tests never run two at
#: once (one xdist worker, one after another). Two at once failed twice in 3 suite runs (2026-12-22):
#: started within 2 s of each other, the killed-agent test's monitor stopped hearing a live leader
#: for 10 s and the other's `l` came after its profile had ended (exit 0, not 3).
MONITOR_APP_FLIGHT = pytest.mark.xdist_group("monitor_app_flight")

@pytest.mark.slow
@MONITOR_APP_FLIGHT
async def test_app_rows_then_l_lands_every_vehicle(tmp_path, mosquitto_broker):
    cfg = _cfg(tmp_path)
    runs = tmp_path / "runs"
    app = monitor_app(cfg, mosquitto_broker.url)
    async with app.run_test(size=(180, 50)) as pilot:
        await pilot.pause(0.5)
        waiting = str(app.query_one("#waiting").render())
        assert f"waiting for swarm three_chain on {mosquitto_broker.url}" in waiting
        assert not app.query_one("#drones").display  # no empty table
        with flight(cfg, mosquitto_broker.url, runs) as fly:
            await until(pilot, lambda: rows_in(app, FLYING), 60, "a row per drone, online, flying", fly)
            assert not app.query_one("#waiting").display
            for d in DRONES:
                assert cell(app, d, "online") == "online" and cell(app, d, "drone") == d
            assert cell(app, "f1", "role") == "follower" and cell(app, "leader", "role") == "leader"
            await until(pilot, lambda: rows_in(app, ("profile",)), 60, "every drone in profile", fly)
            assert "leader ─▶ f1" in str(app.query_one("#graph").render())
            await pilot.press("l")
            assert [c.action for c in app.sent] == [CommandAction.LAND]
            await until(pilot, lambda: fly.poll() is not None, 60, "fly to exit after the land command")
            out, _ = fly.communicate(timeout=10)
            await pilot.pause(0.5)
            assert {cell(app, d, "mode") for d in DRONES} <= {"land", "landed"}
    assert fly.returncode == 3, fly_log(fly)  # every drone landed, before the end of its profile
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["all_landed"] is True
    run_dir = only_run_dir(runs)
    for d in DRONES:
        assert summary["drones"][d]["landed"] is True
        landed_on_command(run_dir, d, app.link.bus.drone)


@pytest.mark.slow
@pytest.mark.alone  # a --distributed flight (five processes) and the app in this worker's loop
@pytest.mark.flaky(reruns=0)  # it stops an agent (SIGSTOP): its tick gap is no sign of a starved machine
@MONITOR_APP_FLIGHT
async def test_app_shows_a_killed_agent_offline(tmp_path, mosquitto_broker):
    """Without --graph: the drones are discovered through the wildcard subscription."""
    cfg = _cfg(tmp_path)
    runs = tmp_path / "runs"
    loaded = load_swarm(cfg)
    options = bus_kwargs(prepare(loaded), GROUND, loaded.security)  # the ground station's keys
    app = MonitorApp(SwarmLink(mosquitto_broker.url, SwarmView("three_chain"), discover=True, bus_options=options),
                     refresh_s=0.2)
    async with app.run_test(size=(180, 50)) as pilot:
        with flight(cfg, mosquitto_broker.url, runs, "--distributed") as fly:
            await until(pilot, lambda: rows_in(app, FLYING), 75, "a row per drone, online, flying", fly)
            assert cell(app, "leader", "role") == "leader" and cell(app, "f2", "role") == "follower"
            await until(pilot, lambda: set(app.snapshot.edges) == {("leader", "f1"), ("f1", "f2")}, 30,
                        "the edges inferred from the sync errors", fly)
            assert "inferred from sync errors" in str(app.query_one("#graph").render())
            agents = [p for p in psutil.Process(fly.pid).children(recursive=True)
                      if "--id" in (cmd := p.cmdline()) and cmd[cmd.index("--id") + 1] == "f2"]
            assert len(agents) == 1, agents
            agents[0].send_signal(signal.SIGSTOP)  # frozen: silent, but its socket stays open
            await until(pilot, lambda: cell(app, "f2", "online") == "stale", 30, "f2 stale")
            assert "f2 stale link" in str(app.query_one("#warnings").render())
            agents[0].send_signal(signal.SIGKILL)  # dead: the kernel closes its socket, the broker fires the will
            await until(pilot, lambda: cell(app, "f2", "online") == "OFFLINE", 30, "f2 offline")
            assert app.snapshot.row("f2").reason == "connection lost"
            assert "f2 OFFLINE" in str(app.query_one("#warnings").render())
            # the others stay connected; waited for, not read once: the monitor runs in this worker's
            # loop, and a stall of it past --stale (1 s) shows a live drone 'stale' for a refresh
            # (seen once in 2 suite runs, 2026-12-22: the leader's ticks were all on time)
            await until(pilot, lambda: [cell(app, d, "online") for d in ("leader", "f1")] == ["online"] * 2,
                        10, "leader and f1 online")
            await pilot.press("l")  # land the two that are left
            await until(pilot, lambda: fly.poll() is not None, 60, "fly to exit after the land command")
    run_dir = only_run_dir(runs)
    for d in ("leader", "f1"):
        landed_on_command(run_dir, d, app.link.bus.drone)


@pytest.mark.slow  # a real-time flight: scheduled with the others, first
def test_once_json_during_a_flight(tmp_path, mosquitto_broker):
    cfg = _cfg(tmp_path)
    prepare(load_swarm(cfg))  # the ground keys exist before the first snapshot (else fly races to make them)
    with flight(cfg, mosquitto_broker.url, tmp_path / "runs") as fly:
        deadline = time.monotonic() + 60
        while True:
            assert fly.poll() is None, fly_log(fly)
            proc = swarmctl("monitor", "--graph", str(cfg), "--broker", mosquitto_broker.url, "--once", "--json",
                            "--timeout", "10", timeout=60)
            assert proc.returncode == 0, proc.stderr
            snap = json.loads(proc.stdout)
            drones = snap["drones"]
            if set(drones) == set(DRONES) and all(r["online"] and r["mode"] in FLYING for r in drones.values()):
                found = swarmctl("monitor", "--swarm", "three_chain", "--broker", mosquitto_broker.url, "--once",
                                 "--json", "--timeout", "10", timeout=60)
                break
            assert time.monotonic() < deadline, snap
            time.sleep(1.0)
    assert snap["swarm"] == "three_chain" and snap["edges"] == [["leader", "f1"], ["f1", "f2"]]
    for d, r in drones.items():
        assert r["link_age_s"] is not None and r["link_age_s"] < 1.0, (d, r)
        assert r["role"] == ("leader" if d == "leader" else "follower") and r["alt_m"] is not None
    assert drones["f2"]["in_neighbour"] == "f1"
    assert found.returncode == 0, found.stderr
    discovered = json.loads(found.stdout)  # no --graph: drones and roles from the bus
    assert set(discovered["drones"]) == set(DRONES)
    for d, r in discovered["drones"].items():
        assert r["online"] is True and r["mode"] in FLYING and r["role"] == drones[d]["role"], (d, r)


def test_once_json_with_nothing_on_the_broker(mosquitto_broker):
    proc = swarmctl("monitor", "--swarm", "nobody", "--broker", mosquitto_broker.url,
                    "--once", "--json", "--timeout", "1", "--no-auth", timeout=30)
    assert proc.returncode == 1 and proc.stdout == ""
    assert f"nothing from swarm nobody on {mosquitto_broker.url} within 1 s" in proc.stderr


def test_monitor_without_the_ground_keys_exits_2(mosquitto_broker):
    """A ground station that cannot verify (or sign) anything does not show unverified data."""
    proc = swarmctl("monitor", "--swarm", "nobody", "--broker", mosquitto_broker.url, "--once", timeout=30)
    assert proc.returncode == 2 and "no message keys for 'ground'" in proc.stderr and "secure init" in proc.stderr


def test_once_with_an_unreachable_broker():
    from swarmctl.bus.broker import free_tcp_port

    url = f"mqtt://127.0.0.1:{free_tcp_port()}"
    prepare(load_swarm("three_chain.yaml"))  # its ground keys: not left to a flight run before on this worker
    proc = swarmctl("monitor", "--swarm", "s", "--graph", "three_chain.yaml", "--broker", url, "--once", "--json",
                    "--timeout", "1", timeout=30)
    assert proc.returncode == 1 and f"could not connect to the broker {url}" in proc.stderr


async def test_peer_bus_discover_hears_every_drone_of_its_swarm(mosquitto_broker):
    """PeerBus(discover=True): wildcard subscription; slots appear per drone; other swarms, our own
    echo and duplicates stay out."""
    url = mosquitto_broker.url
    leader = PeerBus(url, "s", "leader", [], role="leader")
    f1 = PeerBus(url, "s", "f1", ["leader"], role="follower")
    stranger = PeerBus(url, "other", "x", [], role="leader")
    heard = []
    ground = PeerBus(url, "s", "gs", [], role="ground", discover=True, on_state=lambda d, m: heard.append(d))
    buses = (leader, f1, stranger, ground)
    for bus in buses:
        await bus.start()
    try:
        for bus in buses:
            assert await bus.wait_connected(5.0)
        deadline = time.monotonic() + 10
        seq = 0
        while {"leader", "f1"} - {d for d in ground.peers if ground.latest(d) is not None}:
            assert time.monotonic() < deadline, (ground.peers, ground.counters)
            seq += 1
            for bus in (leader, f1, stranger):
                bus.publish_state(state(bus.drone, seq, 0.01 * seq))
            await asyncio.sleep(0.02)
        assert set(ground.peers) == {"leader", "f1"}
        assert ground.status_of("leader").role == "leader" and ground.status_of("f1").online
        await f1.close(reason="landed")
        deadline = time.monotonic() + 10
        while ground.status_of("f1").online:
            assert time.monotonic() < deadline
            await asyncio.sleep(0.02)
        assert ground.status_of("f1").reason == "landed"
        c = ground.counters
        assert c.dropped_unexpected == 0 and c.dropped_old == 0 and c.received == len(heard)
        assert "gs" not in ground.peers and "x" not in ground.peers
    finally:
        for bus in buses:
            await bus.close()


async def test_app_kill_needs_confirmation_and_reaches_the_drones(mosquitto_broker):
    """``k`` opens a modal; ``n`` sends nothing; ``k`` ``y`` sends KILL, received by a drone's PeerBus."""
    drone = PeerBus(mosquitto_broker.url, "s", "d1", [], role="follower")
    await drone.start()
    assert await drone.wait_connected(5.0)
    view = SwarmView("s", {"d1": "follower"})
    app = MonitorApp(SwarmLink(mosquitto_broker.url, view, ["d1"]), refresh_s=0.1)
    try:
        async with app.run_test(size=(160, 40)) as pilot:
            await until(pilot, lambda: app.snapshot is not None and app.snapshot.has_data, 10, "d1 status")
            await pilot.press("k")
            assert isinstance(app.screen, ConfirmKill)
            await pilot.press("n")
            assert not isinstance(app.screen, ConfirmKill) and app.sent == []
            await pilot.press("k", "y")
            assert [c.action for c in app.sent] == [CommandAction.KILL]
            cmd = await asyncio.wait_for(drone.commands.get(), 10)
            assert cmd.action == CommandAction.KILL and cmd.target is None and cmd.nonce == app.sent[0].nonce
            await pilot.press("q")
    finally:
        await drone.close()
