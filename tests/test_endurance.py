"""``swarmctl endurance`` as a subprocess on mock vehicles with a tiny battery."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl.flight_log import read_events, read_log

pytestmark = pytest.mark.slow


def small_battery(capacity_ah: float):
    def edit(data):
        for d in data["drones"]:
            d["sim"]["battery_capacity_ah"] = capacity_ah
    return edit


def test_endurance_ends_in_a_landing_at_critical_battery(tmp_path):
    # 0.02 A h: critical battery after ~11 s of profile (0.03 A h: 17.3 s, measured at load 5)
    cfg = swarm_config(tmp_path, "leader_follower.yaml", edit=small_battery(0.02))
    proc = swarmctl("endurance", "--graph", str(cfg), "--controller", "both", "--runs", str(tmp_path / "runs"),
                    "--json", "--quiet", timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["all_landed"]
    run_dir = next((tmp_path / "runs").iterdir())
    assert (run_dir / "voltage_force.png").stat().st_size > 0
    for d in ("leader", "f1"):
        e = summary["drones"][d]
        assert e["mode"] == "landed" and "critical battery" in e["reason"], e
        assert e["energy_wh"] > 0 and e["time_to_end_s"] > 5
        cols = read_log(run_dir / f"{d}.csv")
        prof = [k for k, m in enumerate(cols["mode"]) if m == "profile"]
        # the battery fell under load while flying, and the landing started at the threshold
        assert cols["battery_v"][prof[-1]] < cols["battery_v"][prof[0]] - 0.5
        assert cols["mode"][prof[-1] + 1] == "land" and cols["battery_remaining"][prof[-1] + 1] <= 0.07
        # logged at >= 10 Hz
        span = cols["t_s"][prof[-1]] - cols["t_s"][prof[0]]
        assert len(prof) / span >= 10
        land = [ev for ev in read_events(run_dir / f"{d}.events.jsonl") if ev.get("new") == "land"]
        assert land and "critical battery" in land[0]["reason"]


def test_endurance_log_survives_sigkill(tmp_path):
    cfg = swarm_config(tmp_path, "leader_follower.yaml", edit=small_battery(0.5))
    runs = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "endurance", "--graph", str(cfg),
                             "--controller", "pid", "--runs", str(runs), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        log_path = None
        while time.monotonic() < deadline:  # wait until the profile has been logged for a while
            logs = list(runs.glob("*/leader.csv"))
            if logs:
                log_path = logs[0]
                cols = read_log(log_path)
                prof = [t for t, m in zip(cols.get("t_s", []), cols.get("mode", []), strict=True) if m == "profile"]
                if len(prof) > 1 and prof[-1] - prof[0] > 4.0:
                    break
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.2)
        else:
            pytest.fail("endurance never reached the profile")
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    cols = read_log(log_path)  # readable, header intact, a torn last line skipped
    assert set(cols) >= {"t_s", "mode", "battery_v", "battery_current_a", "battery_remaining", "thrust_norm", "vz_mps"}
    last_t = cols["t_s"][-1]
    # flushed at least every second: at most the last second (+ one 20 ms tick) is lost
    assert killed_at - last_t <= 1.1, killed_at - last_t
    assert cols["mode"][-1] == "profile"
