"""Rows of the fault matrix (docs/reliability.md) that need a whole swarm: crashes, attackers, leaks.

Each test injects the fault of its row into a real flight (mock PX4s over MAVLink, real brokers)
and asserts on events, counters and exit codes, never on wall-clock durations.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiomqtt
import psutil
import pytest

from swarm_configs import fly_json, free_udp_ports, swarm_config, swarmctl, wait_for_profile
from swarmctl.bus.auth import MessageKeys, Sealer
from swarmctl.bus.broker import MosquittoBroker, free_tcp_port
from swarmctl.bus.peer_bus import parse_broker_url
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    StateMsg,
    StatusMsg,
    cmd_topic,
    encode,
    state_topic,
    status_topic,
)
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_events
from swarmctl.security import store
from swarmctl.security.join import secrets_root
from swarmctl.security.mosquitto_auth import password_line
from swarmctl.sim.sim_cmd import vehicle_options

pytestmark = pytest.mark.slow


def modes_of(run_dir: Path, drone: str) -> list[tuple[str, str]]:
    return [(e["new"], e["reason"]) for e in read_events(run_dir / f"{drone}.events.jsonl") if e["event"] == "mode"]


def test_default_offboard_loss_action_is_land(tmp_path):
    """A killed agent's vehicle lands: the mock's COM_OBL_RC_ACT is 4 (Land) unless the config says hold
    (the landing itself: test_mock_px4_flight, COM_OBL_RC_ACT=4)."""
    cfg = load_swarm(swarm_config(tmp_path))
    assert {o.params["COM_OBL_RC_ACT"] for o in vehicle_options(cfg)} == {4}


def test_killed_leader_agent_its_follower_acts_on_the_last_will(tmp_path):
    """``kill -9`` of the leader's agent in ``--distributed``: f1 holds on the will at once (its
    reason says offline, not stale: neighbour_stale_s is 5 s here), lands after neighbour_lost_s;
    f2 follows f1 down; fly exits 4: the leader's vehicle is not known to be down (its agent died)."""

    def edit(data):
        data["profile"]["duration_s"] = 60.0
        data["failsafe"]["neighbour_stale_s"] = 5.0
        data["failsafe"]["neighbour_lost_s"] = 6.0

    cfg = swarm_config(tmp_path, edit=edit)
    runs = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
                             "--graph", str(cfg), "--runs", str(runs),
                             "--distributed", "--json", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_for_profile(proc, runs, "f2", 120)
        _kill_agent(proc, "leader")
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 4, err[-3000:]  # outcome.NOT_LANDED
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["drones"]["leader"]["mode"] == "failed"
    run_dir = next(runs.iterdir())
    f1 = modes_of(run_dir, "f1")
    i_hold = [m for m, _ in f1].index("hold")
    assert f1[i_hold][1] == "in-neighbour leader offline (connection lost): holding its altitude", f1
    assert f1[i_hold + 1][0] == "land" and "silent for" in f1[i_hold + 1][1], f1
    assert f1[-1][0] == "landed"
    f2 = modes_of(run_dir, "f2")
    assert ("land", "in-neighbour f1 is land") in f2 and f2[-1][0] == "landed", f2


def _kill_agent(proc: subprocess.Popen, drone: str) -> None:
    """``kill -9`` of ``drone``'s agent process among the flight ``proc``'s children."""
    agent = [p for p in psutil.Process(proc.pid).children(recursive=True)
             if "agent" in p.cmdline() and drone in p.cmdline()]
    assert len(agent) == 1, [p.cmdline() for p in agent]
    agent[0].send_signal(signal.SIGKILL)


def _fly_until_profile(cfg: Path, runs: Path, drone: str, ticks: int, *extra: str):
    """``fly --distributed`` (``extra`` flags added) until ``drone`` has flown ``ticks`` ticks of its
    profile: the process and its run folder."""
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none", "--graph", str(cfg),
                             "--runs", str(runs), "--distributed", "--json", "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_profile(proc, runs, drone, 120)
        run_dir = next(runs.iterdir())
        while len(_rows(run_dir, drone, "profile")) < ticks:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
    except BaseException:
        proc.kill()
        raise
    return proc, run_dir


