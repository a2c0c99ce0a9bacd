"""The monitor and the bus dump against real flights: ``swarmctl fly`` subprocesses (real agents,
real MAVSDK <-> mock PX4 over UDP), judged by the vehicles' events logs and the fly summary.

* at 80x24, a per-drone hold, resume and land from the detail menu reach that drone only: it
  holds, resumes its law, lands; its neighbours keep flying the profile until the swarm-wide land;
* ``fly`` prints its embedded broker's URL first; ``monitor --broker URL`` and ``bus dump`` attach
  to it with nothing else known; the dump shows the real traffic decoded and verified, and an
  intruder's messages as forged.

Timeouts are failure guards, never assertions on durations.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import aiomqtt
import pytest

from swarm_configs import swarm_config
from swarmctl.bus.auth import MessageKeys, Sealer
from swarmctl.bus.peer_bus import parse_broker_url
from swarmctl.bus.schema import SCHEMA_VERSION, StateMsg, encode
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_events
from swarmctl.monitor import MonitorApp, SwarmLink
from swarmctl.monitor_view import SwarmView
from swarmctl.outcome import ExitCode
from swarmctl.security.join import bus_kwargs, prepare
from swarmctl.security.store import GROUND
from test_monitor import flight, fly_log, only_run_dir

pytestmark = pytest.mark.slow

DRONES = ("leader", "f1", "f2")


def chain(tmp_path: Path, duration_s: float) -> Path:
    def edit(data):
        data["profile"]["duration_s"] = duration_s

    return swarm_config(tmp_path, edit=edit)


async def until(pilot, predicate, timeout_s: float, what: str, proc: subprocess.Popen) -> None:
    """Let the App run until ``predicate()``; fail after ``timeout_s`` (a guard) or if ``proc`` died."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc.poll() is not None:
            pytest.fail(f"fly exited {proc.returncode} while waiting for {what}:\n{fly_log(proc)}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await pilot.pause(0.2)


def transitions(run_dir: Path, drone: str) -> list[tuple[str, str]]:
    """``(new mode, reason)`` of every mode change in the drone's events log."""
    return [(e["new"], e["reason"]) for e in read_events(run_dir / f"{drone}.events.jsonl") if e["event"] == "mode"]


def commands(run_dir: Path, drone: str) -> list[tuple[str, str | None]]:
    """``(action, target)`` of every command the drone's agent received."""
    return [(e["action"], e.get("target")) for e in read_events(run_dir / f"{drone}.events.jsonl")
            if e["event"] == "command" and "sender" in e]


@pytest.mark.xdist_group("monitor_app_flight")  # with test_monitor.py's app flights: never two at once
async def test_at_80x24_a_per_drone_land_lands_only_that_drone(tmp_path, mosquitto_broker):
    cfg_path = chain(tmp_path, 90.0)  # the swarm-wide land ends it long before
    cfg = load_swarm(cfg_path)
    url = mosquitto_broker.url
    view = SwarmView(cfg.swarm, {d.id: d.role for d in cfg.drones}, cfg.edge_pairs)
    link = SwarmLink(url, view, [d.id for d in cfg.drones], bus_options=bus_kwargs(prepare(cfg), GROUND, cfg.security))
    app = MonitorApp(link, refresh_s=0.2)
    runs = tmp_path / "runs"

    def modes():
        snap = app.snapshot
        return {r.drone: r.mode for r in snap.rows} if snap is not None else {}

    async with app.run_test(size=(80, 24)) as pilot:
        with flight(cfg_path, url, runs) as fly:
            await until(pilot, lambda: set(modes().values()) == {"profile"} and all(
                r.online and not r.stale for r in app.snapshot.rows), 90, "every drone in profile", fly)
            for d in DRONES:
                row = app.snapshot.row(d)
                assert row.px4_mode == "OFFBOARD" and row.statustext, row  # from the agents' statuses
            await pilot.press("down", "down")
            await until(pilot, lambda: app.selected == (cfg.swarm, "f2"), 10, "f2 selected", fly)
            assert "PX4 says: " in str(app.query_one("#detail").render())
            await pilot.press("enter", "h")
            await until(pilot, lambda: modes()["f2"] == "hold", 20, "f2 holding", fly)
            assert modes()["leader"] == modes()["f1"] == "profile"
            await pilot.press("enter", "r")
            await until(pilot, lambda: modes()["f2"] == "profile", 20, "f2 back in its law", fly)
            await pilot.press("enter", "l")
            px4_seen = set()

            def f2_landed() -> bool:
                px4_seen.add(app.snapshot.row("f2").px4_mode)
                return modes()["f2"] == "landed"

            await until(pilot, f2_landed, 60, "f2 landed", fly)
            assert modes()["leader"] == modes()["f1"] == "profile", modes()  # only f2 landed
            assert "LAND" in px4_seen, px4_seen
            await pilot.press("l")
            await until(pilot, lambda: fly.poll() is not None, 60, "fly to exit after the land command", fly)
            out, _ = fly.communicate(timeout=10)
    assert fly.returncode == ExitCode.FAILSAFE, fly_log(fly)  # every drone landed, before the end of its profile
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["all_landed"] is True
    run_dir = only_run_dir(runs)
    f2 = transitions(run_dir, "f2")
    flown = f2[[m for m, _ in f2].index("profile"):]
    assert [m for m, _ in flown] == ["profile", "hold", "profile", "land", "landed"], f2
    for (_, reason), why in zip(flown[1:4], ("hold command", "resume command", "land command"), strict=True):
        assert reason.startswith(why), f2
    assert commands(run_dir, "f2")[:3] == [("hold", "f2"), ("resume", "f2"), ("land", "f2")]
    for d in ("leader", "f1"):
        assert commands(run_dir, d) == [("land", None)], (d, commands(run_dir, d))
        own = transitions(run_dir, d)
        assert "hold" not in [m for m, _ in own], own
        assert next(r for m, r in own if m == "land").startswith("land command"), own


# The dump stops after this many messages (~150 a second from the flying chain): the intruder's two must
# come before it stops. The intruder stays connected until the dump is done: twice in ~45 suite runs,
# with it disconnecting right after its second publish, the dump held only one of the two, early in its
# window (docs/testing.md, "Flakiness": a candidate cause in the embedded amqtt broker, not reproduced).
DUMP_COUNT = 1000


# Alone: besides its flight it runs a bus dump decoding every message, a monitor and an intruder. Beside
# another worker's flight its drones climbed into the |v_z| failsafe (the vehicles answered their
# setpoints ~0.4 s late; a suite run at 0634a12, 2026-12-22), and the dump never got its messages.
@pytest.mark.alone
async def test_fly_prints_its_broker_and_monitor_and_bus_dump_attach(tmp_path):
    cfg_path = chain(tmp_path, 60.0)
    runs = tmp_path / "runs"
    err_path = tmp_path / "fly.err"
    with open(err_path, "w") as err:
        fly = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
                                "--graph", str(cfg_path), "--runs",
                                str(runs), "--json", "--quiet"], stdout=subprocess.PIPE, stderr=err, text=True)
    fly.log_path = err_path
    try:
        deadline = time.monotonic() + 60
        while not (m := re.search(r"^swarmctl: broker (mqtt://127\.0\.0\.1:\d+) \((.*)\); watch: (.*)$",
                                  err_path.read_text(), re.M)):
            assert fly.poll() is None and time.monotonic() < deadline, err_path.read_text()
            await asyncio.sleep(0.1)
        url, kind, watch = m.groups()
        assert kind == "started here, 127.0.0.1 only"
        assert watch == f"swarmctl monitor --broker {url} --swarm three_chain"

        async def swarmctl(*args, env=None):
            proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "swarmctl.cli", *args, env=env,
                                                        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            out, err = await asyncio.wait_for(proc.communicate(), 120)
            return proc.returncode, out.decode(), err.decode()

        dump = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "swarmctl.cli", "bus", "dump", "--broker", url, "--swarm", "three_chain",
            "--count", str(DUMP_COUNT), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        assert b"listening on" in await asyncio.wait_for(dump.stderr.readline(), 60)
        address = parse_broker_url(url)
        topic = "swarm/three_chain/f1/state"
        forged = encode(StateMsg(SCHEMA_VERSION, "f1", 10**9, time.time(), (9.0, 0.0), -50.0, 0.0, 0.0, "profile"))
        # no keys: another key, and none at all; QoS 1: each publish returns once the broker has it
        async with aiomqtt.Client(address.host, address.port) as intruder:
            await intruder.publish(topic, Sealer(MessageKeys.generate()).seal(topic, forged, time.time()), qos=1)
            await intruder.publish(topic, forged, qos=1)
            code, out, err = await swarmctl("monitor", "--broker", url, "--swarm", "three_chain", "--once",
                                            "--json", "--timeout", "60")
            assert code == 0, err
            snap = json.loads(out)
            assert set(snap["drones"]) == set(DRONES) and all(r["online"] for r in snap["drones"].values()), snap
            assert snap["drones"]["f1"]["drops"]["forged"] == 0  # the intruder came before this monitor
            lines, _ = await asyncio.wait_for(dump.communicate(), 120)  # connected until the dump is done
        assert dump.returncode == 0
        readings = [json.loads(line) for line in lines.decode().splitlines()]
        assert len(readings) == DUMP_COUNT
        where = [i for i, r in enumerate(readings) if r["auth"] == "forged"]
        mine = [readings[i] for i in where]
        assert len(mine) == 2 and {r["topic"] for r in mine} == {topic}, where
        assert [r["msg"]["x"] for r in mine] == [[9.0, 0.0], [9.0, 0.0]]  # shown, as what it is
        ok = [r for r in readings if r["auth"] == "ok"]
        assert len(ok) == len(readings) - 2
        # a retained copy of a status already seen live is a replay, as it is for every receiver; so is
        # the live copy of a status published as the dump subscribed, after its retained copy (the
        # same epoch and seq arrive twice: seen once in a clean-clone suite run)
        seen, not_ok = set(), []
        for r in ok:
            key = (r["topic"], r["envelope"]["epoch"], r["envelope"]["seq"])
            if not (r["guard"] == "ok" or (r["kind"] == "status" and (r["retained"] or key in seen))):
                not_ok.append((r["topic"], r["guard"], r["error"], r["retained"]))
            seen.add(key)
        assert not not_ok, not_ok
        states = [r for r in ok if r["kind"] == "state"]
        assert {r["drone"] for r in states} == set(DRONES)
        for r in states:
            assert r["msg"]["sender"] == r["drone"] and set(r["msg"]) >= {"seq", "x", "z_m", "mode", "u_n"}
            assert r["envelope"]["seq"] >= 1 and r["retained"] is False
        assert any(r["kind"] == "status" and r["msg"]["px4_mode"] for r in ok)
        code, out, err = await swarmctl("bus", "dump", "--broker", url, "--swarm", "three_chain", "--count", "5",
                                        env={**os.environ, "SWARMCTL_HOME": str(tmp_path / "elsewhere")})
        assert code == 0, err
        blind = [json.loads(line) for line in out.splitlines()]  # no keys on this "machine"
        assert len(blind) == 5 and all(r["auth"] == "unverified" and r["msg"] is not None for r in blind)
    finally:
        if fly.poll() is None:
            fly.send_signal(signal.SIGINT)  # lands every drone
        fly.communicate(timeout=120)
    run_dir = only_run_dir(runs)
    assert (run_dir / "broker.txt").read_text().strip() == url
