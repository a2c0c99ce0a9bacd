"""Flights on real PX4 firmware: PX4 SITL with the SIH quadrotor, started by swarmctl.

Skipped, with the reason, unless ``$SWARMCTL_PX4_DIR`` names a PX4-Autopilot checkout built with
``make px4_sitl_default`` (sitl/README.md). CI runs the mock suite only. SITL instances use
PX4's fixed ports (14540+i, 19410+i): these tests fly one after another, never beside a mock
flight on the shipped ports.

Thresholds: the three-drone chain on this machine (2 cores) achieved, on SIH's ground truth,
altitude drift per period <= 0.15 m, horizontal drift <= 0.28 m, true sync RMS f1 0.041 m/s,
f2 0.018 m/s (docs/results.md); the test asks for the issue's bounds (0.25 m, 0.3 m, 0.05 m/s).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from swarm_configs import free_udp_ports, swarmctl
from swarmctl.config import SHIPPED_CONFIGS
from swarmctl.flight_log import read_events
from swarmctl.sitl.instances import PX4_DIR_ENV, Px4Build, SitlError


def _px4_build() -> str | None:
    try:
        return str(Px4Build.locate().root) if os.environ.get(PX4_DIR_ENV) else None
    except SitlError:
        return None


pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(_px4_build() is None, reason=f"no PX4 SITL build: set ${PX4_DIR_ENV} to a PX4-Autopilot "
                       "checkout built with `make px4_sitl_default` (sitl/README.md) to fly these"),
]


def sitl_config(tmp_path: Path, edit=None) -> Path:
    """The shipped three_chain_sitl.yaml, self-contained in ``tmp_path`` (absolute model paths, a free
    NatNet port), with ``edit(data)`` applied."""
    data = yaml.safe_load((SHIPPED_CONFIGS / "three_chain_sitl.yaml").read_text())
    ctl = data["control"]
    ctl["leader"]["gains"] = str((SHIPPED_CONFIGS / ctl["leader"]["gains"]).resolve())
    ctl["dmrac"]["nominal_model"] = str((SHIPPED_CONFIGS / ctl["dmrac"]["nominal_model"]).resolve())
    data["mocap"]["command_port"] = free_udp_ports(1)[0]
    if edit is not None:
        edit(data)
    path = tmp_path / "three_chain_sitl.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def fly(config: Path, runs: Path, broker_url: str, *extra: str):
    proc = swarmctl("fly", "--graph", str(config), "--runs", str(runs), "--broker", broker_url, "--json",
                    "--quiet", *extra, timeout=400)
    lines = proc.stdout.strip().splitlines()
    assert lines and runs.exists(), f"no flight (exit {proc.returncode}): {proc.stderr[-3000:]}"
    summary = json.loads(lines[-1])
    run_dir = next(p for p in runs.iterdir() if p.is_dir())
    return proc, summary, run_dir


def test_three_chain_flies_the_whole_profile_on_ground_truth(tmp_path, mosquitto_broker):
    """Issue: on main the leader sank into its min-altitude failsafe after 11.6 s of 24 (EKF v_z bias)."""
    proc, summary, run_dir = fly(sitl_config(tmp_path), tmp_path / "runs", mosquitto_broker.url)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for d, entry in summary["drones"].items():
        assert entry["mode"] == "landed" and entry["landed"], (d, entry)
        assert entry["hold_ticks"] == 0, (d, entry)
        modes = [e for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "mode"]
        land = next(e for e in modes if e["new"] == "land")
        assert "profile done" in land["reason"] or "in-neighbour" in land["reason"], land  # no failsafe
        assert entry["profile_s"] >= 23.5, (d, entry["profile_s"])
    truth = summary["ground_truth"]
    assert set(truth) == {"leader", "f1", "f2"}
    for d, g in truth.items():
        assert len(g["altitude_drift_m"]) == 6, g
        assert g["max_abs_altitude_drift_m"] <= 0.25, (d, g)
        assert g["horizontal_drift_m"] < 0.3, (d, g)
    for d in ("f1", "f2"):
        g = truth[d]
        assert g["true_sync_rms_mps"] <= 0.05, (d, g)
        assert g["true_sync_rms_second_half_mps"] <= 1.15 * g["true_sync_rms_first_half_mps"] + 0.005, (d, g)
    ulogs = list((run_dir / "px4").glob("inst*/log/**/*.ulg"))
    assert len(ulogs) >= 3, ulogs  # PX4's own flight logs are part of the run


def test_refuses_to_arm_when_a_failsafe_parameter_is_not_what_the_config_requires(tmp_path, mosquitto_broker):
    def edit(data):
        data["px4_param_policy"] = "verify"  # the vehicles boot with PX4's defaults: COM_OBL_RC_ACT 0
    proc, summary, run_dir = fly(sitl_config(tmp_path, edit), tmp_path / "runs", mosquitto_broker.url)
    assert proc.returncode != 0
    for d, entry in summary["drones"].items():
        assert entry["mode"] == "failed", entry
        assert "PX4 parameter COM_OF_LOSS_T is 1, the config requires 0.5" in entry["reason"], entry
        assert "not arming" in entry["reason"]
        modes = [e["new"] for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "mode"]
        assert "arm" not in modes and "climb" not in modes, modes


def test_dry_run_checks_the_vehicles_and_never_arms(tmp_path, mosquitto_broker):
    proc, summary, run_dir = fly(sitl_config(tmp_path), tmp_path / "runs", mosquitto_broker.url, "--dry-run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert summary["dry_run"] is True
    for d, entry in summary["drones"].items():
        assert entry["mode"] == "checked", entry
        modes = [e["new"] for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "mode"]
        assert "arm" not in modes, modes
        params = [e for e in read_events(run_dir / f"{d}.events.jsonl") if e["event"] == "param" and "verified" in e]
        assert params and params[-1]["verified"]["COM_OBL_RC_ACT"] == 4, params
