"""``swarmctl experiment``: what each of the paper's experiments flies, its metrics, the report, the CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl.config import load_swarm
from swarmctl.experiment_backends import DroneTrace, Flight, fly_fast
from swarmctl.experiments import (
    PAYLOADS_KG,
    drone_metrics,
    first_failure_s,
    flights,
    override,
    reference_response,
)


@pytest.fixture(scope="module")
def cfg():
    return load_swarm("paper_lab.yaml")


def test_what_each_experiment_flies(cfg):
    base, frozen = flights(1, cfg)
    assert base.solo == {"pid": "pid", "mrac": "mrac"} and not base.endurance
    assert frozen.name == "baseline-frozen" and frozen.cfg.control.follower_law == "frozen"
    (battery,) = flights(4, cfg)
    assert battery.endurance
    pair, pair_frozen, pair_pid = flights(2, cfg)
    assert [d.id for d in pair.cfg.drones] == ["leader", "f1"] and pair.cfg.edges == ["leader -> f1"]
    assert [(f.name, f.cfg.control.follower_law) for f in (pair, pair_frozen, pair_pid)] == [
        ("pair", "dmrac"), ("pair-frozen", "frozen"), ("pair-pid", "pid")]
    e3 = flights(3, cfg)
    assert [f.name for f in e3[:4]] == ["pid-20g", "mrac-20g", "mrac-20g-frozen", "mrac-20g-pid"]
    assert len(e3) == 4 * len(PAYLOADS_KG)
    for kg, pid, mrac in zip(PAYLOADS_KG, e3[::4], e3[1::4], strict=True):
        assert pid.cfg.drone("pid").sim.payload_kg == kg and pid.solo == {"pid": "pid"}
        assert mrac.cfg.drone("leader").sim.payload_kg == 0.0 and mrac.cfg.drone("f1").sim.payload_kg == kg
    chain = flights(5, cfg)[0]
    assert [d.id for d in chain.cfg.drones] == ["leader", "f1", "f2"] and len(flights(5, cfg)) == 3
    # every added drone copies the config's leader airframe and truth, with a spread of at least 10 %
    # drawn from its seed; seeds move noise and spread
    assert all(d.sim.truth == cfg.leader.sim.truth and d.sim.spread >= 0.1 for f in e3 for d in f.cfg.drones)
    assert flights(5, cfg, seed=1)[0].cfg.drone("f1").sim.seed == cfg.drone("f1").sim.seed + 100


def _trace(t, vz, r, nb=None, law="pid") -> DroneTrace:
    n = len(t)
    nan = np.full(n, np.nan)
    return DroneTrace(law, t, r, vz, nan if nb is None else nb, np.full(n, 0.5), np.zeros(n), nan, nan, np.zeros(n))


def test_metrics_on_a_known_response(cfg):
    t = np.arange(0, 8, 0.02)
    r = np.where(t < 1, 0.0, np.where(t < 4, -0.3, 0.3))
    xm = reference_response(cfg, t, r)
    tr = _trace(t, xm, r)
    cfg = override(cfg, duration_s=8.0)  # the trace's: not ended early
    m = drone_metrics(tr, cfg)
    assert m["rms_tracking_mps"] == pytest.approx(0.0, abs=1e-12) and not m["fails"]
    assert m["steps"] == 2 and m["overshoot_pct"] < 2.0  # wn 10, zeta 0.8: 1.5 %
    # a follower 0.1 s behind: lag found, sync error against its neighbour
    lagged = np.interp(t - 0.1, t, xm)
    f = drone_metrics(_trace(t, lagged, r, nb=xm, law="eq6a"), cfg, leader=tr)
    assert f["lag_to_leader_s"] == pytest.approx(0.1, abs=0.021)
    assert f["rms_sync_neighbour_mps"] == pytest.approx(f["rms_sync_leader_mps"])


def test_failure_criterion():
    """The RMS over 1 s against 0.2 m/s: a drone that tracks (0.07-0.14 measured, the square wave's
    edges included) passes; one 0.3 m/s off (on the ground while the reference climbs) fails within
    a second, one briefly off by 0.5 m/s for 0.2 s (0.22 RMS over the window) fails too."""
    t = np.arange(0, 10, 0.02)
    assert first_failure_s(t, np.where(t > 5, 0.19, 0.0)) is None  # under the bound, however long
    assert first_failure_s(t, np.where(t > 5, -0.3, 0.0)) == pytest.approx(5.0 + 1.0 * (0.2 / 0.3) ** 2, abs=0.03)
    assert first_failure_s(t, np.where((t > 5) & (t <= 5.2), 0.5, 0.0)) is not None
    assert first_failure_s(t, np.where((t > 5) & (t <= 5.1), 0.5, 0.0)) is None  # 0.16 RMS over the second


@pytest.mark.parametrize("payload_kg", [0.5])
def test_a_drone_that_cannot_track_is_reported_failing(cfg, payload_kg):
    """500 g on the 0.46 kg airframe (its thrust lifts 0.92 kg): the PID drone alone never climbs to
    the profile (its climb times out and it lands); the follower carrying it the same. Both fail."""
    (pid,) = [f for f in flights(3, cfg) if f.name == "pid-20g"]
    heavy = dataclasses.replace(pid.cfg, drones=[dataclasses.replace(d, sim=dataclasses.replace(
        d.sim, payload_kg=payload_kg)) for d in pid.cfg.drones])
    m = drone_metrics(fly_fast(dataclasses.replace(pid, cfg=heavy))["pid"], cfg)
    assert m["fails"] and m["time_to_failure_s"] == 0.0 and "climb did not settle" in m["failure"], m
    (mrac,) = [f for f in flights(3, cfg) if f.name == "mrac-20g"]
    heavy = dataclasses.replace(mrac.cfg, drones=[mrac.cfg.drone("leader"), dataclasses.replace(
        mrac.cfg.drone("f1"), sim=dataclasses.replace(mrac.cfg.drone("f1").sim, payload_kg=payload_kg))])
    traces = fly_fast(dataclasses.replace(mrac, cfg=heavy))
    f1 = drone_metrics(traces["f1"], cfg, traces["leader"])
    assert f1["fails"], f1
    assert not drone_metrics(traces["leader"], cfg)["fails"]


def test_fast_backend_flies_the_lab_truth(cfg):
    """The PID designed on the identified model overshoots in the paper's range (12-26 %) on the
    lab truth (measured 22.4 % / 0.63 s with seed 0; 3.5 % on the nominal truth)."""
    pair = flights(2, cfg)[0]
    traces = fly_fast(pair)
    lead = drone_metrics(traces["leader"], cfg)
    f1 = drone_metrics(traces["f1"], cfg, traces["leader"])
    assert 12.0 <= lead["overshoot_pct"] <= 26.0
    assert f1["rms_sync_neighbour_mps"] < 0.04  # measured 0.020
    nominal = drone_metrics(fly_fast(Flight("n", override(pair.cfg, truth="nominal")))["leader"], cfg)
    assert nominal["overshoot_pct"] < 6.0  # measured 3.5 %: the design model cannot disagree


def test_cli_experiment_2_writes_report_and_figures(tmp_path):
    out = tmp_path / "rep"
    proc = swarmctl("experiment", "2", "--duration", "8", "--out", str(out), "--json", timeout=180)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    row = res["2"]["stats"]["pair"]
    assert row["f1"]["law"] == ["eq6a"] and row["leader"]["overshoot_pct"]["n"] == 1
    md = (out / "report.md").read_text()
    assert "## Table I" in md and "| 2 |" in md and "13.94" in md and "## The paper's claims" in md
    assert (out / "exp2_communication.png").stat().st_size > 10_000
    assert json.loads((out / "report.json").read_text())["table_1"]["2"]["pid_overshoot_pct"]["mean"] > 0


@pytest.mark.alone  # two simulator processes: both cores, which a flight beside it would miss
def test_cli_all_with_seeds_in_parallel(tmp_path):
    """Every experiment, two seeds, two processes; a small battery keeps Experiment 4 short."""
    def small_battery(data):
        data["drones"][0]["sim"]["battery_capacity_ah"] = 0.1
        for d in data["drones"]:
            d["sim"]["truth"] = {"preset": "lab"}

    config = swarm_config(tmp_path, "three_chain.yaml", edit=small_battery)
    out = tmp_path / "all"
    proc = swarmctl("experiment", "all", "--graph", str(config), "--seeds", "2", "--processes", "2",
                    "--duration", "8", "--out", str(out), "--json", timeout=600)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert set(res) == {"1", "2", "3", "4", "5", "report"}
    stats = res["5"]["stats"]["chain"]
    assert stats["f2"]["overshoot_pct"]["n"] == 2 and stats["f2"]["overshoot_pct"]["std"] > 0  # seeds differ
    battery = res["4"]["stats"]["battery"]
    assert all("critical battery" in battery[d]["end"][0] for d in ("pid", "mrac"))
    md = (out / "report.md").read_text()
    assert " ± " in md  # mean ± spread over seeds
    for name in ("exp1_baseline", "exp3_comparison", "exp3_120g", "exp4_battery_life", "exp4_force_voltage",
                 "exp5_three_drones"):
        assert (out / f"{name}.png").exists()


@pytest.mark.slow
def test_mock_backend_flies_experiment_2_through_the_real_stack(tmp_path):
    """Agents, MQTT and MAVSDK against the mock PX4 fleet, real time (8 s of profile): the same traces."""
    out = tmp_path / "mock"
    proc = swarmctl("experiment", "2", "--backend", "mock", "--duration", "8", "--out", str(out), "--json",
                    timeout=300)
    assert proc.returncode == 0, proc.stderr
    stats = json.loads(proc.stdout)["2"]["stats"]["pair"]
    assert stats["f1"]["law"] == ["eq6a"]
    assert stats["f1"]["steps"]["mean"] >= 3, stats["f1"]  # it flew the profile
    assert stats["f1"]["rms_sync_neighbour_mps"]["mean"] < 0.3
    assert (out / "flights" / "exp2" / "seed0" / "pair" / "f1.csv").exists()
    assert "config.yaml" in {p.name for p in (out / "flights" / "exp2" / "seed0" / "pair").iterdir()}
