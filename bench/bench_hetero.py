"""What adaptation buys on heterogeneous airframes: DMRAC beside its baselines, on one swarm.

Flies a config (default ``hetero_star.yaml``: followers of 0.8, 1.0 and 1.25 times the nominal mass
with 30, 50 and 80 ms motors) once per follower law -- ``dmrac`` (the shipped adaptive law),
``frozen`` (the same law, adaptation off), ``pid`` (the leader's PID tracking the in-neighbour's
v_z), optionally ``gradient`` (the adaptive law without the effectiveness schedule) -- and the same
swarm made homogeneous (every follower on the nominal airframe) with ``dmrac``; prints per follower
the RMS v_z error to the leader over the first and second half of the profile, how long the
heaviest follower's running RMS (one profile period) takes to come within 1.25x the homogeneous
figure, each flight's tick timing (a starved flight is marked, not counted as a result), the
targets of issue 30, and the machine::

    python bench/bench_hetero.py                                   # fast simulator (seconds)
    python bench/bench_hetero.py --backend mock --flights 2        # real agents on the mock PX4
    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_hetero.py --backend sitl --broker mqtt://127.0.0.1:1883

Judged on what the vehicles truly did: the simulated truth (fast), SIH's ground truth (sitl); the
mock's vehicles record no truth, so there the agents' logged v_z is used (an estimate, said so).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

LAWS = ("dmrac", "frozen", "pid")


def machine() -> str:
    load = os.getloadavg()
    return (f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"load {load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f}")


def variant(cfg, law: str, homogeneous: bool = False, duration_s: float | None = None,
            extra_delay_s: float = 0.0, extra_lag_s: float = 0.0, altitude_m: float | None = None):
    """``cfg`` with its followers flying ``law`` (``gradient``: the DMRAC law without the schedule),
    and, if ``homogeneous``, every drone on the leader's airframe (mock: ``sim``; SITL: no per-drone
    ``px4_params``); every drone's simulated truth with ``extra_delay_s`` of input delay and an extra
    motor lag ``extra_lag_s`` (the fast simulator and the mock); with ``altitude_m``, the profile
    flown there with an altitude envelope of 0.3 m to twice it and a battery for an hour (long
    flights: velocity control drifts in altitude, and the failsafes would end them)."""
    control = cfg.control
    if law == "gradient":
        control = dataclasses.replace(control, follower_law="dmrac",
                                      dmrac=dataclasses.replace(control.dmrac, adaptation="gradient"))
    else:
        control = dataclasses.replace(control, follower_law=law)
    drones = cfg.drones
    if extra_delay_s or extra_lag_s:
        drones = [dataclasses.replace(d, sim=dataclasses.replace(d.sim, truth=dataclasses.replace(
            d.sim.truth, extra_delay_s=extra_delay_s, motor_lag_s=extra_lag_s))) for d in drones]
    if homogeneous:
        sim = cfg.leader.sim
        drones = [dataclasses.replace(d, px4_params={},
                                      sim=dataclasses.replace(d.sim, mass_kg=sim.mass_kg, motor_tau_s=sim.motor_tau_s,
                                                              payload_kg=sim.payload_kg))
                  for d in drones]
    profile = cfg.profile if duration_s is None else dataclasses.replace(cfg.profile, duration_s=duration_s)
    failsafe = cfg.failsafe
    if altitude_m is not None:
        profile = dataclasses.replace(profile, start_altitude_m=altitude_m)
        failsafe = dataclasses.replace(failsafe, max_altitude_m=2.0 * altitude_m, climb_timeout_s=4.0 * altitude_m)
        drones = [dataclasses.replace(d, sim=dataclasses.replace(d.sim, battery_capacity_ah=100.0)) for d in drones]
    return dataclasses.replace(cfg, control=control, drones=drones, profile=profile, failsafe=failsafe)


def halves(t: np.ndarray, e: np.ndarray) -> tuple[float, float]:
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    if len(t) < 4:
        return float("nan"), float("nan")
    mid = t[0] + (t[-1] - t[0]) / 2
    return float(np.sqrt(np.mean(e[t < mid] ** 2))), float(np.sqrt(np.mean(e[t >= mid] ** 2)))


def running_rms(t: np.ndarray, e: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """RMS of ``e`` over the trailing ``window_s`` at each sample from ``t[0] + window_s`` on."""
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    c = np.concatenate([[0.0], np.cumsum(e ** 2)])
    start = np.searchsorted(t, t - window_s)
    n = np.arange(1, len(t) + 1) - start
    keep = t >= t[0] + window_s
    return t[keep] - t[0], np.sqrt((c[1:] - c[start])[keep] / n[keep])


def fly_fast(cfg) -> dict:
    """Per follower: (t from its profile start [s], true v_z error to the leader [m/s]); tick timing
    is not a question in simulated time."""
    from swarmctl.experiment_backends import fast_flight

    res = fast_flight(cfg, {d.id: None for d in cfg.drones})
    out = {}
    for d in cfg.drones:
        if d.role != "follower":
            continue
        i = res.index(d.id)
        m = res.in_profile[i]
        out[d.id] = {"t": res.t[m] - res.t[m][0], "e": res.sync_error_leader[i][m], "end": res.ended[d.id][1]}
    return {"followers": out, "timing": {}, "exit": 0}


def fly_process(cfg, backend: str, runs: Path, broker: str | None = None, agents_per_process: int = 0) -> dict:
    """``swarmctl fly`` on ``cfg`` written for ``backend``; per follower the error series (SITL: the
    true v_z of SIH's ground truth; mock: the logged v_z), the drones' tick timing, the exit."""
    from swarmctl.experiment_backends import Flight, flight_config_file
    from swarmctl.flight_log import read_log

    runs.mkdir(parents=True, exist_ok=True)
    path = flight_config_file(Flight("bench", cfg), runs / f"{cfg.swarm}-{len(list(runs.iterdir()))}.yaml", backend)
    before = set(runs.iterdir())
    cmd = [sys.executable, "-m", "swarmctl.cli", "fly", "--graph", str(path), "--runs", str(runs), "--json", "--quiet",
           "--figures", "none"]
    if broker:
        cmd += ["--broker", broker]
    if agents_per_process:
        cmd += ["--distributed", "--agents-per-process", str(agents_per_process)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    new = sorted(p for p in set(runs.iterdir()) - before if p.is_dir())
    if not new:
        return {"followers": {}, "timing": {}, "exit": proc.returncode, "error": proc.stderr[-500:]}
    run = new[-1]
    summary = json.loads((run / "summary.json").read_text())
    timing = {n: (d.get("tick_p99_ms"), d.get("starved")) for n, d in summary["drones"].items()}

    def truth_or_log(drone: str) -> tuple[np.ndarray, np.ndarray]:
        tru = run / "px4" / f"{drone}.truth.csv"
        if tru.exists():
            c = read_log(tru)
            return np.asarray(c["t_s"], float), np.asarray(c["vd_mps"], float)
        c = read_log(run / f"{drone}.csv")
        return np.asarray(c["t_s"], float), np.asarray(c["vz_mps"], float)

    def profile_window(drone: str) -> tuple[float, float]:
        c = read_log(run / f"{drone}.csv")
        t = np.asarray(c["t_s"], float)[np.asarray(c["mode"]) == "profile"]
        return (float(t[0]), float(t[-1])) if len(t) else (np.nan, np.nan)

    lt, lv = truth_or_log(cfg.leader.id)
    out = {}
    for d in cfg.drones:
        if d.role != "follower":
            continue
        t0, t1 = profile_window(d.id)
        t, v = truth_or_log(d.id)
        grid = np.arange(t0, t1, 1.0 / cfg.loop_rate_hz) if np.isfinite(t0) else np.zeros(0)
        e = np.interp(grid, t, v) - np.interp(grid, lt, lv) if len(grid) else np.zeros(0)
        out[d.id] = {"t": grid - t0 if len(grid) else grid, "e": e,
                     "end": summary["drones"][d.id].get("reason", "")}
    return {"followers": out, "timing": timing, "exit": proc.returncode, "run": str(run)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", choices=("fast", "mock", "sitl"), default="fast")
    parser.add_argument("--config", default=None, help="default hetero_star.yaml (sitl: hetero_star_sitl.yaml)")
    parser.add_argument("--laws", default=",".join(LAWS), help="follower laws: dmrac,frozen,pid,gradient")
    parser.add_argument("--flights", type=int, default=1, help="flights per law (mock, sitl)")
    parser.add_argument("--duration", type=float, default=None, help="profile length [s] (default the config's)")
    parser.add_argument("--extra-delay", type=float, default=0.0, metavar="S",
                        help="input delay added to every drone's simulated truth [s] (fast, mock)")
    parser.add_argument("--extra-lag", type=float, default=0.0, metavar="S",
                        help="extra motor lag of every drone's simulated truth [s] (fast, mock)")
    parser.add_argument("--altitude", type=float, default=None, metavar="M",
                        help="fly the profile at this altitude [m], its envelope 0.3 m to twice it, a battery "
                             "for an hour (fast; long flights drift in altitude)")
    parser.add_argument("--windows", type=float, default=0.0, metavar="S",
                        help="also print each follower's RMS over consecutive windows of S seconds (long flights)")
    parser.add_argument("--runs", default=None, help="parent of the run folders (mock, sitl; default a temp folder)")
    parser.add_argument("--broker", default=None, help="MQTT broker URL (mock, sitl; default: the config's / embedded)")
    parser.add_argument("--agents-per-process", type=int, default=0,
                        help="fly --distributed with N agents per process (default 0: every agent in one process)")
    args = parser.parse_args()

    from swarmctl.config import load_swarm

    cfg = load_swarm(args.config or ("hetero_star_sitl.yaml" if args.backend == "sitl" else "hetero_star.yaml"))
    runs = Path(args.runs or tempfile.mkdtemp(prefix="bench-hetero-"))
    laws = args.laws.split(",")
    extra = dict(extra_delay_s=args.extra_delay, extra_lag_s=args.extra_lag, altitude_m=args.altitude)
    cases = [("homogeneous dmrac", variant(cfg, "dmrac", True, args.duration, **extra))]
    cases += [(law, variant(cfg, law, False, args.duration, **extra)) for law in laws]
    flights = 1 if args.backend == "fast" else args.flights
    period = cfg.profile.period_s
    print(f"# {cfg.path} on {args.backend}; profile {cfg.profile.kind} +-{cfg.profile.amplitude_mps:g} m/s, "
          f"period {period:g} s, {cases[0][1].profile.duration_s:g} s; loop {cfg.loop_rate_hz:g} Hz")
    print(f"# machine: {machine()}")
    results: dict[str, list[dict]] = {}
    for name, c in cases:
        for k in range(flights):
            r = (fly_fast(c) if args.backend == "fast" else
                 fly_process(c, args.backend, runs, args.broker, args.agents_per_process))
            results.setdefault(name, []).append(r)
            timing = ", ".join(f"{n} p99 {p:.0f} ms{' STARVED' if s else ''}" for n, (p, s) in r["timing"].items()
                               if p is not None)
            cells = "  ".join(f"{d} {a:.3f}/{b:.3f}" for d, v in r["followers"].items()
                              for a, b in [halves(v["t"], v["e"])])
            print(f"{name:18s} #{k + 1}: exit {r['exit']}  {cells}  {timing}  {r.get('run', '')}", flush=True)
            if args.windows:
                for d, v in r["followers"].items():
                    t, e = v["t"], v["e"]
                    ok = np.isfinite(e)
                    w = [float(np.sqrt(np.mean(e[ok & (t >= a) & (t < a + args.windows)] ** 2)))
                         for a in np.arange(0.0, t[-1] - args.windows + 1e-9, args.windows)] if len(t) else []
                    print(f"    {d} windows of {args.windows:g} s: " + " ".join(f"{x:.3f}" for x in w))

    def mean_halves(name: str, drone: str) -> tuple[float, float]:
        good = [r for r in results[name] if drone in r["followers"] and not any(s for _, s in r["timing"].values())]
        if not good:
            return float("nan"), float("nan")
        h = np.array([halves(r["followers"][drone]["t"], r["followers"][drone]["e"]) for r in good])
        return float(np.mean(h[:, 0])), float(np.mean(h[:, 1]))

    followers = [d.id for d in cfg.drones if d.role == "follower"]
    print("\n| follower | " + " | ".join(name for name, _ in cases) + " |")
    print("|---|" + "---|" * len(cases))
    for d in followers:
        print(f"| {d} | " + " | ".join("{:.3f} / {:.3f}".format(*mean_halves(name, d)) for name, _ in cases) + " |")
    print("(RMS v_z error to the leader [m/s], first / second half of the profile; starved flights left out)")
    homog = np.nanmean([mean_halves("homogeneous dmrac", d)[1] for d in followers])
    if "dmrac" in results and "frozen" in results:
        print(f"\ntargets (second half; homogeneous dmrac {homog:.3f} m/s):")
        for d in followers:
            a, f = mean_halves("dmrac", d)[1], mean_halves("frozen", d)[1]
            print(f"  {d}: dmrac {a:.3f} <= 1.25 x homogeneous {1.25 * homog:.3f}: {a <= 1.25 * homog};  "
                  f"vs frozen {f:.3f}: {100 * (1 - a / f):+.0f} % ")
        heavy = max(followers, key=lambda i: cfg.drone(i).sim.mass_kg or 0.0)
        if args.backend == "sitl":
            heavy = max(followers, key=lambda i: cfg.px4_params_of(i).get("SIH_MASS", 1.0))
        for r in results["dmrac"]:
            v = r["followers"].get(heavy)
            if v is None or len(v["t"]) < 10:
                continue
            tt, rr = running_rms(v["t"], v["e"], period)
            above = np.flatnonzero(rr > 1.25 * homog)
            at = tt[above[-1] + 1] if len(above) and above[-1] + 1 < len(tt) else (tt[0] if not len(above) else None)
            print(f"  {heavy} (heaviest): running RMS over {period:g} s within 1.25 x homogeneous from "
                  + (f"{at:.1f} s of profile on" if at is not None else "never"))


if __name__ == "__main__":
    main()