def _kill_agent_mid_profile(tmp_path, victim: str, network: dict | None = None):
    """``fly --distributed`` on the mock chain (a 40-s profile), ``kill -9`` of ``victim``'s agent
    once f2 has flown 6 s of its profile; the run folder, exit code and summary."""

    def edit(data):
        data["profile"]["duration_s"] = 40.0
        if network is not None:
            data["network"] = network

    proc, run_dir = _fly_until_profile(swarm_config(tmp_path, edit=edit), tmp_path / "runs", "f2", 300)  # 6 s
    try:
        _kill_agent(proc, victim)
        out, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    return run_dir, proc.returncode, json.loads(out.strip().splitlines()[-1]), err


def _rows(run_dir: Path, drone: str, mode: str | None = None) -> list[dict]:
    import csv

    with open(run_dir / f"{drone}.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [r for r in rows if mode is None or r["mode"] == mode]


def _sync_rms(rows: list[dict]) -> float:
    e = [float(r["sync_err_mps"]) for r in rows if r["sync_err_mps"] not in ("", "nan")]
    return (sum(v * v for v in e) / len(e)) ** 0.5


def test_killed_follower_agent_its_follower_reattaches_to_the_leader(tmp_path):
    """issue 32: ``kill -9`` of f1's agent mid-profile on the mock chain: f2 follows the leader
    within 1 s of f1's last state (its logs' clock), never holds, flies the whole profile, its sync
    to its new in-neighbour within 1.5x its sync to f1 before; exit 4 (f1's vehicle is not known
    to be down: its agent died)."""
    run_dir, rc, summary, err = _kill_agent_mid_profile(tmp_path, "f1")
    assert rc == 4, err[-3000:]
    f1_last = float(_rows(run_dir, "f1")[-1]["t_s"])
    events = read_events(run_dir / "f2.events.jsonl")
    (attach,) = [e for e in events if e["event"] == "attach"]
    assert attach["neighbour"] == "leader" and attach["previous"] == "f1", attach
    assert attach["t_s"] - f1_last < 1.0, (attach, f1_last)
    assert "hold" not in [m for m, _ in modes_of(run_dir, "f2")]
    land = [(m, why) for m, why in modes_of(run_dir, "f2") if m == "land"]
    assert land == [("land", "in-neighbour leader is land")] and modes_of(run_dir, "f2")[-1][0] == "landed"
    assert modes_of(run_dir, "leader")[-2][1].startswith("profile done after 40.0 s")
    prof = _rows(run_dir, "f2", "profile")
    before = [r for r in prof if float(r["t_s"]) < f1_last and float(r["t_s"]) > float(prof[0]["t_s"]) + 2.0]
    after = [r for r in prof if float(r["t_s"]) > attach["t_s"] + 1.0]
    assert len(after) > 50 * 20  # the rest of the profile (>= 20 s of it) flown
    # the 1.5x, above a noise floor of 5 mm/s: measured 0.008-0.017 before, 0.006-0.018 after
    # in six runs (one at 1.7x: following the leader, eq. 10 feeds forward its noisier PID output)
    assert _sync_rms(after) < 1.5 * _sync_rms(before) + 0.005, (_sync_rms(before), _sync_rms(after))
    assert summary["drones"]["f2"]["mode"] == "landed"


def test_killed_leader_agent_its_successor_leads_to_the_end(tmp_path):
    """issue 32: ``network.successor: f1``, ``kill -9`` of the leader's agent mid-profile: f1
    takes the lead within 1 s of the leader's last state, ends the profile on the leader's clock
    (its 40 s), f2 follows f1 to the end, neither holds."""
    run_dir, rc, summary, err = _kill_agent_mid_profile(tmp_path, "leader", {"successor": "f1"})
    assert rc == 4, err[-3000:]
    leader_rows = _rows(run_dir, "leader")
    leader_last = float(leader_rows[-1]["t_s"])
    (lead,) = [e for e in read_events(run_dir / "f1.events.jsonl") if e["event"] == "lead"]
    assert lead["previous"] == "leader" and lead["t_s"] - leader_last < 1.0, (lead, leader_last)
    f1 = modes_of(run_dir, "f1")
    assert "hold" not in [m for m, _ in f1] and "hold" not in [m for m, _ in modes_of(run_dir, "f2")]
    assert next(why for m, why in f1 if m == "land").startswith("profile done after 40.0 s"), f1
    assert [why for m, why in modes_of(run_dir, "f2") if m == "land"] == ["in-neighbour f1 is land"]
    assert [e for e in read_events(run_dir / "f2.events.jsonl") if e["event"] == "attach"] == []
    f1_prof = _rows(run_dir, "f1", "profile")
    assert float(f1_prof[-1]["t_s"]) - lead["t_s"] > 20.0  # it flew the rest of the profile
    assert summary["drones"]["f1"]["mode"] == summary["drones"]["f2"]["mode"] == "landed"


def _late_chain(data, late_s: float = 8.0) -> None:
    """three_chain.yaml plus f3 (a copy of f2 on a free port) hearing f2, in ``network.late``."""
    data["profile"]["duration_s"] = 40.0
    f3 = {**data["drones"][2], "id": "f3", "mocap_body": "f3", "system_id": 4,
          "url": f"udpin://0.0.0.0:{free_udp_ports(1)[0]}"}
    f3["sim"] = {**f3["sim"], "seed": 4}
    data["drones"].append(f3)
    data["edges"].append("f2 -> f3")
    data["network"] = {"late": {"f3": late_s}}


def test_a_dry_run_checks_the_late_drones_too(tmp_path):
    cfg = swarm_config(tmp_path, edit=_late_chain)
    proc = swarmctl("fly", "--figures", "none", "--graph", str(cfg), "--runs", str(tmp_path / "runs"),
                    "--distributed", "--dry-run", "--json", "--quiet", timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    modes = {d: e["mode"] for d, e in summary["drones"].items()}
    assert modes == dict.fromkeys(("leader", "f1", "f2", "f3"), "checked"), summary["drones"]


def test_a_late_drone_joins_the_flight_in_progress(tmp_path):
    """issue 32: the mock chain with f3 (hearing f2) in ``network.late``, 8 s after the go: ``fly
    --distributed`` starts its agent process then, sends it its own go; it climbs, settles, enters
    its law behind f2 in the profile, and from 5 s after entering synchronizes to f2 within 1.5x
    f2's sync to f1 over the same ticks (plus a 5 mm/s noise floor); everyone flies to the end."""

    cfg = swarm_config(tmp_path, edit=_late_chain)
    proc = swarmctl("fly", "--figures", "none", "--graph", str(cfg), "--runs", str(tmp_path / "runs"),
                    "--distributed", "--json", "--quiet", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["all_flew_profile"] and summary["all_landed"], summary["drones"]
    run_dir = Path(summary["run_dir"])
    go = [e for e in read_events(run_dir / "f3.events.jsonl") if e["event"] == "go"]
    assert [e.get("ignored") for e in go][:1] == [None], go
    f2, f3 = _rows(run_dir, "f2", "profile"), _rows(run_dir, "f3", "profile")
    assert float(f3[0]["t_s"]) - float(f2[0]["t_s"]) > 8.0  # it joined late ...
    assert float(f2[-1]["t_s"]) - float(f3[0]["t_s"]) > 15.0  # ... with a good part of the profile left
    entered = float(f3[0]["t_s"])
    window = (entered + 5.0, float(f2[-1]["t_s"]))
    f3_sync = _sync_rms([r for r in f3 if window[0] < float(r["t_s"]) < window[1]])
    f2_sync = _sync_rms([r for r in f2 if window[0] < float(r["t_s"]) < window[1]])
    assert f3_sync < 1.5 * f2_sync + 0.005, (f3_sync, f2_sync)
    assert [why for m, why in modes_of(run_dir, "f3") if m == "land"] == ["in-neighbour f2 is land"]


def test_ground_commands_change_an_edge_and_remove_a_drone(tmp_path):
    """issue 32, signed ground commands from a script (``swarmctl command``, a process of its own)
    mid-profile: ``attach --drone f2 --to leader`` (f2 follows the leader: exit 0 once its states
    say so), ``attach --drone f2 --to f1`` (back), ``attach --drone f1 --to f2`` refused (f2 is not
    among f1's candidates: exit 2, f1's event says why), then ``land --drone f1``: f1 lands ("land
    command"), the command exits 0 once f1's status shows it, f2 re-attaches to the leader without
    a hold and flies to the end. A command to a drone not in the config is refused naming the
    known ones."""
    with MosquittoBroker() as broker:
        url = f"mqtt://127.0.0.1:{broker.port}"
        cfg = swarm_config(tmp_path, edit=lambda d: d["profile"].update(duration_s=30.0))
        proc, run_dir = _fly_until_profile(cfg, tmp_path / "runs", "f2", 250, "--broker", url)  # 5 s of its profile
        try:
            bad = swarmctl("command", "land", "--drone", "f9", "--graph", str(cfg), "--broker", url)
            assert bad.returncode == 2 and "known: leader, f1, f2" in bad.stderr, bad.stderr
            edges = [swarmctl("command", "attach", "--drone", drone, "--to", to, "--graph", str(cfg), "--broker", url,
                              "--wait", wait) for drone, to, wait in [("f2", "leader", "10"), ("f2", "f1", "10"),
                                                                      ("f1", "f2", "1")]]
            sent = swarmctl("command", "land", "--drone", "f1", "--graph", str(cfg), "--broker", url, "--wait", "10")
            out, err = proc.communicate(timeout=150)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert [p.returncode for p in edges] == [0, 0, 2], [p.stderr for p in edges]
    assert "f2 profile, following leader" in edges[0].stdout and "f2 profile, following f1" in edges[1].stdout
    assert "not every drone obeyed within 1 s" in edges[2].stderr, edges[2].stderr
    (refused,) = [e for e in read_events(run_dir / "f1.events.jsonl") if e["event"] == "refused"]
    assert refused["reason"] == "f2 is not among its candidates (leader): add it to network.fallbacks", refused
    assert sent.returncode == 0 and "land: done" in sent.stdout and "f1 land" in sent.stdout, sent.stderr
    assert proc.returncode == 3, err[-3000:]  # f1 landed early, on purpose: the outcome says so
    f1 = modes_of(run_dir, "f1")
    assert next(why for m, why in f1 if m == "land").startswith("land command (from "), f1
    attaches = [(e["previous"], e["neighbour"], e["reason"].split(" (")[0].split(":")[0])
                for e in read_events(run_dir / "f2.events.jsonl") if e["event"] == "attach"]
    assert attaches == [("f1", "leader", "attach command"), ("leader", "f1", "attach command"),
                        ("f1", "leader", "in-neighbour f1 is land")], attaches
    assert "hold" not in [m for m, _ in modes_of(run_dir, "f2")]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["drones"]["f2"]["flew_profile"] and summary["drones"]["leader"]["flew_profile"], summary["drones"]
    assert [c["drone"] for c in summary["graph_changes"]] == ["f2"] * 3


def test_the_broker_lost_mid_profile_lands_every_drone_the_leader_included(tmp_path):
    """issue 33: the broker of ``fly --distributed`` stopped 4 s into the profile: the followers hold
    on their stale in-neighbours at once, and every drone -- the leader too, which flew on blind
    before -- lands ``failsafe.bus_lost_s`` (here 3 s) after losing its connection, saying why.
    Exit 3: landed early."""
    broker = MosquittoBroker()
    broker.start()
    try:
        def edit(data):
            data["profile"]["duration_s"] = 30.0
            data["failsafe"]["bus_lost_s"] = 3.0

        proc, run_dir = _fly_until_profile(swarm_config(tmp_path, edit=edit), tmp_path / "runs", "leader", 200,
                                           "--broker", f"mqtt://127.0.0.1:{broker.port}")  # 4 s of its profile
        try:
            broker.stop()
            _out, err = proc.communicate(timeout=150)
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        broker.stop()
    assert proc.returncode == 3, err[-3000:]
    for d in ("leader", "f1", "f2"):
        modes = modes_of(run_dir, d)
        why = next(why for m, why in modes if m == "land")
        assert why.startswith("bus connection lost for 3.") and "cannot reach it" in why, (d, modes)
        assert modes[-1][0] == "landed", (d, modes)
    assert "hold" in [m for m, _ in modes_of(run_dir, "f2")]
    leader_profile = _rows(run_dir, "leader", "profile")
    assert float(leader_profile[-1]["t_s"]) - float(leader_profile[0]["t_s"]) < 10.0  # not the whole 30 s blind


def test_fly_with_an_unreachable_broker_fails(tmp_path):
    """issue 12: every drone failed before takeoff, yet fly said all_landed: true and exited 0."""

    def edit(data):
        data["failsafe"]["connect_timeout_s"] = 3.0

    cfg = swarm_config(tmp_path, edit=edit)
    proc = swarmctl("fly", "--figures", "none",
                    "--graph", str(cfg), "--runs", str(tmp_path / "runs"), "--json", "--quiet",
                    "--broker", f"mqtt://127.0.0.1:{free_tcp_port()}", timeout=180)
    assert proc.returncode == 2, proc.stderr[-2000:]  # outcome.SETUP: nothing took off
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["all_landed"] is False and summary["all_flew_profile"] is False
    assert {d["mode"] for d in summary["drones"].values()} == {"failed"}


def test_broker_password_never_leaks(tmp_path):
    """A broker password (user:pass@ in the URL) appears in no run file, no output, no agent argv."""
    secret = "s3cr3t-Pw-4-leak-test"
    pw_dir = Path(tempfile.mkdtemp(prefix="swarmctl-pw-"))
    os.chmod(pw_dir, 0o755)  # mosquitto reads it after dropping to its own user
    pw = pw_dir / "passwd"
    pw.write_text(password_line("lab", secret) + "\n")
    os.chmod(pw, 0o644)
    broker = MosquittoBroker(extra_config=f"password_file {pw}\nallow_anonymous false\n")
    broker.start()
    try:
        cfg = swarm_config(tmp_path, edit=lambda d: d["profile"].update(duration_s=4.0))
        runs = tmp_path / "runs"
        url = f"mqtt://lab:{secret}@127.0.0.1:{broker.port}"
        proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
                                 "--graph", str(cfg), "--runs",
                                 str(runs), "--distributed", "--broker", url], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        argv_seen: list[str] = []
        while proc.poll() is None:
            for p in psutil.Process(proc.pid).children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    argv_seen.append(" ".join(p.cmdline()))
            time.sleep(0.2)
        out, err = proc.communicate()
    finally:
        broker.stop()
        pw.unlink()
        pw_dir.rmdir()
    assert proc.returncode == 0, err[-3000:]
    assert any("agent" in a for a in argv_seen)
    assert not [a for a in argv_seen if secret in a]
    assert secret not in out and secret not in err.replace(f"--broker {url}", "")  # our own argv aside
    files = [f for f in runs.rglob("*") if f.is_file()]
    assert any(f.name == "broker.txt" for f in files)
    leaks = [f.name for f in files if secret.encode() in f.read_bytes()]
    assert leaks == [], leaks


# ---------------------------------------------------------------------- attackers during a flight


async def _attack(run_dir: Path, cfg, creds: dict, stop: asyncio.Event, sent: dict) -> None:
    """Everything issue 12 tried, on repeat until ``stop``: forged commands, forged and replayed
    leader states, forged statuses, a recording of an earlier flight."""
    broker_txt = run_dir / "broker.txt"
    while not broker_txt.exists():
        await asyncio.sleep(0.05)
    addr = parse_broker_url(broker_txt.read_text().strip())
    swarm = cfg.swarm
    other = Sealer(MessageKeys.generate())  # not the swarm's keys
    old_flight = Sealer(creds.get("keys") or MessageKeys.generate())
    recorded: list[tuple[str, bytes]] = []
    with contextlib.suppress(aiomqtt.MqttError):  # the flight's broker stops at its end
        await _flood(addr, swarm, creds, stop, sent, other, old_flight, recorded)


async def _flood(addr, swarm, creds, stop, sent, other, old_flight, recorded) -> None:
    async with aiomqtt.Client(addr.host, addr.port, identifier="attacker", timeout=5,
                              username=creds.get("username"), password=creds.get("password"),
                              tls_context=creds.get("tls")) as c:
        await c.subscribe(f"swarm/{swarm}/#")
        seq = 10**12
        while not stop.is_set():
            seq += 1
            now = time.time()
            for action in (CommandAction.KILL, CommandAction.LAND, CommandAction.HOLD):
                cmd = encode(CommandMsg(SCHEMA_VERSION, "attacker", action, now, seq))
                forged = [cmd, other.seal(cmd_topic(swarm), cmd, now)]  # unsigned; signed by a foreign key
                if "keys" in creds:  # a drone's swarm key makes a MAC, not a ground signature
                    forged.append(Sealer(creds["keys"]).seal(state_topic(swarm, "f2"), cmd, now))
                for p in forged:
                    await c.publish(cmd_topic(swarm), p)
                    sent["n"] += 1
            evil = encode(StateMsg(SCHEMA_VERSION, "leader", seq, now, (-100.0, 0.0), -1.5, 0.0, -100.0, "land"))
            topic = state_topic(swarm, "leader")
            for p in (evil, other.seal(topic, evil, now), old_flight.seal(topic, evil, now - 120.0)):
                await c.publish(topic, p)
                sent["n"] += 1
            offline = encode(StatusMsg(SCHEMA_VERSION, "leader", False, "leader", "kill", False, "forged", now))
            await c.publish(status_topic(swarm, "leader"), offline, retain=True)
            sent["n"] += 1
            for topic, p in recorded[-20:]:  # replay of this flight
                await c.publish(topic, p)
                sent["n"] += 1
            with contextlib.suppress(TimeoutError):  # record for the next round, ~10 rounds a second
                async with asyncio.timeout(0.1):
                    async for m in c.messages:
                        if not m.topic.value.endswith("/cmd"):
                            recorded.append((m.topic.value, bytes(m.payload)))
                        if len(recorded) > 200:
                            del recorded[:100]


@pytest.mark.parametrize("secure", [False, True], ids=["open-mosquitto", "secure-bus-f2-credentials"])
async def test_attacker_changes_no_drones_behaviour(tmp_path, secure, mosquitto_broker):
    """An attacker floods forged kill/land/hold commands, forged and replayed leader states, a forged
    offline status and an earlier flight's recording for the whole flight. Open (anonymous)
    mosquitto: it has nothing; secure bus: it has f2's certificate, password and the swarm key (a
    compromised drone). Every drone still flies its whole profile and lands.

    Not the embedded amqtt broker: under this flood amqtt 0.12 stopped routing between the agents
    (its log: "messages not broadcasted", connection resets): the followers never heard the leader
    and hovered in ``ready``. Authentication held; the broker did not (docs/reliability.md)."""

    def edit(data):
        data["profile"]["duration_s"] = 8.0
        if secure:
            data["security"] = {"tls": True, "secrets": str(tmp_path / "secrets")}

    cfg_path = swarm_config(tmp_path, edit=edit)
    cfg = load_swarm(cfg_path)
    creds: dict = {}
    if secure:
        store.ensure(secrets_root(cfg), cfg.swarm, [d.id for d in cfg.drones], tls=True)
        f2 = store.load_member(secrets_root(cfg), "f2", tls=True)
        creds = {"username": f2.username, "password": f2.password, "tls": f2.tls.context(), "keys": f2.keys}
    runs = tmp_path / "runs"
    # the swarm in its own process (the attacker is another machine: it must not share the agents' loop)
    broker = [] if secure else ["--broker", mosquitto_broker.url]
    fly = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
        "--graph", str(cfg_path), "--runs", str(runs), "--json",
        "--quiet", *broker, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    stop, sent = asyncio.Event(), {"n": 0}
    try:
        while not list(runs.glob("*/broker.txt")):
            assert fly.returncode is None, await fly.communicate()
            await asyncio.sleep(0.1)
        run_dir = next(runs.iterdir())
        attacker = asyncio.create_task(_attack(run_dir, cfg, creds, stop, sent))
        out, err = await asyncio.wait_for(fly.communicate(), 240)
    finally:
        stop.set()
        if fly.returncode is None:
            fly.kill()
            await fly.wait()
    await asyncio.wait_for(attacker, 30)
    assert fly.returncode == 0, err.decode()[-3000:]
    summary = json.loads(out.decode().strip().splitlines()[-1])
    assert sent["n"] > 50
    assert summary["all_landed"] and summary["all_flew_profile"], summary
    for d in ("leader", "f1", "f2"):
        modes = modes_of(run_dir, d)
        assert not [m for m in modes if m[0] in ("hold", "kill", "killed")], (d, modes)
        assert not [e for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "command"]
    assert "profile done" in summary["drones"]["leader"]["reason"]


def test_shipped_secure_config_flies_through_the_secure_bus(tmp_path):
    """``swarmctl fly --graph three_chain_secure.yaml``: secrets made, TLS mosquitto with passwords and
    ACL started, every drone flies its profile over it."""
    cfg = swarm_config(tmp_path, "three_chain_secure.yaml",
                       edit=lambda d: (d["profile"].update(duration_s=4.0),
                                       d["security"].update(secrets=str(tmp_path / "secrets"))))
    summary, _ = fly_json(cfg, tmp_path / "runs")
    assert summary["all_landed"] and summary["all_flew_profile"]
    run_dir = next((tmp_path / "runs").iterdir())
    assert (run_dir / "broker.txt").read_text().startswith("mqtts://127.0.0.1:")
    assert (tmp_path / "secrets" / "broker" / "acl").exists()
