"""End-to-end on motion capture: ``swarmctl fly`` on ``three_chain_mocap.yaml`` as a subprocess.

The ``swarmctl sim`` child runs the mock vehicles and a NatNet emulator streaming their true
poses; every agent connects its own NatNet client, forwards its rigid body to its PX4 as
VISION_POSITION_ESTIMATE and controls on mocap z / v_z. Dropouts are scheduled on the
emulator's stream clock; the assertions are on the order of events, never on wall time.
"""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_configs import fly_json, free_udp_ports, swarm_config
from swarmctl.flight_log import read_events, read_log
from swarmctl.mocap import frames
from swarmctl.mocap.client import NatNetClient

# No other flight beside these: a mocap flight takes 1.1 cores of 2 (fly 0.9 in its main thread + the
# mock fleet with its emulator 0.45; `/usr/bin/time swarmctl fly --graph three_chain_mocap.yaml`:
# 56 s of CPU in 49 s, a plain three_chain 42 s). Two at once starved both (f2 0.091 m/s to the
# leader against 0.034 alone, states 0.26 s late through mosquitto), and one beside a plain flight
# still failed the leader check (f2 0.086, states 0.13 s late; 2026-12-22).
pytestmark = [pytest.mark.slow, pytest.mark.alone]

#: RMS [m/s] to the in-neighbour, second half of the profile: the margin of tests/test_fly_e2e.py
#: (2.4 x) over what a mocap flight measures (three_chain_mocap.yaml, 2026-12-15: f1 0.021, f2 0.019;
#: 0.021 / 0.019 in an earlier session).
SYNC_RMS_LIMIT_MPS = 0.06
#: RMS [m/s] to the leader, whole profile (measured f1 0.023, f2 0.034).
LEADER_SYNC_RMS_LIMIT_MPS = 0.08


def mocap_config(tmp_path: Path, duration_s: float, dropouts=()) -> Path:
    (port,) = free_udp_ports(1)

    def edit(data):
        data["mocap"]["command_port"] = port
        data["mocap"]["emulator"]["dropouts"] = list(dropouts)
        data["profile"]["duration_s"] = duration_s

    return swarm_config(tmp_path, "three_chain_mocap.yaml", edit=edit)


def only_run_dir(runs: Path) -> Path:
    dirs = [p for p in runs.iterdir() if p.is_dir()]
    assert len(dirs) == 1, dirs
    return dirs[0]


def events_of(run_dir: Path, drone: str) -> list[dict]:
    return read_events(run_dir / f"{drone}.events.jsonl")


def test_three_chain_flies_on_mocap(tmp_path, mosquitto_broker):
    # Through mosquitto, not the embedded broker: on a 2-core machine short of CPU the embedded
    # broker's routing falls behind the agents it shares a loop with, and this flight flew on
    # states up to 0.48 s old (2 of ~8 suite runs, 2026-12-21; docs/bus.md, "The embedded broker
    # falls behind"). That fault is documented and measured by bench/bench_broker_backlog.py; this
    # test is about flying on mocap.
    summary, _ = fly_json(mocap_config(tmp_path, duration_s=12.0), tmp_path / "runs", "--broker", mosquitto_broker.url)
    run_dir = only_run_dir(tmp_path / "runs")
    assert summary["all_landed"] is True
    fleet_log = (run_dir / "mock_fleet.log").read_text()
    assert "natnet emulator: true poses of 3 vehicles" in fleet_log
    assert "natnet emulator: sent " in fleet_log  # the fleet's output after its start reaches the log too
    for d in ("leader", "f1", "f2"):
        entry = summary["drones"][d]
        assert entry["mode"] == "landed" and entry["landed"] is True, entry
        evs = events_of(run_dir, d)
        started = [e for e in evs if e["event"] == "mocap" and e["what"] == "started"]
        assert len(started) == 1 and started[0]["body"] == d and started[0]["use_for_control"] is True
        assert not any(e["event"] == "mode" and "mocap" in e["reason"] for e in evs)  # never landed for mocap
        cols = read_log(run_dir / f"{d}.csv")
        age = np.array(cols["mocap_age_s"])
        assert np.all(np.isfinite(age)) and np.median(age) < 0.05  # a fresh pose every tick
        profile = [z for z, m in zip(cols["z_m"], cols["mode"], strict=True) if m == "profile"]
        assert profile and -2.5 < np.median(profile) < -0.5  # mocap z, NED: up is negative
        if entry["role"] == "follower":
            assert entry["rms_sync_neighbour_second_half_mps"] < SYNC_RMS_LIMIT_MPS, (d, entry)
            assert entry["rms_sync_leader_mps"] < LEADER_SYNC_RMS_LIMIT_MPS, (d, entry)


