"""Flights on PX4 SITL (SIH), judged on ground truth: the figures of docs/results.md ("PX4 SITL").

Run (needs a PX4 build, sitl/README.md; nothing else flying on PX4's ports)::

    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_sitl.py --flights 3 --broker mqtt://127.0.0.1:1883
    python bench/bench_sitl.py --config three_chain_sitl_estimate.yaml --flights 1   # no mocap

It flies ``swarmctl fly`` as a user would (a subprocess per flight), prints per flight and per drone
the leader's overshoot / settling time (measured on what the agents flew on), the ground truth's
altitude drift per period, horizontal drift and true synchronization error, the mean over the
flights, the loop-shaping prediction, the machine, and writes the plots of the last flight to
``--plots`` (v_z of every drone with the reference, true altitude, true horizontal track).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"load {load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f}")


def fly(config: str, runs: Path, broker: str | None) -> tuple[int, dict, Path]:
    cmd = [sys.executable, "-m", "swarmctl.cli", "fly", "--graph", config, "--runs", str(runs), "--json", "--quiet"]
    if broker:
        cmd += ["--broker", broker]
    before = set(runs.iterdir()) if runs.exists() else set()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    lines = proc.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {}
    new = sorted(set(runs.iterdir()) - before) if runs.exists() else []
    return proc.returncode, summary, (new[-1] if new else runs)


def plot(run_dir: Path, out_dir: Path, cfg) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarmctl.flight_log import read_log

    out_dir.mkdir(parents=True, exist_ok=True)
    logs = {d.id: read_log(run_dir / f"{d.id}.csv") for d in cfg.drones}
    truths = {d.id: read_log(run_dir / "px4" / f"{d.id}.truth.csv") for d in cfg.drones}
    lead = logs[cfg.leader.id]
    prof = np.asarray(lead["mode"]) == "profile"
    t0 = float(np.asarray(lead["t_s"])[prof][0])
    fig, (ax_v, ax_z, ax_h) = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for d in cfg.drones:
        cols, tr = logs[d.id], truths[d.id]
        t = np.asarray(cols["t_s"]) - t0
        ax_v.plot(t, cols["vz_mps"], lw=0.9, label=f"{d.id} (mocap, what it flew on)")
        tt = np.asarray(tr["t_s"]) - t0
        ax_z.plot(tt, -np.asarray(tr["down_m"]), lw=0.9, label=f"{d.id} true altitude")
        dn, de = np.asarray(tr["north_m"]) - tr["north_m"][0], np.asarray(tr["east_m"]) - tr["east_m"][0]
        ax_h.plot(tt, np.hypot(dn, de),
                  lw=0.9, label=f"{d.id}")
    t = np.asarray(lead["t_s"]) - t0
    ax_v.plot(t[prof], np.asarray(lead["r_mps"])[prof], "k--", lw=0.8, label="reference r")
    ax_v.set_ylabel("v_z [m/s] (NED, + down)")
    ax_z.set_ylabel("altitude [m] (SIH truth)")
    ax_h.set_ylabel("horizontal distance from\ntake-off [m] (truth)")
    ax_h.set_xlabel("time from the profile start [s]")
    for ax in (ax_v, ax_z, ax_h):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    ax_v.set_xlim(-6, float(t[prof][-1]) + 6)
    ax_v.set_ylim(-1.2, 0.7)
    fig.suptitle(f"PX4 SITL (SIH), {cfg.swarm}: run {run_dir.name}")
    fig.tight_layout()
    paths = [out_dir / f"{cfg.swarm}.png", out_dir / f"{cfg.swarm}.svg"]
    for p in paths:
        fig.savefig(p, dpi=90)
    plt.close(fig)
    return paths


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="three_chain_sitl.yaml")
    parser.add_argument("--flights", type=int, default=3)
    parser.add_argument("--broker", default=None, help="MQTT broker URL (default: the config's / embedded)")
    parser.add_argument("--runs", default=None, help="parent folder of the run folders (default: a temp folder)")
    parser.add_argument("--plots", default="docs/results", help="where the plots of the last flight go")
    args = parser.parse_args()

    from swarmctl.config import load_swarm
    from swarmctl.tune import load_model, tune_model

    cfg = load_swarm(args.config)
    runs = Path(args.runs or tempfile.mkdtemp(prefix="bench_sitl_"))
    print(f"# {args.config}: {args.flights} flights, {machine()}")
    model_path = Path(cfg.path).parent / cfg.control.dmrac.nominal_model  # the airframe's identified model
    if cfg.control.dmrac.nominal_model and model_path.exists():
        from swarmctl.tune import _predicted_step

        model = load_model(model_path)
        res, _fit = tune_model(model)
        ps = _predicted_step(model, res)
        print(f"loop-shaping prediction ({model_path.name}): overshoot {ps['overshoot_pct']:.1f} %, settling "
              f"{ps['settling_time_s']:.2f} s (+-{ps['band']:.0%} band)")
    rows = []
    last = None
    for k in range(args.flights):
        rc, summary, run_dir = fly(args.config, runs, args.broker)
        last = run_dir
        truth = summary.get("ground_truth") or {}
        for d, e in (summary.get("drones") or {}).items():
            g = truth.get(d, {})
            row = {"flight": k + 1, "drone": d, "exit": rc, "end": e.get("mode"),
                   "overshoot_pct": e.get("overshoot_pct"), "settling_s": e.get("settling_time_s"),
                   "sync_meas": e.get("rms_sync_neighbour_mps"), "alt_drift": g.get("max_abs_altitude_drift_m"),
                   "horiz": g.get("horizontal_drift_m"), "sync_true": g.get("true_sync_rms_mps"),
                   "sync_true_1": g.get("true_sync_rms_first_half_mps"),
                   "sync_true_2": g.get("true_sync_rms_second_half_mps")}
            rows.append(row)

            def f(v, fmt=".3f"):
                return "-" if v is None else format(v, fmt)
            print(f"flight {k + 1} {d:6s} exit {rc} {row['end']:7s} overshoot {f(row['overshoot_pct'], '.1f')} % "
                  f"settling {f(row['settling_s'], '.2f')} s | truth: altitude drift {f(row['alt_drift'])} m, "
                  f"horizontal {f(row['horiz'])} m, sync {f(row['sync_true'])} ({f(row['sync_true_1'])}/"
                  f"{f(row['sync_true_2'])}) m/s; measured sync {f(row['sync_meas'])} m/s", flush=True)
    def mean(mine, key):
        v = [r[key] for r in mine if r[key] is not None]
        return f"{np.mean(v):.3f} (max {np.max(v):.3f})" if v else "-"

    for d in [x.id for x in cfg.drones]:
        mine = [r for r in rows if r["drone"] == d]
        m = {k: mean(mine, k) for k in ("overshoot_pct", "settling_s", "alt_drift", "horiz", "sync_true",
                                        "sync_true_1", "sync_true_2")}
        print(f"mean {d:6s} overshoot {m['overshoot_pct']} %, settling {m['settling_s']} s, altitude drift "
              f"{m['alt_drift']} m, horizontal {m['horiz']} m, true sync {m['sync_true']} m/s "
              f"(1st {m['sync_true_1']}, 2nd {m['sync_true_2']})")
    if last is not None and (last / "px4").exists():
        for p in plot(last, Path(args.plots), cfg):
            print(f"plot {p}")
    print(f"run folders: {runs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
