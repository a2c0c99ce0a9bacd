"""A drone that joins a flight in progress (issue 32): how soon it synchronizes.

The chain leader -> f1 -> f2 with f3 hearing f2, f3 in ``network.late``: its agent starts
``--late`` seconds after the go, climbs, settles and enters its law behind f2 in the profile.
Prints when f3 entered the profile (after f2 did), how much of it it flew, its sync RMS to f2 from
5 s after entering to the profile's end beside f2's to f1 over the same time, and the first moment
its running sync RMS (over the last ``--window`` s, one square-wave period by default) came
within 1.5x f2's::

    python bench/bench_join.py                      # fast simulator: the agents' core (seconds)
    python bench/bench_join.py --backend mock       # swarmctl fly --distributed: real processes, mock PX4s
    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_join.py --backend sitl   # + SIH's ground truth

Flights also print each drone's tick timing (a starved flight is not a result).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from chain_flight import chain_data, machine, rms, rows


def four_chain(backend: str, late_s: float, duration_s: float) -> dict:
    """three_chain(_sitl).yaml with f3 (a copy of f2, the next port and system id) hearing f2, late."""
    data = chain_data(backend, duration_s)
    f2 = data["drones"][2]
    port = int(f2["url"].rsplit(":", 1)[1]) + 1
    f3 = {**f2, "id": "f3", "mocap_body": "f3", "system_id": f2["system_id"] + 1,
          "url": f"udpin://0.0.0.0:{port}"}
    if "sim" in f3:
        f3["sim"] = {**f3["sim"], "seed": 4}
    data["drones"].append(f3)
    data["edges"].append("f2 -> f3")
    data["network"] = {**data.get("network", {}), "late": {"f3": late_s}}
    return data


def report(t_f2, e_f2, t_f3, e_f3, window_s: float, label: str) -> None:
    """The join's figures from both followers' times [s] and sync errors [m/s] in their profile."""
    t_f2, e_f2, t_f3, e_f3 = (np.asarray(a, float) for a in (t_f2, e_f2, t_f3, e_f3))
    entered, end = t_f3[0], t_f2[-1]
    print(f"  {label}: f3 entered the profile {entered - t_f2[0]:.2f} s after f2, flew {end - entered:.1f} s of it")
    w3 = (t_f3 > entered + 5.0) & (t_f3 <= end)
    w2 = (t_f2 > entered + 5.0) & (t_f2 <= end)
    print(f"  {label}: from 5 s after entering: f3 sync RMS to f2 {rms(e_f3[w3]):.4f}, f2 to f1 "
          f"{rms(e_f2[w2]):.4f} m/s (ratio {rms(e_f3[w3]) / rms(e_f2[w2]):.2f})")
    ratios = []
    for k in range(1, 11):  # per second after entering
        a = rms(e_f3[(t_f3 > entered + k - 1) & (t_f3 <= entered + k)])
        b = rms(e_f2[(t_f2 > entered + k - 1) & (t_f2 <= entered + k)])
        ratios.append(f"{a / b:.1f}")
    print(f"  {label}: f3/f2 sync RMS in each of the first 10 s after entering: {' '.join(ratios)}")
    first = None
    for t in np.arange(entered + window_s, end, 0.1):
        a = rms(e_f3[(t_f3 > t - window_s) & (t_f3 <= t)])
        b = rms(e_f2[(t_f2 > t - window_s) & (t_f2 <= t)])
        if a <= 1.5 * b:
            first = t - entered
            break
    print(f"  {label}: running RMS (last {window_s:g} s) within 1.5x f2's "
          + (f"{first:.1f} s after entering" if first is not None else "never"))


def fast(late_s: float, duration_s: float, window_s: float | None) -> None:
    from swarmctl.config import load_swarm, resolve_config_path
    from swarmctl.control.reference import SquareWave
    from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
    from swarmctl.sim.plant import PlantParams
    from swarmctl.sim.truth import Truth

    ctrl = ControllerParams.from_config(load_swarm(resolve_config_path("paper_lab.yaml")))
    wave, lab = SquareWave(0.3, 4.0), Truth(vz_noise_mps=0.02, vz_lag_s=0.02)
    heavy = PlantParams(mass_kg=1.15 * PlantParams().mass_kg)
    chain = [SimDrone("L", "leader", truth=lab, seed=1), SimDrone("F1", "follower", "L", truth=lab, seed=2),
             SimDrone("F2", "follower", "F1", plant_params=heavy, truth=lab, seed=3),
             SimDrone("F3", "follower", "F2", truth=lab, seed=4, start_s=late_s)]
    res = simulate(chain, ctrl, wave, duration_s=duration_s)
    print(f"fast simulator, the shipped paper_lab.yaml controllers, F2 15 % heavy, F3 started {late_s:g} s in "
          f"(the profile began {res.profile_start_s:.2f} s in)")
    print(f"  ended: {json.dumps({d: why for d, (_t, why) in res.ended.items()})}")
    entered = next(t for t, m, _ in res.modes["F3"] if m == "profile")
    e2, e3 = res.sync_error_neighbour[res.index("F2")], res.sync_error_neighbour[res.index("F3")]
    on2 = (res.t >= res.profile_start_s) & np.isfinite(e2)
    on3 = (res.t >= entered) & np.isfinite(e3)
    report(res.t[on2], e2[on2], res.t[on3], e3[on3], window_s or wave.period_s, "fast")


def flight(backend: str, late_s: float, duration_s: float, window_s: float | None, out: Path) -> None:
    import yaml

    from swarmctl.config import load_swarm
    from swarmctl.report import summarize

    cfg_path = out / "config.yaml"
    cfg_path.write_text(yaml.safe_dump(four_chain(backend, late_s, duration_s), sort_keys=False))
    runs = out / "runs"
    proc = subprocess.run([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none", "--graph", str(cfg_path),
                           "--runs", str(runs), "--distributed", "--json", "--quiet"],
                          capture_output=True, text=True, timeout=900)
    if not proc.stdout.strip():
        sys.exit(f"the flight printed no summary (exit {proc.returncode}): {proc.stderr[-2000:]}")
    flown = json.loads(proc.stdout.strip().splitlines()[-1])
    run_dir = Path(flown["run_dir"])
    cfg = load_swarm(cfg_path)
    summary = summarize(run_dir, cfg, formats=())
    print(f"{backend}: chain + f3 started {late_s:g} s after the go (fly exit {proc.returncode})")
    for d in cfg.drones:
        s, end = summary["drones"][d.id], flown["drones"][d.id]
        p99, late = s.get("tick_p99_ms", float("nan")), s.get("ticks_late", 0)
        print(f"  {d.id}: {end.get('mode')} ({end.get('reason', '')}), flew the profile {end.get('flew_profile')}, "
              f"tick p99 {p99:.1f} ms, {late} late")
    r2, r3 = rows(run_dir, "f2", "profile"), rows(run_dir, "f3", "profile")
    if not r3:
        sys.exit("f3 never entered the profile")

    def col(rs, name):
        return [float(r[name]) if r[name] not in ("", "nan") else np.nan for r in rs]

    report(col(r2, "t_s"), col(r2, "sync_err_mps"), col(r3, "t_s"), col(r3, "sync_err_mps"),
           window_s or cfg.profile.period_s, "agents' logs")
    for d, g in summary.get("ground_truth", {}).items():
        if "true_sync_rms_mps" in g:
            halves = [g.get(f"true_sync_rms_{h}_half_mps") for h in ("first", "second")]
            print(f"  {d} ground truth: sync RMS to its in-neighbour {g['true_sync_rms_mps']:.4f} m/s (its own "
                  "profile's first/second half " + "/".join("-" if v is None else f"{v:.4f}" for v in halves) + ")")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", choices=("fast", "mock", "sitl"), default="fast")
    ap.add_argument("--late", type=float, default=8.0, help="f3's agent starts this long after the go [s]")
    ap.add_argument("--duration", type=float, default=40.0, help="profile length [s]")
    ap.add_argument("--window", type=float, default=None,
                    help="running RMS window [s] (default: one period of the square wave)")
    args = ap.parse_args()
    print("machine:", machine())
    if args.backend == "fast":
        fast(args.late, args.duration, args.window)
        return
    with tempfile.TemporaryDirectory(prefix="swarmctl-join-") as tmp:
        flight(args.backend, args.late, args.duration, args.window, Path(tmp))


if __name__ == "__main__":
    main()