def test_dropout_of_one_body_warns_then_lands_that_drone(tmp_path):
    """f2's rigid body goes untracked for good 10 s into the stream (the swarm is flying by then). The
    stream starts with the mock fleet and the profile 5.3 s later (connect, health, climb: simulated
    time, so no earlier on a quiet machine, later on a loaded one); f2 lands 1 s after the dropout,
    5.7 s into the leader's 9-s profile (measured at load 3.5)."""
    summary, _ = fly_json(mocap_config(tmp_path, duration_s=9.0, dropouts=["f2:10:1e9"]), tmp_path / "runs",
                          returncode=3)  # f2 landed before the end of the profile (FAILSAFE)
    run_dir = only_run_dir(tmp_path / "runs")
    assert summary["all_landed"] is True and summary["all_flew_profile"] is False
    assert not summary["drones"]["f2"]["flew_profile"] and summary["drones"]["leader"]["flew_profile"]
    evs = events_of(run_dir, "f2")
    i_warn = next(i for i, e in enumerate(evs) if e["event"] == "mocap" and e["what"] == "warning")
    i_land = next(i for i, e in enumerate(evs) if e["event"] == "mode" and e["new"] == "land")
    assert i_warn < i_land
    assert evs[i_warn]["age_s"] >= 0.2 and evs[i_warn]["dropouts"] == 1  # age > dropout_warn_s, logged to 1 ms
    assert evs[i_land]["reason"].startswith("mocap lost: rigid body 'f2'"), evs[i_land]
    assert "mocap.dropout_land_s" in evs[i_land]["reason"]
    assert [e["what"] for e in evs if e["event"] == "mocap"].count("warning") == 1  # once per dropout
    assert summary["drones"]["f2"]["landed"] is True and summary["drones"]["f2"]["mode"] == "landed"
    for d in ("leader", "f1"):  # the others finish their flight and land normally
        entry = summary["drones"][d]
        assert entry["landed"] is True and entry["mode"] == "landed", entry
        assert "mocap" not in entry["reason"]
        assert not any(e["event"] == "mocap" and e["what"] == "lost" for e in events_of(run_dir, d))
    assert "profile done" in summary["drones"]["leader"]["reason"]


def test_mocap_emulate_graph_streams_the_vehicles_true_poses(tmp_path):
    """``swarmctl mocap-emulate --graph FILE``: mock vehicles + the emulator of their true poses."""
    cfg = mocap_config(tmp_path, duration_s=5.0)
    port = yaml.safe_load(cfg.read_text())["mocap"]["command_port"]
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "mocap-emulate", "--graph", str(cfg),
                             "--noise-position-m", "0"], stdout=subprocess.PIPE, text=True)
    try:
        lines = []
        while not lines or not lines[-1].startswith("mock fleet of"):
            line = proc.stdout.readline()
            assert line, f"mocap-emulate exited: {lines}"
            lines.append(line)
        assert lines[0].startswith("natnet emulator: true poses of 3 vehicles") and f":{port}," in lines[0]

        async def look():
            async with NatNetClient("127.0.0.1", command_port=port) as client:
                await client.connect(5.0)
                defs = await client.request_model_definitions(5.0)
                await client.wait_frames(3)
                return defs.name_to_id, {n: client.latest_valid(n) for n in defs.name_to_id}

        names, poses = asyncio.run(look())
        assert names == {"leader": 1, "f1": 2, "f2": 3}
        for sample in poses.values():  # the vehicles sit on the ground at home: NED (0, 0, 0), level
            ned = frames.pose_motive_to_ned(np.array(sample.pose.position_m), np.array(sample.pose.quaternion_xyzw),
                                            frames.MocapFrameConfig())
            assert ned.position_ned_m == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
            assert math.isclose(ned.quaternion_wxyz[0], 1.0, abs_tol=1e-6)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(10)
