"""End-to-end: ``swarmctl fly`` as a subprocess, real MAVSDK <-> mock PX4 over UDP, real brokers.

Synchronization thresholds, tied to what the flights achieve. The profile is a +-0.3 m/s square
wave (steps of 0.6 m/s every 2 s). Each follower hears its in-neighbour through the bus one or two
control ticks late (20-40 ms at 50 Hz) and responds through the same 2nd-order dynamics, so during
every step the error to the in-neighbour is a transient of the order of step size x delay / rise time.
Measured RMS to the in-neighbour over the second half of the profile, these flights on a loaded
2-core machine: 0.009-0.025 m/s (issue 15), heterogeneous chain f1 0.0225 / f2 0.0184; to the leader
0.020 (f1) - 0.034 (f2, two hops) m/s. The limits are 2.4 x the worst of these: 0.06 m/s to the
in-neighbour, 0.08 m/s to the leader. (Under a load average of 9 one mosquitto flight measured f2
0.035 in the second half against 0.020 in the first: the drift check below failed it, the 0.06 limit
did not; it passed on the re-run.) A follower that does not move (error ~ the reference itself)
has RMS ~0.33 m/s, one that lags a whole half-period far more, one with the law's sign flipped
diverges. What these 24 s flights cannot tell apart is the adaptive law from the same law frozen:
the heterogeneous chain flown with gamma 1e-12 measured f1 0.0225 / f2 0.0133 (the hover phase
already learned the weight): that check is in tests/test_fastsim.py, over 120 simulated seconds.
The second half must also be no worse than the first (the adaptive law must not drift), up to 5 %
or, for errors at the noise floor (0.04 m/s, an eighth of the amplitude: the bus-delay transient of
a follower that already tracks, with a relay episode), that floor.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarm_configs import fly_json, swarm_config, swarmctl, wait_for_profile
from swarmctl.flight_log import read_events, read_log

#: RMS [m/s] to the in-neighbour, second half of the profile: 2.4 x the worst measured (0.025).
SYNC_RMS_LIMIT_MPS = 0.06
#: RMS [m/s] to the leader, whole profile: 2.4 x the worst measured (0.034, two hops from it).
LEADER_SYNC_RMS_LIMIT_MPS = 0.08
#: Largest altitude difference [m] between a follower and the leader at the end of the profile.
ALTITUDE_SPREAD_M = 0.25
#: Below this RMS [m/s] the error is the bus-delay transient and estimate noise: no trend to judge.
#: 0.03 until 2026-12-22, when two flights of 5 suite runs failed on it alone, at 0.0314 and 0.0319
#: (halves 0.013 -> 0.032: one relay episode of 150 ms in the second half; a flight starved beside
#: a --distributed one), as one had at 0.035 under load 9; healthy second halves measure 0.006-0.025.
#: A 24-s flight cannot show the law's drift anyway (the docstring above): that is judged over
#: simulated hours in tests/test_robust_adaptation.py and tests/test_fastsim.py.
SYNC_NOISE_FLOOR_MPS = 0.04
#: Median age [s] of the in-neighbour state a follower flew on, from its sender's stamp: ~4 x the
#: worst measured (10-22 ms at 50 Hz: up to a tick of waiting plus the relay). The median, not the
#: tail: the embedded broker's intermittent late episodes (docs/testing.md, "Flakiness") are not fixed.
NB_DELAY_P50_LIMIT_S = 0.08
#: A follower whose law starts from zero parameters (``control.dmrac.theta0: zeros``) follows only
#: once it has learned to: measured (leader_follower.yaml, gamma 0.5, the 24 s profile; 8 flights
#: beside a running suite, load average 1.7-3.6) RMS to the leader 0.125-0.167 m/s in the first half
#: and 0.049-0.094 in the second (second / first 0.39-0.58). The drift guards' prior is the nominal
#: matching gains (before, it was the start, zero: the projection's ellipsoid then barely held theta*,
#: and 3 flights of 23 stuck on its edge at 0.128-0.236 m/s). The same flight with the update switched
#: off (``dtheta = 0``): 0.303 / 0.317, and the follower sinks into its min-altitude failsafe (exit 3);
#: with the update's sign flipped it diverges (|v_z| 3.15 m/s, exit 3). So exit 0 with the whole
#: profile flown is what catches a law that does not learn; the RMS limit is 2.1 x the worst learned,
#: and second < 0.9 x first says it learned in this flight (0.58 worst).
LEARNED_SYNC_RMS_LIMIT_MPS = 0.20
RUN_FILES = ["summary.json", "summary.md", "vz.png", "sync_error.png", "thrust.png", "gains.png", "config.yaml"]

pytestmark = pytest.mark.slow


def only_run_dir(runs: Path) -> Path:
    dirs = [p for p in runs.iterdir() if p.is_dir()]
    assert len(dirs) == 1, dirs
    return dirs[0]


def check_flight(summary: dict, run_dir: Path, drones=("leader", "f1", "f2")) -> None:
    assert summary["all_landed"] is True
    for name in RUN_FILES:
        assert (run_dir / name).stat().st_size > 0, name
    for d in drones:
        entry = summary["drones"][d]
        assert entry["mode"] == "landed" and entry["landed"] is True, entry
        cols = read_log(run_dir / f"{d}.csv")
        assert len(cols["t_s"]) > 500
        assert "profile" in cols["mode"]
        events = read_events(run_dir / f"{d}.events.jsonl")
        modes = [e["new"] for e in events if e["event"] == "mode"]
        assert modes[-1] == "landed" and "profile" in modes
        bus = events[-1]  # the agent's last word: its bus counters
        assert bus["event"] == "bus" and bus["sent"] > 500 and bus["dropped_forged"] == 0, bus
        if entry["role"] == "follower":
            # velocities in sync keep the altitudes together: no drift from a bad switch-over
            lead = read_log(run_dir / "leader.csv")
            lz = [z for z, m in zip(lead["z_m"], lead["mode"], strict=True) if m == "profile"]
            fz = [z for z, m in zip(cols["z_m"], cols["mode"], strict=True) if m == "profile"]
            assert abs(fz[-1] - lz[-1]) < ALTITUDE_SPREAD_M, (d, fz[-1], lz[-1])
            assert max(abs(z - fz[0]) for z in fz) < 0.6 + ALTITUDE_SPREAD_M  # 0.3 m/s x 2 s half-period
            first = entry["rms_sync_neighbour_first_half_mps"]
            second = entry["rms_sync_neighbour_second_half_mps"]
            assert second < SYNC_RMS_LIMIT_MPS, (d, entry)
            assert second <= max(first * 1.05, SYNC_NOISE_FLOOR_MPS), (d, entry)  # 5 %: one flight's noise
            assert entry["rms_sync_leader_mps"] < LEADER_SYNC_RMS_LIMIT_MPS, (d, entry)
            assert 0.0 < entry["nb_delay_p50_s"] < NB_DELAY_P50_LIMIT_S, (d, entry)


def test_fly_shipped_three_chain_on_embedded_broker(shipped_chain_flight):
    """The mission's command (the shipped chain, embedded amqtt broker) on free ports: the shipped ones
    (14540..) are PX4 SITL's, and a test that takes them fails beside a running SITL or another
    flight (parallel workers). The bare name resolving to the shipped file: test_shipped_configs.
    The flight (tests/conftest.py) is the one the run-folder tests check too."""
    summary, run_dir = shipped_chain_flight
    check_flight(summary, run_dir)
    assert json.loads((run_dir / "summary.json").read_text())["all_landed"] is True
    assert (run_dir / "broker.txt").read_text().startswith("mqtt://127.0.0.1:")


def test_fly_through_real_mosquitto(tmp_path, mosquitto_broker):
    cfg = swarm_config(tmp_path)
    summary, _ = fly_json(cfg, tmp_path / "runs", "--broker", mosquitto_broker.url, figures="png")
    run_dir = only_run_dir(tmp_path / "runs")
    check_flight(summary, run_dir)
    assert (run_dir / "broker.txt").read_text().strip() == mosquitto_broker.url


def test_fly_ticking_on_data_on_uvloop_through_mosquitto(tmp_path, mosquitto_broker):
    """``tick_on: data`` on uvloop (``SWARMCTL_EVENT_LOOP``), the lowest-latency setup measured: the
    leader ticks on its vehicle's samples, each follower on its in-neighbour's state. The same flight
    checks, and the neighbour's state is fresh when a follower's tick reads it: on the clock, agents
    started together tick in phase and it is about a period old (16.6 ms median at 50 Hz, measured);
    here it is the tick's own latency after the message arrived (0.06 ms median, measured)."""
    def edit(data):
        data["tick_on"] = "data"

    cfg = swarm_config(tmp_path, edit=edit)
    proc = swarmctl("fly", "--graph", str(cfg), "--runs", str(tmp_path / "runs"), "--json", "--quiet",
                    "--figures", "png", "--broker", mosquitto_broker.url, env={"SWARMCTL_EVENT_LOOP": "uvloop"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    run_dir = only_run_dir(tmp_path / "runs")
    check_flight(summary, run_dir)
    assert json.loads((run_dir / "run.json").read_text())["event_loop"] == "uvloop"
    period_s = 1.0 / 50.0
    for d in ("f1", "f2"):
        cols = read_log(run_dir / f"{d}.csv")
        ages = sorted(a for a, m in zip(cols["nb_age_s"], cols["mode"], strict=True) if m == "profile")
        assert ages[len(ages) // 2] < 0.25 * period_s, (d, ages[len(ages) // 2])


@pytest.mark.alone  # 4 processes (2 agent processes, mosquitto, the fleet); 1 per drone beside other flights failed
def test_fly_distributed_in_agent_processes_of_two(tmp_path):
    """``--distributed --agents-per-process 2``: the leader and f1 in one ``swarmctl agent`` process,
    f2 alone in another (one process per drone is flown by test_reliability.py and test_monitor.py)."""
    cfg = swarm_config(tmp_path)
    summary, _ = fly_json(cfg, tmp_path / "runs", "--distributed", "--agents-per-process", "2", figures="png")
    run_dir = only_run_dir(tmp_path / "runs")
    check_flight(summary, run_dir)
    assert sorted(p.name for p in run_dir.glob("*.agent.log")) == ["f2.agent.log", "leader+f1.agent.log"]


def test_heterogeneous_chain_synchronizes(tmp_path):
    def edit(data):
        masses = {"leader": None, "f1": 0.52, "f2": 0.40}
        for d in data["drones"]:
            d["sim"]["mass_kg"] = masses[d["id"]]
            d["sim"]["spread"] = 0.1
        data["drones"][2]["sim"]["payload_kg"] = 0.08

    cfg = swarm_config(tmp_path, edit=edit)
    summary, _ = fly_json(cfg, tmp_path / "runs", figures="png")
    check_flight(summary, only_run_dir(tmp_path / "runs"))


def test_a_follower_starting_from_zero_gains_learns_to_follow_in_flight(tmp_path):
    """The adaptation, in flight: a follower whose parameters start at zero has nothing to follow with
    but its adaptive law. Fails if the update is switched off (``dtheta = 0``: it never leaves zero,
    ~0.3 m/s, and lands early), has its sign flipped, or learns too slowly to follow by mid-profile."""
    def edit(data):
        data["control"]["dmrac"].update(theta0="zeros", gamma=0.5)

    cfg = swarm_config(tmp_path, "leader_follower.yaml", edit=edit)
    summary, _ = fly_json(cfg, tmp_path / "runs")  # exit 0: frozen or sign-flipped, f1 lands early (3)
    assert summary["all_landed"] and summary["all_flew_profile"], summary
    f1 = summary["drones"]["f1"]
    first, second = f1["rms_sync_neighbour_first_half_mps"], f1["rms_sync_neighbour_second_half_mps"]
    assert second < LEARNED_SYNC_RMS_LIMIT_MPS, f1
    assert second < 0.9 * first, f1  # measured 0.39-0.58 (frozen: 1.05): it learned in this flight


def test_fly_bad_config_exits_2(tmp_path):
    cfg = swarm_config(tmp_path, loop_rate_hz=5000)
    proc = swarmctl("fly", "--figures", "png", "--graph", str(cfg), "--runs", str(tmp_path / "runs"))
    assert proc.returncode == 2
    assert "loop_rate_hz: expected a number <= 250 [Hz], got 5000" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_ctrl_c_lands_every_drone(tmp_path):
    def edit(data):
        data["profile"]["duration_s"] = 120.0

    cfg = swarm_config(tmp_path, edit=edit)
    runs = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none",
                             "--graph", str(cfg), "--runs", str(runs),
                             "--json", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_profile(proc, runs, "f2", 90)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, err[-3000:]  # landed, but the profile was cut short (outcome.FAILSAFE)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["all_landed"] and not summary["all_flew_profile"]
    run_dir = only_run_dir(runs)
    for d in ("leader", "f1", "f2"):
        modes = [(e["new"], e["reason"]) for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "mode"]
        assert ("land", "land command (Ctrl-C)") in modes, modes
        assert modes[-1][0] == "landed"


def test_fly_refuses_a_port_in_use(tmp_path):
    cfg = swarm_config(tmp_path)
    port = int(yaml.safe_load(cfg.read_text())["drones"][1]["url"].rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("0.0.0.0", port))
        proc = swarmctl("fly", "--figures", "png", "--graph", str(cfg), "--runs", str(tmp_path / "runs"))
    assert proc.returncode == 2
    assert f"drone f1: UDP port {port}" in proc.stderr and "already in use" in proc.stderr
    assert not (tmp_path / "runs").exists()  # nothing started, no run folder


def test_fly_refuses_ports_a_stray_vehicle_already_sends_to(tmp_path):
    """A PX4 SITL instance left running sends MAVLink to 14540+i with system ids 1..3: the mock fleet on
    the same ports and ids would be flown together with it (seen: the agents flew SITL and mock at once)."""
    import threading

    cfg = swarm_config(tmp_path)
    port = int(yaml.safe_load(cfg.read_text())["drones"][2]["url"].rsplit(":", 1)[1])
    stop = threading.Event()

    def stray_vehicle():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(b"\xfd\x09\x00\x00\x00\x03\x01\x00\x00\x00", ("127.0.0.1", port))
                stop.wait(0.01)

    sender = threading.Thread(target=stray_vehicle, daemon=True)
    sender.start()
    try:
        proc = swarmctl("fly", "--figures", "png", "--graph", str(cfg), "--runs", str(tmp_path / "runs"))
    finally:
        stop.set()
        sender.join()
    assert proc.returncode == 2, proc.stderr
    assert f"drone f2: UDP port {port} already receives datagrams" in proc.stderr
    assert not (tmp_path / "runs").exists()
