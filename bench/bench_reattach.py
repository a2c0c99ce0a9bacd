"""Time-varying networks (issue 32): how the swarm flies when drones and links are lost.

Fast simulator (default): random trees of each ``--sizes`` drones (heterogeneous masses, a lab's
sensor lag and noise) over a ``--duration`` profile with as many random link losses (0.6-3 s) as
drones and a tenth of them killed; prints the switches, the live followers that flew to the end,
each follower's sync RMS to the leader against the same flight without faults (worst ratio), the
parameters' growth (largest norm over the first, worst follower; with and without the faults), and
the simulated-time speed with and without faults; then the chain with f1 killed 10 s into the
profile (switch delay, sync before/after)::

    python bench/bench_reattach.py                       # fast simulator (seconds)
    python bench/bench_reattach.py --backend mock        # real agents, mock PX4s, mosquitto: kill -9 f1
    python bench/bench_reattach.py --backend mock --victim leader   # the leader, successor f1
    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_reattach.py --backend sitl

The flights (``mock``, ``sitl``) run ``swarmctl fly --distributed`` on three_chain(.yaml /
_sitl.yaml) and ``kill -9`` the victim's agent once f2 has flown a quarter of its profile; they
print when the follower re-attached (or the successor took the lead) after the victim's last
logged tick, the holds, who flew the whole profile, the sync before and after (the agents' logs;
on SITL, SIH's ground truth too) and the tick timing.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from chain_flight import chain_data, machine, rms, rows


def fast(sizes: list[int], duration_s: float, seed: int) -> None:
    from swarmctl.config import load_swarm, resolve_config_path
    from swarmctl.control.reference import SquareWave
    from swarmctl.sim.fastsim import ControllerParams, Fault, SimDrone, simulate
    from swarmctl.sim.plant import PlantParams
    from swarmctl.sim.truth import Truth

    ctrl = ControllerParams.from_config(load_swarm(resolve_config_path("paper_lab.yaml")))
    wave, lab = SquareWave(0.3, 4.0), Truth(vz_noise_mps=0.02, vz_lag_s=0.02)
    print(f"fast simulator, the shipped paper_lab.yaml controllers, square wave 0.3 m/s / 4 s, {duration_s:g} s")
    print(f"{'drones':>6} {'switches':>8} {'killed':>6} {'flew to end':>11} {'worst sync ratio':>16} "
          f"{'gain growth (faults / none)':>27} {'x real time (faults / none)':>28}")
    for n in sizes:
        rng = random.Random(seed + n)
        drones = [SimDrone("d0", "leader", truth=lab, seed=0)]
        for i in range(1, n):
            mass = PlantParams().mass_kg * rng.uniform(0.9, 1.15)
            drones.append(SimDrone(f"d{i}", "follower", f"d{rng.randrange(i)}", plant_params=PlantParams(mass_kg=mass),
                                   truth=lab, seed=i))
        t0 = simulate(drones[:2], ctrl, wave, duration_s=2.0).profile_start_s
        faults = []
        for _ in range(n):
            start = t0 + rng.uniform(2.0, 0.85 * duration_s)
            faults.append(Fault(f"d{rng.randrange(1, n)}", start, start + rng.uniform(0.6, 3.0)))
        killed = {f"d{i}" for i in rng.sample(range(1, n), max(1, n // 10))}
        faults += [Fault(d, t0 + rng.uniform(5.0, 0.85 * duration_s), kind="agent") for d in sorted(killed)]
        a = time.perf_counter()
        res = simulate(drones, ctrl, wave, duration_s=duration_s, faults=faults)
        b = time.perf_counter()
        base = simulate(drones, ctrl, wave, duration_s=duration_s)
        c = time.perf_counter()
        live = [d for d in res.ids[1:] if d not in killed]
        to_end = sum(abs(res.ended[d][0] - res.ended["d0"][0]) < 0.05 for d in live)
        ratios, growth = [], []
        for d in live:
            i = res.index(d)
            e, e0 = res.sync_error_leader[i][res.in_profile[i]], base.sync_error_leader[i][base.in_profile[i]]
            ratios.append(rms(e) / rms(e0))
            g, g0 = res.gain_norm[i][res.in_profile[i]], base.gain_norm[i][base.in_profile[i]]
            growth.append((float(g.max() / g[0]), float(g0.max() / g0[0])))
        sim_s = res.t[-1]
        print(f"{n:>6} {sum(len(v) for v in res.links.values()):>8} {len(killed):>6} {to_end:>6}/{len(live):<4} "
              f"{max(ratios):>16.2f} {max(g for g, _ in growth):>17.2f} / {max(g for _, g in growth):<7.2f} "
              f"{sim_s / (b - a):>14.0f} / {sim_s / (c - b):<8.0f}")
    chain = [SimDrone("L", "leader", truth=lab, seed=1), SimDrone("F1", "follower", "L", truth=lab, seed=2),
             SimDrone("F2", "follower", "F1", plant_params=PlantParams(mass_kg=1.15 * PlantParams().mass_kg),
                      truth=lab, seed=3)]
    t0 = simulate(chain, ctrl, wave, duration_s=2.0).profile_start_s
    res = simulate(chain, ctrl, wave, duration_s=max(duration_s, 24.0), faults=[Fault("F1", t0 + 10.0, kind="agent")])
    (when, _, nb, why), = res.links["F2"]
    i, t = res.index("F2"), res.t
    e = res.sync_error_neighbour[i]
    print(f"chain, F1 killed 10 s into the profile: F2 follows {nb} {when - t0 - 10.0:.2f} s later ({why}); "
          f"sync RMS to its in-neighbour before {rms(e[(t > t0 + 4) & (t < t0 + 10)]):.4f}, from 1 s after "
          f"{rms(e[(t > when + 1.0) & res.in_profile[i]]):.4f} m/s")


def flight(backend: str, victim: str, duration_s: float, out: Path) -> None:
    import psutil
    import yaml

    from swarmctl.config import load_swarm
    from swarmctl.flight_log import read_events
    from swarmctl.report import summarize

    data = chain_data(backend, duration_s)
    if victim == "leader":
        data["network"] = {**data.get("network", {}), "successor": "f1"}
    cfg_path = out / "config.yaml"
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    runs = out / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none", "--graph",
                             str(cfg_path), "--runs", str(runs), "--distributed", "--json", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600.0
    run_dir = None
    try:
        while time.monotonic() < deadline:
            run_dir = next(runs.iterdir(), None) if runs.exists() else None
            if run_dir and (run_dir / "f2.csv").exists() and \
                    sum(r["mode"] == "profile" for r in rows(run_dir, "f2")) >= 50 * duration_s / 4:
                break
            if proc.poll() is not None:
                sys.exit(f"the flight ended before the kill: {proc.communicate()[1][-2000:]}")
            time.sleep(0.2)
        agent = [p for p in psutil.Process(proc.pid).children(recursive=True)
                 if "agent" in p.cmdline() and victim in p.cmdline()]
        agent[0].send_signal(signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert run_dir is not None
    cfg = load_swarm(cfg_path)
    summary = summarize(run_dir, cfg, formats=())
    last = float(rows(run_dir, victim)[-1]["t_s"])
    heir = "f1" if victim == "leader" else "f2"
    changes = [e for e in read_events(run_dir / f"{heir}.events.jsonl") if e["event"] in ("attach", "lead")]
    f2_start = next(float(r["t_s"]) for r in rows(run_dir, "f2") if r["mode"] == "profile")
    print(f"{backend}: kill -9 of {victim}'s agent {last - f2_start:.1f} s into f2's profile "
          f"(fly exit {proc.returncode})")
    for c in changes:
        print(f"  {heir}: {c['event']} {c.get('neighbour') or ''} {c['t_s'] - last:.3f} s after {victim}'s last "
              f"tick ({c['reason']})")
    for d in cfg.drones:
        modes = [(e["new"], e["reason"]) for e in read_events(run_dir / f"{d.id}.events.jsonl") if e["event"] == "mode"]
        s = summary["drones"][d.id]
        print(f"  {d.id}: holds {sum(m == 'hold' for m, _ in modes)}, ended {modes[-1] if modes else '-'}, tick p99 "
              f"{s.get('tick_p99_ms', float('nan')):.1f} ms, {s.get('ticks_late', 0)} late")
    r2 = [r for r in rows(run_dir, "f2") if r["mode"] == "profile"]
    t_change = changes[0]["t_s"] if changes else last
    e_before = [float(r["sync_err_mps"]) for r in r2 if float(r2[0]["t_s"]) + 2 < float(r["t_s"]) < last]
    e_after = [float(r["sync_err_mps"]) for r in r2 if float(r["t_s"]) > t_change + 1.0]
    print(f"  f2 sync RMS to its in-neighbour (agents' logs): before {rms(e_before):.4f}, from 1 s after "
          f"{rms(e_after):.4f} m/s")
    def f(v) -> str:
        return "-" if v is None else f"{v:.4f}"

    for d, g in summary.get("ground_truth", {}).items():
        if "true_sync_rms_mps" in g:
            print(f"  {d} ground truth: sync RMS {f(g['true_sync_rms_mps'])}"
                  + (f", before/after its graph changed {f(g['true_sync_rms_before_change_mps'])}/"
                     f"{f(g.get('true_sync_rms_after_change_mps'))}" if "true_sync_rms_before_change_mps" in g else "")
                  + " m/s")
    print("  summary:", json.dumps({d: v.get("mode") for d, v in json.loads(stdout.strip().splitlines()[-1])
                                    ["drones"].items()}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", choices=("fast", "mock", "sitl"), default="fast")
    ap.add_argument("--sizes", default="10,25,50", help="fast: graph sizes, comma-separated")
    ap.add_argument("--duration", type=float, default=60.0, help="profile length [s] (flights: 40 by default)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--victim", choices=("f1", "leader"), default="f1", help="flights: whose agent is killed")
    args = ap.parse_args()
    print("machine:", machine())
    if args.backend == "fast":
        fast([int(s) for s in args.sizes.split(",")], args.duration, args.seed)
        return
    with tempfile.TemporaryDirectory(prefix="swarmctl-reattach-") as tmp:
        flight(args.backend, args.victim, args.duration if args.duration != 60.0 else 40.0, Path(tmp))


if __name__ == "__main__":
    main()
